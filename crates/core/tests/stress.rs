//! Numerical stability: extreme focus and aperture, the scene far from the origin or
//! scaled, degenerate geometry, a million samples in one pixel, and property tests of the
//! intersection routines against f64 references. No test here may see a NaN or an Inf.

use glam::Vec3A;
use proptest::prelude::*;
use rackfocus_core::film::PixelSums;
use rackfocus_core::geometry::{Ray, RayShear, Sphere, Triangle};
use rackfocus_core::integrator::trace_sample;

mod common;
use common::{parse as scene, render_film as film};

/// spheres-dof, moved by `o` and scaled by `k` about the origin (camera included).
fn spheres(o: f64, k: f64, lens: f64, focus: f64, spp: u32, seed: u64) -> String {
    let p = |x: f64, y: f64, z: f64| format!("[{}, {}, {}]", x * k + o, y * k + o, z * k + o);
    let mut t = format!(
        "[camera]\nlook_from = {}\nlook_at = {}\nvfov = 45\nlens_radius = {}\nfocus_distance = {}\n[image]\nwidth = 48\nheight = 36\nspp = {spp}\nseed = {seed}\n[render]\nmax_depth = 5\n[environment]\nradiance = [1, 1, 1]\n[materials.g]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n[materials.r]\ntype = \"diffuse\"\nalbedo = [0.8, 0.2, 0.2]\n",
        p(0.0, 1.0, 0.0),
        p(0.0, 1.0, 5.0),
        lens * k,
        focus * k
    );
    for (c, r, m) in [
        ((0.0, -1000.0, 0.0), 1000.0, "g"),
        ((-1.2, 0.5, 2.5), 0.5, "r"),
        ((1.0, 0.3, 3.5), 0.3, "r"),
        ((0.0, 1.0, 5.0), 1.0, "g"),
        ((2.0, 0.75, 8.0), 0.75, "r"),
    ] {
        t += &format!(
            "[[shapes]]\ntype = \"sphere\"\ncenter = {}\nradius = {}\nmaterial = \"{m}\"\n",
            p(c.0, c.1, c.2),
            r * k
        );
    }
    t
}

fn rmse(a: &[f32], b: &[f32]) -> f64 {
    (a.iter()
        .zip(b)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum::<f64>()
        / a.len() as f64)
        .sqrt()
}

#[test]
fn extreme_focus_and_aperture_never_produce_nan() {
    for focus in [1e-3, 1e-1, 1.0, 5.0, 1e3, 1e7] {
        for lens in [0.0, 1e-6, 0.1, 1.0, 10.0, 100.0] {
            let f = film(&scene(&spheres(0.0, 1.0, lens, focus, 2, 0)));
            assert_eq!(f.invalid_samples(), 0, "focus {focus}, lens {lens}");
            assert!(f.rgb().iter().all(|v| v.is_finite()));
        }
    }
}

#[test]
fn translation_and_scale_keep_the_image() {
    let base = film(&scene(&spheres(0.0, 1.0, 0.1, 5.0, 16, 0))).rgb();
    // The noise of this render: two seeds differ by sqrt(2) times it.
    let other = film(&scene(&spheres(0.0, 1.0, 0.1, 5.0, 16, 1))).rgb();
    let noise = rmse(&base, &other) / 2f64.sqrt();
    for o in [1e3, 1e5, 1e6, 1e7] {
        let moved = film(&scene(&spheres(o, 1.0, 0.1, 5.0, 16, 0))).rgb();
        let e = rmse(&base, &moved);
        // pbrt-v4's RMSE grows by 3.4% at 1e6; the target is 1%. Same seed, so the
        // difference is numerical error alone.
        assert!(
            e < 0.01 * noise,
            "offset {o}: rmse {e} against noise {noise}"
        );
    }
    for k in [1e-4, 1e-2, 1e2, 1e4] {
        let scaled = film(&scene(&spheres(0.0, k, 0.1, 5.0, 16, 0))).rgb();
        let e = rmse(&base, &scaled);
        assert!(
            e < 0.05 * noise,
            "scale {k}: rmse {e} against noise {noise}"
        );
    }
}

