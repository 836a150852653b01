//! Adaptive sampling: the same samples for every pixel however the frame is split, a sky
//! that stops at the minimum, and a threshold that means what it says.

mod common;

use common::*;

/// A sphere in front of the lens, out of focus, under a sky: blurred edges are noisy,
/// the sky is not.
fn scene(threshold: f64, spp: u32) -> String {
    format!(
        r#"
[camera]
look_from = [0, 1, 0]
look_at = [0, 1, 5]
vfov = 40
lens_radius = 0.2
focus_distance = 8
[image]
width = 40
height = 30
spp = {spp}
[sampler]
noise_threshold = {threshold}
min_spp = 8
[environment]
radiance = [1, 1, 1]
[materials.red]
type = "diffuse"
albedo = [0.8, 0.2, 0.2]
[[shapes]]
type = "sphere"
center = [0.4, 1, 4]
radius = 0.8
material = "red"
[[shapes]]
type = "sphere"
center = [0, -100, 5]
radius = 100
material = "red"
"#
    )
}

#[test]
fn an_adaptive_render_is_the_same_for_any_threads_and_tiles() {
    let s = parse(&scene(0.05, 256));
    let want = render_with(&s, 1, 16);
    let counts: Vec<u64> = want.pixels.iter().map(|p| p.count).collect();
    assert!(counts.contains(&8), "some pixels stop at min_spp");
    assert!(counts.iter().any(|&c| c > 8), "some take more");
    assert!(counts
        .iter()
        .all(|&c| [8, 16, 32, 64, 128, 256].contains(&c)));
    for (threads, tile) in [(2, 16), (7, 16), (2, 61), (7, 61), (1, 5)] {
        let got = render_with(&s, threads, tile);
        assert!(
            got.pixels == want.pixels,
            "{threads} threads, tile {tile}: the image differs"
        );
    }
}

#[test]
fn a_constant_sky_converges_at_the_minimum_everywhere() {
    let s = parse(
        "[camera]\nlook_from = [0, 1, 0]\nlook_at = [0, 1, 5]\nlens_radius = 0.1\n\
         [image]\nwidth = 24\nheight = 16\nspp = 512\n[sampler]\nnoise_threshold = 0.001\n\
         [environment]\nradiance = [0.3, 0.6, 1]\n",
    );
    let f = render_film(&s);
    let min = rackfocus_core::adaptive::DEFAULT_MIN_SPP as u64;
    assert!(
        f.pixels.iter().all(|p| p.count == min),
        "the default min_spp ({min}) everywhere"
    );
}

/// The relative error of each pixel against a reference, where the pixel stopped early.
#[test]
fn the_threshold_bounds_the_measured_error() {
    let t = 0.04;
    let reference = render_film(&parse(&scene(0.0, 8192)));
    let f = render_film(&parse(&scene(t, 4096)));
    let (mut sq, mut n, mut stopped) = (0.0, 0, 0);
    for (p, r) in f.pixels.iter().zip(&reference.pixels) {
        if p.count >= 4096 {
            continue;
        }
        stopped += 1;
        // The estimator's measure: each channel's error over its brightness and the
        // dark floor, the channels' mean square (the relative MSE `bench error` reports).
        let (m, mr) = (p.mean(), r.mean());
        let f2 = rackfocus_core::adaptive::DARK_FLOOR.powi(2);
        sq += (0..3)
            .map(|c| ((m[c] - mr[c]) as f64).powi(2) / ((mr[c] as f64).powi(2) + f2))
            .sum::<f64>()
            / 3.0;
        n += 1;
    }
    let rms = (sq / n.max(1) as f64).sqrt();
    assert!(
        stopped > 600,
        "most pixels stop before the maximum ({stopped})"
    );
    // Stopped pixels' own estimate was below t (their neighbours' too), so their error
    // against the reference should be about t or less; 1.5 t leaves room for the
    // estimate's own noise at few samples and the reference's.
    assert!(
        rms < 1.5 * t,
        "RMS relative error {rms:.4} of stopped pixels vs T = {t}"
    );
    assert!(
        rms > 0.05 * t,
        "the estimate is not absurdly pessimistic ({rms:.5})"
    );
}
