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

/// A scene with a checkerboard `c` of 0.2 and 0.8 (4 x 4 squares over the unit square),
/// and `body` after it (with a shape in it, as a scene must have).
fn with_board(body: &str) -> String {
    format!(
        "[camera]\nlook_from = [0, 0, 0]\nlook_at = [0, 0, 1]\n[image]\nwidth = 4\nheight = 4\nspp = 1\n\
         [textures.c]\ntype = \"checkerboard\"\ntex1 = [0.2, 0.2, 0.2]\ntex2 = [0.8, 0.8, 0.8]\n\
         uscale = 4\nvscale = 4\n{body}{}",
        if body.contains("[[shapes]]") {
            ""
        } else {
            "[[shapes]]\ntype = \"sphere\"\ncenter = [0, 0, 5]\nradius = 1\nmaterial = \"a\"\n"
        }
    )
}

/// The material that shades material `name` of `s` at surface coordinates `uv`.
fn shaded(s: &Scene, index: u32, uv: glam::Vec2) -> rackfocus_core::material::Material {
    let mut slot = rackfocus_core::material::Material::Emissive;
    s.shading_material(
        index,
        (Vec3A::new(0.1, 0.2, 3.0), -Vec3A::Z),
        &|| uv,
        &mut slot,
    )
    .clone()
}

#[test]
fn roughness_textures_set_each_hits_alpha_through_their_map() {
    use rackfocus_core::material::Material;
    let s = parse(&with_board(
        "[materials.a]\ntype = \"conductor\"\nalbedo = [0.9, 0.9, 0.9]\nroughness_texture = \"c\"\n\
         [materials.b]\ntype = \"dielectric\"\nroughness_texture = \"c\"\nroughness_map = \"sqrt\"\n\
         [materials.c]\ntype = \"coated-conductor\"\nalbedo = [0.9, 0.5, 0.2]\nroughness = 0.5\n\
         metal_roughness_texture = \"c\"\nroughness_map = \"identity\"\n\
         [materials.d]\ntype = \"coated-diffuse\"\nalbedo = [0.5, 0.5, 0.5]\nroughness_texture = \"c\"\n",
    ));
    // Squares alternate at u = 0.25: (0.1, 0.1) reads 0.2, (0.35, 0.1) reads 0.8.
    let (even, odd) = (glam::Vec2::new(0.1, 0.1), glam::Vec2::new(0.35, 0.1));
    let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
    for (uv, v) in [(even, 0.2f32), (odd, 0.8)] {
        match shaded(&s, 0, uv) {
            Material::Conductor { alpha, .. } => assert!(close(alpha, v * v), "{alpha}"),
            m => panic!("{m:?}"),
        }
        // Smooth glass with a texture is rough glass of the texture's alpha.
        match shaded(&s, 1, uv) {
            Material::RoughDielectric { alpha, ior, .. } => {
                assert!(close(alpha, v.sqrt()) && ior == 1.5, "{alpha}")
            }
            m => panic!("{m:?}"),
        }
        match shaded(&s, 2, uv) {
            Material::Coated(c) => {
                // The coat keeps its roughness 0.5 (alpha 0.25); the metal's is the texture.
                assert!(close(c.alpha, 0.25), "{}", c.alpha);
                assert!(close(c.metal.unwrap().alpha, v), "{:?}", c.metal);
            }
            m => panic!("{m:?}"),
        }
        match shaded(&s, 3, uv) {
            Material::Coated(c) => assert!(close(c.alpha, v * v) && c.metal.is_none()),
            m => panic!("{m:?}"),
        }
    }
    // A roughness and a texture for it, or a texture not defined, are refused by field.
    let both = with_board(
        "[materials.a]\ntype = \"conductor\"\nalbedo = [1, 1, 1]\nroughness = 0.1\nroughness_texture = \"c\"\n",
    );
    let e = parse_with(&both, Path::new(".")).err().unwrap().to_string();
    assert!(
        e.contains("materials.a.roughness_texture") && e.contains("not both"),
        "{e}"
    );
    let unknown = with_board(
        "[materials.a]\ntype = \"conductor\"\nalbedo = [1, 1, 1]\nroughness_texture = \"nope\"\n",
    );
    let e = parse_with(&unknown, Path::new("."))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("no texture named `nope` (defined: c)"), "{e}");
}

