//! Determinism of the whole core: a frame cut into any tiles and sample ranges, traced on
//! any number of threads and merged in any order, is bit-identical to one render; and the
//! bits of a small render are pinned so any change to them is made on purpose.

use rackfocus_core::render::{render_region, tiles, Region};
use rackfocus_core::sampling::mix64;
use rackfocus_core::{Film, Scene};

mod common;
use common::{parse as scene, render_with};

/// A small scene that exercises every material, an area light, a point light, a mesh-like
/// quad, the lens with blades and a Gaussian filter.
const SCENE: &str = r#"
[camera]
look_from = [0, 1, -4]
look_at = [0, 0.8, 0]
vfov = 40
lens_radius = 0.08
blades = 6
focus_distance = 4

[image]
width = 40
height = 30
spp = 12
filter = "gaussian"
seed = 7

[render]
max_depth = 6
outputs = ["depth", "normal", "albedo"]

[environment]
radiance = [0.3, 0.35, 0.4]

[materials.white]
type = "diffuse"
albedo = [0.8, 0.8, 0.8]
[materials.metal]
type = "conductor"
albedo = [0.9, 0.7, 0.4]
roughness = 0.3
[materials.glass]
type = "dielectric"
[materials.lamp]
type = "emissive"
radiance = [8, 8, 6]

[[shapes]]
type = "quad"
origin = [-5, 0, -5]
edge_u = [0, 0, 10]
edge_v = [10, 0, 0]
material = "white"
[[shapes]]
type = "sphere"
center = [-0.8, 0.5, 0]
radius = 0.5
material = "metal"
[[shapes]]
type = "sphere"
center = [0.7, 0.5, 0.5]
radius = 0.5
material = "glass"
[[shapes]]
type = "quad"
origin = [-0.5, 3, -0.5]
edge_u = [1, 0, 0]
edge_v = [0, 0, 1]
material = "lamp"

[[lights]]
type = "point"
position = [2, 2, -2]
intensity = [3, 3, 3]
"#;

fn full(scene: &Scene, threads: usize, tile: u32) -> Film {
    render_with(scene, threads, tile)
}

#[test]
fn thread_counts_and_tile_sizes_give_the_same_bits() {
    let s = scene(SCENE);
    let reference = full(&s, 1, 16);
    for (threads, tile) in [(2, 16), (7, 16), (2, 5), (7, 1), (3, 64)] {
        let f = full(&s, threads, tile);
        assert_eq!(
            f.digest(),
            reference.digest(),
            "{threads} threads, tile {tile}"
        );
        assert_eq!(f, reference);
    }
}

/// The frame in bands, as `render_bands` hands it on.
fn bands(s: &Scene, threads: usize, tile: u32) -> Vec<Film> {
    let opts = rackfocus_core::RenderOptions {
        threads,
        tile,
        frame: 1,
        s0: 0,
        s1: s.settings.spp as u64,
    };
    let mut out = Vec::new();
    rackfocus_core::render_bands(s, &opts, None, None, &mut |b| out.push(b)).expect("render");
    out
}

#[test]
fn bands_come_top_to_bottom_and_are_the_rows_of_the_film() {
    let s = scene(SCENE);
    let reference = full(&s, 1, 16);
    for (threads, tile) in [(1, 16), (2, 7), (3, 1), (2, 64)] {
        let got = bands(&s, threads, tile);
        let mut y = 0;
        let mut whole = Film::new(0, 0, reference.width, reference.height, reference.aovs);
        for b in &got {
            assert_eq!((b.x0, b.y0, b.width), (0, y, reference.width));
            assert_eq!(
                b.height,
                tile.min(reference.height - y),
                "{threads} threads"
            );
            y += b.height;
            whole.merge(b);
        }
        assert_eq!(y, reference.height);
        assert_eq!(whole, reference, "{threads} threads, tile {tile}");
    }
    // Kept as means, band by band: the same digest, means and counts as the whole film.
    let s = scene(&SCENE.replace("outputs = [\"depth\", \"normal\", \"albedo\"]", ""));
    assert!(!s.settings.aovs.any());
    let reference = full(&s, 2, 16);
    let mut means = rackfocus_core::FrameMeans::new(0, 0, reference.width, reference.height);
    for b in bands(&s, 2, 8) {
        assert!(!means.is_complete());
        means.add_band(&b);
    }
    assert!(means.is_complete());
    assert_eq!(means.digest(), reference.digest());
    assert_eq!(means.rgb_interleaved(), reference.rgb());
    let counts: Vec<f32> = reference.pixels.iter().map(|p| p.count as f32).collect();
    assert_eq!(means.spp, counts);
    assert_eq!(means.invalid_samples(), reference.invalid_samples());
}

