//! Scene features checked against what they must do: f-number apertures, autofocus,
//! point lights against the analytic irradiance, environment maps, the real meshes.
// Expected values use the platform's maths: they judge results, they decide no sample.
#![allow(clippy::disallowed_methods)]

use glam::Vec3A;
use rackfocus_core::film::{Aovs, Film, SampleValue};
use rackfocus_core::Scene;
use std::path::{Path, PathBuf};

mod common;
use common::{parse, parse_with, render_film};

fn mean_rgb(s: &Scene) -> Vec<f32> {
    render_film(s).rgb()
}

const CAM: &str = "[camera]\nlook_from = [0, 0, -5]\nlook_at = [0, 0, 0]\nvfov = 40\n";
const BALL: &str = "[materials.m]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n[[shapes]]\ntype = \"sphere\"\ncenter = [0, 0, 0]\nradius = 1\nmaterial = \"m\"\n";

#[test]
fn f_number_gives_the_blender_lens_radius() {
    // 36 mm sensor across a square image with vfov 40: f = 18 / tan(20 deg) = 49.45 mm;
    // at f/2 the radius is f / 4 = 12.36 mm = 0.01236 scene units (metres).
    let s = parse(&format!(
        "{CAM}f_number = 2\n[image]\nwidth = 64\nheight = 64\n{BALL}"
    ));
    let expect = 18.0 / (20f64.to_radians().tan()) / 1000.0 / 4.0;
    assert!(
        (s.camera.aperture.radius as f64 - expect).abs() < 1e-6,
        "{}",
        s.camera.aperture.radius
    );
}

#[test]
fn autofocus_focuses_on_what_the_centre_ray_hits() {
    let s = parse(&format!(
        "{CAM}lens_radius = 0.1\nautofocus = [0.5, 0.5]\n{BALL}"
    ));
    assert!(
        (s.camera.focus_distance - 4.0).abs() < 1e-4,
        "{}",
        s.camera.focus_distance
    );
    let s = parse(&format!(
        "{CAM}lens_radius = 0.1\nfocus_point = [0.5, 0.5, 2]\n{BALL}"
    ));
    assert!((s.camera.focus_distance - 7.0).abs() < 1e-5);
}

#[test]
fn focus_defaults_to_look_at() {
    let s = parse(&format!("{CAM}lens_radius = 0.1\n{BALL}"));
    assert!((s.camera.focus_distance - 5.0).abs() < 1e-6);
}

#[test]
fn point_light_matches_the_analytic_irradiance() {
    // A diffuse plane (albedo a) 1 unit under a point light of intensity I, seen straight
    // down by a pinhole: radiance a/pi * I / d^2 at the foot of the light (cos = 1).
    let text = "[camera]\nlook_from = [0, 3, 0]\nlook_at = [0, 0, 0]\nup = [0, 0, 1]\nvfov = 1\n[image]\nwidth = 4\nheight = 4\nspp = 4\n[render]\nmax_depth = 1\n[materials.m]\ntype = \"diffuse\"\nalbedo = [0.6, 0.6, 0.6]\n[[shapes]]\ntype = \"quad\"\norigin = [-5, 0, -5]\nedge_u = [0, 0, 10]\nedge_v = [10, 0, 0]\nmaterial = \"m\"\n[[lights]]\ntype = \"point\"\nposition = [0, 1, 0]\nintensity = [2, 2, 2]\n";
    let s = parse(text);
    let rgb = mean_rgb(&s);
    let expect = 0.6 / std::f32::consts::PI * 2.0;
    for v in rgb {
        assert!((v - expect).abs() < 2e-3 * expect, "{v} vs {expect}");
    }
}

#[test]
fn area_light_seen_directly_has_its_radiance() {
    let text = "[camera]\nlook_from = [0, 0, -3]\nlook_at = [0, 0, 0]\nvfov = 5\n[image]\nwidth = 4\nheight = 4\nspp = 2\n[materials.l]\ntype = \"emissive\"\nradiance = [3, 2, 1]\n[[shapes]]\ntype = \"quad\"\norigin = [1, -1, 0]\nedge_u = [-2, 0, 0]\nedge_v = [0, 2, 0]\nmaterial = \"l\"\n";
    let s = parse(text);
    let rgb = mean_rgb(&s);
    // One-sided: edge_u x edge_v = (0, 0, -4) faces the camera.
    assert_eq!(&rgb[..3], &[3.0, 2.0, 1.0]);
    let flipped = text
        .replace("edge_u = [-2, 0, 0]", "edge_u = [2, 0, 0]")
        .replace("origin = [1, -1, 0]", "origin = [-1, -1, 0]");
    assert_eq!(&mean_rgb(&parse(&flipped))[..3], &[0.0, 0.0, 0.0]);
}