#[test]
fn a_mix_amount_texture_chooses_by_the_texture_at_each_hit() {
    use rackfocus_core::material::Material;
    // Amount 0 on one square, 1 on the other: the choice follows the board exactly.
    let s = parse(
        &with_board(
            "[materials.a]\ntype = \"diffuse\"\nalbedo = [1, 1, 1]\n\
             [materials.k]\ntype = \"diffuse\"\nalbedo = [0, 0, 0]\n\
             [materials.m]\ntype = \"mix\"\nmaterials = [\"a\", \"k\"]\namount_texture = \"c\"\n",
        )
        .replace("[0.2, 0.2, 0.2]", "[0, 0, 0]")
        .replace("[0.8, 0.8, 0.8]", "[1, 1, 1]"),
    );
    for u in 0..4 {
        let uv = glam::Vec2::new(0.1 + u as f32 * 0.25, 0.1);
        let want = if u % 2 == 0 { Vec3A::ONE } else { Vec3A::ZERO };
        // Materials are indexed by name: a, k, m.
        match shaded(&s, 2, uv) {
            Material::Diffuse { albedo } => assert_eq!(albedo, want, "u {}", uv.x),
            m => panic!("{m:?}"),
        }
    }
}

#[test]
fn alpha_masks_cut_shapes_where_the_texture_says_and_halve_at_one_half() {
    use rackfocus_core::geometry::Ray;
    let quad = |extra: &str| {
        format!(
            "[materials.m]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n[[shapes]]\ntype = \"quad\"\n\
             origin = [-1, -1, 2]\nedge_u = [2, 0, 0]\nedge_v = [0, 2, 0]\nmaterial = \"m\"\n{extra}\
             [[shapes]]\ntype = \"sphere\"\ncenter = [0, 0, 10]\nradius = 1\nmaterial = \"m\"\n"
        )
    };
    // A ray through the quad's point (x, y) hits it (t = 2) or, behind it, the sphere.
    let through = |s: &Scene, x: f32, y: f32| {
        let ray = Ray {
            o: Vec3A::ZERO,
            d: Vec3A::new(x, y, 2.0).normalize(),
            time: 0.0,
        };
        let hit = s.geometry.intersect(&ray, f32::INFINITY).map(|h| h.t);
        // Shadow rays see what camera rays see.
        assert_eq!(s.geometry.occluded(&ray, 5.0), hit.is_some_and(|t| t < 5.0));
        hit.is_some_and(|t| t < 5.0)
    };
    let opaque = parse(&with_board(&quad("")));
    assert!(through(&opaque, 0.1, 0.1));
    let cut = parse(&with_board(&quad("alpha = 0\n")));
    assert!(!through(&cut, 0.1, 0.1) && !through(&cut, -0.7, 0.4));
    // A 0/1 board: the quad is there on every other square of its (u, v).
    let board = with_board(&quad("alpha_texture = \"c\"\n"))
        .replace("[0.2, 0.2, 0.2]", "[0, 0, 0]")
        .replace("[0.8, 0.8, 0.8]", "[1, 1, 1]");
    let masked = parse(&board);
    for k in 0..8 {
        // u runs along x from -1: squares of width 0.5 alternate, starting with a hole.
        let x = -0.875 + 0.25 * k as f32;
        let there = ((x + 1.0) / 0.5).floor() as i32 % 2 == 1;
        assert_eq!(through(&masked, x, -0.8), there, "x {x}");
    }
    // An object's masks hold in each of its instances.
    let object = with_board(
        "[materials.m]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n\
         [[objects.o.shapes]]\ntype = \"quad\"\norigin = [-1, -1, 0]\nedge_u = [2, 0, 0]\n\
         edge_v = [0, 2, 0]\nmaterial = \"m\"\nalpha_texture = \"c\"\n\
         [[instances]]\nobject = \"o\"\nmatrix = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 2]]\n\
         [[shapes]]\ntype = \"sphere\"\ncenter = [0, 0, 10]\nradius = 1\nmaterial = \"m\"\n",
    )
    .replace("[0.2, 0.2, 0.2]", "[0, 0, 0]")
    .replace("[0.8, 0.8, 0.8]", "[1, 1, 1]");
    let instanced = parse(&object);
    for k in 0..8 {
        let x = -0.875 + 0.25 * k as f32;
        assert_eq!(
            through(&instanced, x, -0.8),
            through(&masked, x, -0.8),
            "x {x}"
        );
    }
    // Alpha 0.5: about half the rays stop, each the same way every time.
    let half = parse(&with_board(&quad("alpha = 0.5\n")));
    let n = 4000;
    let stopped = (0..n)
        .filter(|i| {
            let (x, y) = ((i % 63) as f32 / 63.0 - 0.5, (i / 63) as f32 / 64.0 - 0.5);
            let first = through(&half, x, y);
            assert_eq!(first, through(&half, x, y));
            first
        })
        .count();
    let f = stopped as f64 / n as f64;
    assert!((f - 0.5).abs() < 0.03, "alpha 0.5 stopped {f}");
    // Out of range, both forms, or on an emitter: refused by field.
    for (extra, want) in [
        ("alpha = 1.5\n", "`shapes[0].alpha`: must lie in [0, 1]"),
        ("alpha = 0.5\nalpha_texture = \"c\"\n", "not both"),
        ("alpha_texture = \"x\"\n", "no texture named `x`"),
        (
            "alpha = 0.5\nemission = [1, 1, 1]\n",
            "cannot have an alpha mask",
        ),
    ] {
        let e = parse_with(&with_board(&quad(extra)), Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains(want), "{extra}: {e}");
    }
}

