//! Every kind of bad input exits 2 with a message that names the file, line and field,
//! never panics, and writes no output.

use crate::util::*;
use std::path::Path;

/// Runs `render` on `text` and checks the exit code, the message and that no image exists.
fn expect_error(text: &str, needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let scene = write(dir.path(), "bad.toml", text);
    check(dir.path(), scene.to_str().unwrap(), needles);
}

fn check(dir: &Path, scene: &str, needles: &[&str]) {
    let o = run(&["render", scene, "-o", "out.exr", "--png", "out.png"], dir);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "exit code for {needles:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "expected `{n}` in: {err}");
    }
    assert!(!dir.join("out.exr").exists() && !dir.join("out.png").exists());
}

fn replace(from: &str, to: &str) -> String {
    assert!(MINIMAL.contains(from), "{from}");
    MINIMAL.replace(from, to)
}

#[test]
fn unknown_field() {
    expect_error(
        &replace("vfov = 40", "vfov = 40\nfocal_lenght = 3"),
        &["bad.toml:6", "focal_lenght"],
    );
}

#[test]
fn unknown_field_in_a_shape() {
    expect_error(
        &replace("radius = 0.5", "radius = 0.5\nradiu = 2"),
        &["bad.toml:", "radiu"],
    );
}

#[test]
fn missing_mesh() {
    let t = format!(
        "{MINIMAL}\n[[shapes]]\ntype = \"mesh\"\nfile = \"nope.obj\"\nmaterial = \"grey\"\n"
    );
    expect_error(&t, &["bad.toml:29", "shapes[1].file", "nope.obj"]);
}

#[test]
fn unreadable_mesh_is_reported() {
    // A folder where a file is expected cannot be read.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("dir.obj")).unwrap();
    let t = format!(
        "{MINIMAL}\n[[shapes]]\ntype = \"mesh\"\nfile = \"dir.obj\"\nmaterial = \"grey\"\n"
    );
    let scene = write(dir.path(), "bad.toml", &t);
    check(
        dir.path(),
        scene.to_str().unwrap(),
        &["shapes[1].file", "dir.obj"],
    );
}

fn with_mesh(name: &str, bytes: &[u8], needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join(name), bytes).unwrap();
    let t =
        format!("{MINIMAL}\n[[shapes]]\ntype = \"mesh\"\nfile = \"{name}\"\nmaterial = \"grey\"\n");
    let scene = write(dir.path(), "bad.toml", &t);
    check(dir.path(), scene.to_str().unwrap(), needles);
}

#[test]
fn malformed_obj() {
    with_mesh(
        "m.obj",
        b"v 0 0 0\nv 1 0 zero\nf 1 2 3\n",
        &["m.obj", "malformed OBJ"],
    );
    with_mesh("i.obj", b"v 0 0 0\nv 1 0 0\nf 1 2 9\n", &["i.obj"]);
    with_mesh(
        "b.obj",
        &[0xff, 0xfe, 0x00, 0x12, 0x80],
        &["b.obj", "not text"],
    );
}

#[test]
fn truncated_ply() {
    let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n";
    with_mesh("t.ply", ply.as_bytes(), &["t.ply:", "truncated PLY"]);
    let mut bin = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    bin.extend([0u8; 20]);
    with_mesh("b.ply", &bin, &["b.ply", "truncated PLY"]);
    with_mesh(
        "h.ply",
        b"ply\nformat ascii 1.0\nelement vertex 3\n",
        &["h.ply", "end_header"],
    );
}

#[test]
fn non_finite_numbers() {
    expect_error(
        &replace("lens_radius = 0.05", "lens_radius = nan"),
        &["bad.toml:6", "camera.lens_radius", "finite"],
    );
    expect_error(
        &replace("radius = 0.5", "radius = inf"),
        &["shapes[0].radius", "finite"],
    );
    expect_error(
        &replace("center = [0, 0.5, 0]", "center = [0, -inf, 0]"),
        &["shapes[0].center", "finite"],
    );
}

