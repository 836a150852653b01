//! Participating media from pbrt-v4 files: what the importer reads and refuses, and a fog
//! box with a glass ball of smoke against pbrt-v4's own render of it.

use crate::util::*;

/// A camera in fog looking at a sphere of denser smoke under a white sky, with `integrator`.
fn fog(integrator: &str, extra: &str) -> String {
    format!(
        r#"MakeNamedMedium "fog" "string type" "homogeneous"
    "rgb sigma_a" [0.05 0.05 0.05] "rgb sigma_s" [0.2 0.2 0.2]
MakeNamedMedium "smoke" "string type" "homogeneous" "rgb sigma_a" [2 2 2] "rgb sigma_s" [1 1 1]
{extra}
MediumInterface "" "fog"
LookAt 0 0 -5  0 0 0  0 1 0
Camera "perspective" "float fov" [ 40 ]
Film "rgb" "integer xresolution" [ 16 ] "integer yresolution" [ 16 ]
Sampler "independent" "integer pixelsamples" [ 16 ]
{integrator}
WorldBegin
LightSource "infinite" "rgb L" [ 1 1 1 ]
AttributeBegin
  MediumInterface "smoke" "fog"
  Material "interface"
  Shape "sphere" "float radius" [ 1 ]
AttributeEnd
AttributeBegin
  Translate 0 -2 0
  Material "diffuse"
  Shape "sphere" "float radius" [ 0.5 ]
AttributeEnd
"#
    )
}

/// Renders pbrt-v4 text: the exit status, stderr and (on success) the image's mean.
fn render_text(text: &str) -> (Option<i32>, String, Option<f64>) {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "m.pbrt", text);
    let o = run(
        &["render", p.to_str().unwrap(), "-o", "o.exr", "--json"],
        dir.path(),
    );
    let mean = o.status.success().then(|| {
        let img = exr::prelude::read_first_flat_layer_from_file(dir.path().join("o.exr")).unwrap();
        let red = img.layer_data.channel_data.list.iter();
        let v: Vec<f32> = red
            .filter(|c| c.name.to_string() == "R")
            .flat_map(|c| c.sample_data.values_as_f32())
            .collect();
        v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64
    });
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    (o.status.code(), stderr(&o), mean)
}

#[test]
fn pbrt_media_are_read_under_volpath_and_left_out_with_a_warning_under_path() {
    let (code, err, fogged) = render_text(&fog("Integrator \"volpath\"", ""));
    assert_eq!(code, Some(0), "{err}");
    assert!(!err.contains("medi"), "no warning about media: {err}");
    // pbrt-v4's default integrator is volpath.
    let (_, err_default, default) = render_text(&fog("", ""));
    assert!(!err_default.contains("medi"), "{err_default}");
    assert_eq!(fogged, default, "the default integrator is volpath");
    let (code, err, clear) = render_text(&fog("Integrator \"path\"", ""));
    assert_eq!(code, Some(0), "{err}");
    assert!(
        err.contains("m.pbrt:1: warning") && err.contains("ignored by Integrator \"path\""),
        "{err}"
    );
    // Under path the interface sphere is invisible and the fog gone: the sky, white.
    let (fogged, clear) = (fogged.unwrap(), clear.unwrap());
    assert!((clear - 1.0).abs() < 0.05, "clear {clear}");
    assert!(
        fogged < 0.9 * clear,
        "fog and smoke dim the sky: {fogged} against {clear}"
    );
}

