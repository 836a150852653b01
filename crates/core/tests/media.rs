//! Participating media checked against what they must do: the transmittance of a slab as
//! Beer-Lambert's law gives it, energy kept by a scattering medium of albedo 1 (alone and
//! inside glass) under a uniform sky, and the same bits on any split of the frame.
// Beer-Lambert's law uses the platform's exp: it judges renders, it decides no sample.
#![allow(clippy::disallowed_methods)]

use rackfocus_core::Scene;

mod common;
use common::{parse as scene, render_film, render_with};

/// Per channel, the mean of the frame.
fn channel_means(s: &Scene) -> [f64; 3] {
    let rgb = render_film(s).rgb();
    let n = (rgb.len() / 3) as f64;
    let mut m = [0.0f64; 3];
    for px in rgb.chunks(3) {
        for c in 0..3 {
            m[c] += px[c] as f64 / n;
        }
    }
    m
}

/// A narrow view through a slab of absorbing medium 2 units thick (between two quads
/// that only bound it) at an emitter of radiance 1.
fn slab(sigma_a: [f64; 3], sigma_s: [f64; 3], sampler: &str) -> String {
    format!(
        r#"
[camera]
look_from = [0, 0, 0]
look_at = [0, 0, 1]
vfov = 2
[image]
width = 16
height = 16
spp = 256
sampler = "{sampler}"
[render]
max_depth = 0
[media.fog]
type = "homogeneous"
sigma_a = {sigma_a:?}
sigma_s = {sigma_s:?}
[materials.light]
type = "emissive"
radiance = [1, 1, 1]
[materials.boundary]
type = "interface"
# The near face's normal points at the camera, the far face's away: inside is between.
[[shapes]]
type = "quad"
origin = [-50, -50, 1]
edge_u = [0, 100, 0]
edge_v = [100, 0, 0]
material = "boundary"
medium = {{ inside = "fog" }}
[[shapes]]
type = "quad"
origin = [-50, -50, 3]
edge_u = [100, 0, 0]
edge_v = [0, 100, 0]
material = "boundary"
medium = {{ inside = "fog" }}
[[shapes]]
type = "quad"
origin = [-50, -50, 5]
edge_u = [0, 100, 0]
edge_v = [100, 0, 0]
material = "light"
"#
    )
}

#[test]
fn a_slab_transmits_as_beer_lambert_says() {
    // Rays leave at most 1 degree off the axis: the path through the slab is 2 to
    // 2.0003 long. Each sample's estimate is 0 or T/P, unbiased for T; 65,536 samples
    // of a quantity in [0, 3] leave a 4-sigma error under 0.02 of T.
    let sigma = [0.1, 0.5, 1.0];
    for sampler in ["sobol", "independent"] {
        let m = channel_means(&scene(&slab(sigma, [0.0; 3], sampler)));
        for c in 0..3 {
            let want = (-sigma[c] * 2.0001f64).exp();
            assert!(
                (m[c] / want - 1.0).abs() < 0.02,
                "{sampler}: channel {c}: {} against exp(-{} x 2) = {want}",
                m[c],
                sigma[c]
            );
        }
    }
    // Scattering out of the beam removes light as absorption does (max_depth 0: no
    // scattered light comes back).
    let m = channel_means(&scene(&slab([0.0; 3], sigma, "sobol")));
    for c in 0..3 {
        let want = (-sigma[c] * 2.0001f64).exp();
        assert!((m[c] / want - 1.0).abs() < 0.02, "scattering {c}: {}", m[c]);
    }
    // A vacuum slab (no media at all) is invisible: exactly the emitter.
    let clear = slab([0.0; 3], [0.0; 3], "sobol");
    assert_eq!(channel_means(&scene(&clear)), [1.0; 3]);
}

