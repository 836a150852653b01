//! `rackfocus render`: the example scenes, outputs, JSON summary and determinism.

use crate::util::*;

#[test]
fn renders_exr_and_png_with_a_json_summary() {
    let (dir, scene) = minimal_scene();
    let o = run(
        &[
            "render", &scene, "-o", "out.exr", "--png", "out.png", "--json",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&o);
    for k in [
        "seconds",
        "cpu_seconds",
        "spp",
        "width",
        "height",
        "samples_per_second",
        "rays_per_second",
        "invalid_samples",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert_eq!(v["spp"], 4);
    assert_eq!(v["width"], 24);
    assert_eq!(v["invalid_samples"], 0);
    // The EXR holds plain RGBA, the sample count and the metadata.
    let img = exr::prelude::read_all_flat_layers_from_file(dir.path().join("out.exr")).unwrap();
    let layer = &img.layer_data[0];
    let names: Vec<String> = layer
        .channel_data
        .list
        .iter()
        .map(|c| c.name.to_string())
        .collect();
    for n in ["R", "G", "B", "A", "spp.Y"] {
        assert!(names.contains(&n.to_string()), "{names:?}");
    }
    let attrs: Vec<String> = layer
        .attributes
        .other
        .keys()
        .map(|k| k.to_string())
        .collect();
    for k in [
        "rackfocus:version",
        "rackfocus:build",
        "rackfocus:scene_hash",
        "rackfocus:seed",
        "rackfocus:spp",
        "rackfocus:sampler",
        "rackfocus:frame",
    ] {
        assert!(attrs.contains(&k.to_string()), "{attrs:?}");
    }
    let png = std::fs::read(dir.path().join("out.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // Nothing temporary is left behind.
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 3, "{left:?}");
}

#[test]
fn flags_override_the_scene() {
    let (dir, scene) = minimal_scene();
    let o = run(
        &[
            "render", &scene, "-o", "o.exr", "--spp", "2", "--width", "10", "--height", "6",
            "--json",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&o);
    assert_eq!(
        (v["spp"].as_u64(), v["width"].as_u64(), v["height"].as_u64()),
        (Some(2), Some(10), Some(6))
    );
}

#[test]
fn thread_count_does_not_change_the_image() {
    let (dir, scene) = minimal_scene();
    let mut digests = Vec::new();
    for t in ["1", "2", "7"] {
        let o = run(
            &["render", &scene, "-o", "o.exr", "--threads", t, "--json"],
            dir.path(),
        );
        assert!(o.status.success(), "{}", stderr(&o));
        digests.push(json(&o)["image_digest"].as_str().unwrap().to_string());
    }
    assert!(digests.iter().all(|d| d == &digests[0]), "{digests:?}");
    // A different seed changes it.
    let o = run(
        &["render", &scene, "-o", "o.exr", "--seed", "9", "--json"],
        dir.path(),
    );
    assert_ne!(json(&o)["image_digest"].as_str().unwrap(), digests[0]);
}

#[test]
fn example_scenes_render_without_nan() {
    let scenes = repo().join("scenes");
    for name in ["spheres-dof.toml", "cornell-dof.toml", "bunny-dof.toml"] {
        if name == "bunny-dof.toml" && shared_data().is_none() {
            continue;
        }
        let dir = tempfile::tempdir().unwrap();
        let o = run(
            &[
                "render",
                scenes.join(name).to_str().unwrap(),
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
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert_eq!(json(&o)["invalid_samples"], 0, "{name}");
        let img = exr::prelude::read_first_flat_layer_from_file(dir.path().join("o.exr")).unwrap();
        for c in &img.layer_data.channel_data.list {
            assert!(
                c.sample_data.values_as_f32().all(|v| v.is_finite()),
                "{name}: {}",
                c.name
            );
        }
    }
}

#[test]
fn auxiliary_outputs_are_written_as_layers() {
    let dir = tempfile::tempdir().unwrap();
    let text = MINIMAL.replace(
        "[environment]",
        "[render]\noutputs = [\"depth\", \"normal\", \"albedo\"]\n\n[environment]",
    );
    let scene = write(dir.path(), "s.toml", &text);
    let o = run(
        &["render", scene.to_str().unwrap(), "-o", "o.exr"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let img = exr::prelude::read_first_flat_layer_from_file(dir.path().join("o.exr")).unwrap();
    let names: Vec<String> = img
        .layer_data
        .channel_data
        .list
        .iter()
        .map(|c| c.name.to_string())
        .collect();
    for n in [
        "depth.Z", "normal.X", "normal.Y", "normal.Z", "albedo.R", "albedo.G", "albedo.B",
    ] {
        assert!(names.contains(&n.to_string()), "{names:?}");
    }
    // The centre pixel sees the sphere: depth near 3 - 0.5 (camera 3.04 from the centre).
    let w = 24;
    let depth = img
        .layer_data
        .channel_data
        .list
        .iter()
        .find(|c| c.name.to_string() == "depth.Z")
        .unwrap();
    let d: Vec<f32> = depth.sample_data.values_as_f32().collect();
    let centre = d[8 * w + 12];
    assert!((centre - 2.55).abs() < 0.2, "depth at centre {centre}");
}

#[test]
fn debug_sample_replays_one_sample() {
    let (dir, scene) = minimal_scene();
    let a = run(&["render", &scene, "--debug-sample", "12,8,3"], dir.path());
    let b = run(&["render", &scene, "--debug-sample", "12,8,3"], dir.path());
    assert!(a.status.success(), "{}", stderr(&a));
    assert_eq!(stdout(&a), stdout(&b));
    let v = json(&a);
    assert_eq!(v["valid"], true);
    // No image was written.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn exposure_and_tonemap_change_only_the_png() {
    let (dir, scene) = minimal_scene();
    for (name, extra) in [
        ("a", vec![]),
        ("b", vec!["--exposure", "-2", "--tonemap", "filmic"]),
    ] {
        let mut args = vec!["render", &scene, "-o"];
        let exr = format!("{name}.exr");
        let png = format!("{name}.png");
        args.push(&exr);
        args.push("--png");
        args.push(&png);
        args.extend(extra.iter().copied());
        let o = run(&args, dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let same = run(&["diff", "a.exr", "b.exr"], dir.path());
    assert_eq!(same.status.code(), Some(0), "the EXR must not change");
    let pa = std::fs::read(dir.path().join("a.png")).unwrap();
    let pb = std::fs::read(dir.path().join("b.png")).unwrap();
    assert_ne!(pa, pb, "the PNG follows exposure and tone map");
}

#[test]
fn every_exr_compression_is_lossless_and_a_bad_name_is_refused() {
    let (dir, scene) = minimal_scene();
    let o = run(&["render", &scene, "-o", "zip.exr"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let zip = std::fs::read(dir.path().join("zip.exr")).unwrap();
    for c in ["none", "rle", "zips", "zip", "piz"] {
        let name = format!("{c}.exr");
        let o = run(
            &["render", &scene, "-o", &name, "--exr-compression", c],
            dir.path(),
        );
        assert!(o.status.success(), "{c}: {}", stderr(&o));
        let bytes = std::fs::read(dir.path().join(&name)).unwrap();
        // zip is the default: the same file; every other one the same pixels.
        assert_eq!(bytes == zip, c == "zip", "{c}");
        let d = run(&["diff", "zip.exr", &name], dir.path());
        assert_eq!(d.status.code(), Some(0), "{c}: {}", stdout(&d));
        assert!(stdout(&d).contains("bit-identical"), "{c}: {}", stdout(&d));
    }
    let o = run(
        &[
            "render",
            &scene,
            "-o",
            "x.exr",
            "--exr-compression",
            "pxr24",
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("piz"), "{}", stderr(&o));
}

#[test]
fn diff_reports_each_channels_mean_its_blocks_and_a_difference_picture() {
    let (dir, scene) = minimal_scene();
    for (name, seed) in [("a.exr", "1"), ("b.exr", "2")] {
        let o = run(&["render", &scene, "-o", name, "--seed", seed], dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let o = run(
        &[
            "diff",
            "a.exr",
            "b.exr",
            "--json",
            "--diff-png",
            "d.png",
            "--png-a",
            "pa.png",
            "--png-b",
            "pb.png",
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let d = json(&o);
    let means: Vec<f64> = d["means_a"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(means.len(), 3);
    let all = d["mean_a"].as_f64().unwrap();
    assert!((means.iter().sum::<f64>() / 3.0 - all).abs() < 1e-9 * all.max(1.0));
    let blocks = d["blocks_within_5pct"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&blocks), "{blocks}");
    for name in ["d.png", "pa.png", "pb.png"] {
        let png = std::fs::read(dir.path().join(name)).unwrap();
        assert_eq!(&png[1..4], b"PNG", "{name}");
    }
    // An image against itself: every block within 5%, the same means.
    let o = run(&["diff", "a.exr", "a.exr", "--json"], dir.path());
    let d = json(&o);
    assert_eq!(d["blocks_within_5pct"].as_f64(), Some(1.0));
    assert_eq!(d["means_a"], d["means_b"]);
}