#[test]
fn pbrt_media_the_importer_cannot_read_are_warned_of_or_refused_with_their_line() {
    // A grid medium renders as vacuum, said so.
    let grid = fog(
        "",
        "MakeNamedMedium \"grid\" \"string type\" \"uniformgrid\" \"float density\" [1]",
    );
    let (code, err, _) = render_text(&grid);
    assert_eq!(code, Some(0), "{err}");
    assert!(
        err.contains("m.pbrt:4: warning") && err.contains("\"uniformgrid\" is not supported"),
        "{err}"
    );
    // A nanovdb medium, whose volume is a file not read, is refused.
    let vdb = fog(
        "",
        "MakeNamedMedium \"grid\" \"string type\" \"nanovdb\" \"string filename\" \"c.nvdb\"",
    );
    let (code, err, _) = render_text(&vdb);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("m.pbrt:4") && err.contains("\"nanovdb\" is not supported"),
        "{err}"
    );
    // A name no MakeNamedMedium defines, a medium defined twice, a bad g or scale.
    let undefined = fog("", "").replace("\"smoke\" \"fog\"", "\"soot\" \"fog\"");
    let (code, err, _) = render_text(&undefined);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("m.pbrt:14") && err.contains("no medium named \"soot\""),
        "{err}"
    );
    let twice = fog(
        "",
        "MakeNamedMedium \"fog\" \"string type\" \"homogeneous\"",
    );
    let (code, err, _) = render_text(&twice);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("m.pbrt:4") && err.contains("redefined"),
        "{err}"
    );
    for (param, needle) in [
        ("\"float g\" [1]", "\"g\""),
        ("\"float scale\" [-1]", "\"scale\""),
    ] {
        let bad = fog(
            "",
            &format!("MakeNamedMedium \"x\" \"string type\" \"homogeneous\" {param}"),
        );
        let (code, err, _) = render_text(&bad);
        assert_eq!(code, Some(2), "{err}");
        assert!(err.contains("m.pbrt:4") && err.contains(needle), "{err}");
    }
}

#[test]
fn native_media_errors_name_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let base = r#"[camera]
look_from = [0, 0, -3]
look_at = [0, 0, 0]
[image]
width = 8
height = 8
spp = 1
[materials.m]
type = "interface"
[media.fog]
type = "homogeneous"
g = 0.2
[[shapes]]
type = "sphere"
center = [0, 0, 0]
radius = 1
material = "m"
medium = { inside = "fog" }
"#;
    for (from, to, needle) in [
        ("g = 0.2", "g = 1.5", "media.fog.g"),
        ("g = 0.2", "sigma_a = [-1, 0, 0]", "media.fog.sigma_a"),
        (
            "inside = \"fog\"",
            "inside = \"smog\"",
            "no medium named `smog`",
        ),
        (
            "look_at = [0, 0, 0]",
            "look_at = [0, 0, 0]\nmedium = \"haze\"",
            "camera.medium",
        ),
    ] {
        let p = write(dir.path(), "m.toml", &base.replace(from, to));
        let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains(needle), "`{needle}` in {}", stderr(&o));
        assert!(!dir.path().join("o.exr").exists());
    }
}

#[test]
fn the_fog_box_matches_pbrt_v4s_render_of_it() {
    // pbrt-v4's volpath rendered scenes/fog-box.pbrt at 2048 spp (docs/accuracy/media.sh).
    // Here 256 spp: two seeds measured 98% and 100% of the 12x12 blocks within 5%, and
    // channel means within 0.7% of pbrt-v4's.
    // The reference is part of the project (a `.gitignore` exception keeps it tracked).
    let dir = tempfile::tempdir().unwrap();
    let scene = repo().join("scenes/fog-box.pbrt");
    let reference = repo().join("docs/accuracy/media/fog-box-pbrt-v4-96x96-2048spp.exr");
    let (blocks, means) = render_against(dir.path(), &scene, &["--spp", "256"], &reference);
    assert!(blocks >= 0.95, "{:.1}% of blocks within 5%", 100.0 * blocks);
    for (c, r) in means.iter().enumerate() {
        assert!((r - 1.0).abs() < 0.02, "channel {c} at {r} of pbrt-v4's");
    }
}

#[test]
fn convert_keeps_the_media_and_the_bits() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo().join("scenes/fog-box.pbrt");
    let o = run(
        &["convert", scene.to_str().unwrap(), "-o", "f.toml"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let toml = std::fs::read_to_string(dir.path().join("f.toml")).unwrap();
    assert!(
        toml.contains("[media.smoke]") && toml.contains("medium = \"fog\""),
        "{toml}"
    );
    for (input, out) in [(scene.to_str().unwrap(), "a.exr"), ("f.toml", "b.exr")] {
        let o = run(&["render", input, "--spp", "4", "-o", out], dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let o = run(&["diff", "a.exr", "b.exr"], dir.path());
    assert!(
        o.status.success() && stdout(&o).contains("bit-identical"),
        "{}",
        stdout(&o)
    );
}
