//! Depth of field checked against the thin-lens formulas: blur-circle size, aperture
//! shape, the uniform-radius centre weighting, sharpness on the focal plane, plane against
//! sphere focus, and energy through the lens. Tolerances come from the geometry (a pixel
//! of quantisation) or from the noise of the estimate, not guesses.
// The formulas use the platform's trigonometry: they judge renders, they decide no sample.
#![allow(clippy::disallowed_methods)]

use rackfocus_core::Scene;

mod common;
use common::{parse as scene, render_film};

fn luminance_image(s: &Scene) -> Vec<f64> {
    let rgb = render_film(s).rgb();
    rgb.chunks(3)
        .map(|c| (c[0] + c[1] + c[2]) as f64 / 3.0)
        .collect()
}

const N: usize = 101;
const TAN_HALF: f64 = 0.17632698; // tan(10 degrees): vfov 20

/// A tiny emitter on the axis at distance `s`, focus at `f`, lens radius `r`.
fn point_light(s: f64, f: f64, r: f64, extra: &str) -> String {
    format!(
        "[camera]\nlook_from = [0, 0, 0]\nlook_at = [0, 0, 1]\nvfov = 20\nlens_radius = {r}\nfocus_distance = {f}\n{extra}\n[image]\nwidth = {N}\nheight = {N}\nspp = 256\n[render]\nmax_depth = 0\n[materials.l]\ntype = \"emissive\"\nradiance = [1000, 1000, 1000]\n[[shapes]]\ntype = \"sphere\"\ncenter = [0, 0, {s}]\nradius = {}\nmaterial = \"l\"\n",
        s * 0.01
    )
}

/// Predicted blur-circle diameter in pixels: a point at depth s seen through a lens of
/// radius R focused at f spreads over R |1/f - 1/s| in units of the film plane at z = 1.
fn predicted_diameter(s: f64, f: f64, r: f64) -> f64 {
    2.0 * r * (1.0 / f - 1.0 / s).abs() / TAN_HALF * (N as f64 / 2.0)
}

/// Full width at half maximum along the centre row and column, with linear interpolation at
/// the two crossings. Blurring a sharp edge with the emitter's own small disc spreads it
/// symmetrically about the edge, so the half-maximum points stay on the blur circle.
fn widths(img: &[f64]) -> (f64, f64) {
    let c = N / 2;
    let line = |get: &dyn Fn(usize) -> f64| -> f64 {
        let peak = (c - 2..=c + 2).map(get).sum::<f64>() / 5.0;
        let half = peak / 2.0;
        let mut left = 0.0;
        for x in (1..=c).rev() {
            if get(x - 1) < half {
                left = (x - 1) as f64 + (half - get(x - 1)) / (get(x) - get(x - 1));
                break;
            }
        }
        let mut right = 0.0;
        for x in c..N - 1 {
            if get(x + 1) < half {
                right = x as f64 + (get(x) - half) / (get(x) - get(x + 1));
                break;
            }
        }
        right - left
    };
    // Averaged over the three central rows (columns) to tame the noise at the edges.
    let rows = (c - 1..=c + 1)
        .map(|r| line(&|x| img[r * N + x]))
        .sum::<f64>()
        / 3.0;
    let cols = (c - 1..=c + 1)
        .map(|k| line(&|y| img[y * N + k]))
        .sum::<f64>()
        / 3.0;
    (rows, cols)
}

#[test]
fn blur_circle_matches_the_thin_lens_formula() {
    for (s, f, r) in [
        (10.0, 5.0, 0.5),
        (4.0, 8.0, 0.3),
        (20.0, 4.0, 0.2),
        (3.0, 6.0, 0.15),
    ] {
        let img = luminance_image(&scene(&point_light(s, f, r, "")));
        let (w, h) = widths(&img);
        let d = predicted_diameter(s, f, r);
        assert!(d > 8.0 && d < N as f64 - 4.0, "test setup: diameter {d}");
        // One pixel: the box filter and the pixel grid quantise the edge.
        assert!(
            (w - d).abs() < 1.0 && (h - d).abs() < 1.0,
            "s {s} f {f} R {r}: measured {w:.2} x {h:.2}, predicted {d:.2}"
        );
    }
}