#[test]
fn out_of_range_values() {
    expect_error(
        &replace("lens_radius = 0.05", "lens_radius = -0.1"),
        &["bad.toml:6", "camera.lens_radius", ">= 0"],
    );
    expect_error(
        &replace("focus_distance = 3", "focus_distance = 0"),
        &["bad.toml:7", "camera.focus_distance", "> 0"],
    );
    expect_error(
        &replace("focus_distance = 3", "focus_distance = -2"),
        &["camera.focus_distance"],
    );
    expect_error(
        &replace("vfov = 40", "vfov = 0"),
        &["bad.toml:5", "camera.vfov", "(0, 180)"],
    );
    expect_error(&replace("vfov = 40", "vfov = 180"), &["camera.vfov"]);
    expect_error(
        &replace("width = 24", "width = 0"),
        &["bad.toml:10", "image.width"],
    );
    expect_error(
        &replace("width = 24", "width = 24\niso = -3"),
        &["bad.toml:11", "image.iso", "> 0"],
    );
    expect_error(
        &replace("width = 24", "width = 24\nmax_component_value = 0"),
        &["bad.toml:11", "image.max_component_value", "> 0"],
    );
    expect_error(
        &replace(
            "width = 24",
            "width = 24\niso = 1e300\nexposure_time = 1e300",
        ),
        &["image.iso", "[1e-9, 1e9]"],
    );
    expect_error(
        &replace("radius = 0.5", "radius = -1"),
        &["shapes[0].radius", "> 0"],
    );
    expect_error(
        &replace("albedo = [0.5, 0.5, 0.5]", "albedo = [0.5, -0.5, 0.5]"),
        &["materials.grey.albedo"],
    );
}

#[test]
fn zero_size_from_the_command_line() {
    let (dir, scene) = minimal_scene();
    let o = run(
        &["render", &scene, "-o", "o.exr", "--height", "0"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("image.height"), "{}", stderr(&o));
}

#[test]
fn look_from_equal_to_look_at() {
    expect_error(
        &replace("look_at = [0, 0.5, 0]", "look_at = [0, 1, -3]"),
        &["bad.toml:3", "camera.look_at", "equals look_from"],
    );
}

#[test]
fn up_parallel_to_the_view() {
    expect_error(
        &replace("look_at = [0, 0.5, 0]", "look_at = [0, 5, -3]"),
        &["bad.toml:4", "camera.up", "parallel"],
    );
}

#[test]
fn not_toml() {
    expect_error("this is { not toml\n", &["bad.toml:1"]);
    expect_error(
        &replace("spp = 4", "spp = \"four\""),
        &["bad.toml:12", "spp"],
    );
}

#[test]
fn binary_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bin.toml");
    std::fs::write(&p, [0x7f, b'E', b'L', b'F', 0, 1, 2, 0xff, 0xfe]).unwrap();
    check(
        dir.path(),
        p.to_str().unwrap(),
        &["bin.toml", "not a text file"],
    );
}

#[test]
fn empty_scene() {
    expect_error("", &["bad.toml", "nothing to see"]);
    expect_error("  \n# only a comment\n", &["bad.toml", "nothing to see"]);
    let no_shapes = "[camera]\nlook_from = [0, 0, -1]\nlook_at = [0, 0, 0]\n";
    expect_error(no_shapes, &["bad.toml", "nothing to see"]);
}

#[test]
fn missing_scene_file() {
    let dir = tempfile::tempdir().unwrap();
    check(
        dir.path(),
        "does-not-exist.toml",
        &["does-not-exist.toml", "cannot read"],
    );
}

#[test]
fn unknown_material_name() {
    expect_error(
        &replace("material = \"grey\"", "material = \"gray\""),
        &["shapes[0].material", "gray", "grey"],
    );
}

#[test]
fn autofocus_on_nothing() {
    expect_error(
        &replace("focus_distance = 3", "autofocus = [0.5, 0.01]")
            .replace("[environment]\nradiance = [1, 1, 1]\n", ""),
        &["camera.autofocus", "hits nothing"],
    );
}