#[test]
fn a_displacement_texture_bump_maps_the_shading_normal_by_its_slope() {
    use rackfocus_core::geometry::Ray;
    // A ramp d = 0.4 u as a PFM (8 texels, linear between their centres) on a quad with
    // dp/du = (2, 0, 0) and dp/dv = (0, 2, 0) facing +z: the bumped dp/du is
    // (2, 0, 0.4), and the normal (-0.8, 0, 4), normalized.
    let dir = tempfile::tempdir().unwrap();
    let mut pfm = b"Pf\n8 1\n-1\n".to_vec();
    for i in 0..8 {
        pfm.extend((0.4f32 * (i as f32 + 0.5) / 8.0).to_le_bytes());
    }
    std::fs::write(dir.path().join("ramp.pfm"), pfm).unwrap();
    let scene = |bump: &str| {
        format!(
            "[camera]\nlook_from = [0, 0, 0]\nlook_at = [0, 0, 1]\n[image]\nwidth = 4\nheight = 4\n\
             [textures.ramp]\ntype = \"image\"\nfile = \"ramp.pfm\"\n\
             [materials.m]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n{bump}\
             [[shapes]]\ntype = \"quad\"\norigin = [-1, -1, 2]\nedge_u = [2, 0, 0]\n\
             edge_v = [0, 2, 0]\nmaterial = \"m\"\n"
        )
    };
    let normal_at = |s: &Scene, x: f32| {
        let ray = Ray {
            o: Vec3A::ZERO,
            d: Vec3A::new(x, 0.1, 2.0).normalize(),
            time: 0.0,
        };
        let hit = s.geometry.intersect(&ray, f32::INFINITY).unwrap();
        let mut sp = s.geometry.surface(&ray, &hit);
        s.bump(&ray, &hit, &mut sp);
        (sp.ns, sp.ng)
    };
    let plain = parse_with(&scene(""), dir.path()).unwrap();
    let bumped = parse_with(&scene("displacement_texture = \"ramp\"\n"), dir.path()).unwrap();
    for x in [-0.3f32, 0.2] {
        let (ns, ng) = normal_at(&plain, x);
        assert_eq!(ns, ng, "no bump map, no change");
        let (ns, ng) = normal_at(&bumped, x);
        let want = Vec3A::new(-0.8, 0.0, 4.0).normalize() * ng.z.signum();
        assert!(
            (ns - want).abs().max_element() < 1e-3,
            "x {x}: {ns} vs {want}"
        );
    }
    // A mix applies the bump map of the material it chooses: always the bumped one at
    // amount 1 (through a second mix too), never at amount 0.
    let mixed = |amount: &str| {
        scene(&format!(
            "[materials.b]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n\
             displacement_texture = \"ramp\"\n\
             [materials.inner]\ntype = \"mix\"\nmaterials = [\"f\", \"b\"]\namount = {amount}\n\
             [materials.f]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n"
        ))
        .replace(
            "[materials.m]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n",
            &format!("[materials.m]\ntype = \"mix\"\nmaterials = [\"f\", \"inner\"]\namount = {amount}\n"),
        )
    };
    let always = parse_with(&mixed("1"), dir.path()).unwrap();
    let never = parse_with(&mixed("0"), dir.path()).unwrap();
    for x in [-0.3f32, 0.2] {
        assert_eq!(normal_at(&always, x), normal_at(&bumped, x), "x {x}");
        let (ns, ng) = normal_at(&never, x);
        assert_eq!(ns, ng, "x {x}");
    }
    let e = parse_with(&scene("displacement_texture = \"bumps\"\n"), dir.path())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("materials.m.displacement_texture") && e.contains("no texture named `bumps`"),
        "{e}"
    );
}

