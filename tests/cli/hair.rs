//! Hair: pbrt-v4's `hair` material on curves renders as pbrt-v4 renders it, in RGB and in
//! the spectral mode; the native format's `type = "hair"` is checked field by field.

use crate::util::*;

#[test]
fn hair_matches_pbrt_v4s_render_in_rgb_and_spectral() {
    // scenes/hair.pbrt at 256 spp against pbrt-v4's render at 1024. Measured
    // (docs/accuracy/hair.sh): 100% of blocks and means within 0.5% in both modes, two
    // seeds; the same fibers read as diffuse 0.5 have 38% of blocks and blue 1.33.
    let reference = repo().join("docs/accuracy/hair/hair-pbrt-v4-96x96-1024spp.exr");
    let scene = repo().join("scenes/hair.pbrt");
    for extra in [&[][..], &["--spectral"][..]] {
        let dir = tempfile::tempdir().unwrap();
        let mut args = vec!["--spp", "256"];
        args.extend_from_slice(extra);
        let got = render_against(dir.path(), &scene, &args, &reference);
        assert_matches(got, &format!("hair {extra:?}"));
    }
}

/// A native scene: one hair fiber across the view, its material's fields `fields`.
fn fiber(fields: &str) -> String {
    format!(
        r#"[camera]
look_from = [0, 0, -3]
look_at = [0, 0, 0]
vfov = 20

[image]
width = 24
height = 16
spp = 4

[environment]
radiance = [1, 1, 1]

[materials.hair]
type = "hair"
{fields}

[[shapes]]
type = "curve"
points = [[-1, 0, 0], [-0.3, 0.1, 0], [0.3, -0.1, 0], [1, 0, 0]]
width = 0.2
curve_type = "cylinder"
material = "hair"
"#
    )
}

#[test]
fn hair_fields_are_checked_and_pbrt_hair_converts_with_its_bits() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for fields in [
        "",
        "reflectance = [0.6, 0.4, 0.2]",
        "eumelanin = 2.0\npheomelanin = 0.5",
    ] {
        let p = write(d, "ok.toml", &fiber(fields));
        let o = run(
            &["render", p.to_str().unwrap(), "-o", "ok.exr", "--json"],
            d,
        );
        assert!(o.status.success(), "{fields}: {}", stderr(&o));
        assert_eq!(json(&o)["invalid_samples"], 0, "{fields}");
    }
    let cases = [
        (
            "sigma_a = [1, 1, 1]\nreflectance = [0.5, 0.5, 0.5]",
            "materials.hair.sigma_a",
            "one way",
        ),
        ("beta_m = 1.5", "materials.hair.beta_m", "[0, 1]"),
        ("eta = 0.5", "materials.hair.eta", "[1, 10]"),
        (
            "reflectance = [1.5, 0.5, 0.5]",
            "materials.hair.reflectance",
            "",
        ),
        ("eumelanin = -1", "materials.hair.eumelanin", "[0, 10000]"),
    ];
    for (fields, field, why) in cases {
        let p = write(d, "bad.toml", &fiber(fields));
        let o = run(&["render", p.to_str().unwrap(), "-o", "bad.exr"], d);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{fields}: {e}");
        assert!(
            e.contains(field) && e.contains(why),
            "`{field}`, `{why}` in {e}"
        );
        assert!(!d.join("bad.exr").exists());
    }
    // pbrt-v4's hair converts to the native scene, which renders the same bits.
    let scene = repo().join("scenes/hair.pbrt");
    let o = run(&["convert", scene.to_str().unwrap(), "-o", "h.toml"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::read_to_string(d.join("h.toml"))
        .unwrap()
        .contains("type = \"hair\""));
    let size = ["--spp", "4", "--width", "32", "--height", "32", "--strict"];
    for (input, out) in [(scene.to_str().unwrap(), "a.exr"), ("h.toml", "b.exr")] {
        let mut args = vec!["render", input, "-o", out];
        args.extend_from_slice(&size);
        let o = run(&args, d);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let o = run(&["diff", "a.exr", "b.exr"], d);
    assert!(stdout(&o).contains("bit-identical"), "{}", stdout(&o));
    // pbrt-v4's precedence: sigma_a over reflectance over melanin, the others warned of.
    let text = std::fs::read_to_string(&scene).unwrap().replace(
        "\"rgb reflectance\" [0.7 0.45 0.25]",
        "\"rgb sigma_a\" [1 2 3] \"rgb reflectance\" [0.7 0.45 0.25]",
    );
    let p = write(d, "both.pbrt", &text);
    let o = run(
        &[
            "render",
            p.to_str().unwrap(),
            "-o",
            "both.exr",
            "--spp",
            "1",
        ],
        d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("\"reflectance\" is ignored since \"sigma_a\""),
        "{}",
        stderr(&o)
    );
}

#[test]
fn white_fibers_in_a_white_furnace_vanish() {
    // Fibers that absorb nothing, lit by a uniform sky, scatter all they get: the image is
    // the sky's, however the light bounces between them (measured: bit-identical here).
    // Absorbing fibers, the same otherwise, show.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut furnace = fiber("sigma_a = [0, 0, 0]\nbeta_m = 0.2").replace(
        "[environment]",
        "[render]\nmax_depth = 100\n\n[environment]",
    );
    furnace = furnace.replace("spp = 4", "spp = 64");
    for k in 0..6 {
        let y = -0.25 + 0.1 * k as f64;
        furnace += &format!(
            "\n[[shapes]]\ntype = \"curve\"\npoints = [[-1, {y}, 0.1], [-0.3, {}, 0], [0.3, {}, 0.2], \
             [1, {y}, 0]]\nwidth = 0.08\ncurve_type = \"cylinder\"\nmaterial = \"hair\"\n",
            y + 0.1,
            y - 0.1
        );
    }
    let (head, _) = furnace.split_once("[[shapes]]").unwrap();
    let sky = format!(
        "{head}[[shapes]]\ntype = \"sphere\"\ncenter = [0, 0, 100]\nradius = 0.001\nmaterial = \"hair\"\n"
    );
    let absorbing = furnace.replace("sigma_a = [0, 0, 0]", "sigma_a = [0.5, 0.5, 0.5]");
    for (name, text) in [
        ("furnace", &furnace),
        ("sky", &sky),
        ("absorbing", &absorbing),
    ] {
        let p = write(d, &format!("{name}.toml"), text);
        let o = run(
            &["render", p.to_str().unwrap(), "-o", &format!("{name}.exr")],
            d,
        );
        assert!(o.status.success(), "{name}: {}", stderr(&o));
    }
    let diff = |a: &str| {
        let o = run(&["diff", "--json", a, "sky.exr"], d);
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    };
    let white = diff("furnace.exr");
    assert!(white["max_abs"].as_f64().unwrap() < 1e-3, "{white}");
    let dark = diff("absorbing.exr");
    assert!(dark["mean_a"].as_f64().unwrap() < 0.9, "{dark}");
}