#[test]
fn six_blades_make_a_hexagon() {
    let (s, f, r) = (10.0, 5.0, 0.5);
    let d = predicted_diameter(s, f, r);
    let img = luminance_image(&scene(&point_light(
        s,
        f,
        r,
        "blades = 6\nblade_rotation = 0",
    )));
    let (w, h) = widths(&img);
    // A vertex on the right vector: flat-to-flat (cos 30 of the diameter) up, where the
    // edges are straight and the half-maximum sits on them; vertex-to-vertex across, where
    // the emitter's own extent rounds the corner inward by up to half its image (2.9 px).
    assert!(
        (h - d * 0.8660254).abs() < 1.0,
        "up {h} vs {}",
        d * 0.8660254
    );
    assert!(
        w > d - 3.0 && w < d + 1.0 && w > h + 2.0,
        "across {w} vs {d}"
    );
}

#[test]
fn uniform_radius_lens_sampling_is_centre_weighted() {
    let (s, f, r) = (10.0, 5.0, 0.5);
    let d = predicted_diameter(s, f, r);
    let at = |img: &[f64], dx: usize| img[(N / 2) * N + N / 2 + dx];
    let uniform = luminance_image(&scene(&point_light(s, f, r, "")));
    let crowded = luminance_image(&scene(&point_light(
        s,
        f,
        r,
        "lens_sampling = \"uniform-radius\"",
    )));
    let half = (d / 4.0) as usize;
    // Concentric: flat disc (centre and half radius equal within noise);
    // uniform radius: density 1/r, the centre far brighter than half-way out.
    assert!((at(&uniform, 0) / at(&uniform, half) - 1.0).abs() < 0.25);
    assert!(
        at(&crowded, 0) > 3.0 * at(&crowded, half),
        "{} vs {}",
        at(&crowded, 0),
        at(&crowded, half)
    );
}

#[test]
fn energy_through_the_lens_does_not_depend_on_the_aperture() {
    // Depth of field spreads the light; it neither brightens nor darkens the image.
    let total = |r: f64| {
        luminance_image(&scene(&point_light(10.0, 5.0, r, "")))
            .iter()
            .sum::<f64>()
    };
    let pinhole = total(0.0);
    for r in [0.1, 0.3, 0.5] {
        let t = total(r);
        assert!((t / pinhole - 1.0).abs() < 0.01, "R {r}: {t} vs {pinhole}");
    }
}

/// A checkerboard on the plane z = f facing the camera.
fn checker_plane(r: f64, surface: &str) -> String {
    let r = r * 3.75;
    format!(
        "[camera]\nlook_from = [0, 0, 0]\nlook_at = [0, 0, 1]\nvfov = 60\nlens_radius = {r}\nfocus_distance = 5\nfocus_surface = \"{surface}\"\n[image]\nwidth = {N}\nheight = {N}\nspp = 64\n[render]\nmax_depth = 1\n[environment]\nradiance = [1, 1, 1]\n[textures.c]\ntype = \"checkerboard\"\ntex1 = [1, 1, 1]\ntex2 = [0, 0, 0]\nuscale = 10\nvscale = 10\n[materials.m]\ntype = \"diffuse\"\ntexture = \"c\"\n[[shapes]]\ntype = \"triangle-mesh\"\npositions = [[-10, -10, 5], [10, -10, 5], [10, 10, 5], [-10, 10, 5]]\nuvs = [[0, 0], [1, 0], [1, 1], [0, 1]]\nindices = [[0, 2, 1], [0, 3, 2]]\nmaterial = \"m\"\n"
    )
}

/// Pixels of a row whose value is strictly between 10% and 90% of the range: the width of
/// the edges' transitions, summed over the row.
fn transition_pixels(img: &[f64], y: usize) -> usize {
    let row = &img[y * N..(y + 1) * N];
    let (lo, hi) = row
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    row.iter()
        .filter(|&&v| v > lo + 0.1 * (hi - lo) && v < lo + 0.9 * (hi - lo))
        .count()
}