/// A ball of medium (or of glass filled with it) under a uniform sky of radiance 1.
fn furnace(sigma_s: [f64; 3], material: &str, nee: &str, spectral: bool) -> String {
    format!(
        r#"
[camera]
look_from = [0, 0, -3]
look_at = [0, 0, 0]
vfov = 30
[image]
width = 16
height = 16
spp = 64
[render]
max_depth = 1000
environment_nee = "{nee}"
spectral = {spectral}
[environment]
radiance = [1, 1, 1]
[media.cloud]
type = "homogeneous"
sigma_a = [0, 0, 0]
sigma_s = {sigma_s:?}
g = 0.6
[materials.interface]
type = "interface"
[materials.glass]
type = "dielectric"
ior = 1.5
[[shapes]]
type = "sphere"
center = [0, 0, 0]
radius = 1
material = "{material}"
medium = {{ inside = "cloud" }}
"#
    )
}

#[test]
fn a_scattering_medium_of_albedo_one_keeps_the_energy() {
    // Without light sampling every path ends in the sky with weight 1 (to rounding):
    // a grey medium's collision weight is sigma_s / sigma_t = 1, and glass only turns
    // light (its radiance scale going in is undone coming out).
    for material in ["interface", "glass"] {
        let rgb = render_film(&scene(&furnace([2.0; 3], material, "off", false))).rgb();
        let dev = rgb
            .iter()
            .map(|&v| (v as f64 - 1.0).abs())
            .fold(0.0, f64::max);
        assert!(dev < 1e-3, "{material}: a pixel is {dev} from 1");
    }
    // A coloured medium weighs each collision per channel, and the sky sampled by NEE
    // adds MIS: 1 on average. 16x16 pixels x 64 spp, per-sample deviation well under 1:
    // 4 sigma of the mean is under 0.016.
    for (sigma_s, nee) in [
        ([2.0; 3], "on"),
        ([0.5, 2.0, 4.0], "off"),
        ([0.5, 2.0, 4.0], "on"),
    ] {
        let m = channel_means(&scene(&furnace(sigma_s, "interface", nee, false)));
        for (c, v) in m.iter().enumerate() {
            assert!(
                (v - 1.0).abs() < 0.016,
                "{sigma_s:?}, NEE {nee}: channel {c} {v}"
            );
        }
    }
    // In the spectral mode the medium is lifted to the path's wavelengths; a grey one
    // stays grey, and the sky comes out white.
    let m = channel_means(&scene(&furnace([2.0; 3], "glass", "on", true)));
    for (c, v) in m.iter().enumerate() {
        assert!((v - 1.0).abs() < 0.02, "spectral: channel {c} {v}");
    }
}

#[test]
fn a_scene_with_media_gives_the_same_bits_on_any_split() {
    let mut text = furnace([0.5, 2.0, 4.0], "glass", "on", false);
    text = text.replace("spp = 64", "spp = 8");
    // A diffuse floor and a light in fog, which the camera is in, too.
    text.push_str(
        r#"
[media.fog]
type = "homogeneous"
sigma_a = [0.01, 0.02, 0.03]
sigma_s = [0.1, 0.1, 0.1]
le = [0.5, 0.2, 0.1]
[materials.floor]
type = "diffuse"
albedo = [0.5, 0.5, 0.5]
[[shapes]]
type = "quad"
origin = [-4, -1, -4]
edge_u = [0, 0, 8]
edge_v = [8, 0, 0]
material = "floor"
[[lights]]
type = "point"
position = [0, 3, -1]
intensity = [5, 5, 5]
"#,
    );
    text = text.replace("vfov = 30", "vfov = 30\nmedium = \"fog\"");
    let s = scene(&text);
    let a = render_with(&s, 1, 4);
    let b = render_with(&s, 2, 16);
    assert!(a.total_samples() > 0);
    assert_eq!(a.rgb(), b.rgb(), "the split changed the image");
    let lit = a.rgb().iter().filter(|&&v| v > 0.0).count();
    assert!(lit > 0, "the fogged scene is black");
}