/// A scene of a curve shape (`curve` holds its fields) seen from the origin down +z, with
/// a sphere behind it at z = 10.
fn curve_scene(curve: &str) -> String {
    format!(
        "[camera]\nlook_from = [0, 0, 0]\nlook_at = [0, 0, 1]\n[image]\nwidth = 4\nheight = 4\nspp = 1\n\
         [materials.m]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n\
         [[shapes]]\ntype = \"curve\"\nmaterial = \"m\"\n{curve}\
         [[shapes]]\ntype = \"sphere\"\ncenter = [0, 0, 10]\nradius = 1\nmaterial = \"m\"\n"
    )
}

#[test]
fn curves_are_hit_within_their_width_face_the_ray_and_are_checked() {
    use rackfocus_core::geometry::Ray;
    const LINE: &str = "points = [[-1, 0, 2], [-0.3, 0, 2], [0.3, 0, 2], [1, 0, 2]]\n";
    // What a ray through (x, y, 2) hits first: (t, the surface's normal . d, u).
    let through = |s: &Scene, x: f32, y: f32| {
        let ray = Ray {
            o: Vec3A::ZERO,
            d: Vec3A::new(x, y, 2.0).normalize(),
            time: 0.0,
        };
        let hit = s.geometry.intersect(&ray, f32::INFINITY)?;
        assert_eq!(s.geometry.occluded(&ray, 5.0), hit.t < 5.0);
        let sp = s.geometry.surface(&ray, &hit);
        let uv = s.geometry.uv(&ray, &hit);
        (hit.t < 5.0).then_some((hit.t, sp.ns.dot(ray.d).abs(), uv.x))
    };
    let flat = parse(&curve_scene(&format!("{LINE}width = 0.1\n")));
    let (t, facing, u) = through(&flat, 0.5, 0.04).expect("hit inside the width");
    assert!(
        (t - Vec3A::new(0.5, 0.04, 2.0).length()).abs() < 1e-3,
        "t {t}"
    );
    // It faces the ray as far as its tangent lets it: |n . d| = sin(d, tangent).
    let along = Vec3A::new(0.5, 0.04, 2.0).normalize().x;
    let want = (1.0 - along * along).sqrt();
    assert!(
        (facing - want).abs() < 0.01,
        "a flat curve faces the ray: {facing} vs {want}"
    );
    assert!((u - 0.75).abs() < 0.03, "u {u}");
    assert!(through(&flat, 0.5, 0.06).is_none());
    assert!(through(&flat, 1.1, 0.0).is_none());
    // A cylinder turns its normal away from the ray toward its edges.
    let tube = parse(&curve_scene(&format!(
        "{LINE}width = 0.1\ncurve_type = \"cylinder\"\n"
    )));
    let (_, centre, _) = through(&tube, 0.0, 0.0).unwrap();
    let (_, edge, _) = through(&tube, 0.0, 0.048).unwrap();
    assert!(centre > 0.99 && edge < 0.4, "centre {centre}, edge {edge}");
    // Tapered from 0.2 to 0: wide at the start, thin at the end.
    let taper = parse(&curve_scene(&format!("{LINE}width0 = 0.2\nwidth1 = 0\n")));
    assert!(through(&taper, -0.9, 0.08).is_some());
    assert!(through(&taper, 0.9, 0.08).is_none());
    // Two segments sharing a point bend through all seven control points' curve.
    let bent = parse(&curve_scene(
        "points = [[-1, 0, 2], [-0.7, 0.5, 2], [-0.3, 0.5, 2], [0, 0.5, 2], [0.3, 0.5, 2], \
         [0.7, 0, 2], [1, 0, 2]]\nwidth = 0.05\n",
    ));
    assert!(through(&bent, 0.0, 0.5).is_some() && through(&bent, 0.0, 0.0).is_none());
    // Scaled by 2, the width doubles with the curve.
    let scaled = parse(&curve_scene(&format!(
        "{}width = 0.1\nscale = 2\n",
        LINE.replace(", 2]", ", 1]")
    )));
    assert!(through(&scaled, 1.0, 0.09).is_some() && through(&scaled, 1.0, 0.11).is_none());
    // A mask cuts it away; an instanced object's curve is hit as the curve itself is.
    let cut = parse(&curve_scene(&format!("{LINE}width = 0.1\nalpha = 0\n")));
    assert!(through(&cut, 0.5, 0.0).is_none());
    let object = format!(
        "[camera]\nlook_from = [0, 0, 0]\nlook_at = [0, 0, 1]\n\
         [materials.m]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n\
         [[objects.o.shapes]]\ntype = \"curve\"\nmaterial = \"m\"\nwidth = 0.1\n{LINE}\
         [[instances]]\nobject = \"o\"\nmatrix = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]\n\
         [[shapes]]\ntype = \"sphere\"\ncenter = [0, 0, 10]\nradius = 1\nmaterial = \"m\"\n"
    );
    let instanced = parse(&object);
    for (x, y) in [(0.5, 0.04), (0.5, 0.06), (-0.2, 0.0)] {
        let a = through(&instanced, x, y).map(|h| h.0);
        let b = through(&flat, x, y).map(|h| h.0);
        assert_eq!(a.is_some(), b.is_some(), "({x}, {y})");
    }
    // Refused by field.
    for (curve, want) in [
        (
            "points = [[0, 0, 2], [1, 0, 2], [2, 0, 2]]\n",
            "3 control points: a cubic Bezier curve needs 3n + 1",
        ),
        (
            &format!("{LINE}split_depth = 11\n"),
            "`shapes[0].split_depth`: must lie in 0..=10",
        ),
        (
            &format!("{LINE}curve_type = \"ribbon\"\n"),
            "a ribbon curve needs `normals`",
        ),
        (
            &format!("{LINE}normals = [[0, 0, 1], [0, 0, 1]]\n"),
            "only a ribbon curve takes normals",
        ),
        (
            &format!("{LINE}curve_type = \"ribbon\"\nnormals = [[0, 0, 1]]\n"),
            "1 normals for 1 segments: a ribbon needs 2",
        ),
        (
            &format!("{LINE}width = -1\n"),
            "`shapes[0].width`: must be >= 0",
        ),
        (&format!("{LINE}width = 0\n"), "a width > 0 at one end"),
        (
            &format!("{LINE}emission = [1, 1, 1]\n"),
            "unknown field `emission`",
        ),
    ] {
        let e = parse_with(&curve_scene(curve), Path::new("."))
            .err()
            .unwrap_or_else(|| panic!("{curve}: accepted"))
            .to_string();
        assert!(e.contains(want), "{curve}: {e}");
    }
    let glowing = curve_scene(LINE).replace(
        "type = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n",
        "type = \"emissive\"\nradiance = [1, 1, 1]\n",
    );
    let e = parse_with(&glowing, Path::new("."))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("a curve cannot emit light"), "{e}");
}