#[test]
fn degenerate_geometry_and_grazing_rays() {
    // A camera skimming a floor; a zero-area triangle, a sliver, two coincident quads, a
    // huge triangle and a tiny sphere; nothing may turn into NaN.
    let text = "[camera]\nlook_from = [0, 1e-4, -5]\nlook_at = [0, 1e-4, 5]\nvfov = 60\nlens_radius = 0.01\nfocus_distance = 5\n[image]\nwidth = 48\nheight = 36\nspp = 8\n[render]\nmax_depth = 8\n[environment]\nradiance = [1, 1, 1]\n[materials.a]\ntype = \"diffuse\"\nalbedo = [0.7, 0.7, 0.7]\n[materials.b]\ntype = \"conductor\"\nalbedo = [0.9, 0.9, 0.9]\nroughness = 0.2\n[materials.c]\ntype = \"dielectric\"\n[materials.l]\ntype = \"emissive\"\nradiance = [5, 5, 5]\n\
        [[shapes]]\ntype = \"quad\"\norigin = [-1e6, 0, -1e6]\nedge_u = [0, 0, 2e6]\nedge_v = [2e6, 0, 0]\nmaterial = \"a\"\n\
        [[shapes]]\ntype = \"quad\"\norigin = [-1, 0, 1]\nedge_u = [0, 0, 2]\nedge_v = [2, 0, 0]\nmaterial = \"b\"\n\
        [[shapes]]\ntype = \"triangle\"\nvertices = [[0, 0.5, 2], [1, 0.5, 2], [2, 0.5, 2]]\nmaterial = \"a\"\n\
        [[shapes]]\ntype = \"triangle\"\nvertices = [[0, 0.2, 3], [5, 0.2, 3], [0, 0.2000001, 3]]\nmaterial = \"b\"\n\
        [[shapes]]\ntype = \"triangle\"\nvertices = [[-1e7, 2, 1e3], [1e7, 2, 1e3], [0, 1e7, 1e3]]\nmaterial = \"a\"\n\
        [[shapes]]\ntype = \"sphere\"\ncenter = [0, 0.5, 1]\nradius = 1e-6\nmaterial = \"l\"\n\
        [[shapes]]\ntype = \"sphere\"\ncenter = [0.5, 0.3, 2]\nradius = 0.3\nmaterial = \"c\"\n";
    let f = film(&scene(text));
    assert_eq!(f.invalid_samples(), 0);
    assert!(f.rgb().iter().all(|v| v.is_finite()));
}

#[test]
fn a_million_samples_in_one_pixel_do_not_drift() {
    // The fixed-point sums are exact, so the pixel's mean equals the mean of its samples
    // computed in f64 to the fixed-point resolution, where an f32 running sum drifts.
    let s = scene(&spheres(0.0, 1.0, 0.1, 5.0, 1, 0));
    let n = 1_000_000u64;
    let mut sums = PixelSums::default();
    let mut f64_sum = 0.0f64;
    let mut f32_sum = 0.0f32;
    for i in 0..n {
        let (v, _) = trace_sample(&s, 1, 24, 20, i);
        sums.add_sample(v.radiance);
        f64_sum += v.radiance.x as f64;
        f32_sum += v.radiance.x;
    }
    let exact = f64_sum / n as f64;
    let ours = sums.mean()[0] as f64;
    assert_eq!(sums.count, n);
    assert_eq!(sums.invalid, 0);
    // Per-sample rounding is at most 2^-25; the f32 conversion of the mean at most an ulp.
    assert!(
        (ours - exact).abs() < 2e-7,
        "fixed point {ours} vs f64 {exact}"
    );
    let naive = f32_sum as f64 / n as f64;
    assert!(
        (naive - exact).abs() > 10.0 * (ours - exact).abs(),
        "f32 accumulation drift {naive} vs {exact}"
    );
}

/// f64 reference ray-sphere: nearest t > 0, by the textbook quadratic in f64.
fn sphere_f64(o: [f64; 3], d: [f64; 3], c: [f64; 3], r: f64) -> Option<f64> {
    let f = [o[0] - c[0], o[1] - c[1], o[2] - c[2]];
    let b = f[0] * d[0] + f[1] * d[1] + f[2] * d[2];
    let cc = f[0] * f[0] + f[1] * f[1] + f[2] * f[2] - r * r;
    let disc = b * b - cc;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    [-b - s, -b + s].into_iter().find(|&t| t > 0.0)
}

/// f64 reference ray-triangle (Moller-Trumbore in f64).
fn triangle_f64(o: [f64; 3], d: [f64; 3], p: [[f64; 3]; 3]) -> Option<f64> {
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let e1 = sub(p[1], p[0]);
    let e2 = sub(p[2], p[0]);
    let h = cross(d, e2);
    let a = dot(e1, h);
    if a.abs() < 1e-14 {
        return None;
    }
    let s = sub(o, p[0]);
    let u = dot(s, h) / a;
    let q = cross(s, e1);
    let v = dot(d, q) / a;
    if u < 0.0 || v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = dot(e2, q) / a;
    (t > 0.0).then_some(t)
}

fn v3(a: [f64; 3]) -> Vec3A {
    Vec3A::new(a[0] as f32, a[1] as f32, a[2] as f32)
}

fn coord() -> impl Strategy<Value = f64> {
    -10.0f64..10.0
}

