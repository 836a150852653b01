//! pbrt-v4 scene files: directives doing what they must, real scenes rendering and
//! converging, and malformed files reported with file and line.

use crate::util::*;
use std::path::Path;

const HEAD: &str = r#"LookAt 0 0 -5  0 0 0  0 1 0
Camera "perspective" "float fov" [ 40 ]
Film "rgb" "integer xresolution" [ 64 ] "integer yresolution" [ 48 ]
Sampler "independent" "integer pixelsamples" [ 8 ]
WorldBegin
LightSource "infinite" "rgb L" [ 1 1 1 ]
"#;

/// `body` after HEAD at 1024 spp and one bounce: what a surface shows of the white sky.
fn under_sky(body: &str) -> String {
    format!(
        "{}{body}",
        HEAD.replace("[ 8 ]", "[ 1024 ]").replace(
            "WorldBegin",
            "Integrator \"path\" \"integer maxdepth\" [ 1 ]\nWorldBegin"
        )
    )
}

/// Renders `body` after HEAD and returns the RGB pixels (64x48).
fn render_pbrt(body: &str) -> Vec<[f32; 3]> {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "t.pbrt", &format!("{HEAD}{body}"));
    let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    read_rgb(&dir.path().join("o.exr"))
}

fn px(img: &[[f32; 3]], x: usize, y: usize) -> [f32; 3] {
    img[y * 64 + x]
}

#[test]
fn translate_and_named_material_put_a_red_sphere_on_the_right() {
    let img = render_pbrt(
        "MakeNamedMaterial \"red\" \"string type\" [ \"diffuse\" ] \"rgb reflectance\" [ 0.9 0.1 0.1 ]\nAttributeBegin\nNamedMaterial \"red\"\nTranslate 1 0 0\nShape \"sphere\" \"float radius\" [ 0.5 ]\nAttributeEnd\n",
    );
    // pbrt-v4 orientation: world +x is on the right of the image.
    let right = px(&img, 32 + 14, 24);
    let left = px(&img, 32 - 14, 24);
    assert!(
        right[0] > 2.0 * right[1],
        "sphere not on the right: {right:?}"
    );
    assert_eq!(left, [1.0, 1.0, 1.0], "sky on the left");
}

#[test]
fn rotate_moves_an_object_about_the_axis() {
    // A sphere at +x rotated 90 degrees about +z lands at +y: the top of the image.
    let img = render_pbrt("AttributeBegin\nRotate 90 0 0 1\nTranslate 1 0 0\nShape \"sphere\" \"float radius\" [ 0.4 ]\nAttributeEnd\n");
    let top = px(&img, 32, 24 - 13);
    let right = px(&img, 32 + 14, 24);
    assert!(
        top[0] < 0.9,
        "expected the sphere above the centre: {top:?}"
    );
    assert_eq!(right, [1.0, 1.0, 1.0]);
}

#[test]
fn attribute_end_restores_the_transform_and_material() {
    let img = render_pbrt(
        "Material \"diffuse\" \"rgb reflectance\" [ 0.1 0.1 0.9 ]\nAttributeBegin\nMaterial \"diffuse\" \"rgb reflectance\" [ 0.9 0.1 0.1 ]\nTranslate 1 0 0\nAttributeEnd\nShape \"sphere\" \"float radius\" [ 0.5 ]\n",
    );
    let c = px(&img, 32, 24);
    assert!(
        c[2] > 2.0 * c[0],
        "the outer (blue) material and identity transform apply: {c:?}"
    );
}

#[test]
fn object_instances_are_placed_by_their_transforms() {
    let img = render_pbrt(
        "ObjectBegin \"ball\"\nShape \"sphere\" \"float radius\" [ 0.3 ]\nObjectEnd\nAttributeBegin\nTranslate -1 0 0\nObjectInstance \"ball\"\nAttributeEnd\nAttributeBegin\nTranslate 1 0 0\nObjectInstance \"ball\"\nAttributeEnd\n",
    );
    assert!(px(&img, 32 - 14, 24)[0] < 0.9 && px(&img, 32 + 14, 24)[0] < 0.9);
    assert_eq!(px(&img, 32, 24), [1.0, 1.0, 1.0]);
}

#[test]
fn area_light_emits_on_the_side_of_its_normals() {
    // A quad facing the camera (-z) emits; the same quad with ReverseOrientation does not.
    let quad = "Shape \"trianglemesh\" \"point3 P\" [ -1 -1 0  1 -1 0  1 1 0  -1 1 0 ] \"integer indices\" [ 0 2 1  0 3 2 ]\n";
    let head_dark = HEAD.replace("LightSource \"infinite\" \"rgb L\" [ 1 1 1 ]\n", "");
    let dir = tempfile::tempdir().unwrap();
    for (rev, expect) in [("", 4.0f32), ("ReverseOrientation\n", 0.0)] {
        let text = format!("{head_dark}AttributeBegin\n{rev}AreaLightSource \"diffuse\" \"rgb L\" [ 4 4 4 ]\n{quad}AttributeEnd\n");
        let p = write(dir.path(), "l.pbrt", &text);
        let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
        let img = read_rgb(&dir.path().join("o.exr"));
        assert_eq!(px(&img, 32, 24)[1], expect, "reverse = {rev:?}");
    }
}

#[test]
fn unsupported_parameters_warn_with_their_line_and_strict_refuses() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "w.pbrt",
        &format!("{HEAD}Shape \"sphere\" \"float radius\" [ 0.5 ] \"float bogus\" [ 1 ]\n"),
    );
    let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
    assert!(o.status.success());
    assert!(
        stderr(&o).contains("w.pbrt:7: warning") && stderr(&o).contains("bogus"),
        "{}",
        stderr(&o)
    );
    let o = run(
        &["render", p.to_str().unwrap(), "-o", "o2.exr", "--strict"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("w.pbrt:7") && stderr(&o).contains("--strict"),
        "{}",
        stderr(&o)
    );
    assert!(!dir.path().join("o2.exr").exists());
}