#[test]
fn mix_textures_blend_constants_and_textures_and_bad_ones_are_named() {
    let s = parse(&with_board(
        "[textures.half]\ntype = \"mix\"\ntex1 = [0, 0, 0]\ntex2 = \"c\"\namount = 0.5\n\
         [textures.outer]\ntype = \"mix\"\ntex1 = \"half\"\ntex2 = 1\namount = \"c\"\n\
         [materials.a]\ntype = \"diffuse\"\ntexture = \"outer\"\n\
         [materials.r]\ntype = \"conductor\"\nalbedo = [0.9, 0.9, 0.9]\nroughness_texture = \"half\"\n",
    ));
    use rackfocus_core::material::Material;
    // On a 0.2 square: half = 0.1, outer = 0.8 half + 0.2 = 0.28; on a 0.8 one: half = 0.4,
    // outer = 0.2 half + 0.8 = 0.88.
    for (uv, want) in [
        (glam::Vec2::new(0.1, 0.1), 0.28f32),
        (glam::Vec2::new(0.3, 0.1), 0.88),
    ] {
        let Material::Diffuse { albedo } = shaded(&s, 0, uv) else {
            panic!("a textured diffuse material shades as a diffuse one");
        };
        assert!(
            (albedo - Vec3A::splat(want)).abs().max_element() < 1e-5,
            "{uv}: {albedo}"
        );
    }
    for (body, want) in [
        (
            "[textures.m]\ntype = \"mix\"\ntex1 = \"nope\"\n",
            "`textures.m.tex1`: no texture named `nope`",
        ),
        (
            "[textures.m]\ntype = \"mix\"\ntex1 = \"n\"\n[textures.n]\ntype = \"mix\"\ntex2 = \"m\"\n",
            "mix textures nest more than 32 deep (or a mix contains itself)",
        ),
        (
            "[textures.m]\ntype = \"mix\"\ntex2 = [1, -1, 0]\n",
            "`textures.m.tex2`: components must be >= 0",
        ),
    ] {
        let text = with_board(&format!("{body}[materials.a]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n"));
        let e = parse_with(&text, Path::new(".")).err().unwrap().to_string();
        assert!(e.contains(want), "{body}: {e}");
    }
}