#[test]
#[should_panic(expected = "next whole rows")]
fn a_band_out_of_order_is_refused() {
    let s = scene(&SCENE.replace("outputs = [\"depth\", \"normal\", \"albedo\"]", ""));
    let got = bands(&s, 1, 8);
    let mut means = rackfocus_core::FrameMeans::new(0, 0, s.settings.width, s.settings.height);
    means.add_band(&got[1]);
}

#[test]
fn random_partitions_merged_in_random_orders_give_the_same_bits() {
    let s = scene(SCENE);
    let set = &s.settings;
    let reference = full(&s, 2, 8);
    let mut rng = 12345u64;
    let mut next = |n: u64| {
        rng = mix64(rng);
        rng % n
    };
    for trial in 0..6 {
        // Random tile size, and each tile's samples cut into random ranges.
        let tile = 1 + next(17) as u32;
        let mut units: Vec<Region> = Vec::new();
        for t in tiles(set.width, set.height, tile, 0, set.spp as u64) {
            let mut s0 = 0;
            while s0 < set.spp as u64 {
                let s1 = (s0 + 1 + next(set.spp as u64)).min(set.spp as u64);
                units.push(Region { s0, s1, ..t });
                s0 = s1;
            }
        }
        // Shuffle the order of arrival.
        for i in (1..units.len()).rev() {
            let j = next(i as u64 + 1) as usize;
            units.swap(i, j);
        }
        let mut film = Film::new(0, 0, set.width, set.height, set.aovs);
        for u in &units {
            film.merge(&render_region(&s, 1, u, None).0);
        }
        assert_eq!(
            film.digest(),
            reference.digest(),
            "trial {trial}, tile {tile}"
        );
    }
}

#[test]
fn the_frame_is_part_of_every_sample_address() {
    let s = scene(SCENE);
    let r = Region {
        x0: 10,
        y0: 10,
        width: 4,
        height: 4,
        s0: 0,
        s1: 4,
    };
    let a = render_region(&s, 1, &r, None).0;
    let b = render_region(&s, 2, &r, None).0;
    assert_ne!(a.digest(), b.digest());
}

/// Samples traced together, their paths' bounces taken in turn, give exactly what each
/// traced alone gives: radiance, auxiliary values and rays, for every material and light of
/// the scene, whichever path ends first.
#[test]
fn paths_traced_together_are_each_traced_alone() {
    // And with a moving camera: the render loop decides it once a region, these at each call.
    let moving = SCENE.replacen(
        "focus_distance = 4\n",
        "focus_distance = 4\nshutter = [0.2, 0.9]\n\n[camera.motion_end]\n\
         look_from = [0.3, 1.1, -4]\nlook_at = [0.1, 0.8, 0]\n",
        1,
    );
    for s in [scene(SCENE), scene(&spectral(SCENE)), scene(&moving)] {
        paths_traced_together_are_each_traced_alone_in(&s);
    }
    let s = scene(&moving);
    assert!(s.shutter.is_some() && s.camera_for(0).motion.is_some());
    // The render loop's samples are these calls' samples, in every pixel (the frame is
    // frame 1, whose seeds `sample_frame` gives).
    assert_eq!(
        first_difference(&full(&s, 1, 12), &frame_by_calls(&s)),
        None
    );
}