#[test]
fn environment_map_is_read_sampled_and_unbiased() {
    // A uniform 16x8 map of radiance 1 behaves as the constant environment: the furnace
    // stays at 1 with the map sampled by NEE and combined by MIS.
    let dir = tempfile::tempdir().unwrap();
    let mut film = Film::new(0, 0, 16, 8, Aovs::default());
    for y in 0..8 {
        for x in 0..16 {
            film.add(
                x,
                y,
                &SampleValue {
                    radiance: Vec3A::ONE,
                    ..Default::default()
                },
            );
        }
    }
    rackfocus_core::output::write_exr(&dir.path().join("env.exr"), &film, &vec![]).unwrap();
    let text = format!("{CAM}[image]\nwidth = 16\nheight = 16\nspp = 64\n[render]\nmax_depth = 20\n[environment]\nmap = \"env.exr\"\n[materials.m]\ntype = \"diffuse\"\nalbedo = [1, 1, 1]\n[[shapes]]\ntype = \"sphere\"\ncenter = [0, 0, 0]\nradius = 1\nmaterial = \"m\"\n");
    let s = parse_with(&text, dir.path()).unwrap();
    assert!(
        s.env_light_index.is_some(),
        "a map is sampled by NEE by default"
    );
    let rgb = mean_rgb(&s);
    let mean = rgb.iter().sum::<f32>() / rgb.len() as f32;
    assert!((mean - 1.0).abs() < 0.016, "{mean}");
    // The same in pbrt-v4's equal-area octahedral layout (a square map).
    let mut sq = Film::new(0, 0, 16, 16, Aovs::default());
    for y in 0..16 {
        for x in 0..16 {
            sq.add(
                x,
                y,
                &SampleValue {
                    radiance: Vec3A::ONE,
                    ..Default::default()
                },
            );
        }
    }
    rackfocus_core::output::write_exr(&dir.path().join("oct.exr"), &sq, &vec![]).unwrap();
    let oct = text.replace(
        "map = \"env.exr\"",
        "map = \"oct.exr\"\nlayout = \"octahedral\"",
    );
    let rgb = mean_rgb(&parse_with(&oct, dir.path()).unwrap());
    let mean = rgb.iter().sum::<f32>() / rgb.len() as f32;
    assert!((mean - 1.0).abs() < 0.016, "octahedral: {mean}");
    // A non-square octahedral map is refused.
    let e = parse_with(
        &text.replace(
            "map = \"env.exr\"",
            "map = \"env.exr\"\nlayout = \"octahedral\"",
        ),
        dir.path(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("square"), "{e}");
    // A missing map is reported with the field.
    let e = parse_with(&text.replace("env.exr", "none.exr"), dir.path())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("environment.map") && e.contains("none.exr"),
        "{e}"
    );
}

fn shared() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/meshes");
    if p.is_dir() {
        Some(p)
    } else {
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr(),
            "skipped: {} is absent (a user's clone has no ../shared)",
            p.display()
        );
        None
    }
}

#[test]
fn bunny_obj_and_binary_ply_agree() {
    let Some(dir) = shared() else { return };
    let load = |name: &str| {
        let p = dir.join(name);
        rackfocus_scene::mesh::load_mesh(&p, &std::fs::read(&p).unwrap()).unwrap()
    };
    let obj = load("stanford-bunny.obj");
    let ply = load("bunny.ply");
    assert_eq!(obj.indices.len(), 69_451);
    assert_eq!(ply.indices.len(), 69_451);
    assert!(obj.positions.len() <= 35_947 && ply.positions.len() == 35_947);
    let teapot = load("teapot.obj");
    assert!(!teapot.indices.is_empty());
}

#[test]
fn distant_and_spot_lights_match_the_analytic_irradiance() {
    let base = "[camera]\nlook_from = [0, 3, 0]\nlook_at = [0, 0, 0]\nup = [0, 0, 1]\nvfov = 1\n[image]\nwidth = 4\nheight = 4\nspp = 4\n[render]\nmax_depth = 1\n[materials.m]\ntype = \"diffuse\"\nalbedo = [0.6, 0.6, 0.6]\n[[shapes]]\ntype = \"quad\"\norigin = [-5, 0, -5]\nedge_u = [0, 0, 10]\nedge_v = [10, 0, 0]\nmaterial = \"m\"\n";
    let a = 0.6 / std::f32::consts::PI;
    // Distant light at 60 degrees from the normal: E cos(60).
    let d = format!("{base}[[lights]]\ntype = \"distant\"\ndirection = [0.8660254, -0.5, 0]\nirradiance = [2, 2, 2]\n");
    for v in mean_rgb(&parse(&d)) {
        assert!((v - a * 2.0 * 0.5).abs() < 1e-3, "distant: {v}");
    }
    // Spot light 2 above the plane pointing down: I / d^2 inside the cone.
    let s = format!("{base}[[lights]]\ntype = \"spot\"\nposition = [0, 2, 0]\ntarget = [0, 0, 0]\nintensity = [8, 8, 8]\ncone_angle = 20\ncone_delta = 5\n");
    for v in mean_rgb(&parse(&s)) {
        assert!((v - a * 8.0 / 4.0).abs() < 1e-3, "spot: {v}");
    }
    // Pointing away from the seen spot, the cone leaves it dark.
    let away = s.replace("target = [0, 0, 0]", "target = [3, 0, 0]");
    assert!(mean_rgb(&parse(&away)).iter().all(|&v| v == 0.0));
}