#[test]
fn an_image_textures_encoding_decodes_its_8_bit_values() {
    let dir = tempfile::tempdir().unwrap();
    image::RgbImage::from_pixel(2, 2, image::Rgb([100, 100, 100]))
        .save(dir.path().join("t.png"))
        .unwrap();
    let scene = |encoding: &str| {
        with_board(&format!(
            "[textures.t]\ntype = \"image\"\nfile = \"t.png\"\n{encoding}\
             [materials.a]\ntype = \"diffuse\"\ntexture = \"t\"\n"
        ))
    };
    let albedo = |encoding: &str| {
        let s = parse_with(&scene(encoding), dir.path()).unwrap();
        match shaded(&s, 0, glam::Vec2::new(0.3, 0.3)) {
            rackfocus_core::material::Material::Diffuse { albedo } => albedo.x,
            other => panic!("{other:?}"),
        }
    };
    let v = 100.0f32 / 255.0;
    assert!((albedo("") - ((v + 0.055) / 1.055).powf(2.4)).abs() < 1e-4);
    assert!((albedo("encoding = \"linear\"\n") - v).abs() < 1e-6);
    assert!((albedo("encoding = \"gamma 2\"\n") - v * v).abs() < 1e-5);
    let e = parse_with(&scene("encoding = \"gamma -1\"\n"), dir.path())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("textures.t.encoding") && e.contains("is not an encoding"),
        "{e}"
    );
}

#[test]
fn diffuse_transmission_reads_its_colours_from_textures_scaled_and_clamped() {
    use rackfocus_core::material::Material;
    let s = parse(&with_board(
        "[materials.a]\ntype = \"diffuse-transmission\"\nreflectance_texture = \"c\"\n\
         transmittance = [0.5, 0.6, 0.7]\nscale = 1.5\n\
         [materials.b]\ntype = \"diffuse-transmission\"\ntransmittance_texture = \"c\"\n\
         [materials.c]\ntype = \"diffuse-transmission\"\nreflectance = [0.2, 0.4, 0.8]\nscale = 0.5\n",
    ));
    let (even, odd) = (glam::Vec2::new(0.1, 0.1), glam::Vec2::new(0.35, 0.1));
    let dt = |m: Material| match m {
        Material::DiffuseTransmission {
            reflectance,
            transmittance,
        } => (reflectance, transmittance),
        m => panic!("{m:?}"),
    };
    let near = |(r, t): (Vec3A, Vec3A), (wr, wt): (Vec3A, Vec3A)| {
        assert!(
            (r - wr).abs().max_element() < 1e-6 && (t - wt).abs().max_element() < 1e-6,
            "{r} {t} against {wr} {wt}"
        )
    };
    // pbrt-v4 clamps scale times each colour to [0, 1].
    let (r, t) = dt(shaded(&s, 0, even));
    near((r, t), (Vec3A::splat(0.3), Vec3A::new(0.75, 0.9, 1.0)));
    let (r, _) = dt(shaded(&s, 0, odd));
    assert_eq!(r, Vec3A::ONE);
    near(
        dt(shaded(&s, 1, odd)),
        (Vec3A::splat(0.25), Vec3A::splat(0.8)),
    );
    // Without textures the scale is applied once, when the scene is built.
    near(
        dt(shaded(&s, 2, even)),
        (Vec3A::new(0.1, 0.2, 0.4), Vec3A::splat(0.125)),
    );
}