/// The scene's frame 1 as `trace_pixel_sample` traces it, a sample at a time.
fn frame_by_calls(s: &Scene) -> Film {
    use rackfocus_core::integrator::trace_pixel_sample;
    let camera = s.camera_for(1);
    let (w, h) = (s.settings.width, s.settings.height);
    let mut film = Film::new(0, 0, w, h, s.settings.aovs);
    let frame = s.settings.sample_frame(1);
    for y in 0..h {
        for x in 0..w {
            let seed =
                rackfocus_core::sampling::PixelSampler::pixel_seed(s.settings.seed, frame, x, y);
            for i in 0..s.settings.spp as u64 {
                film.add(x, y, &trace_pixel_sample(s, camera, seed, x, y, i).0);
            }
        }
    }
    film
}

/// The first channel of `a`'s pixels whose bits differ from `b`'s.
fn first_difference(a: &Film, b: &Film) -> Option<usize> {
    let (a, b) = (a.rgb(), b.rgb());
    assert_eq!(a.len(), b.len());
    (0..a.len()).find(|&i| a[i].to_bits() != b[i].to_bits())
}

fn paths_traced_together_are_each_traced_alone_in(s: &Scene) {
    use rackfocus_core::integrator::{trace_pixel_sample, trace_pixel_samples};
    let camera = s.camera_for(0);
    let bits = |(v, st): (
        rackfocus_core::film::SampleValue,
        rackfocus_core::integrator::SampleStats,
    )| {
        let v3 = |a: glam::Vec3A| a.to_array().map(f32::to_bits);
        (
            v3(v.radiance),
            v.depth.to_bits(),
            v3(v.normal),
            v3(v.albedo),
            st.rays,
        )
    };
    let mut rays = 0;
    for (x, y) in [(3, 2), (20, 15), (31, 8), (12, 27), (39, 29)] {
        let seed = rackfocus_core::sampling::PixelSampler::pixel_seed(s.settings.seed, 0, x, y);
        let alone = |i: u64| bits(trace_pixel_sample(s, camera, seed, x, y, i));
        for i in [0u64, 5, 1 << 20] {
            let two = trace_pixel_samples::<2>(s, camera, seed, x, y, i);
            let three = trace_pixel_samples::<3>(s, camera, seed, x, y, i);
            let lanes = two.iter().zip(0u64..).chain(three.iter().zip(0u64..));
            for (&got, k) in lanes {
                let want = alone(i + k);
                assert_eq!(bits(got), want, "pixel ({x}, {y}) sample {i}+{k}");
                rays += got.1.rays;
            }
        }
    }
    // 75 samples, some of whose paths go on past their first hit.
    assert!(rays > 5 * 3 * 5);
}

/// A layered material's next-event estimate in the render loop traces its shadow ray before
/// the material's walks (`render::layered_region`); the per-sample calls evaluate first, as
/// for every other material. The same bits either way, pixel by pixel, on a coated floor
/// that the spheres shadow and a coated metal sphere.
#[test]
fn layered_materials_give_the_same_bits_whether_their_shadow_rays_go_first() {
    let text = SCENE
        .replacen(
            "[materials.white]\ntype = \"diffuse\"\n",
            "[materials.white]\ntype = \"coated-diffuse\"\nroughness = 0.3\n",
            1,
        )
        .replacen(
            "[materials.metal]\ntype = \"conductor\"\nalbedo = [0.9, 0.7, 0.4]\nroughness = 0.3\n",
            "[materials.metal]\ntype = \"coated-conductor\"\nalbedo = [0.9, 0.7, 0.4]\nmetal_roughness = 0.3\n",
            1,
        );
    let s = scene(&text);
    assert!(s.has_layered(), "the scene has its layered materials");
    let f = full(&s, 1, 16);
    assert_eq!(first_difference(&f, &frame_by_calls(&s)), None);
    assert_ne!(
        f.digest(),
        full(&scene(SCENE), 1, 16).digest(),
        "the coats change the image"
    );
}