#[test]
fn the_focal_plane_stays_sharp_and_sphere_focus_blurs_off_axis() {
    let y = 20; // a row well off the axis
    let pin = transition_pixels(&luminance_image(&scene(&checker_plane(0.0, "plane"))), y);
    let wide = transition_pixels(&luminance_image(&scene(&checker_plane(0.4, "plane"))), y);
    let sphere = transition_pixels(&luminance_image(&scene(&checker_plane(0.4, "sphere"))), y);
    // On the focal plane a 1.5-unit lens keeps the edges as sharp as a pinhole (the row
    // crosses three edges; each may straddle one pixel more or less).
    assert!(
        wide <= pin + 3,
        "plane focus blurred the focal plane: {wide} vs {pin}"
    );
    // Sphere focus focuses this off-axis row about 18% nearer than the plane: each of its
    // edges spreads over several pixels.
    assert!(
        sphere >= 3 * wide && sphere > wide + 6,
        "sphere focus {sphere} vs plane {wide}"
    );
}

/// Full width at half maximum along row `y` around column `cx`.
fn fwhm_row(img: &[f64], y: usize, cx: usize) -> f64 {
    let get = |x: usize| img[y * N + x];
    let peak = (cx - 1..=cx + 1).map(get).sum::<f64>() / 3.0;
    let half = peak / 2.0;
    let mut left = cx as f64;
    for x in (1..=cx).rev() {
        if get(x - 1) < half {
            left = (x - 1) as f64 + (half - get(x - 1)) / (get(x) - get(x - 1));
            break;
        }
    }
    let mut right = cx as f64;
    for x in cx..N - 1 {
        if get(x + 1) < half {
            right = x as f64 + (get(x) - half) / (get(x) - get(x + 1));
            break;
        }
    }
    right - left
}

#[test]
fn sphere_focus_blurs_off_axis_points_of_the_focal_plane_by_the_predicted_amount() {
    // An emitter on the focal plane z = f, 8 degrees off axis. Plane focus: sharp (its own
    // image, ~2.3 px). Sphere focus: the focal point of that ray lies at depth f cos(8 deg),
    // so the point blurs by 2 R |1 / (f cos) - 1 / f| on the film plane at z = 1.
    let (f, r) = (5.0f64, 6.0f64);
    let theta = 8f64.to_radians();
    let x0 = f * theta.tan();
    let text = |surface: &str| {
        format!(
            "[camera]\nlook_from = [0, 0, 0]\nlook_at = [0, 0, 1]\nvfov = 20\nlens_radius = {r}\nfocus_distance = {f}\nfocus_surface = \"{surface}\"\n[image]\nwidth = {N}\nheight = {N}\nspp = 1024\n[render]\nmax_depth = 0\n[materials.l]\ntype = \"emissive\"\nradiance = [1000, 1000, 1000]\n[[shapes]]\ntype = \"sphere\"\ncenter = [{x0}, 0, {f}]\nradius = 0.008\nmaterial = \"l\"\n"
        )
    };
    // Image column of the point: x / z over tan(10 deg), from the centre.
    let cx = (N as f64 / 2.0 + (x0 / f) / TAN_HALF * N as f64 / 2.0) as usize;
    let plane = fwhm_row(&luminance_image(&scene(&text("plane"))), N / 2, cx);
    let sphere = fwhm_row(&luminance_image(&scene(&text("sphere"))), N / 2, cx);
    let predicted = 2.0 * r * (1.0 / (f * theta.cos()) - 1.0 / f) / TAN_HALF * N as f64 / 2.0;
    assert!(plane < 3.0, "plane focus: {plane} px");
    assert!(predicted > 6.0, "test setup: {predicted}");
    assert!(
        (sphere - predicted).abs() < 1.5,
        "sphere focus {sphere} px, predicted {predicted}"
    );
}