proptest! {
    // A fixed seed: the suite must give the same verdict on every run (and no regression
    // files are written into the source tree).
    #![proptest_config(ProptestConfig {
        cases: 2000,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_2026),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn ray_sphere_agrees_with_f64(o in [coord(), coord(), coord()], t in [coord(), coord(), coord()], c in [coord(), coord(), coord()], r in 0.01f64..5.0) {
        let o32 = v3(o);
        let d32 = (v3(t) - o32).normalize();
        prop_assume!(d32.is_finite());
        let d = [d32.x as f64, d32.y as f64, d32.z as f64];
        let o = [o32.x as f64, o32.y as f64, o32.z as f64];
        let c32 = v3(c);
        let c = [c32.x as f64, c32.y as f64, c32.z as f64];
        let r32 = r as f32;
        let reference = sphere_f64(o, d, c, r32 as f64);
        let got = Sphere { center: c32, radius: r32 }.intersect(&Ray { o: o32, d: d32, time: 0.0 }, f32::INFINITY);
        match (reference, got) {
            (Some(a), Some(b)) => prop_assert!((a - b as f64).abs() <= 1e-4 * (1.0 + a), "f64 {a} vs {b}"),
            (None, None) => {}
            // Grazing rays and rays starting on the surface may differ; allow them only
            // when the reference is within rounding of tangency or of t = 0.
            (a, b) => {
                let f = [o[0] - c[0], o[1] - c[1], o[2] - c[2]];
                let b_ = f[0] * d[0] + f[1] * d[1] + f[2] * d[2];
                let disc = b_ * b_ - (f[0] * f[0] + f[1] * f[1] + f[2] * f[2] - (r32 as f64).powi(2));
                let near_zero = a.is_some_and(|t| t < 1e-3) || b.is_some_and(|t| t < 1e-3);
                prop_assert!(disc.abs() < 1e-3 * (1.0 + r32 as f64 * r32 as f64) || near_zero, "f64 {a:?} vs {b:?}, disc {disc}");
            }
        }
    }

    #[test]
    fn ray_triangle_agrees_with_f64(o in [coord(), coord(), coord()], p in [[coord(), coord(), coord()], [coord(), coord(), coord()], [coord(), coord(), coord()]], w in [0.0f64..1.0, 0.0f64..1.0]) {
        // Aim at a point inside the triangle (barycentrics from w), away from its edges.
        let (w0, w1) = (w[0] * 0.9 + 0.05, w[1] * 0.9 + 0.05);
        let (b1, b2) = if w0 + w1 > 0.95 { (0.95 - w0 * 0.5, 0.0 + w1 * 0.05) } else { (w0, w1) };
        let target = [0, 1, 2].map(|k| p[0][k] * (1.0 - b1 - b2) + p[1][k] * b1 + p[2][k] * b2);
        let tri = Triangle { p: [v3(p[0]), v3(p[1]), v3(p[2])] };
        prop_assume!(tri.area() > 1e-2);
        let o32 = v3(o);
        let d32 = (v3(target) - o32).normalize();
        prop_assume!(d32.is_finite());
        let reference = triangle_f64([o32.x as f64, o32.y as f64, o32.z as f64], [d32.x as f64, d32.y as f64, d32.z as f64], tri.p.map(|v| [v.x as f64, v.y as f64, v.z as f64]));
        let got = tri.intersect(&Ray { o: o32, d: d32, time: 0.0 }, &RayShear::new(d32), f32::INFINITY).map(|h| h.0);
        if let Some(a) = reference {
            prop_assume!(a > 1e-3);
            let b = got.expect("the watertight test misses a ray aimed inside the triangle");
            // The error along the ray is the error across the plane over the cosine of the
            // incidence: grazing hits are ill-conditioned in any precision.
            let n = (tri.p[1] - tri.p[0]).cross(tri.p[2] - tri.p[0]).normalize();
            let cos = (n.dot(d32) as f64).abs().max(1e-3);
            prop_assert!((a - b as f64).abs() <= 2e-5 * (1.0 + a) / cos, "f64 {a} vs {b} (cos {cos})");
        }
    }

    #[test]
    fn rays_through_a_shared_edge_never_slip_between_triangles(ox in coord(), oy in coord(), oz in -20.0f64..-5.0, s in 0.0f64..1.0, q in [[coord(), coord(), coord()], [coord(), coord(), coord()]]) {
        // Two triangles sharing the edge a-b, with their third vertices on either side.
        let a = [-3.0, -3.0, 0.0];
        let b = [3.0, 3.0, 0.0];
        let c1 = [q[0][0].min(-0.5) - 3.0, q[0][1].max(0.5) + 3.0, q[0][2] * 0.1];
        let c2 = [q[1][0].max(0.5) + 3.0, q[1][1].min(-0.5) - 3.0, q[1][2] * 0.1];
        let t1 = Triangle { p: [v3(a), v3(b), v3(c1)] };
        let t2 = Triangle { p: [v3(b), v3(a), v3(c2)] };
        let on_edge = Vec3A::new((a[0] + (b[0] - a[0]) * s) as f32, (a[1] + (b[1] - a[1]) * s) as f32, 0.0);
        let o32 = v3([ox, oy, oz]);
        let d = (on_edge - o32).normalize();
        let ray = Ray { o: o32, d, time: 0.0 };
        let sh = RayShear::new(d);
        prop_assert!(t1.intersect(&ray, &sh, f32::INFINITY).is_some() || t2.intersect(&ray, &sh, f32::INFINITY).is_some(), "slipped through at s = {s}");
    }
}