/// The pinned bits of a small render. If an intended change to sampling, geometry or
/// shading alters them, update the constant in the same commit and say why.
#[test]
fn golden_render_hash() {
    let s = scene(SCENE);
    let f = full(&s, 2, 16);
    let hex: String = f.digest().iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(f.invalid_samples(), 0);
    assert_eq!(hex, GOLDEN, "the render's bits changed");
}

const GOLDEN: &str = "4a038b925b1acf7feb5e91d00bdf81ed4661eaeef5aaa147544312aea19d1aec";

/// `scene` with the spectral mode on.
fn spectral(scene: &str) -> String {
    scene.replacen("[render]\n", "[render]\nspectral = true\n", 1)
}

/// The spectral mode keeps every promise the RGB path does: any threads and tiles give the
/// same bits, and its bits are pinned (a change says why in its commit).
#[test]
fn golden_hash_of_the_spectral_mode() {
    let s = scene(&spectral(SCENE));
    assert!(s.settings.spectral());
    let (one, two) = (full(&s, 1, 8), full(&s, 2, 16));
    assert_eq!(one.digest(), two.digest());
    assert_eq!(one.invalid_samples(), 0);
    let rgb = full(&scene(SCENE), 2, 16);
    let mean = |f: &Film| f.rgb().iter().map(|&v| v as f64).sum::<f64>();
    let (m_spectral, m_rgb) = (mean(&one), mean(&rgb));
    assert!(
        (m_spectral / m_rgb - 1.0).abs() < 0.1,
        "the same scene, near the same brightness: {m_spectral} against {m_rgb}"
    );
    assert_eq!(
        hex(&one),
        GOLDEN_SPECTRAL,
        "the spectral mode's bits changed"
    );
}

const GOLDEN_SPECTRAL: &str = "21ba606a64e9fa876183275168215e2248ddfd76c16781cf2796de79803091db";

fn furnace(albedo: f32, nee: &str, sampler: &str) -> (f64, f64) {
    let text = format!(
        r#"
[camera]
look_from = [0, 0, -3]
look_at = [0, 0, 0]
vfov = 30
[image]
width = 16
height = 16
spp = 64
sampler = "{sampler}"
[render]
max_depth = 50
environment_nee = "{nee}"
[environment]
radiance = [1, 1, 1]
[materials.m]
type = "diffuse"
albedo = [{albedo}, {albedo}, {albedo}]
[[shapes]]
type = "sphere"
center = [0, 0, 0]
radius = 1
material = "m"
"#
    );
    let s = scene(&text);
    let f = full(&s, 2, 8);
    let rgb = f.rgb();
    let n = rgb.len() as f64;
    let mean = rgb.iter().map(|&v| v as f64).sum::<f64>() / n;
    let max_dev = rgb
        .iter()
        .map(|&v| (v as f64 - albedo as f64).abs())
        .fold(0.0, f64::max);
    (mean, max_dev)
}

#[test]
fn white_furnace() {
    // A convex diffuse sphere in a uniform environment of radiance 1 reflects `albedo`
    // everywhere: with BSDF sampling alone exactly (one bounce, then the sky); with the
    // environment also sampled by NEE and combined by MIS, within noise. Pixels that
    // see the sky directly are 1; with albedo 1 every pixel is 1.
    let (mean, dev) = furnace(1.0, "off", "sobol");
    assert!(
        (mean - 1.0).abs() < 1e-5 && dev < 1e-4,
        "mean {mean}, dev {dev}"
    );
    for sampler in ["sobol", "independent"] {
        let (mean, _) = furnace(1.0, "on", sampler);
        // 16x16 pixels x 64 spp; per-sample std of the MIS estimate is < 0.5, so the
        // mean's std is < 0.5 / 128 = 0.004: 4 sigma = 0.016.
        assert!((mean - 1.0).abs() < 0.016, "{sampler}: mean {mean}");
    }
}