#[test]
fn float_textures_give_roughness_mix_amounts_and_alpha_cut_outs() {
    let dir = tempfile::tempdir().unwrap();
    let quad = "Shape \"trianglemesh\" \"point3 P\" [ -2 -1.5 0  2 -1.5 0  2 1.5 0  -2 1.5 0 ] \"point2 uv\" [ 0 0 1 0 1 1 0 1 ] \"integer indices\" [ 0 1 2 0 2 3 ]";
    // A leaf: an image whose alpha is 0 on the left half and 1 on the right, cutting a
    // black quad out of the white sky where it is 0 (8 texels: the bilinear lookup blends
    // only next to the middle and the wrapped-around edge).
    let img = image::RgbaImage::from_fn(8, 1, |x, _| {
        image::Rgba([0, 0, 0, if x < 4 { 0 } else { 255 }])
    });
    img.save(dir.path().join("leaf.png")).unwrap();
    let body = format!("Texture \"leaf\" \"float\" \"imagemap\" \"string filename\" \"leaf.png\"\nMaterial \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\n{quad} \"texture alpha\" \"leaf\"\n");
    let p = write(dir.path(), "a.pbrt", &format!("{HEAD}{body}"));
    let o = run(&["render", p.to_str().unwrap(), "-o", "a.exr"], dir.path());
    assert!(
        o.status.success() && !stderr(&o).contains("warning"),
        "{}",
        stderr(&o)
    );
    let a = read_rgb(&dir.path().join("a.exr"));
    let (l, r) = (px(&a, 32 - 10, 24), px(&a, 32 + 10, 24));
    assert!(l[1] > 0.99 && r[1] == 0.0, "left {l:?} right {r:?}");
    // A constant "float alpha" 0 hides the quad entirely.
    let p = write(
        dir.path(),
        "z.pbrt",
        &format!("{HEAD}Material \"diffuse\"\n{quad} \"float alpha\" 0\n"),
    );
    let o = run(&["render", p.to_str().unwrap(), "-o", "z.exr"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(read_rgb(&dir.path().join("z.exr"))
        .iter()
        .all(|c| c[1] > 0.99));
    // A mix whose amount is a float checkerboard of 0 and 1: white and black squares, a
    // flat diffuse quad under the sky of 1 showing its reflectance.
    let named = "MakeNamedMaterial \"white\" \"string type\" \"diffuse\" \"rgb reflectance\" [ 0.8 0.8 0.8 ]\nMakeNamedMaterial \"black\" \"string type\" \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\n";
    let (_, err) = centre_under_sky(dir.path(), &format!("Texture \"amt\" \"float\" \"checkerboard\" \"float uscale\" 2 \"float vscale\" 2 \"float tex1\" 0 \"float tex2\" 1\n{named}Material \"mix\" \"string materials\" [ \"white\" \"black\" ] \"texture amount\" \"amt\"\n{quad}\n"));
    assert!(!err.contains("warning"), "{err}");
    let m = read_rgb(&dir.path().join("m.exr"));
    let (ll, lr) = (px(&m, 32 - 10, 24 + 8), px(&m, 32 + 10, 24 + 8));
    assert!((ll[1] - 0.8).abs() < 0.02 && lr[1] == 0.0, "{ll:?} {lr:?}");
    // Roughness from a float texture: a constant one is its number (the same bits), an
    // image one is the native format's roughness texture, read through pbrt-v4's remap.
    let digest = |name: &str, body: &str| {
        let p = write(dir.path(), name, &format!("{HEAD}{body}"));
        let o = run(
            &["render", p.to_str().unwrap(), "-o", "r.exr", "--json"],
            dir.path(),
        );
        assert!(
            o.status.success() && !stderr(&o).contains("warning"),
            "{}",
            stderr(&o)
        );
        json(&o)["image_digest"].as_str().unwrap().to_string()
    };
    let tex = "Texture \"r\" \"float\" \"constant\" \"float value\" 0.3\n";
    assert_eq!(
        digest(
            "r1.pbrt",
            &format!("{tex}Material \"conductor\" \"texture roughness\" \"r\"\nShape \"sphere\"\n")
        ),
        digest(
            "r2.pbrt",
            "Material \"conductor\" \"float roughness\" 0.3\nShape \"sphere\"\n"
        ),
    );
    let body = "Texture \"g\" \"float\" \"imagemap\" \"string filename\" \"leaf.png\" \"float scale\" 0.5\nTexture \"h\" \"float\" \"scale\" \"texture tex\" \"g\" \"float scale\" 0.5\nMaterial \"coatedconductor\" \"texture conductor.roughness\" \"h\" \"bool remaproughness\" false\nShape \"sphere\"\n";
    let p = write(dir.path(), "g.pbrt", &format!("{HEAD}{body}"));
    let o = run(
        &["convert", p.to_str().unwrap(), "-o", "g.toml"],
        dir.path(),
    );
    assert!(
        o.status.success() && !stderr(&o).contains("warning"),
        "{}",
        stderr(&o)
    );
    let text = std::fs::read_to_string(dir.path().join("g.toml")).unwrap();
    for want in [
        "metal_roughness_texture = \"ftex:h\"",
        "roughness_map = \"identity\"",
        "scale = 0.25",
    ] {
        assert!(text.contains(want), "{want} not in {text}");
    }
    // A bump map: "displacement" from a float texture tilts the shading normals (the
    // image changes) with no warning, and converts to the native displacement_texture.
    // (A light from one side, so that the normal shows; the sky alone is the same from
    // every direction.)
    let sun = "LightSource \"distant\" \"point3 from\" [ 3 0 -1 ] \"point3 to\" [ 0 0 0 ] \"rgb L\" [ 2 2 2 ]\n";
    let bump = format!("{sun}Texture \"g\" \"float\" \"imagemap\" \"string filename\" \"leaf.png\" \"float scale\" 0.05\nMaterial \"diffuse\" \"texture displacement\" \"g\"\n{quad}\n");
    let flat = digest("flat.pbrt", &format!("{sun}Material \"diffuse\"\n{quad}\n"));
    assert_ne!(digest("bump.pbrt", &bump), flat);
    let o = run(&["convert", "bump.pbrt", "-o", "bump.toml"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(dir.path().join("bump.toml")).unwrap();
    assert!(text.contains("displacement_texture = \"ftex:g\""), "{text}");
    // A float texture of a class not read is warned of; --strict refuses it.
    let body = "Texture \"w\" \"float\" \"wrinkled\"\nMaterial \"conductor\" \"texture roughness\" \"w\"\nShape \"sphere\"\n";
    let p = write(dir.path(), "w.pbrt", &format!("{HEAD}{body}"));
    let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains("w.pbrt:7: warning: float Texture class \"wrinkled\" is not supported")
            && e.contains(
                "w.pbrt:8: warning: no supported float texture named \"w\" for \"roughness\""
            ),
        "{e}"
    );
    let o = run(
        &["render", p.to_str().unwrap(), "-o", "o.exr", "--strict"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    // pbrt-v4's shapes not read here are left out with a warning (a misspelt one is
    // refused, as pbrt-v4 refuses it).
    let body = "Shape \"cone\" \"float radius\" 0.5\nShape \"sphere\"\n";
    let p = write(dir.path(), "c.pbrt", &format!("{HEAD}{body}"));
    let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains("c.pbrt:7: warning: Shape \"cone\" is not supported and was left out"),
        "{e}"
    );
}

#[test]
fn command_line_overrides_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "t.pbrt", &format!("{HEAD}Shape \"sphere\"\n"));
    let o = run(
        &[
            "render",
            p.to_str().unwrap(),
            "-o",
            "o.exr",
            "--spp",
            "2",
            "--width",
            "20",
            "--height",
            "10",
            "--json",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&o);
    assert_eq!(
        (v["spp"].as_u64(), v["width"].as_u64(), v["height"].as_u64()),
        (Some(2), Some(20), Some(10))
    );
}

fn expect_pbrt_error(text: &str, needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "bad.pbrt", text);
    let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    for n in needles {
        assert!(e.contains(n), "expected `{n}` in {e}");
    }
    assert!(!dir.path().join("o.exr").exists());
}

#[test]
fn malformed_files_name_the_file_and_line() {
    expect_pbrt_error(
        &format!("{HEAD}AttributeEnd\n"),
        &["bad.pbrt:7", "AttributeEnd without"],
    );
    expect_pbrt_error(
        &format!("{HEAD}AttributeBegin\nShape \"sphere\"\n"),
        &["bad.pbrt:7", "AttributeBegin without"],
    );
    expect_pbrt_error(
        &format!("{HEAD}Shape \"sphere\" \"float radius\" [ 1 2 ]\n"),
        &["bad.pbrt:7", "radius", "1 value"],
    );
    expect_pbrt_error(
        &format!("{HEAD}Shape \"sphere\" \"string radius\" \"big\"\n"),
        &["bad.pbrt:7", "radius"],
    );
    expect_pbrt_error(
        &format!("{HEAD}Shape \"cnoe\"\n"),
        &["bad.pbrt:7", "unknown shape"],
    );
    expect_pbrt_error(
        &format!("{HEAD}\nMaterial \"dielectric\" \"spectrum eta\" [ 400 1.5 700 0 ]\n"),
        &["bad.pbrt:8", "eta must be > 0 (got 0 at 700 nm)"],
    );
    expect_pbrt_error(
        &format!("{HEAD}Include \"missing.pbrt\"\n"),
        &["bad.pbrt:7", "missing.pbrt"],
    );
    expect_pbrt_error(
        &format!("{HEAD}Shape \"plymesh\" \"string filename\" \"none.ply\"\n"),
        &["bad.pbrt:7", "none.ply"],
    );
    expect_pbrt_error(
        &format!("{HEAD}Translate 1 nan 0\n"),
        &["bad.pbrt:7", "finite"],
    );
    expect_pbrt_error(
        &format!("{HEAD}Frobnicate 3\n"),
        &["bad.pbrt:7", "unknown directive"],
    );
    expect_pbrt_error(&format!("{HEAD}Shape \"trianglemesh\" \"point3 P\" [ 0 0 0 1 0 0 0 1 0 0 0 1 ] \"integer indices\" [ 0 1 7 ]\n"), &["bad.pbrt:7", "out of range"]);
}

#[test]
fn errors_found_after_import_name_the_pbrt_directive_and_parameter() {
    let sky = |f: &str| {
        HEAD.replace(
            "LightSource \"infinite\" \"rgb L\" [ 1 1 1 ]",
            &format!("LightSource \"infinite\" \"string filename\" \"{f}\""),
        )
    };
    expect_pbrt_error(
        &format!("{}Shape \"sphere\"\n", sky("nosky.exr")),
        &[
            "bad.pbrt:6: LightSource \"infinite\": parameter \"filename\": cannot read environment map",
            "nosky.exr",
        ],
    );
    expect_pbrt_error(
        &format!("{HEAD}\nTexture \"wood\" \"spectrum\" \"imagemap\" \"string filename\" \"gone.png\"\nMaterial \"diffuse\" \"texture reflectance\" \"wood\"\nShape \"sphere\"\n"),
        &[
            "bad.pbrt:8: Texture \"wood\": parameter \"filename\": cannot read texture",
            "gone.png",
        ],
    );
    expect_pbrt_error(
        &format!("{HEAD}LightSource \"spot\" \"float coneangle\" [ 200 ]\nShape \"sphere\"\n"),
        &["bad.pbrt:7: LightSource \"spot\": parameter \"coneangle\": must lie in (0, 180]"],
    );
    // The error names no field of the converted scene.
    let dir = tempfile::tempdir().unwrap();
    let body = "LightSource \"spot\" \"float coneangle\" [ 200 ]\nShape \"sphere\"\n";
    let p = write(dir.path(), "s.pbrt", &format!("{HEAD}{body}"));
    let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
    assert!(!stderr(&o).contains("field `"), "{}", stderr(&o));
}

#[test]
fn value_checks_apply_to_pbrt_files() {
    let cam = |params: &str| {
        HEAD.replace(
            "Camera \"perspective\" \"float fov\" [ 40 ]",
            &format!("Camera \"perspective\" {params}"),
        )
    };
    expect_pbrt_error(
        &format!("{}Shape \"sphere\"\n", cam("\"float lensradius\" [ -1 ]")),
        &["bad.pbrt:2", "lensradius"],
    );
    expect_pbrt_error(
        &format!("{}Shape \"sphere\"\n", cam("\"float focaldistance\" [ 0 ]")),
        &["bad.pbrt:2", "focaldistance"],
    );
    expect_pbrt_error(
        &format!("{}Shape \"sphere\"\n", cam("\"float fov\" [ 180 ]")),
        &["bad.pbrt:2", "fov"],
    );
    expect_pbrt_error(
        &format!("{}Shape \"sphere\"\n", HEAD.replace("[ 64 ]", "[ 0 ]")),
        &["bad.pbrt:3", "xresolution"],
    );
    expect_pbrt_error(
        &format!(
            "{}Shape \"sphere\"\n",
            HEAD.replace("LookAt 0 0 -5  0 0 0", "LookAt 0 0 0  0 0 0")
        ),
        &["bad.pbrt:1", "LookAt"],
    );
    expect_pbrt_error(
        &format!(
            "{}Shape \"sphere\"\n",
            HEAD.replace("LookAt 0 0 -5  0 0 0  0 1 0", "LookAt 0 0 -5  0 0 0  0 0 1")
        ),
        &["bad.pbrt:1", "parallel"],
    );
}

#[test]
fn truncated_ply_in_a_pbrt_file() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("m.ply"), "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n").unwrap();
    let p = write(
        dir.path(),
        "p.pbrt",
        &format!("{HEAD}Shape \"plymesh\" \"string filename\" \"m.ply\"\n"),
    );
    let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("m.ply") && stderr(&o).contains("truncated PLY"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn every_shared_scene_parses_and_renders() {
    let Some(data) = shared_data() else { return };
    let dir = tempfile::tempdir().unwrap();
    for s in [
        "cornell-box/scene-v4.pbrt",
        "veach-mis/scene-v4.pbrt",
        "cornell-box-original/cornell-box.pbrt",
        "coffee/scene-v4.pbrt",
        "killeroos/killeroo-simple.pbrt",
        "killeroos/killeroo-gold.pbrt",
        "killeroos/killeroo-coated-gold.pbrt",
    ] {
        let o = run(
            &[
                "render",
                data.join("scenes").join(s).to_str().unwrap(),
                "-o",
                "o.exr",
                "--spp",
                "2",
                "--width",
                "64",
                "--height",
                "48",
                "--json",
            ],
            dir.path(),
        );
        assert!(o.status.success(), "{s}: {}", stderr(&o));
        // Film, sensor, integrator and media warnings are fine; none about what is seen.
        for w in stderr(&o).lines().filter(|l| l.contains("warning")) {
            assert!(
                !["material", "texture", "shape", "spectrum", "approximated"]
                    .iter()
                    .any(|k| w.to_lowercase().contains(k)),
                "{s}: {w}"
            );
        }
        let v = json(&o);
        assert_eq!(v["invalid_samples"], 0, "{s}");
    }
}

fn rmse(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let se: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| (0..3).map(|c| ((p[c] - q[c]) as f64).powi(2)).sum::<f64>())
        .sum();
    (se / (3 * a.len()) as f64).sqrt()
}

fn mean(v: &[[f32; 3]]) -> f64 {
    v.iter().map(|p| (p[0] + p[1] + p[2]) as f64).sum::<f64>() / (3 * v.len()) as f64
}

#[test]
fn bitterli_cornell_box_converges_to_the_tungsten_reference() {
    let Some(data) = shared_data() else { return };
    let dir = tempfile::tempdir().unwrap();
    let scene = data.join("scenes/cornell-box/scene-v4.pbrt");
    // Two renders with different seeds at the reference's resolution: their difference
    // measures our noise, so the bound on the error against Tungsten is derived from it,
    // not guessed.
    let mut imgs = Vec::new();
    for seed in ["1", "2"] {
        let out = format!("o{seed}.exr");
        let o = run(
            &[
                "render",
                scene.to_str().unwrap(),
                "-o",
                &out,
                "--spp",
                "4",
                "--seed",
                seed,
            ],
            dir.path(),
        );
        assert!(o.status.success(), "{}", stderr(&o));
        imgs.push(read_rgb(&dir.path().join(out)));
    }
    let reference = read_rgb(&data.join("scenes/cornell-box/reference/TungstenRender.exr"));
    let noise = rmse(&imgs[0], &imgs[1]) / 2f64.sqrt();
    let err = rmse(&imgs[0], &reference);
    // Measured here: noise 0.047, error 0.049 (the rest is the reference's own noise and
    // what differs between the renderers). At 64 spp the error is 0.0104.
    assert!(err < 1.15 * noise, "rmse {err} against noise {noise}");
    let (mo, mr) = (mean(&imgs[0]), mean(&reference));
    // Measured: 0.120071 against 0.119961 (0.09%).
    assert!((mo / mr - 1.0).abs() < 0.005, "mean {mo} vs reference {mr}");
}

#[test]
fn veach_mis_lights_and_geometry_match_the_tungsten_reference() {
    let Some(data) = shared_data() else { return };
    let dir = tempfile::tempdir().unwrap();
    let scene = data.join("scenes/veach-mis/scene-v4.pbrt");
    let o = run(
        &[
            "render",
            scene.to_str().unwrap(),
            "-o",
            "v.exr",
            "--spp",
            "4",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let ours = read_rgb(&dir.path().join("v.exr"));
    let reference = read_rgb(&data.join("scenes/veach-mis/reference/TungstenRender.exr"));
    assert_eq!(ours.len(), reference.len());
    // The three emitters seen directly (centres of the big and middle spheres) have the
    // file's radiance, as in the reference: camera, transforms and light units agree.
    for (x, y) in [(840usize, 140usize), (640, 140)] {
        let a = ours[y * 1280 + x];
        let b = reference[y * 1280 + x];
        assert!(
            (a[0] / b[0] - 1.0).abs() < 1e-3,
            "light at ({x}, {y}): {a:?} vs {b:?}"
        );
    }
    // The diffuse back wall, lit directly: within 10% (measured 7%; the rest of the
    // difference is light the plates reflect onto it, see below).
    let region = |img: &[[f32; 3]]| -> f64 {
        let mut s = 0.0;
        for y in 0..200 {
            for x in 0..300 {
                s += img[y * 1280 + x][1] as f64;
            }
        }
        s / 60000.0
    };
    let (a, b) = (region(&ours), region(&reference));
    assert!((a / b - 1.0).abs() < 0.10, "wall {a} vs {b}");
    // The copper plates: the smoothest one (alpha 0.01) reflects the big light (L 7.6)
    // as a near mirror, F L with the file's eta and k (F at normal incidence is
    // ((n-1)^2 + k^2) / ((n+1)^2 + k^2), written out here). The reference reflects 0.30
    // of that in each of red, green and blue alike: its colour is copper's Fresnel colour,
    // so the only difference is a grey factor of 0.3, which the Fresnel equations cannot
    // give a conductor of this eta and k (its reflectance is above 0.5 in every channel at
    // every angle). The Tungsten scene's plates carry an albedo of 0.3 that the pbrt-v4
    // file does not (pbrt-v4's conductor has no albedo): the reference is not a render of
    // this file there, and the test checks that explanation, not a pinned ratio.
    let eta = [0.200438f64, 0.924033, 1.102212];
    let k = [3.912949f64, 2.452848, 2.142188];
    let mean_over = |img: &[[f32; 3]], c: usize| -> f64 {
        let mut s = 0.0;
        for y in 280..330 {
            for x in 790..880 {
                s += img[y * 1280 + x][c] as f64;
            }
        }
        s / (50.0 * 90.0)
    };
    for c in 0..3 {
        let f0 = ((eta[c] - 1.0).powi(2) + k[c] * k[c]) / ((eta[c] + 1.0).powi(2) + k[c] * k[c]);
        let (a, b) = (mean_over(&ours, c), mean_over(&reference, c));
        assert!(
            (a / (f0 * 7.599088) - 1.0).abs() < 0.03,
            "channel {c}: ours {a} vs F L {}",
            f0 * 7.599088
        );
        assert!(
            (b / a - 0.30).abs() < 0.01,
            "channel {c}: reference / ours {} (expected Tungsten's 0.3 albedo)",
            b / a
        );
    }
}

#[test]
fn convert_writes_a_native_scene_that_renders_the_same_bits() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "c.pbrt",
        &format!("{HEAD}MakeNamedMaterial \"m\" \"string type\" \"conductor\" \"spectrum eta\" \"metal-Au-eta\" \"spectrum k\" \"metal-Au-k\" \"float roughness\" 0.2\nNamedMaterial \"m\"\nShape \"sphere\" \"float radius\" 0.7\nAttributeBegin\nAreaLightSource \"diffuse\" \"blackbody L\" [ 3000 ] \"float scale\" 4\nTranslate 0 2 0\nShape \"disk\" \"float radius\" 0.5\nAttributeEnd\n"),
    );
    let text = convert(dir.path(), &p, "c.toml");
    assert!(
        text.contains("type = \"conductor\"") && text.contains("type = \"triangle-mesh\""),
        "{text}"
    );
    let digest = |scene: &str| image_digest(dir.path(), scene);
    assert_eq!(digest("c.pbrt"), digest("c.toml"));
}

/// A pbrt-v4 `coateddiffuse` takes pbrt-v4's exit weight (docs/accuracy/layered.md); `convert`
/// keeps it, and `mis = "balanced"` in the native scene selects the unbiased one, which makes
/// the rough coat's image darker where light sampling lights it.
#[test]
fn a_pbrt_coated_material_keeps_pbrt_v4s_exit_weight_through_convert() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "c.pbrt",
        &format!("{}Material \"coateddiffuse\" \"rgb reflectance\" [ 0.8 0.8 0.8 ] \"float roughness\" 0.45 \"bool remaproughness\" false\nShape \"sphere\" \"float radius\" 1.2\nAttributeBegin\nAreaLightSource \"diffuse\" \"rgb L\" [ 40 40 40 ]\nTranslate 0 1 -3\nShape \"sphere\" \"float radius\" 0.1\nAttributeEnd\n", HEAD.replace("LightSource \"infinite\" \"rgb L\" [ 1 1 1 ]\n", "")),
    );
    let text = convert(dir.path(), &p, "c.toml");
    assert!(text.contains("mis = \"pbrt-v4\""), "{text}");
    assert_eq!(
        image_digest(dir.path(), "c.pbrt"),
        image_digest(dir.path(), "c.toml")
    );
    let mean_of = |scene: &str| {
        let o = run(&["render", scene, "-o", "m.exr", "--spp", "64"], dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
        mean(&read_rgb(&dir.path().join("m.exr")))
    };
    let balanced = text.replace("mis = \"pbrt-v4\"", "mis = \"balanced\"");
    write(dir.path(), "b.toml", &balanced);
    let (pbrt, ours) = (mean_of("c.toml"), mean_of("b.toml"));
    eprintln!("pbrt-v4 weight {pbrt}, balanced {ours}");
    assert!(
        pbrt > ours * 1.002,
        "pbrt-v4's weight {pbrt}, balanced {ours}"
    );
    write(
        dir.path(),
        "x.toml",
        &text.replace("mis = \"pbrt-v4\"", "mis = \"both\""),
    );
    let o = run(&["render", "x.toml", "-o", "x.exr"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("expected `balanced` or `pbrt-v4`"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn convert_writes_image_paths_relative_to_the_toml() {
    // The pbrt scene in a/ refers to a texture in a/tex/ and an environment map beside
    // it; the TOML is written to b/c/, and renders the same bits from there.
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    std::fs::create_dir_all(a.join("tex")).unwrap();
    std::fs::create_dir_all(dir.path().join("b/c")).unwrap();
    let mut png = image::RgbImage::new(4, 4);
    for (x, y, p) in png.enumerate_pixels_mut() {
        *p = image::Rgb([(60 * x) as u8, (60 * y) as u8, 128]);
    }
    png.save(a.join("tex/t.png")).unwrap();
    // A 2x2 PFM environment map.
    let mut pfm = b"PF\n2 2\n-1.0\n".to_vec();
    for v in [
        0.2f32, 0.4, 0.6, 0.8, 1.0, 0.5, 0.3, 0.7, 0.9, 0.1, 0.2, 0.3,
    ] {
        pfm.extend(v.to_le_bytes());
    }
    std::fs::write(a.join("sky.pfm"), pfm).unwrap();
    let scene = HEAD.replace(
        "LightSource \"infinite\" \"rgb L\" [ 1 1 1 ]",
        "LightSource \"infinite\" \"string filename\" \"sky.pfm\"",
    ) + "Texture \"t\" \"spectrum\" \"imagemap\" \"string filename\" \"tex/t.png\"\nMaterial \"diffuse\" \"texture reflectance\" \"t\"\nShape \"sphere\" \"float radius\" [ 1.5 ]\n";
    let p = write(&a, "s.pbrt", &scene);
    let text = convert(dir.path(), &p, "b/c/s.toml");
    assert!(text.contains("file = \"../../a/tex/t.png\""), "{text}");
    assert!(text.contains("map = \"../../a/sky.pfm\""), "{text}");
    let digest = |scene: &Path| {
        let o = run(
            &["render", scene.to_str().unwrap(), "-o", "o.exr", "--json"],
            dir.path(),
        );
        assert!(o.status.success(), "{}", stderr(&o));
        json(&o)["image_digest"].as_str().unwrap().to_string()
    };
    assert_eq!(digest(&p), digest(&dir.path().join("b/c/s.toml")));
}

#[test]
fn a_scene_far_from_the_origin_keeps_its_shape() {
    // Everything moved 1e7 units: f32 has a spacing of 1.0 there, but numbers are read and
    // transforms composed in f64 and the renderer works relative to the camera.
    let near = format!("{HEAD}Shape \"sphere\" \"float radius\" [ 0.5 ]\n");
    let far = near
        .replace(
            "LookAt 0 0 -5  0 0 0",
            "LookAt 1e7 1e7 9999995  1e7 1e7 1e7",
        )
        .replace(
            "Shape \"sphere\"",
            "Translate 1e7 1e7 1e7\nShape \"sphere\"",
        );
    let dir = tempfile::tempdir().unwrap();
    let pa = write(dir.path(), "near.pbrt", &near);
    let pb = write(dir.path(), "far.pbrt", &far);
    for (p, o) in [(&pa, "near.exr"), (&pb, "far.exr")] {
        let r = run(&["render", p.to_str().unwrap(), "-o", o], dir.path());
        assert!(r.status.success(), "{}", stderr(&r));
    }
    let (ia, ib) = (
        read_rgb(&dir.path().join("near.exr")),
        read_rgb(&dir.path().join("far.exr")),
    );
    let e = rmse(&ia, &ib);
    assert!(
        e < 0.02,
        "rmse {e} between the scene at the origin and at 1e7"
    );
}

#[test]
fn octahedral_environment_map_follows_the_light_transform() {
    // An equal-area octahedral map bright only where light-space z > 0 (the inner diamond),
    // turned so light +z is world +y: a diffuse sphere is lit from above.
    let dir = tempfile::tempdir().unwrap();
    let n = 32usize;
    exr::prelude::write_rgb_file(dir.path().join("sky.exr"), n, n, |x, y| {
        let u = 2.0 * (x as f32 + 0.5) / n as f32 - 1.0;
        let v = 2.0 * (y as f32 + 0.5) / n as f32 - 1.0;
        if u.abs() + v.abs() < 1.0 {
            (2.0f32, 2.0f32, 2.0f32)
        } else {
            (0.0, 0.0, 0.0)
        }
    })
    .unwrap();
    let scene = HEAD.replace(
        "LightSource \"infinite\" \"rgb L\" [ 1 1 1 ]\n",
        "AttributeBegin\nRotate -90 1 0 0\nLightSource \"infinite\" \"string filename\" \"sky.exr\"\nAttributeEnd\n",
    ) + "Shape \"sphere\" \"float radius\" [ 1 ]\n";
    let p = write(dir.path(), "o.pbrt", &scene);
    let o = run(
        &["render", p.to_str().unwrap(), "-o", "o.exr", "--spp", "64"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let img = read_rgb(&dir.path().join("o.exr"));
    let top = px(&img, 32, 24 - 9);
    let bottom = px(&img, 32, 24 + 9);
    assert!(
        top[1] > 0.5 && top[1] > 3.0 * bottom[1],
        "top {top:?} bottom {bottom:?}"
    );
    // Above the sphere the camera sees the bright upper sky; below it the dark lower half.
    assert!(px(&img, 32, 1)[1] > 1.5 && px(&img, 32, 46)[1] < 0.01);
}

#[test]
fn include_coordinate_systems_and_mesh_shapes() {
    let dir = tempfile::tempdir().unwrap();
    // A PLY quad (binary), a disk and a bilinear patch, each placed by its own transform;
    // the camera's coordinate system is recalled with CoordSysTransform.
    let mut ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
    for v in [
        -0.3f32, -0.3, 0.0, 0.3, -0.3, 0.0, 0.3, 0.3, 0.0, -0.3, 0.3, 0.0,
    ] {
        ply.extend(v.to_le_bytes());
    }
    ply.push(4);
    for i in [0i32, 1, 2, 3] {
        ply.extend(i.to_le_bytes());
    }
    std::fs::write(dir.path().join("q.ply"), ply).unwrap();
    write(dir.path(), "inc.pbrt", "AttributeBegin\nTranslate -1.2 0 0\nShape \"plymesh\" \"string filename\" \"q.ply\"\nAttributeEnd\n");
    let body = "Include \"inc.pbrt\"\nAttributeBegin\nTranslate 1.2 0 0\nShape \"disk\" \"float radius\" [ 0.3 ]\nAttributeEnd\nAttributeBegin\nCoordSysTransform \"camera\"\nTranslate 0 0.9 5\nShape \"bilinearmesh\" \"point3 P\" [ -0.3 -0.2 0  0.3 -0.2 0  -0.3 0.2 0  0.3 0.2 0 ]\nAttributeEnd\n";
    let p = write(dir.path(), "m.pbrt", &format!("{HEAD}{body}"));
    let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let img = read_rgb(&dir.path().join("o.exr"));
    // Left: the PLY quad; right: the disk; above the centre: the patch placed in camera
    // space 5 units ahead and 0.9 up. The centre itself sees the sky.
    assert!(px(&img, 32 - 17, 24)[0] < 0.9, "ply quad");
    assert!(px(&img, 32 + 17, 24)[0] < 0.9, "disk");
    assert!(px(&img, 32, 24 - 12)[0] < 0.9, "bilinear patch");
    assert_eq!(px(&img, 32, 24), [1.0, 1.0, 1.0]);
}

#[test]
fn screenwindow_zooms_the_film() {
    let a = 64.0 / 48.0;
    let body = "Shape \"sphere\" \"float radius\" [ 0.5 ]\n";
    let full = render_pbrt(body);
    let dir = tempfile::tempdir().unwrap();
    let zoomed = HEAD.replace(
        "\"float fov\" [ 40 ]",
        &format!(
            "\"float fov\" [ 40 ] \"float screenwindow\" [ {} {} -0.5 0.5 ]",
            -a / 2.0,
            a / 2.0
        ),
    );
    let p = write(dir.path(), "z.pbrt", &format!("{zoomed}{body}"));
    let o = run(&["render", p.to_str().unwrap(), "-o", "z.exr"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let zoom = read_rgb(&dir.path().join("z.exr"));
    // The sphere spans about 6.6 pixels of radius at full view and 13 when zoomed twice.
    assert_eq!(px(&full, 32 + 10, 24), [1.0, 1.0, 1.0]);
    assert!(px(&zoom, 32 + 10, 24)[0] < 0.9);
    assert_eq!(px(&zoom, 32 + 16, 24), [1.0, 1.0, 1.0]);
}

#[test]
fn checkerboard_and_image_textures_colour_the_reflectance() {
    let quad = "Shape \"trianglemesh\" \"point3 P\" [ -2 -1.5 0  2 -1.5 0  2 1.5 0  -2 1.5 0 ] \"point2 uv\" [ 0 0 1 0 1 1 0 1 ] \"integer indices\" [ 0 1 2 0 2 3 ]\n";
    let img = render_pbrt(&format!(
        "Texture \"checks\" \"spectrum\" \"checkerboard\" \"float uscale\" [ 2 ] \"float vscale\" [ 2 ] \"rgb tex1\" [ 0.9 0.9 0.9 ] \"rgb tex2\" [ 0.1 0.1 0.8 ]\nMaterial \"diffuse\" \"texture reflectance\" \"checks\"\n{quad}"
    ));
    // Four squares: (u, v) in [0, 0.5)^2 is tex1 (even), its neighbours tex2. The quad's
    // u runs with world +x (right), v with +y (up).
    let lower_left = px(&img, 32 - 10, 24 + 8);
    let lower_right = px(&img, 32 + 10, 24 + 8);
    assert!(
        lower_left[0] > 0.8 && lower_right[2] > 3.0 * lower_right[0],
        "{lower_left:?} {lower_right:?}"
    );
    // An image map: an 8x1 EXR, red on the left half, green on the right (looked up
    // bilinearly, it blends only near the middle and the wrapped-around edge).
    let dir = tempfile::tempdir().unwrap();
    exr::prelude::write_rgb_file(dir.path().join("t.exr"), 8, 1, |x, _| {
        if x < 4 {
            (0.8f32, 0.0f32, 0.0f32)
        } else {
            (0.0, 0.8, 0.0)
        }
    })
    .unwrap();
    let p = write(dir.path(), "i.pbrt", &format!("{HEAD}Texture \"img\" \"spectrum\" \"imagemap\" \"string filename\" \"t.exr\"\nMaterial \"diffuse\" \"texture reflectance\" \"img\"\n{quad}"));
    let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let img = read_rgb(&dir.path().join("o.exr"));
    let (l, r) = (px(&img, 32 - 10, 24), px(&img, 32 + 10, 24));
    assert!(
        l[0] > 0.5 && l[1] < 0.05 && r[1] > 0.5 && r[0] < 0.05,
        "{l:?} {r:?}"
    );
}

#[test]
fn cropwindow_renders_the_same_pixels_as_the_full_frame() {
    let dir = tempfile::tempdir().unwrap();
    let body = "Shape \"sphere\" \"float radius\" [ 0.8 ]\n";
    let full = write(dir.path(), "f.pbrt", &format!("{HEAD}{body}"));
    let crop = write(
        dir.path(),
        "c.pbrt",
        &format!(
            "{}{body}",
            HEAD.replace(
                "\"integer yresolution\" [ 48 ]",
                "\"integer yresolution\" [ 48 ] \"float cropwindow\" [ 0.25 0.75 0.5 1 ]"
            )
        ),
    );
    for (p, o) in [(&full, "f.exr"), (&crop, "c.exr")] {
        let r = run(&["render", p.to_str().unwrap(), "-o", o], dir.path());
        assert!(r.status.success(), "{}", stderr(&r));
    }
    let f = read_rgb(&dir.path().join("f.exr"));
    let c = read_rgb(&dir.path().join("c.exr"));
    // pbrt-v4's rounding: x from ceil(64 * 0.25) = 16 to 48, y from 24 to 48.
    assert_eq!(c.len(), 32 * 24);
    for y in 0..24 {
        for x in 0..32 {
            assert_eq!(
                c[y * 32 + x],
                f[(y + 24) * 64 + x + 16],
                "pixel ({x}, {y}) of the crop"
            );
        }
    }
}

#[test]
fn scale_transform_concat_identity_and_named_coordinate_systems() {
    // Scale 2 makes a 0.25 sphere as wide as a 0.5 one; Transform and ConcatTransform take
    // column-major matrices (pbrt-v4); Identity resets; CoordinateSystem names a frame.
    let img = render_pbrt(
        "AttributeBegin\nTranslate 5 5 5\nCoordinateSystem \"off\"\nIdentity\nScale 2 2 2\nShape \"sphere\" \"float radius\" [ 0.25 ]\nAttributeEnd\n\
         AttributeBegin\nTransform [ 1 0 0 0  0 1 0 0  0 0 1 0  1.3 0 0 1 ]\nConcatTransform [ 1 0 0 0  0 1 0 0  0 0 1 0  0 0.9 0 1 ]\nShape \"sphere\" \"float radius\" [ 0.2 ]\nAttributeEnd\n\
         AttributeBegin\nCoordSysTransform \"off\"\nShape \"sphere\" \"float radius\" [ 0.2 ]\nAttributeEnd\n",
    );
    // The scaled sphere (radius 0.5 on screen) covers the centre and 5 pixels out.
    assert!(px(&img, 32 + 5, 24)[0] < 0.9 && px(&img, 32, 24)[0] < 0.9);
    // The transformed sphere sits at (1.3, 0.9): right and up.
    assert!(px(&img, 32 + 18, 24 - 12)[0] < 0.9);
    // Nothing at (-1.3, -0.9).
    assert_eq!(px(&img, 32 - 18, 24 + 12), [1.0, 1.0, 1.0]);
}

#[test]
fn point_spot_and_distant_lights_from_pbrt() {
    // A floor lit only by one light at a time, seen from above.
    let head = "LookAt 0 5 0  0 0 0  0 0 1\nCamera \"perspective\" \"float fov\" [ 10 ]\nFilm \"rgb\" \"integer xresolution\" [ 8 ] \"integer yresolution\" [ 8 ]\nSampler \"independent\" \"integer pixelsamples\" [ 4 ]\nIntegrator \"path\" \"integer maxdepth\" [ 1 ]\nWorldBegin\nMaterial \"diffuse\" \"rgb reflectance\" [ 0.5 0.5 0.5 ]\nShape \"trianglemesh\" \"point3 P\" [ -9 0 -9  9 0 -9  9 0 9  -9 0 9 ] \"integer indices\" [ 0 2 1  0 3 2 ]\n";
    let dir = tempfile::tempdir().unwrap();
    let a = 0.5 / std::f32::consts::PI;
    for (light, expect) in [
        ("LightSource \"point\" \"rgb I\" [ 4 4 4 ] \"point3 from\" [ 0 2 0 ]", a * 4.0 / 4.0),
        ("LightSource \"spot\" \"rgb I\" [ 4 4 4 ] \"point3 from\" [ 0 2 0 ] \"point3 to\" [ 0 0 0 ] \"float coneangle\" [ 30 ]", a * 4.0 / 4.0),
        ("LightSource \"distant\" \"rgb L\" [ 3 3 3 ] \"point3 from\" [ 0 1 0 ] \"point3 to\" [ 0 0 0 ]", a * 3.0),
        ("LightSource \"point\" \"blackbody I\" [ 6500 ] \"float scale\" [ 4 ] \"point3 from\" [ 0 2 0 ]", a),
    ] {
        let p = write(dir.path(), "l.pbrt", &format!("{head}{light}\n"));
        let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
        assert!(o.status.success(), "{light}: {}", stderr(&o));
        let img = read_rgb(&dir.path().join("o.exr"));
        let c = img[4 * 8 + 4];
        // The centre pixel is within 0.2 units of the light's foot: cos^3 > 0.99.
        let lum = 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
        assert!((lum / expect - 1.0).abs() < 0.02, "{light}: {c:?} vs {expect}");
    }
}

#[test]
fn sampler_and_filter_parameters_are_read_or_reported() {
    let dir = tempfile::tempdir().unwrap();
    let text = HEAD.replace(
        "Sampler \"independent\" \"integer pixelsamples\" [ 8 ]",
        "Sampler \"stratified\" \"integer xsamples\" [ 2 ] \"integer ysamples\" [ 3 ] \"integer seed\" [ 5 ] \"float wobble\" [ 1 ]\nPixelFilter \"mitchell\" \"float B\" [ 0.3 ]",
    ) + "Shape \"sphere\"\n";
    let p = write(dir.path(), "s.pbrt", &text);
    let o = run(
        &["render", p.to_str().unwrap(), "-o", "o.exr", "--json"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&o);
    // Stratified: xsamples x ysamples per pixel.
    assert_eq!(v["spp"], 6);
    let e = stderr(&o);
    assert!(
        e.contains("s.pbrt:4: warning") && e.contains("wobble"),
        "{e}"
    );
    assert!(e.contains("mitchell") && e.contains("Gaussian"), "{e}");
    // The sampler's seed is the render's seed.
    let img = exr::prelude::read_first_flat_layer_from_file(dir.path().join("o.exr")).unwrap();
    let seed = img
        .layer_data
        .attributes
        .other
        .iter()
        .find(|(k, _)| *k == "rackfocus:seed")
        .map(|(_, v)| format!("{v:?}"));
    assert!(seed.unwrap_or_default().contains('5'));
}

/// A 16x16 map: bright in its top rows, dimmer on the left, in values every format holds
/// exactly (halves and quarters of small powers of two).
fn test_map(x: usize, y: usize) -> [f32; 3] {
    let v = if y < 6 { 2.0 } else { 0.25 };
    let s = if x < 5 { 0.5 } else { 1.0 };
    [v * s, v, 0.5 * v]
}

#[test]
fn environment_maps_read_the_same_pixels_from_exr_pfm_and_hdr() {
    let dir = tempfile::tempdir().unwrap();
    let n = 16;
    exr::prelude::write_rgb_file(dir.path().join("sky.exr"), n, n, |x, y| {
        let [r, g, b] = test_map(x, y);
        (r, g, b)
    })
    .unwrap();
    // PFM: the bottom row first, little-endian (a negative scale).
    let mut pfm = format!("PF\n{n} {n}\n-1.0\n").into_bytes();
    for y in (0..n).rev() {
        for x in 0..n {
            for c in test_map(x, y) {
                pfm.extend(c.to_le_bytes());
            }
        }
    }
    std::fs::write(dir.path().join("sky.pfm"), pfm).unwrap();
    let hdr: Vec<image::Rgb<f32>> = (0..n * n)
        .map(|k| image::Rgb(test_map(k % n, k / n)))
        .collect();
    let f = std::fs::File::create(dir.path().join("sky.hdr")).unwrap();
    image::codecs::hdr::HdrEncoder::new(f)
        .encode(&hdr, n, n)
        .unwrap();
    let mut images = Vec::new();
    for ext in ["exr", "pfm", "hdr"] {
        let scene = HEAD.replace(
            "LightSource \"infinite\" \"rgb L\" [ 1 1 1 ]\n",
            &format!("LightSource \"infinite\" \"string filename\" \"sky.{ext}\"\n"),
        ) + "Shape \"sphere\" \"float radius\" [ 1 ]\n";
        let p = write(dir.path(), &format!("{ext}.pbrt"), &scene);
        let out = format!("{ext}.exr");
        let o = run(&["render", p.to_str().unwrap(), "-o", &out], dir.path());
        assert!(o.status.success(), "{ext}: {}", stderr(&o));
        images.push(read_rgb(&dir.path().join(out)));
    }
    assert!(images[0].iter().any(|p| p[0] != p[1]), "the map shows");
    assert!(images[0] == images[1], "PFM differs from EXR");
    assert!(images[0] == images[2], "HDR differs from EXR");
}

#[test]
fn tga_textures_read_as_png_does_and_bad_images_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let img = image::RgbImage::from_fn(8, 4, |x, y| {
        image::Rgb([(x * 30) as u8, (y * 60) as u8, 200])
    });
    img.save(dir.path().join("t.png")).unwrap();
    img.save(dir.path().join("t.tga")).unwrap();
    let quad = "Shape \"trianglemesh\" \"point3 P\" [ -2 -1.5 0  2 -1.5 0  2 1.5 0  -2 1.5 0 ] \"point2 uv\" [ 0 0 1 0 1 1 0 1 ] \"integer indices\" [ 0 1 2 0 2 3 ]\n";
    let mut images = Vec::new();
    for ext in ["png", "tga"] {
        let p = write(
            dir.path(),
            &format!("{ext}.pbrt"),
            &format!("{HEAD}Texture \"t\" \"spectrum\" \"imagemap\" \"string filename\" \"t.{ext}\"\nMaterial \"diffuse\" \"texture reflectance\" \"t\"\n{quad}"),
        );
        let out = format!("{ext}.exr");
        let o = run(&["render", p.to_str().unwrap(), "-o", &out], dir.path());
        assert!(o.status.success(), "{ext}: {}", stderr(&o));
        images.push(read_rgb(&dir.path().join(out)));
    }
    assert!(images[0] == images[1], "TGA differs from PNG");
    // A texture that is not an image says it is a texture, and names its file.
    std::fs::write(dir.path().join("bad.tga"), b"not an image").unwrap();
    let p = write(
        dir.path(),
        "bad.pbrt",
        &format!("{HEAD}Texture \"t\" \"spectrum\" \"imagemap\" \"string filename\" \"bad.tga\"\nMaterial \"diffuse\" \"texture reflectance\" \"t\"\n{quad}"),
    );
    let o = run(
        &["render", p.to_str().unwrap(), "-o", "bad.exr"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("bad.pbrt:7: Texture \"t\": parameter \"filename\": cannot read texture")
            && e.contains("bad.tga"),
        "{e}"
    );
    assert!(!dir.path().join("bad.exr").exists());
}

/// Unpolarised Fresnel reflectance of glass (index `eta`) for light at `cos` inside (< 0)
/// or outside (> 0), written out here so the test does not lean on the renderer's.
fn fresnel(cos: f64, eta: f64) -> f64 {
    let (cos, eta) = if cos < 0.0 {
        (-cos, 1.0 / eta)
    } else {
        (cos, eta)
    };
    let sin2_t = (1.0 - cos * cos) / (eta * eta);
    if sin2_t >= 1.0 {
        return 1.0;
    }
    let cos_t = (1.0 - sin2_t).sqrt();
    let rs = (cos - eta * cos_t) / (cos + eta * cos_t);
    let rp = (eta * cos - cos_t) / (eta * cos + cos_t);
    0.5 * (rs * rs + rp * rp)
}

#[test]
fn coateddiffuse_is_a_varnished_base_as_the_layer_equations_say() {
    // A sphere under a uniform white sky shows its directional albedo. Under a smooth coat
    // (index 1.5) of no thickness over a Lambertian base r, at normal incidence, that is
    // F0 + (1 - F0) r (1 - Fi) / (1 - r Fi), Fi the cosine-weighted internal reflectance.
    let n = 100_000;
    let fi: f64 = (0..n)
        .map(|k| {
            let c = (k as f64 + 0.5) / n as f64;
            fresnel(-c, 1.5) * 2.0 * c / n as f64
        })
        .sum();
    let dir = tempfile::tempdir().unwrap();
    for r in [0.25, 0.75] {
        let want = fresnel(1.0, 1.5) + (1.0 - fresnel(1.0, 1.5)) * r * (1.0 - fi) / (1.0 - r * fi);
        let scene = format!(
            "{}Material \"coateddiffuse\" \"rgb reflectance\" [ {r} {r} {r} ] \"float thickness\" [ 1e-7 ] \"integer maxdepth\" [ 100 ]\nShape \"sphere\" \"float radius\" [ 1.5 ]\n",
            HEAD.replace("[ 8 ]", "[ 1024 ]")
        );
        let p = write(dir.path(), "c.pbrt", &scene);
        let o = run(&["render", p.to_str().unwrap(), "-o", "c.exr"], dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
        let img = read_rgb(&dir.path().join("c.exr"));
        // 64 pixels within 4 of the centre (the sphere's radius is about 20): cosines
        // above 0.98, 65,536 samples, a standard error near 0.002.
        let mut sum = 0.0;
        for y in 20..28 {
            for x in 28..36 {
                sum += px(&img, x, y)[1] as f64;
            }
        }
        let got = sum / 64.0;
        assert!(
            (got - want).abs() < 0.008,
            "reflectance {r}: the sphere's centre shows {got}, the layer equations {want}"
        );
    }
}

#[test]
fn loopsubdiv_refines_a_control_mesh_to_its_limit_surface() {
    // An octahedron of radius 1.2 subdivided 4 times: a smooth, nearly round body, smaller
    // than its control mesh (the limit lies inside the hull).
    let octa = "Shape \"loopsubdiv\" \"integer levels\" [ 4 ] \"point3 P\" [ 1.2 0 0  -1.2 0 0  0 1.2 0  0 -1.2 0  0 0 1.2  0 0 -1.2 ] \"integer indices\" [ 0 2 4  2 1 4  1 3 4  3 0 4  2 0 5  1 2 5  3 1 5  0 3 5 ]\n";
    let img = render_pbrt(&format!(
        "Material \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\n{octa}"
    ));
    let black = |x: usize, y: usize| px(&img, x, y)[1] < 0.05;
    assert!(black(32, 24), "the centre is the body");
    // The control mesh reaches 1.2 along x (about 8.5 pixels at this distance); the limit
    // surface of a regular octahedron's vertex lies near 0.6 of it.
    let edge = (0..32).find(|&d| !black(32 + d, 24)).unwrap();
    assert!(
        (3..=7).contains(&edge),
        "the body ends {edge} pixels right of the centre"
    );
    for (scene, want) in [
        (
            octa.replace("[ 4 ]", "[ 13 ]"),
            "\"levels\" must lie in 0..=12",
        ),
        (
            octa.replace("0 3 5 ]", "0 5 3 ]"),
            "loopsubdiv: the edge from vertex",
        ),
        (
            octa.replace("\"integer indices\"", "\"integer indexes\""),
            "loopsubdiv needs \"integer indices\"",
        ),
    ] {
        expect_pbrt_error(&format!("{HEAD}{scene}"), &["bad.pbrt:7", want]);
    }
}

#[test]
fn spectrum_files_are_read_for_metals_and_bad_ones_are_named() {
    let dir = tempfile::tempdir().unwrap();
    // Gold's complex index as pbrt-v4's named spectrum has it at 650/550/450 nm.
    std::fs::write(
        dir.path().join("eta.spd"),
        "# eta\n450 1.442\n550 0.374\n650 0.143\n",
    )
    .unwrap();
    std::fs::write(dir.path().join("k.spd"), "450 1.603 550 2.385 650 3.983\n").unwrap();
    std::fs::write(dir.path().join("bad.spd"), "450 1.0\n440 2.0\n").unwrap();
    let sphere = "Shape \"sphere\" \"float radius\" [ 1 ]\n";
    let metal = |eta: &str, k: &str| {
        format!("{HEAD}Material \"conductor\" \"spectrum eta\" \"{eta}\" \"spectrum k\" \"{k}\"\n{sphere}")
    };
    let mut images = Vec::new();
    for (name, text) in [
        ("files", metal("eta.spd", "k.spd")),
        ("named", metal("metal-Au-eta", "metal-Au-k")),
    ] {
        let p = write(dir.path(), &format!("{name}.pbrt"), &text);
        let out = format!("{name}.exr");
        let o = run(&["render", p.to_str().unwrap(), "-o", &out], dir.path());
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
        images.push(read_rgb(&dir.path().join(out)));
    }
    assert!(
        images[0] == images[1],
        "a file's spectrum differs from the named one"
    );
    let p = write(dir.path(), "bad.pbrt", &metal("bad.spd", "k.spd"));
    let o = run(&["render", p.to_str().unwrap(), "-o", "x.exr"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("bad.pbrt:7: parameter `eta`: spectrum file")
            && stderr(&o).contains("line 2: wavelength 440 does not increase"),
        "{}",
        stderr(&o)
    );
    let p = write(dir.path(), "missing.pbrt", &metal("nope.spd", "k.spd"));
    let o = run(&["render", p.to_str().unwrap(), "-o", "x.exr"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("\"nope.spd\" is no named spectrum"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn scale_textures_scale_images_checkerboards_and_colours() {
    let quad = "Shape \"trianglemesh\" \"point3 P\" [ -2 -1.5 0  2 -1.5 0  2 1.5 0  -2 1.5 0 ] \"point2 uv\" [ 0 0 1 0 1 1 0 1 ] \"integer indices\" [ 0 1 2 0 2 3 ]\n";
    let checks = "Texture \"c\" \"spectrum\" \"checkerboard\" \"rgb tex1\" [ 0.8 0.8 0.8 ] \"rgb tex2\" [ 0.4 0.4 0.4 ]\n";
    let plain = render_pbrt(&format!(
        "{checks}Texture \"half\" \"spectrum\" \"checkerboard\" \"rgb tex1\" [ 0.4 0.4 0.4 ] \"rgb tex2\" [ 0.2 0.2 0.2 ]\nMaterial \"diffuse\" \"texture reflectance\" \"half\"\n{quad}"
    ));
    let scaled = render_pbrt(&format!(
        "{checks}Texture \"s\" \"spectrum\" \"scale\" \"texture tex\" \"c\" \"float scale\" 0.5\nMaterial \"diffuse\" \"texture reflectance\" \"s\"\n{quad}"
    ));
    assert!(
        plain == scaled,
        "a checkerboard scaled by 0.5 is the half checkerboard"
    );
    let colour = render_pbrt(&format!(
        "Texture \"s\" \"spectrum\" \"scale\" \"rgb tex\" [ 0.8 0.6 0.4 ] \"float scale\" 0.5\nMaterial \"diffuse\" \"texture reflectance\" \"s\"\n{quad}"
    ));
    let direct = render_pbrt(&format!(
        "Material \"diffuse\" \"rgb reflectance\" [ 0.4 0.3 0.2 ]\n{quad}"
    ));
    assert!(colour == direct, "a colour scaled by 0.5");
}

#[test]
fn pbrt_v4s_block_rules_are_errors_in_its_words_and_its_leniency_loads() {
    let sphere = "Shape \"sphere\" \"float radius\" [ 1 ]\n";
    let cases = [
        (
            format!("{HEAD}{sphere}Camera \"perspective\"\n"),
            "bad.pbrt:8: Options cannot be set inside world block; \"Camera\" not allowed.",
        ),
        (
            format!("{HEAD}WorldBegin\n"),
            "bad.pbrt:7: Options cannot be set inside world block; \"WorldBegin\" not allowed.",
        ),
        (
            HEAD.replace("WorldBegin\n", &format!("{sphere}WorldBegin\n")),
            "bad.pbrt:5: Scene description must be inside world block; \"Shape\" not allowed.",
        ),
        (
            format!("{HEAD}ObjectBegin \"a\"\n{sphere}ObjectEnd\nObjectBegin \"b\"\nObjectInstance \"a\"\nObjectEnd\n"),
            "bad.pbrt:11: ObjectInstance can't be called inside instance definition",
        ),
        (
            format!("{HEAD}Scale 1 0 1\n{sphere}"),
            "bad.pbrt:8: Shape \"sphere\": the current transformation matrix is singular",
        ),
    ];
    for (text, want) in &cases {
        expect_pbrt_error(text, &[want]);
    }
    // A singular matrix over an empty group is accepted, as pbrt-v4 accepts it.
    let img = render_pbrt(&format!(
        "AttributeBegin\nConcatTransform [ 0 0 0 0  0 0 0 0  0 0 0 0  0 0 0 1 ]\nAttributeEnd\nMaterial \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\n{sphere}"
    ));
    assert!(px(&img, 32, 24)[1] < 0.05 && px(&img, 1, 1)[1] > 0.9);
}

#[test]
fn rough_glass_blurs_what_is_seen_through_it() {
    // A glass slab in front of a half-black, half-white backdrop: smooth, the edge stays
    // sharp; rough, it spreads. No warning either way.
    let scene = |roughness: &str| {
        format!(
            "{}Material \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\nShape \"trianglemesh\" \"point3 P\" [ -4 -3 2  0 -3 2  0 3 2  -4 3 2 ] \"integer indices\" [ 0 1 2 0 2 3 ]\nMaterial \"dielectric\" \"float eta\" 1.5 \"float roughness\" {roughness}\nShape \"trianglemesh\" \"point3 P\" [ -2 -2 0  2 -2 0  2 2 0  -2 2 0 ] \"integer indices\" [ 0 1 2 0 2 3 ]\n",
            HEAD.replace("[ 8 ]", "[ 64 ]")
        )
    };
    let dir = tempfile::tempdir().unwrap();
    let mut rows = Vec::new();
    for r in ["0", "0.5"] {
        let p = write(dir.path(), "g.pbrt", &scene(r));
        let o = run(&["render", p.to_str().unwrap(), "-o", "g.exr"], dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
        let img = read_rgb(&dir.path().join("g.exr"));
        rows.push((20..44).map(|x| px(&img, x, 24)[1]).collect::<Vec<f32>>());
    }
    // Count the pixels between dark and bright along the row through the edge.
    let mixed = |row: &[f32]| row.iter().filter(|&&v| v > 0.1 && v < 0.6).count();
    assert!(
        mixed(&rows[1]) >= mixed(&rows[0]) + 3,
        "smooth {:?}\nrough {:?}",
        rows[0],
        rows[1]
    );
}

/// The mean green of the 8x8 pixels at the centre of a 1,024 spp, one-bounce render of
/// `body` under the uniform white sky, and what the renderer printed.
fn centre_under_sky(dir: &Path, body: &str) -> (f64, String) {
    let p = write(dir, "m.pbrt", &under_sky(body));
    let o = run(&["render", p.to_str().unwrap(), "-o", "m.exr"], dir);
    assert!(o.status.success(), "{}", stderr(&o));
    let img = read_rgb(&dir.join("m.exr"));
    let mut sum = 0.0;
    for y in 20..28 {
        for x in 28..36 {
            sum += px(&img, x, y)[1] as f64;
        }
    }
    (sum / 64.0, stderr(&o))
}

#[test]
fn mix_and_diffusetransmission_are_pbrt_v4s() {
    let dir = tempfile::tempdir().unwrap();
    // One bounce under a uniform sky of 1: a convex diffuse body shows its reflectance. A
    // mix of 0.8 and black at amount 0.25 picks the black one a quarter of the time.
    let named = "MakeNamedMaterial \"white\" \"string type\" \"diffuse\" \"rgb reflectance\" [ 0.8 0.8 0.8 ]\nMakeNamedMaterial \"black\" \"string type\" \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\n";
    let sphere = "Shape \"sphere\" \"float radius\" [ 1.5 ]\n";
    for (amount, want) in [(0.25, 0.6), (0.9, 0.08)] {
        let (got, err) = centre_under_sky(
            dir.path(),
            &format!("{named}Material \"mix\" \"string materials\" [ \"white\" \"black\" ] \"float amount\" [ {amount} ]\n{sphere}"),
        );
        assert!(!err.contains("warning"), "{err}");
        assert!(
            (got - want).abs() < 0.01,
            "mix amount {amount}: {got}, want {want}"
        );
    }
    // A disk facing the camera, open to the sky on both sides: R + T.
    let disk = "Shape \"disk\" \"float radius\" [ 1.5 ]\n";
    let (got, err) = centre_under_sky(
        dir.path(),
        &format!("Material \"diffusetransmission\" \"rgb reflectance\" [ 0.3 0.3 0.3 ] \"rgb transmittance\" [ 0.5 0.5 0.5 ]\n{disk}"),
    );
    assert!(!err.contains("warning"), "{err}");
    assert!((got - 0.8).abs() < 0.01, "diffusetransmission R + T: {got}");
    // pbrt-v4's defaults, 0.25 each, and its scale.
    let (got, _) = centre_under_sky(
        dir.path(),
        &format!("Material \"diffusetransmission\" \"float scale\" [ 1.5 ]\n{disk}"),
    );
    assert!(
        (got - 0.75).abs() < 0.01,
        "diffusetransmission defaults: {got}"
    );
    // A mix names materials that exist, on its own line.
    expect_pbrt_error(
        &format!(
            "{HEAD}{named}\nMaterial \"mix\" \"string materials\" [ \"white\" \"grey\" ]\n{sphere}"
        ),
        &["bad.pbrt:10", "mix: no material named \"grey\""],
    );
}

#[test]
fn gzip_compressed_ply_renders_as_the_plain_file_and_a_bomb_is_refused() {
    use std::io::Write;
    let gz = |data: &[u8]| {
        let mut z = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        z.write_all(data).unwrap();
        z.finish().unwrap()
    };
    let dir = tempfile::tempdir().unwrap();
    let mut ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
    for v in [-1.0f32, -1.0, 0.0, 1.0, -1.0, 0.0, 0.0, 1.0, 0.0] {
        ply.extend(v.to_le_bytes());
    }
    ply.push(3);
    for i in [0i32, 1, 2] {
        ply.extend(i.to_le_bytes());
    }
    std::fs::write(dir.path().join("t.ply"), &ply).unwrap();
    std::fs::write(dir.path().join("t.ply.gz"), gz(&ply)).unwrap();
    let mut outs = Vec::new();
    for f in ["t.ply", "t.ply.gz"] {
        let p = write(
            dir.path(),
            "g.pbrt",
            &format!("{HEAD}Shape \"plymesh\" \"string filename\" \"{f}\"\n"),
        );
        let o = run(&["render", p.to_str().unwrap(), "-o", "g.exr"], dir.path());
        assert!(o.status.success(), "{f}: {}", stderr(&o));
        assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
        outs.push(read_rgb(&dir.path().join("g.exr")));
    }
    assert_eq!(outs[0], outs[1]);
    assert!(px(&outs[0], 32, 24)[0] < 0.9, "the triangle is there");
    // 64 MiB of zeros in 64 KiB: refused at the budget, naming the file, without
    // allocating past it.
    std::fs::write(dir.path().join("bomb.ply.gz"), gz(&vec![0u8; 64 << 20])).unwrap();
    let p = write(
        dir.path(),
        "b.pbrt",
        &format!("{HEAD}Shape \"plymesh\" \"string filename\" \"bomb.ply.gz\"\n"),
    );
    let o = run(
        &[
            "render",
            p.to_str().unwrap(),
            "-o",
            "b.exr",
            "--max-scene-memory",
            "16M",
        ],
        dir.path(),
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("bomb.ply.gz") && e.contains("decompresses to more than"),
        "{e}"
    );
    assert!(!dir.path().join("b.exr").exists());
}

#[test]
fn instances_render_as_copies_of_their_object_would() {
    // A tetrahedron mesh and a sphere in one object, shown three times (turned, scaled
    // unevenly, moved), against the same shapes written out under the same transforms.
    let object = "Shape \"trianglemesh\" \"point3 P\" [ 0 0 0  0.6 0 0  0 0.6 0  0 0 0.6 ] \"integer indices\" [ 0 2 1  0 1 3  0 3 2  1 2 3 ]\nTranslate 0 0.5 0\nShape \"sphere\" \"float radius\" [ 0.2 ]\n";
    let places = [
        "Translate -1.2 0 0\nRotate 30 0 1 0",
        "Translate 0 -0.5 0\nScale 1.5 0.6 1",
        "Translate 1.2 0.3 -1\nRotate -50 1 0 0",
    ];
    let mut inst = format!("ObjectBegin \"o\"\n{object}ObjectEnd\n");
    let mut copies = String::new();
    for p in places {
        inst.push_str(&format!(
            "AttributeBegin\n{p}\nObjectInstance \"o\"\nAttributeEnd\n"
        ));
        copies.push_str(&format!("AttributeBegin\n{p}\n{object}AttributeEnd\n"));
    }
    let material = "Material \"diffuse\" \"rgb reflectance\" [ 0.7 0.3 0.2 ]\n";
    let a = render_pbrt(&format!("{material}{inst}"));
    let b = render_pbrt(&format!("{material}{copies}"));
    // The same surfaces, up to the rounding of a transformed ray: the images agree to
    // within the noise of 8 spp, pixel by pixel, and their means closely.
    let covered = a.iter().filter(|p| p[0] < 0.99).count();
    assert!(covered > 150, "the instances cover {covered} pixels");
    let differ = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| (x[0] - y[0]).abs() > 0.25)
        .count();
    assert!(differ <= 12, "{differ} pixels differ by more than 0.25");
    assert!(
        (mean(&a) - mean(&b)).abs() < 0.003,
        "{} vs {}",
        mean(&a),
        mean(&b)
    );
    // convert writes the object once and its instances.
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "i.pbrt", &format!("{HEAD}{material}{inst}"));
    let text = convert(dir.path(), &p, "i.toml");
    assert_eq!(text.matches("[[instances]]").count(), 3, "{text}");
    assert_eq!(text.matches("[[objects.o.shapes]]").count(), 2, "{text}");
    let digest = |scene: &str| image_digest(dir.path(), scene);
    assert_eq!(digest("i.pbrt"), digest("i.toml"));
}

#[test]
fn ten_thousand_bunnies_load_in_the_memory_of_one() {
    let Some(data) = shared_data() else { return };
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(data.join("meshes/bunny.ply"), dir.path().join("bunny.ply")).unwrap();
    // 10,000 instances of the 69,451-triangle bunny (0.69 billion triangles if copied) on
    // a 100 x 100 grid, each turned its own way.
    let mut s = String::from("LookAt 1.2 3 -2.5  1.2 0 1.2  0 1 0\nCamera \"perspective\" \"float fov\" 60\nFilm \"rgb\" \"integer xresolution\" 96 \"integer yresolution\" 64\nSampler \"independent\" \"integer pixelsamples\" 4\nWorldBegin\nLightSource \"infinite\"\nObjectBegin \"bunny\"\nShape \"plymesh\" \"string filename\" \"bunny.ply\"\nObjectEnd\n");
    for i in 0..10_000 {
        let (x, z) = (i % 100, i / 100);
        s.push_str(&format!(
            "AttributeBegin\nTranslate {} 0 {}\nRotate {} 0 1 0\nObjectInstance \"bunny\"\nAttributeEnd\n",
            x as f64 * 0.25,
            z as f64 * 0.25,
            (i * 37) % 360
        ));
    }
    let p = write(dir.path(), "bunnies.pbrt", &s);
    let o = run(
        &["render", p.to_str().unwrap(), "-o", "b.exr", "--json"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&o);
    let peak = v["peak_rss_bytes"].as_u64().unwrap();
    eprintln!(
        "10,000 bunnies: peak RSS {:.1} MiB",
        peak as f64 / 1048576.0
    );
    assert!(peak < 200 << 20, "peak RSS {peak} bytes");
    // Bunnies fill the lower part of the frame.
    let img = read_rgb(&dir.path().join("b.exr"));
    let hit = img.iter().filter(|p| p[0] < 0.99).count();
    assert!(
        hit > img.len() / 3,
        "{hit} of {} pixels show a bunny",
        img.len()
    );
}

#[test]
fn curves_of_every_basis_and_type_render_and_bad_ones_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let black = "Material \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\n";
    let render = |name: &str, body: &str| {
        let p = write(dir.path(), name, &format!("{HEAD}{black}{body}"));
        let o = run(&["render", p.to_str().unwrap(), "-o", "c.exr"], dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
        (read_rgb(&dir.path().join("c.exr")), stderr(&o))
    };
    // A black cubic Bezier across the middle, 0.6 wide (about 8 pixels), before the sky.
    let (img, err) = render(
        "a.pbrt",
        "Shape \"curve\" \"point3 P\" [ -3 0 0  -1 0 0  1 0 0  3 0 0 ] \"float width\" 0.6\n",
    );
    assert!(!err.contains("warning"), "{err}");
    assert_eq!(px(&img, 32, 24)[1], 0.0);
    assert!(px(&img, 32, 10)[1] > 0.99 && px(&img, 32, 38)[1] > 0.99);
    // A quadratic B-spline of three points runs between the midpoints of its two legs.
    let (img, err) = render(
        "b.pbrt",
        "Shape \"curve\" \"string basis\" \"bspline\" \"integer degree\" 2 \"point3 P\" [ -2 0 0  0 0 0  2 0 0 ] \"float width\" 0.6 \"string type\" \"cylinder\"\n",
    );
    assert!(!err.contains("warning"), "{err}");
    for x in [23, 41] {
        assert_eq!(px(&img, x, 24)[1], 0.0, "x {x}");
    }
    for x in [13, 51] {
        assert!(px(&img, x, 24)[1] > 0.99, "x {x}");
    }
    // A ribbon facing the camera is seen; one edge-on is not.
    let ribbon = |n: &str| {
        format!("Shape \"curve\" \"point3 P\" [ -3 0 0  -1 0 0  1 0 0  3 0 0 ] \"float width\" 0.6 \"string type\" \"ribbon\" \"normal N\" [ {n} {n} ]\n")
    };
    let (img, _) = render("c.pbrt", &ribbon("0 0 -1"));
    assert_eq!(px(&img, 32, 24)[1], 0.0);
    let (img, _) = render("d.pbrt", &ribbon("0 1 0"));
    assert!(img.iter().all(|c| c[1] > 0.99));
    // Normals on a flat curve and an area light on a curve are warned of.
    let (_, err) = render(
        "e.pbrt",
        "AttributeBegin\nAreaLightSource \"diffuse\" \"rgb L\" [ 1 1 1 ]\nShape \"curve\" \"point3 P\" [ -3 0 0  -1 0 0  1 0 0  3 0 0 ] \"normal N\" [ 0 0 1 0 0 1 ]\nAttributeEnd\n",
    );
    assert!(
        err.contains("e.pbrt:10: warning: an area light on a curve")
            && err.contains("e.pbrt:10: warning: Curve normals are only used"),
        "{err}"
    );
    // convert writes the cubic Bezier segments it rendered: the same bits.
    let two = "Shape \"curve\" \"string basis\" \"bspline\" \"point3 P\" [ -3 0 0  -1 1 0  1 -1 0  3 0 0  3 2 0 ] \"float width0\" 0.4 \"float width1\" 0.1\n";
    let p = write(dir.path(), "f.pbrt", &format!("{HEAD}{black}{two}"));
    let text = convert(dir.path(), &p, "f.toml");
    assert!(text.contains("type = \"curve\""), "{text}");
    let digest = |scene: &str| image_digest(dir.path(), scene);
    assert_eq!(digest("f.pbrt"), digest("f.toml"));
    // What pbrt-v4 refuses, in its words, with the line.
    let p4 = "\"point3 P\" [ -3 0 0  -1 0 0  1 0 0  3 0 0 ]";
    for (shape, want) in [
        (format!("\"integer degree\" 4 {p4}"), "Invalid degree 4"),
        (
            "\"point3 P\" [ 0 0 0  1 0 0  2 0 0  3 0 0  4 0 0 ]".to_string(),
            "Invalid number of control points 5: for the degree 3 Bezier basis 4 + n * 3",
        ),
        (
            "\"string basis\" \"bspline\" \"point3 P\" [ 0 0 0  1 0 0  2 0 0 ]".to_string(),
            "Invalid number of control points 3: for the degree 3 b-spline basis, must have >= 4",
        ),
        (
            format!("\"string basis\" \"catmull\" {p4}"),
            "Invalid basis \"catmull\"",
        ),
        (
            format!("\"string type\" \"wavy\" {p4}"),
            "Unknown curve type \"wavy\"",
        ),
        (
            format!("\"string type\" \"ribbon\" {p4}"),
            "Must provide normals \"N\"",
        ),
        (
            format!("\"string type\" \"ribbon\" \"normal N\" [ 0 0 1 ] {p4}"),
            "Invalid number of normals 1: must provide 2 normals",
        ),
        (
            format!("\"integer splitdepth\" 11 {p4}"),
            "\"splitdepth\" must lie in 0..=10",
        ),
        ("\"float width\" 1".to_string(), "curve needs \"point3 P\""),
    ] {
        expect_pbrt_error(
            &format!("{HEAD}Shape \"curve\" {shape}\n"),
            &["bad.pbrt:7:", want],
        );
    }
}

#[test]
fn image_encodings_decode_8_bit_files_and_other_wraps_are_warned_of() {
    let dir = tempfile::tempdir().unwrap();
    image::RgbImage::from_pixel(2, 2, image::Rgb([100, 100, 100]))
        .save(dir.path().join("t.png"))
        .unwrap();
    let quad = "Shape \"trianglemesh\" \"point3 P\" [ -2 -1.5 0  2 -1.5 0  2 1.5 0  -2 1.5 0 ] \"point2 uv\" [ 0 0 1 0 1 1 0 1 ] \"integer indices\" [ 0 1 2 0 2 3 ]";
    // One bounce under a sky of 1: the flat quad shows its reflectance, the file's 100
    // decoded by the encoding (sRGB by default, as pbrt-v4).
    let centre = |params: &str| {
        let body = format!("Texture \"t\" \"spectrum\" \"imagemap\" \"string filename\" \"t.png\" {params}\nMaterial \"diffuse\" \"texture reflectance\" \"t\"\n{quad}\n");
        centre_under_sky(dir.path(), &body)
    };
    let v = 100.0f64 / 255.0;
    let srgb = ((v + 0.055) / 1.055).powf(2.4);
    for (params, want) in [
        (
            "\"string filter\" \"trilinear\" \"string wrap\" \"repeat\"",
            srgb,
        ),
        ("\"string encoding\" \"sRGB\"", srgb),
        ("\"string encoding\" \"linear\"", v),
        ("\"string encoding\" \"gamma 1.8\"", v.powf(1.8)),
    ] {
        let (got, err) = centre(params);
        assert!(!err.contains("warning"), "{params}: {err}");
        assert!(
            (got - want).abs() < 0.01 * want,
            "{params}: {got} vs {want}"
        );
    }
    let (_, err) = centre("\"string wrap\" \"clamp\"");
    assert!(
        err.contains("m.pbrt:8: warning: Texture \"t\": \"wrap\" \"clamp\" is not supported"),
        "{err}"
    );
    expect_pbrt_error(
        &format!("{HEAD}Texture \"t\" \"spectrum\" \"imagemap\" \"string filename\" \"t.png\" \"string encoding\" \"log\"\n"),
        &["bad.pbrt:7:", "log: unknown color encoding"],
    );
}

#[test]
fn mix_textures_blend_as_pbrt_v4s_and_convert_keeps_them() {
    let dir = tempfile::tempdir().unwrap();
    let quad = "Shape \"trianglemesh\" \"point3 P\" [ -2 -1.5 0  2 -1.5 0  2 1.5 0  -2 1.5 0 ] \"point2 uv\" [ 0 0 1 0 1 1 0 1 ] \"integer indices\" [ 0 1 2 0 2 3 ]";
    // A spectrum mix of 0.8 and black by a float checkerboard of 0 and 1: a flat quad
    // under a sky of 1, one bounce, shows 0.8 where the amount is 0 and black where it is 1;
    // a float mix of 0.25 and 0.75 by the same board reads as roughness without a warning.
    let textures = "Texture \"amt\" \"float\" \"checkerboard\" \"float uscale\" 2 \"float vscale\" 2 \"float tex1\" 0 \"float tex2\" 1\n\
         Texture \"col\" \"spectrum\" \"mix\" \"rgb tex1\" [ 0.8 0.8 0.8 ] \"rgb tex2\" [ 0 0 0 ] \"texture amount\" \"amt\"\n\
         Texture \"rough\" \"float\" \"mix\" \"float tex1\" 0.25 \"float tex2\" 0.75 \"texture amount\" \"amt\"\n";
    let (_, err) = centre_under_sky(
        dir.path(),
        &format!("{textures}Material \"diffuse\" \"texture reflectance\" \"col\"\n{quad}\n"),
    );
    assert!(!err.contains("warning"), "{err}");
    let m = read_rgb(&dir.path().join("m.exr"));
    let (ll, lr) = (px(&m, 32 - 10, 24 + 8), px(&m, 32 + 10, 24 + 8));
    let (dark, light) = if ll[1] < lr[1] { (ll, lr) } else { (lr, ll) };
    assert!(
        (light[1] - 0.8).abs() < 0.02 && dark[1] == 0.0,
        "{ll:?} {lr:?}"
    );
    let body = format!(
        "{textures}Material \"conductor\" \"texture roughness\" \"rough\"\nShape \"sphere\"\n"
    );
    let p = write(dir.path(), "r.pbrt", &format!("{HEAD}{body}"));
    let o = run(
        &["convert", p.to_str().unwrap(), "-o", "r.toml"],
        dir.path(),
    );
    assert!(
        o.status.success() && !stderr(&o).contains("warning"),
        "{}",
        stderr(&o)
    );
    let text = std::fs::read_to_string(dir.path().join("r.toml")).unwrap();
    assert!(text.contains("type = \"mix\""), "{text}");
    let digest = |scene: &str| image_digest(dir.path(), scene);
    assert_eq!(digest("r.pbrt"), digest("r.toml"));
}

/// The image digest `render --json` reports for `scene` (relative to `dir`).
/// `rackfocus convert PBRT -o OUT` in `dir`: the native scene's text.
fn convert(dir: &Path, pbrt: &Path, out: &str) -> String {
    let o = run(&["convert", pbrt.to_str().unwrap(), "-o", out], dir);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::read_to_string(dir.join(out)).unwrap()
}

fn image_digest(dir: &Path, scene: &str) -> String {
    let o = run(&["render", scene, "-o", "o.exr", "--json"], dir);
    assert!(o.status.success(), "{}", stderr(&o));
    json(&o)["image_digest"].as_str().unwrap().to_string()
}

#[test]
fn thindielectric_reflects_its_panes_inner_bounces_and_passes_the_rest_straight() {
    let dir = tempfile::tempdir().unwrap();
    // A pane before a black wall under a sky of 1: the camera sees the sky reflected, R;
    // what passes ends on the wall. A thin pane of eta 1.5 reflects r + t^2 r / (1 - r^2)
    // with r = 0.04 at normal incidence (0.0769); one glass surface reflects r.
    let scene = |ty: &str| {
        format!(
            "Material \"{ty}\" \"float eta\" 1.5\n\
             Shape \"trianglemesh\" \"point3 P\" [ -2 -2 0  2 -2 0  2 2 0  -2 2 0 ] \"integer indices\" [ 0 1 2 0 2 3 ]\n\
             Material \"diffuse\" \"rgb reflectance\" [ 0 0 0 ]\n\
             Shape \"trianglemesh\" \"point3 P\" [ -9 -9 2  9 -9 2  9 9 2  -9 9 2 ] \"integer indices\" [ 0 1 2 0 2 3 ]\n"
        )
    };
    let (thin, err) = centre_under_sky(dir.path(), &scene("thindielectric"));
    assert!(!err.contains("warning"), "{err}");
    let (r, t) = (0.04f64, 0.96f64);
    let want = r + t * t * r / (1.0 - r * r);
    assert!((thin - want).abs() < 0.005, "thin {thin} vs {want}");
    let (solid, _) = centre_under_sky(dir.path(), &scene("dielectric"));
    assert!((solid - r).abs() < 0.005, "solid {solid} vs {r}");
    // Seen against the sky alone, a thin pane passes what it does not reflect: 1.
    let (open, _) = centre_under_sky(
        dir.path(),
        "Material \"thindielectric\"\nShape \"trianglemesh\" \"point3 P\" [ -2 -2 0  2 -2 0  2 2 0  -2 2 0 ] \"integer indices\" [ 0 1 2 0 2 3 ]\n",
    );
    assert!((open - 1.0).abs() < 1e-3, "{open}");
    // The native format: thin = true, smooth only.
    let p = write(
        dir.path(),
        "t.pbrt",
        &format!("{HEAD}{}", scene("thindielectric")),
    );
    let text = convert(dir.path(), &p, "t.toml");
    assert!(text.contains("thin = true"), "{text}");
    assert_eq!(
        image_digest(dir.path(), "t.pbrt"),
        image_digest(dir.path(), "t.toml")
    );
    let rough = text.replace("thin = true", "thin = true\nroughness = 0.3");
    std::fs::write(dir.path().join("r.toml"), rough).unwrap();
    let o = run(&["render", "r.toml", "-o", "o.exr"], dir.path());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("a thin dielectric is smooth"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn cylinders_are_tessellated_tubes_that_shade_as_convex_surfaces() {
    let dir = tempfile::tempdir().unwrap();
    // A tube of radius 1 along y (z turned to y), seen side on: black inside its outline,
    // sky outside it; under one bounce of a white sky its outside shows its reflectance.
    let tube = "Material \"diffuse\" \"rgb reflectance\" [ 0.5 0.5 0.5 ]\nAttributeBegin\nRotate 90 1 0 0\nShape \"cylinder\" \"float radius\" 1 \"float zmin\" -1 \"float zmax\" 1\nAttributeEnd\n";
    let (centre, err) = centre_under_sky(dir.path(), tube);
    assert!(!err.contains("warning"), "{err}");
    assert!((centre - 0.5).abs() < 0.01, "{centre}");
    let img = read_rgb(&dir.path().join("m.exr"));
    for (x, y) in [(32 + 10, 24), (32 - 10, 24), (32, 24 + 10), (32, 24 - 10)] {
        assert!((px(&img, x, y)[1] - 0.5).abs() < 0.05, "({x}, {y})");
    }
    // The tube's near rim is 16.5 pixels above and below the centre; its sides 13.5.
    for (x, y) in [(32 + 17, 24), (32 - 17, 24), (32, 24 + 20), (32, 24 - 20)] {
        assert!(px(&img, x, y)[1] > 0.99, "({x}, {y})");
    }
    expect_pbrt_error(
        &format!("{HEAD}Shape \"cylinder\" \"float zmin\" 1 \"float zmax\" 1\n"),
        &["bad.pbrt:7:", "cylinder needs a radius > 0, zmin != zmax"],
    );
}

#[test]
fn iso_shutter_and_maxcomponentvalue_expose_the_film_as_pbrt_v4_does() {
    let body = "Material \"diffuse\" \"rgb reflectance\" [ 0.5 0.4 0.3 ]\nShape \"sphere\" \"float radius\" [ 1 ]\n";
    let render = |film: &str, camera: &str| {
        let dir = tempfile::tempdir().unwrap();
        let head = HEAD
            .replace(
                "\"float fov\" [ 40 ]",
                &format!("\"float fov\" [ 40 ] {camera}"),
            )
            .replace("[ 48 ]", &format!("[ 48 ] {film}"));
        let p = write(dir.path(), "t.pbrt", &format!("{head}{body}"));
        let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
        (read_rgb(&dir.path().join("o.exr")), stderr(&o))
    };
    let (base, _) = render("", "");
    // pbrt-v4's imaging ratio: (shutterclose - shutteropen) * iso / 100 = 0.5 * 300 / 100.
    let (lit, warned) = render(
        "\"float iso\" [ 300 ] \"string sensor\" \"cie1931\"",
        "\"float shutteropen\" [ 0.25 ] \"float shutterclose\" [ 0.75 ]",
    );
    assert!(!warned.contains("warning"), "{warned}");
    for (a, b) in base.iter().zip(&lit) {
        for c in 0..3 {
            assert!(
                (b[c] - 1.5 * a[c]).abs() <= 1e-6 * (1.0 + a[c]),
                "{a:?} {b:?}"
            );
        }
    }
    // The clamp bounds each sample's largest XYZ component: the sky (1, 1, 1) has Z = 1.089.
    let (clamped, _) = render("\"float maxcomponentvalue\" [ 0.5 ]", "");
    let z = |p: &[f32; 3]| 0.019_333_9 * p[0] + 0.119_192 * p[1] + 0.950_304_1 * p[2];
    let sky = clamped[0];
    assert!((z(&sky) - 0.5).abs() < 1e-5, "{sky:?}");
    assert!(clamped.iter().all(|p| z(p) <= 0.5 + 1e-5));
    // A camera's sensor is named in a warning (it is the CIE 1931 observer here).
    let (_, warned) = render("\"string sensor\" \"canon_eos_5d_mkiv\"", "");
    assert!(
        warned.contains("\"canon_eos_5d_mkiv\"") && warned.contains("CIE 1931"),
        "{warned}"
    );
    // White balance as pbrt-v4's: from a 4000 K white to D65, so the D65-white sky turns
    // blue; at 6500 K (D65 itself) it stays white.
    let (warm, warned) = render("\"float whitebalance\" [ 4000 ]", "");
    assert!(!warned.contains("warning"), "{warned}");
    let sky = warm[0];
    assert!(sky[2] > 1.2 * sky[0], "{sky:?}");
    let (neutral, _) = render("\"float whitebalance\" [ 6500 ]", "");
    assert!(
        neutral[0].iter().all(|&c| (c - 1.0).abs() < 0.01),
        "{:?}",
        neutral[0]
    );
    // A shutter that never opens, and a negative ISO, are refused with their line.
    let dir = tempfile::tempdir().unwrap();
    for (bad, what) in [
        (
            "\"float shutteropen\" [ 1 ] \"float shutterclose\" [ 1 ]",
            "shutter would never open",
        ),
        ("", "Film parameter \"iso\" must be a finite number > 0"),
        (
            "",
            "Film parameter \"whitebalance\" must be a colour temperature",
        ),
    ] {
        let film = match what {
            _ if !bad.is_empty() => "",
            w if w.contains("iso") => "\"float iso\" [ -5 ]",
            _ => "\"float whitebalance\" [ -5 ]",
        };
        let head = HEAD
            .replace(
                "\"float fov\" [ 40 ]",
                &format!("\"float fov\" [ 40 ] {bad}"),
            )
            .replace("[ 48 ]", &format!("[ 48 ] {film}"));
        let p = write(dir.path(), "bad.pbrt", &format!("{head}{body}"));
        let o = run(&["render", p.to_str().unwrap(), "-o", "o.exr"], dir.path());
        assert!(!o.status.success());
        let e = stderr(&o);
        assert!(e.contains(what) && e.contains("bad.pbrt:"), "{e}");
    }
}

/// Each channel's image mean against pbrt-v4's own render of the file as shipped (at its
/// size, 16 spp here: the means sit within half a per cent of 256 spp's), in RGB and in
/// the spectral mode. The spectral mode meets the issue's 1% on every channel. In RGB the
/// target is 2%, and the two channels that miss it are pinned to today's gap, both the
/// difference between an RGB product and a spectrum (the spectral mode closes both):
/// coffee's red (a saturated orange under a coat, docs/accuracy/spectral-albedo.txt) and
/// the Cornell box's blue (an orange light on coloured walls, 65 bounces deep).
/// docs/accuracy/pbrt-v4/README.md has the 256-spp figures.
#[test]
fn each_channels_mean_is_near_pbrt_v4s_own_render() {
    let Some(data) = shared_data() else { return };
    let scenes = data.join("scenes");
    // (scene, file, reference, size, the bands of R, G, B: rackfocus / pbrt-v4)
    let target = (0.98, 1.02);
    let cases = [
        (
            "coffee/scene-v4.pbrt",
            "coffee/pbrt-v4/coffee-200x250-256spp.exr",
            ("200", "250"),
            [(1.05, 1.12), target, target],
        ),
        (
            "classroom/scene-v4.pbrt",
            "classroom/pbrt-v4/classroom-256x144-256spp.exr",
            ("256", "144"),
            [target, target, target],
        ),
        (
            "cornell-box/scene-v4.pbrt",
            "cornell-box/pbrt-v4/cornell-box-256x256-256spp.exr",
            ("256", "256"),
            [target, target, (1.02, 1.06)],
        ),
        (
            "killeroos/killeroo-simple.pbrt",
            "killeroos/pbrt-v4/killeroo-simple-350x350-256spp.exr",
            ("350", "350"),
            [target, target, target],
        ),
    ];
    let dir = tempfile::tempdir().unwrap();
    let spectral = [(0.99, 1.01); 3];
    let runs = cases
        .iter()
        .map(|&(f, r, s, bands)| (f, r, s, bands, None))
        .chain(
            cases
                .iter()
                .map(|&(f, r, s, _)| (f, r, s, spectral, Some("--spectral"))),
        );
    for (file, reference, (w, h), bands, mode) in runs {
        let scene = scenes.join(file);
        let mut args = vec![
            "render",
            scene.to_str().unwrap(),
            "--width",
            w,
            "--height",
            h,
            "--spp",
            "16",
            "-o",
            "o.exr",
        ];
        args.extend(mode);
        let o = run(&args, dir.path());
        assert!(o.status.success(), "{file}: {}", stderr(&o));
        let reference = scenes.join(reference);
        let d = run(
            &["diff", "--json", "o.exr", reference.to_str().unwrap()],
            dir.path(),
        );
        let d = json(&d);
        for (c, (lo, hi)) in bands.iter().enumerate() {
            let ratio = d["means_a"][c].as_f64().unwrap() / d["means_b"][c].as_f64().unwrap();
            assert!(
                (*lo..=*hi).contains(&ratio),
                "{file} {mode:?}, channel {c}: rackfocus / pbrt-v4 = {ratio:.4}, outside [{lo}, {hi}]"
            );
        }
    }
}

/// A conductor whose eta and k are sampled spectra keeps them whole in the spectral mode:
/// a smooth sphere under a white sky reflects, at normal incidence, F0(lambda) of its
/// spectra lit by D65, and the centre of the image is that colour (computed here at every
/// nm from the file's pairs). In RGB the spectra are reduced to three values, and the
/// colour parts from it.
#[test]
fn a_conductors_sampled_spectra_are_used_whole_in_the_spectral_mode() {
    let eta = [
        (380.0, 0.3),
        (450.0, 1.6),
        (520.0, 0.4),
        (600.0, 0.2),
        (700.0, 0.9),
        (780.0, 0.3),
    ];
    let k = [
        (380.0, 1.5),
        (480.0, 2.5),
        (560.0, 3.5),
        (650.0, 2.0),
        (780.0, 4.0),
    ];
    let list = |p: &[(f64, f64)]| {
        p.iter()
            .map(|(l, v)| format!("{l} {v}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let body = format!(
        "Material \"conductor\" \"spectrum eta\" [ {} ] \"spectrum k\" [ {} ]\nShape \"sphere\" \"float radius\" [ 1 ]\n",
        list(&eta),
        list(&k)
    );
    let lerp = |p: &[(f64, f64)], l: f64| -> f64 {
        if l <= p[0].0 {
            return p[0].1;
        }
        if l >= p[p.len() - 1].0 {
            return p[p.len() - 1].1;
        }
        let i = p.iter().position(|q| q.0 >= l).unwrap().max(1);
        let t = (l - p[i - 1].0) / (p[i].0 - p[i - 1].0);
        (1.0 - t) * p[i - 1].1 + t * p[i].1
    };
    use rackfocus_core::spectrum::{cie, d65_nm, srgb_from_xyz};
    let (mut xyz, mut y_white) = ([0.0f64; 3], 0.0);
    for (i, c) in cie::CMF_1931.iter().enumerate() {
        let l = 360 + i as u32;
        let (n, kk) = (lerp(&eta, l as f64), lerp(&k, l as f64));
        let f0 = ((n - 1.0) * (n - 1.0) + kk * kk) / ((n + 1.0) * (n + 1.0) + kk * kk);
        let d = d65_nm(l);
        for c3 in 0..3 {
            xyz[c3] += c[c3] * f0 * d;
        }
        y_white += c[1] * d;
    }
    let want = srgb_from_xyz(xyz.map(|v| (v / y_white) as f32));
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "m.pbrt", &under_sky(&body));
    let centre = |mode: Option<&str>| {
        let mut args = vec!["render", p.to_str().unwrap(), "-o", "m.exr"];
        args.extend(mode);
        let o = run(&args, dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
        let img = read_rgb(&dir.path().join("m.exr"));
        let mut sum = [0.0f64; 3];
        for y in 22..26 {
            for x in 30..34 {
                for (s, v) in sum.iter_mut().zip(px(&img, x, y)) {
                    *s += v as f64 / 16.0;
                }
            }
        }
        sum
    };
    let spectral = centre(Some("--spectral"));
    for c in 0..3 {
        let r = spectral[c] / want[c] as f64;
        assert!(
            (r - 1.0).abs() < 0.01,
            "channel {c}: {spectral:?} against {want:?}"
        );
    }
    let rgb = centre(None);
    let apart = (0..3)
        .map(|c| (rgb[c] / want[c] as f64 - 1.0).abs())
        .fold(0.0, f64::max);
    assert!(
        apart > 0.02,
        "RGB {rgb:?} is as close as spectral to {want:?}"
    );
}

/// A glass whose index is a spectrum disperses in the spectral mode: each path reads the
/// index at its hero wavelength and carries that wavelength alone (pbrt-v4's
/// `TerminateSecondary`). Seen at normal incidence under a white sky, with one bounce, a
/// smooth sphere of such glass reflects R(lambda) = ((n - 1) / (n + 1))^2 of D65 at each
/// wavelength; the image, which the sphere fills, is that colour (computed here at every
/// nm), for a sampled index and for pbrt-v4's named SF11 glass. An RGB render reads one
/// index, and its reflection is grey.
#[test]
fn a_glass_with_an_index_spectrum_disperses_in_the_spectral_mode() {
    let list = pairs_text(&DISPERSIVE);
    let f11: Vec<(f64, f64)> = rackfocus_scene::pbrt::spectrum::glass_index_spectrum("glass-F11")
        .unwrap()
        .iter()
        .map(|p| (p[0], p[1]))
        .collect();
    for (eta_param, eta) in [
        (format!("[ {list} ]"), DISPERSIVE.to_vec()),
        ("\"glass-F11\"".into(), f11),
    ] {
        let body = format!(
            "Material \"dielectric\" \"spectrum eta\" {eta_param}\nShape \"sphere\" \"float radius\" [ 1 ]\n"
        );
        let (spectral, rgb, want) = glass_reflection(&body, &eta);
        for c in 0..3 {
            let r = spectral[c] / want[c] as f64;
            assert!(
                (r - 1.0).abs() < 0.01,
                "{eta_param}, channel {c}: {spectral:?} against {want:?}"
            );
        }
        assert!(
            (rgb[0] - rgb[2]).abs() < 1e-3 * rgb[1] && (want[0] - want[2]).abs() > 0.05 * want[1],
            "{eta_param}: RGB {rgb:?} should be grey, the spectral colour {want:?} not"
        );
    }
}

/// A made-up glass index spectrum, far more dispersive than any glass.
const DISPERSIVE: [(f64, f64); 4] = [(380.0, 1.3), (500.0, 1.5), (620.0, 2.4), (780.0, 2.6)];

/// (nm, value) pairs as a pbrt-v4 spectrum's numbers.
fn pairs_text(p: &[(f64, f64)]) -> String {
    p.iter()
        .map(|(l, v)| format!("{l} {v}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The sRGB of light of spectrum `e` (scaled to luminance 1) reflected at normal incidence
/// by a glass of index `eta` (nm, n): R(lambda) = ((n - 1) / (n + 1))^2, summed at every
/// nm through the CIE 1931 observer.
fn reflected(eta: &[(f64, f64)], e: &dyn Fn(f64) -> f64) -> [f32; 3] {
    use rackfocus_core::spectrum::{cie, sampled, srgb_from_xyz};
    let (mut xyz, mut y) = ([0.0f64; 3], 0.0);
    for (i, c) in cie::CMF_1931.iter().enumerate() {
        let l = 360.0 + i as f64;
        let n = sampled(eta, l);
        let r = ((n - 1.0) / (n + 1.0)).powi(2);
        for k in 0..3 {
            xyz[k] += c[k] * r * e(l);
        }
        y += c[1] * e(l);
    }
    srgb_from_xyz(xyz.map(|v| (v / y) as f32))
}

/// `body` (a glass sphere) under a white sky in a narrow view, the sphere filling the
/// image and every ray within 13 degrees of normal incidence (where Fresnel's reflectance
/// is within 0.3% of its normal value): the image's mean in the spectral mode and in RGB,
/// and the sRGB of D65 reflected at normal incidence by a glass of index `eta` (nm, n).
fn glass_reflection(body: &str, eta: &[(f64, f64)]) -> ([f64; 3], [f64; 3], [f32; 3]) {
    let want = reflected(eta, &|l| rackfocus_core::spectrum::d65_nm(l as u32));
    let dir = tempfile::tempdir().unwrap();
    let scene = under_sky(body).replace("\"float fov\" [ 40 ]", "\"float fov\" [ 5 ]");
    let p = write(dir.path(), "g.pbrt", &scene);
    let mean = |mode: Option<&str>| {
        let mut args = vec!["render", p.to_str().unwrap(), "-o", "g.exr"];
        args.extend(mode);
        let o = run(&args, dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
        let img = read_rgb(&dir.path().join("g.exr"));
        let mut sum = [0.0f64; 3];
        for p in &img {
            for (s, v) in sum.iter_mut().zip(p) {
                *s += *v as f64 / img.len() as f64;
            }
        }
        sum
    };
    (mean(Some("--spectral")), mean(None), want)
}

/// A light's black-body or sampled spectrum is used whole in the spectral mode. The same
/// glass sphere as above (its index a spectrum, so its reflectance R(lambda) is known at
/// every nm) fills the view and reflects, near normal incidence, a two-sided area light
/// behind the camera, or the sky: the image is the light's spectrum times R, through the
/// observer.
/// The same light given as its RGB, lifted to a smooth spectrum, gives another colour.
#[test]
fn a_lights_spectrum_is_used_whole_in_the_spectral_mode() {
    let n_list = pairs_text(&DISPERSIVE);
    let glow = [
        (380.0, 0.0),
        (450.0, 3.0),
        (520.0, 0.2),
        (600.0, 0.1),
        (680.0, 2.0),
        (780.0, 0.5),
    ];
    let glow_list = pairs_text(&glow);
    use rackfocus_core::spectrum::{planck, sampled_beyond, Beyond};
    let expect =
        |e: &dyn Fn(f64) -> f64, luminance: f32| reflected(&DISPERSIVE, e).map(|v| v * luminance);
    let dir = tempfile::tempdir().unwrap();
    let area = |l: &str| {
        format!(
            "AttributeBegin\nAreaLightSource \"diffuse\" {l} \"float scale\" [ 3 ] \"bool twosided\" true\n\
             Shape \"trianglemesh\" \"point3 P\" [ -8 -8 -5.5  8 -8 -5.5  8 8 -5.5  -8 8 -5.5 ] \"integer indices\" [ 0 1 2 0 2 3 ]\n\
             AttributeEnd\n"
        )
    };
    let sky = |l: &str| format!("LightSource \"infinite\" {l} \"float scale\" [ 3 ]\n");
    let black_body = "\"blackbody L\" [ 2000 ]".to_string();
    type Place<'a> = &'a dyn Fn(&str) -> String;
    let cases: [(&str, Place, String, [f32; 3]); 3] = [
        (
            "area, blackbody",
            &area,
            black_body.clone(),
            expect(&|l| planck(l, 2000.0), 3.0),
        ),
        (
            "area, sampled",
            &area,
            format!("\"spectrum L\" [ {glow_list} ]"),
            // 0 beyond 780 nm, as pbrt-v4 reads it (its end value would add 0.5 there).
            expect(&|l| sampled_beyond(&glow, l, Beyond::Zero), 3.0),
        ),
        (
            "sky, blackbody",
            &sky,
            black_body,
            expect(&|l| planck(l, 2000.0), 3.0),
        ),
    ];
    for (name, light, l_param, want) in cases {
        let scene = |l: &str| {
            format!(
                "LookAt 0 0 -5  0 0 0  0 1 0\nCamera \"perspective\" \"float fov\" [ 5 ]\n\
                 Film \"rgb\" \"integer xresolution\" [ 64 ] \"integer yresolution\" [ 48 ]\n\
                 Sampler \"independent\" \"integer pixelsamples\" [ 1024 ]\n\
                 Integrator \"path\" \"integer maxdepth\" [ 1 ]\nWorldBegin\n{}\
                 Material \"dielectric\" \"spectrum eta\" [ {n_list} ]\nShape \"sphere\" \"float radius\" [ 1 ]\n",
                light(l)
            )
        };
        let mean = |text: &str, file: &str| {
            let p = write(dir.path(), file, text);
            let o = run(
                &["render", p.to_str().unwrap(), "--spectral", "-o", "l.exr"],
                dir.path(),
            );
            assert!(o.status.success(), "{}", stderr(&o));
            assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
            let img = read_rgb(&dir.path().join("l.exr"));
            let mut sum = [0.0f64; 3];
            for p in &img {
                for (s, v) in sum.iter_mut().zip(p) {
                    *s += *v as f64 / img.len() as f64;
                }
            }
            sum
        };
        let whole = mean(&scene(&l_param), "whole.pbrt");
        for c in 0..3 {
            let r = whole[c] / want[c] as f64;
            assert!(
                (r - 1.0).abs() < 0.01,
                "{name}, channel {c}: {whole:?} against {want:?}"
            );
        }
        // The light as its RGB (what an RGB render uses), lifted.
        let rgb = match name {
            "area, sampled" => rackfocus_scene::pbrt::spectrum::emission_rgb(&glow),
            _ => rackfocus_scene::pbrt::spectrum::blackbody_rgb(2000.0),
        };
        let lifted = mean(
            &scene(&format!("\"rgb L\" [ {} {} {} ]", rgb[0], rgb[1], rgb[2])),
            "lifted.pbrt",
        );
        let apart = (0..3)
            .map(|c| (lifted[c] / want[c] as f64 - 1.0).abs())
            .fold(0.0, f64::max);
        assert!(
            apart > 0.03,
            "{name}: the lifted RGB {lifted:?} is as close to {want:?}"
        );
    }
}

/// A long emission spectrum is kept at each whole nm from 360 to 830 (what both modes read
/// of it), so an area light over many shapes copies 471 pairs to each, not the file's all.
#[test]
fn a_long_light_spectrum_is_kept_at_each_nm_only() {
    let pairs: Vec<(f64, f64)> = (0..2000)
        .map(|i| (300.0 + i as f64 * 0.3, 1.0 + (i % 7) as f64))
        .collect();
    let body = format!(
        "AttributeBegin\nAreaLightSource \"diffuse\" \"spectrum L\" [ {} ]\n{}AttributeEnd\n",
        pairs_text(&pairs),
        "Shape \"sphere\" \"float radius\" [ 0.2 ]\n".repeat(3)
    );
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "long.pbrt", &format!("{HEAD}{body}"));
    let o = run(
        &["convert", p.to_str().unwrap(), "-o", "long.toml"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(dir.path().join("long.toml")).unwrap();
    let file: toml::Table = text.parse().unwrap();
    let shapes = file["shapes"].as_array().unwrap();
    assert_eq!(shapes.len(), 3);
    for s in shapes {
        let spectrum = s["emission"]["spectrum"].as_array().unwrap();
        // Its first and last pairs, and the 471 whole nm from 360 to 830 between them.
        assert_eq!(spectrum.len(), 473, "{s:?}");
        let nm = |i: usize| spectrum[i][0].as_float().unwrap();
        assert_eq!(
            (nm(0), nm(1), nm(471), nm(472)),
            (300.0, 360.0, 830.0, 300.0 + 1999.0 * 0.3)
        );
    }
}

#[test]
fn diffusetransmission_takes_textures_without_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let body = r#"Texture "checks" "spectrum" "checkerboard" "float uscale" [4] "float vscale" [4]
  "rgb tex1" [0.8 0.2 0.1] "rgb tex2" [0.1 0.3 0.9]
Material "diffusetransmission" "texture transmittance" "checks" "float scale" [0.9]
Shape "sphere" "float radius" [ 1 ]
"#;
    let p = write(dir.path(), "t.pbrt", &format!("{HEAD}{body}"));
    let o = run(
        &["convert", p.to_str().unwrap(), "-o", "t.toml"],
        dir.path(),
    );
    assert!(
        o.status.success() && !stderr(&o).contains("warning"),
        "{}",
        stderr(&o)
    );
    let toml = std::fs::read_to_string(dir.path().join("t.toml")).unwrap();
    assert!(
        toml.contains("transmittance_texture = ") && toml.contains("scale = 0.9"),
        "{toml}"
    );
    let img = render_pbrt(body);
    // The sphere's middle, lit through from the sky behind as well as from the front,
    // differs from checker square to checker square.
    let distinct: std::collections::BTreeSet<[u32; 3]> =
        img.iter().map(|p| p.map(|v| (v * 20.0) as u32)).collect();
    assert!(distinct.len() > 4, "{distinct:?}");
}