#[test]
fn output_into_a_missing_folder() {
    let (dir, scene) = minimal_scene();
    let o = run(&["render", &scene, "-o", "no/such/dir/o.exr"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("does not exist"), "{}", stderr(&o));
}

#[test]
fn an_image_too_large_for_memory_is_refused() {
    let (dir, scene) = minimal_scene();
    let o = run(
        &[
            "render", &scene, "-o", "o.exr", "--width", "65536", "--height", "65536",
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("pixels") && !stderr(&o).contains("panicked"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_ply_header_claiming_a_trillion_vertices_is_an_error_not_an_abort() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("huge.ply"), "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0").unwrap();
    let t = format!(
        "{MINIMAL}\n[[shapes]]\ntype = \"mesh\"\nfile = \"huge.ply\"\nmaterial = \"grey\"\n"
    );
    let scene = write(dir.path(), "bad.toml", &t);
    check(
        dir.path(),
        scene.to_str().unwrap(),
        &["huge.ply", "truncated PLY"],
    );
}

// Found by fuzzing and by hand (issue 11): each once panicked, hung or ran out of memory.

#[test]
fn an_element_of_no_properties_and_a_huge_count_does_not_spin() {
    // Once: counted through 10^18 items of nothing. Now: nothing to read, and the mesh
    // (no vertex element) is refused at once.
    let t = std::time::Instant::now();
    with_mesh(
        "n.ply",
        b"ply\nformat ascii 1.0\nelement junk 1000000000000000000\nend_header\n",
        &["n.ply"],
    );
    assert!(t.elapsed() < std::time::Duration::from_secs(20));
}

#[test]
fn a_backslash_before_a_multibyte_character_in_a_pbrt_string_is_that_character() {
    // Once: a panic slicing inside the character (exit 101).
    let dir = tempfile::tempdir().unwrap();
    let scene = write(
        dir.path(),
        "s.pbrt",
        "LookAt 0 0 5 0 0 0 0 1 0\nCamera \"perspective\"\nWorldBegin\nMaterial \"diffuse\" \"string name\" \"a\\é\\\"\"\nShape \"sphere\"\n",
    );
    let o = run(
        &["convert", scene.to_str().unwrap(), "-o", "out.toml"],
        dir.path(),
    );
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    assert_ne!(o.status.code(), Some(101));
}

#[test]
fn a_mesh_that_is_a_fifo_or_a_device_is_refused_before_reading() {
    // Once: a FIFO hung `submit` and `/dev/zero` read until memory ran out.
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe.ply");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    std::os::unix::fs::symlink("/dev/zero", dir.path().join("zero.ply")).unwrap();
    let mut names = vec!["zero.ply"];
    if made.is_ok_and(|s| s.success()) {
        names.push("pipe.ply");
    } else {
        eprintln!("skipped the FIFO case: mkfifo is absent");
    }
    for name in names {
        let t = format!(
            "{MINIMAL}\n[[shapes]]\ntype = \"mesh\"\nfile = \"{name}\"\nmaterial = \"grey\"\n"
        );
        let scene = write(dir.path(), "bad.toml", &t);
        check(
            dir.path(),
            scene.to_str().unwrap(),
            &[name, "not a regular file"],
        );
        // `submit` reads the scene's files into its bundle before it connects.
        let o = run(
            &[
                "submit",
                scene.to_str().unwrap(),
                "--coordinator",
                "http://127.0.0.1:1",
            ],
            dir.path(),
        );
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("not a regular file"), "{}", stderr(&o));
    }
}

/// 20,000 instances of a 20,000-triangle grid (spread 200 by 100, each lit or not):
/// 400 million triangles if copied.
fn grid_instances(area_light: &str) -> String {
    let mut s = String::from(
        "LookAt 10000 5000 -40000 10000 5000 0 0 1 0\nCamera \"perspective\" \"float fov\" 40\nFilm \"rgb\" \"integer xresolution\" 64 \"integer yresolution\" 32\nSampler \"independent\" \"integer pixelsamples\" 1\nWorldBegin\nLightSource \"infinite\"\nObjectBegin \"grid\"\n",
    );
    s.push_str(area_light);
    let (n, tris) = (101usize, 20_000usize);
    s.push_str("Shape \"trianglemesh\" \"point3 P\" [");
    for i in 0..n * n {
        s.push_str(&format!(" {} {} 0", i % n, i / n));
    }
    s.push_str(" ] \"integer indices\" [");
    for t in 0..tris / 2 {
        let (x, y) = (t % (n - 1), t / (n - 1));
        let k = y * n + x;
        s.push_str(&format!(
            " {k} {} {} {} {} {}",
            k + 1,
            k + n,
            k + 1,
            k + n + 1,
            k + n
        ));
    }
    s.push_str(" ]\nObjectEnd\n");
    for i in 0..20_000 {
        let (x, y) = (i % 200, i / 200);
        s.push_str(&format!(
            "AttributeBegin\nTranslate {} {} 0\nObjectInstance \"grid\"\nAttributeEnd\n",
            x * 101,
            y * 101
        ));
    }
    s
}

#[test]
fn instances_share_their_object_within_the_memory_budget() {
    // They once exhausted memory, then were refused: now the object is built once.
    let dir = tempfile::tempdir().unwrap();
    let scene = write(dir.path(), "many.pbrt", &grid_instances(""));
    let o = run(
        &[
            "render",
            scene.to_str().unwrap(),
            "-o",
            "out.exr",
            "--max-scene-memory",
            "256M",
            "--json",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let peak = json(&o)["peak_rss_bytes"].as_u64().unwrap();
    assert!(peak < 256 << 20, "peak RSS {peak} bytes");
}

#[test]
fn instances_of_an_area_light_past_the_budget_are_refused_with_the_numbers() {
    // Area lights are not instanced (as in pbrt-v4): such an object is copied, and
    // 400 million triangles are refused before they are made.
    let dir = tempfile::tempdir().unwrap();
    let lit = grid_instances("AreaLightSource \"diffuse\" \"rgb L\" [ 1 1 1 ]\n");
    let scene = write(dir.path(), "many.pbrt", &lit);
    let t = std::time::Instant::now();
    let o = run(
        &[
            "render",
            scene.to_str().unwrap(),
            "-o",
            "out.exr",
            "--max-scene-memory",
            "256M",
        ],
        dir.path(),
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("many.pbrt:") && err.contains("ObjectInstance"),
        "{err}"
    );
    assert!(
        err.contains("20000 each") && err.contains("--max-scene-memory"),
        "{err}"
    );
    assert!(t.elapsed() < std::time::Duration::from_secs(60));
    assert!(!dir.path().join("out.exr").exists());
}

#[test]
fn coated_diffuse_fields_are_checked() {
    let coated = |extra: &str| {
        replace(
            "type = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]",
            &format!("type = \"coated-diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n{extra}"),
        )
    };
    for (extra, needles) in [
        ("thickness = 0", ["materials.grey.thickness", "must be > 0"]),
        ("ior = -1", ["materials.grey.ior", "must be > 0"]),
        ("roughness = 2", ["materials.grey.roughness", "[0, 1]"]),
        ("max_depth = 0", ["materials.grey.max_depth", "1..=100"]),
        ("samples = 1000", ["materials.grey.samples", "1..=100"]),
        (
            "texture = \"t\"",
            ["materials.grey.texture", "give albedo or texture"],
        ),
    ] {
        expect_error(&coated(extra), &needles);
    }
}

#[test]
fn coated_conductor_fields_are_checked() {
    let coated = |extra: &str| {
        replace(
            "type = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]",
            &format!("type = \"coated-conductor\"\n{extra}"),
        )
    };
    for (extra, needles) in [
        ("", ["materials.grey.albedo", "needs albedo, or eta and k"]),
        (
            "albedo = [0.9, 0.6, 0.3]\neta = [1, 1, 1]\nk = [2, 2, 2]",
            ["materials.grey.albedo", "not both"],
        ),
        (
            "albedo = [0.9, 0.6, 0.3]\nmetal_roughness = -1",
            ["materials.grey.metal_roughness", "[0, 1]"],
        ),
        (
            "albedo = [0.9, 0.6, 0.3]\nthickness = -1",
            ["materials.grey.thickness", "must be > 0"],
        ),
    ] {
        expect_error(&coated(extra), &needles);
    }
}

#[test]
fn conductor_and_glass_spectra_are_checked() {
    let metal = |extra: &str| {
        replace(
            "type = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]",
            &format!("type = \"conductor\"\n{extra}"),
        )
    };
    let ek = "eta = [0.2, 0.4, 1.4]\nk = [3, 2, 1.6]";
    for (extra, needles) in [
        (
            format!("{ek}\neta_spectrum = [[400, 0.2], [700, 0.3]]"),
            [
                "materials.grey.eta_spectrum",
                "both eta_spectrum and k_spectrum",
            ],
        ),
        (
            format!("{ek}\neta_spectrum = [[400, 0.2], [300, 0.3]]\nk_spectrum = [[400, 3]]"),
            ["materials.grey.eta_spectrum", "wavelengths must increase"],
        ),
        (
            format!("{ek}\neta_spectrum = [[400, 0.2]]\nk_spectrum = [[400, -3]]"),
            ["materials.grey.k_spectrum", "value >= 0"],
        ),
        (
            "albedo = [0.9, 0.6, 0.3]\neta_spectrum = [[400, 0.2]]\nk_spectrum = [[400, 3]]"
                .to_string(),
            ["materials.grey.eta_spectrum", "need eta and k"],
        ),
    ] {
        expect_error(&metal(&extra), &needles);
    }
    // A glass's index spectrum: its values are indices, > 0.
    let glass = |extra: &str| {
        replace(
            "type = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]",
            &format!("type = \"dielectric\"\n{extra}"),
        )
    };
    for (extra, needles) in [
        (
            "ior_spectrum = [[400, 1.5], [700, 0]]",
            ["materials.grey.ior_spectrum", "pair 1", "value > 0"],
        ),
        (
            "ior_spectrum = [[400, 1.5], [400, 1.6]]",
            [
                "materials.grey.ior_spectrum",
                "pair 1",
                "wavelengths must increase",
            ],
        ),
        (
            "ior_spectrum = []",
            ["materials.grey.ior_spectrum", "needs 1 to", "(got 0)"],
        ),
    ] {
        expect_error(&glass(extra), &needles);
    }
}

#[test]
fn mix_and_diffuse_transmission_fields_are_checked() {
    let grey = "type = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]";
    let with = |to: &str| replace(grey, to);
    for (scene, needles) in [
        (
            with("type = \"mix\"\nmaterials = [\"grey\", \"nothing\"]"),
            ["materials.grey.materials", "no material named `nothing`"],
        ),
        (
            with("type = \"mix\"\nmaterials = [\"grey\", \"grey\"]"),
            ["materials.grey.materials", "contains itself"],
        ),
        (
            // A cycle through another mix.
            format!(
                "{}\n[materials.grey2]\ntype = \"mix\"\nmaterials = [\"grey\", \"grey\"]\n",
                with("type = \"mix\"\nmaterials = [\"grey2\", \"grey\"]")
            ),
            ["materials.grey.materials", "contains itself"],
        ),
        (
            with("type = \"mix\"\nmaterials = [\"a\", \"b\"]\namount = 1.5"),
            ["materials.grey.amount", "[0, 1]"],
        ),
        (
            with("type = \"mix\"\nmaterials = [\"a\"]"),
            ["materials", "grey"],
        ),
        (
            with("type = \"diffuse-transmission\"\ntransmittance = [2, 0, 0]"),
            ["materials.grey.transmittance", ""],
        ),
    ] {
        expect_error(&scene, &needles);
    }
}

#[test]
fn objects_and_instances_fields_are_checked() {
    let object = "\n[[objects.ball.shapes]]\ntype = \"sphere\"\ncenter = [0, 0, 0]\nradius = 0.2\nmaterial = \"grey\"\n";
    for (extra, needles) in [
        (
            "\n[[instances]]\nobject = \"cube\"\n".to_string(),
            vec!["instances[0].object", "no object named `cube` (defined: ball)"],
        ),
        (
            "\n[[instances]]\nobject = \"ball\"\nmatrix = [[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0]]\n"
                .to_string(),
            vec!["instances[0].matrix", "singular"],
        ),
        (
            "\n[[instances]]\nobject = \"ball\"\nmatrix = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n"
                .to_string(),
            vec!["bad.toml", "matrix"],
        ),
        (
            format!("{object}emission = [1, 1, 1]\n\n[[instances]]\nobject = \"ball\"\n"),
            vec!["objects.ball.shapes[0].material", "cannot emit light"],
        ),
        (
            object.replace("radius = 0.2", "radius = -1"),
            vec!["objects.ball.shapes[0].radius", "must be > 0"],
        ),
    ] {
        let text = if extra.contains("[[objects") {
            format!("{MINIMAL}{extra}")
        } else {
            format!("{MINIMAL}{object}{extra}")
        };
        expect_error(&text, &needles);
    }
    // An emissive material of no radiance (what pbrt-v4's `interface` becomes) may be in
    // an object: it lights nothing.
    let dir = tempfile::tempdir().unwrap();
    let dark = format!(
        "{MINIMAL}\n[materials.none]\ntype = \"emissive\"\nradiance = [0, 0, 0]\n{}\n[[instances]]\nobject = \"ball\"\n",
        object.replace("\"grey\"", "\"none\"")
    );
    let scene = write(dir.path(), "dark.toml", &dark);
    let o = run(
        &["render", scene.to_str().unwrap(), "-o", "o.exr"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn emission_spectra_are_checked() {
    let shape = |emission: &str| {
        replace(
            "material = \"grey\"",
            &format!("material = \"grey\"\nemission = {emission}"),
        )
    };
    for (emission, needles) in [
        (
            "{ blackbody = 0 }",
            vec!["shapes[0].emission.blackbody", "kelvin in [1, 1e6]"],
        ),
        (
            "{ blackbody = 3000, spectrum = [[400, 1]] }",
            vec![
                "shapes[0].emission",
                "`blackbody` or `spectrum`, one of them",
            ],
        ),
        (
            "{ luminance = 2 }",
            vec!["shapes[0].emission", "one of them"],
        ),
        (
            "{ spectrum = [[400, 0], [700, 0]] }",
            vec!["shapes[0].emission", "no light between 360 and 830 nm"],
        ),
        (
            "{ spectrum = [[400, 1], [300, 1]] }",
            vec![
                "shapes[0].emission.spectrum",
                "pair 1",
                "wavelengths must increase",
            ],
        ),
        (
            "{ spectrum = [[400, -1]] }",
            vec!["shapes[0].emission.spectrum", "value >= 0"],
        ),
        (
            "{ blackbody = 3000, luminance = -1 }",
            vec!["shapes[0].emission.luminance", "must be >= 0"],
        ),
        (
            "{ blackbody = 3000, colour = 1 }",
            vec!["bad.toml:21", "unknown field `colour`"],
        ),
        ("[1, 1]", vec!["bad.toml:21", "3"]),
        (
            "\"warm\"",
            vec!["bad.toml:21", "an RGB colour [r, g, b] or a table"],
        ),
    ] {
        expect_error(&shape(emission), &needles);
    }
    // A light's intensity is an emission too.
    let light = format!(
        "{MINIMAL}\n[[lights]]\ntype = \"point\"\nposition = [0, 2, 0]\nintensity = {{ blackbody = -5 }}\n"
    );
    expect_error(&light, &["lights[0].intensity.blackbody", "kelvin"]);
}