/// A spot light's cone (its cosines are computed at load) in view, falloff edge included.
const SPOT: &str = r#"
[camera]
look_from = [0, 3, 0]
look_at = [0, 0, 0]
up = [0, 0, 1]
vfov = 60
lens_radius = 0.05
focus_distance = 3
[image]
width = 32
height = 32
spp = 8
[render]
max_depth = 3
[materials.m]
type = "diffuse"
albedo = [0.6, 0.6, 0.6]
[[shapes]]
type = "quad"
origin = [-5, 0, -5]
edge_u = [0, 0, 10]
edge_v = [10, 0, 0]
material = "m"
[[lights]]
type = "spot"
position = [0, 2, 0]
target = [0.2, 0, 0.1]
intensity = [8, 8, 8]
cone_angle = 20
cone_delta = 5
"#;

/// A pbrt-v4 scene whose import does trigonometry and exponentials: a portrait frame
/// (the field of view is converted from the shorter side: tan and atan), a disk (its
/// outline: sin and cos) and a black-body spot light (Planck's law: exp).
const PBRT: &str = r#"
LookAt 0 1.2 -4  0 0.5 0  0 1 0
Camera "perspective" "float fov" [35] "float lensradius" [0.03] "float focaldistance" [4]
Film "rgb" "integer xresolution" [24] "integer yresolution" [40]
WorldBegin
LightSource "spot" "blackbody I" [3000] "point3 from" [0 3 0] "point3 to" [0 0 0]
  "float coneangle" [30] "float conedelta" [5] "float scale" [4]
AttributeBegin
  Material "diffuse" "rgb reflectance" [0.5 0.5 0.5]
  Translate 0 0.5 0
  Shape "sphere" "float radius" [0.5]
AttributeEnd
AttributeBegin
  Material "diffuse" "rgb reflectance" [0.4 0.4 0.4]
  Rotate -90 1 0 0
  Shape "disk" "float radius" [3]
AttributeEnd
"#;

fn hex(f: &rackfocus_core::Film) -> String {
    f.digest().iter().map(|b| format!("{b:02x}")).collect()
}

/// The pinned bits of the two scenes above: scene loading's maths is portable too
/// (crates/core/clippy.toml forbids the platform's). Update with a commit that says why.
#[test]
fn golden_hashes_of_a_spot_light_and_a_pbrt_import() {
    let spot = full(&scene(SPOT), 2, 16);
    assert_eq!(spot.invalid_samples(), 0);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("golden.pbrt");
    std::fs::write(&p, PBRT).unwrap();
    let opts = rackfocus_scene::LoadOptions::default();
    let (pbrt, _warnings) =
        rackfocus_scene::load_scene_with(&p, &rackfocus_scene::Overrides::default(), &opts)
            .expect("the pbrt scene loads");
    let (w, h) = (pbrt.settings.width, pbrt.settings.height);
    assert_eq!((w, h), (24, 40), "the portrait frame");
    let opts = rackfocus_core::RenderOptions {
        threads: 2,
        tile: 16,
        frame: 1,
        s0: 0,
        s1: 8,
    };
    let imported = rackfocus_core::render(&pbrt, &opts, None, None).unwrap().0;
    assert_eq!(imported.invalid_samples(), 0);
    assert!(
        imported.rgb().iter().any(|&v| v > 0.0),
        "the spot lights the scene"
    );
    assert_eq!(
        [hex(&spot), hex(&imported)],
        [GOLDEN_SPOT, GOLDEN_PBRT],
        "the bits changed"
    );
}

const GOLDEN_SPOT: &str = "36f7143143391369cf1e378e899872e8f78ff5f2897a7d790d27ffdc06c4446f";
const GOLDEN_PBRT: &str = "8bc9e0b922b2218cf740325869d978a0a2787a9055f696eb240b3fceb5a2f19e";
