//! Animated cameras: tracks evaluated per frame, retiming, focus following a point, a dolly,
//! the errors, and the measured result of the example focus pull: each subject is sharpest
//! where the focus reaches it.

mod common;

use common::{parse, parse_with};
use rackfocus_core::render::{render_region, Region};
use rackfocus_scene::parse_scene;
use rackfocus_scene::Overrides;
use std::path::Path;

fn example() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenes/focus-pull.toml"
    ))
    .unwrap()
}

fn with_overrides(text: &str, ov: &Overrides) -> rackfocus_core::Scene {
    parse_scene(
        Path::new("t.toml"),
        text.as_bytes(),
        ov,
        &|p| std::fs::read(p),
        Path::new("."),
    )
    .unwrap()
}

#[test]
fn the_focus_track_is_evaluated_per_frame_and_retimes() {
    let s = parse(&example());
    assert_eq!(s.settings.frames, 48);
    assert_eq!(s.camera_for(1).focus_distance, 2.0);
    assert_eq!(s.camera_for(48).focus_distance, 8.0);
    let mut prev = 0.0;
    for k in 1..=48 {
        let f = s.camera_for(k).focus_distance;
        assert!(f >= prev, "the pull is monotone");
        prev = f;
    }
    // Ease in: the first step is smaller than the middle one.
    let step = |k| s.camera_for(k + 1).focus_distance - s.camera_for(k).focus_distance;
    assert!(step(1) < step(24));
    // `--frames 96`: the same curve, sampled twice as densely.
    let r = with_overrides(
        &example(),
        &Overrides {
            frames: Some(96),
            ..Default::default()
        },
    );
    assert_eq!(r.settings.frames, 96);
    assert_eq!(r.camera_for(1).focus_distance, 2.0);
    assert_eq!(r.camera_for(96).focus_distance, 8.0);
    // Frame 1 is the still camera.
    assert_eq!(s.camera.focus_distance, 2.0);
}

const BASE: &str = r#"
[camera]
look_from = [0, 1, 0]
look_at = [0, 1, 5]
lens_radius = 0.05
[image]
width = 32
height = 24
spp = 4
[environment]
radiance = [1, 1, 1]
"#;

#[test]
fn focus_follows_a_point_along_the_view_axis_and_the_eye_can_dolly() {
    let text = format!(
        "{BASE}[animation]\nframes = 3\n\
         [[animation.tracks]]\nparam = \"focus_point\"\ninterpolation = \"linear\"\n\
         keys = [{{ frame = 1, value = [3, 1, 4] }}, {{ frame = 3, value = [-3, 1, 10] }}]\n\
         [[animation.tracks]]\nparam = \"look_from\"\ninterpolation = \"linear\"\n\
         keys = [{{ frame = 1, value = [0, 1, 0] }}, {{ frame = 3, value = [0, 1, 2] }}]\n"
    );
    let s = parse(&text);
    // Along the view axis (+z), from the moving eye: 4 - 0, then 7 - 1, then 10 - 2.
    assert_eq!(s.camera_for(1).focus_distance, 4.0);
    assert_eq!(s.camera_for(2).focus_distance, 6.0);
    assert_eq!(s.camera_for(3).focus_distance, 8.0);
    assert_eq!(s.camera_for(3).eye.to_array(), [0.0, 0.0, 2.0]);
}

#[test]
fn bad_tracks_are_reported_with_their_field() {
    let err = |tracks: &str, frames: u32| {
        let text = format!("{BASE}[animation]\nframes = {frames}\n{tracks}");
        parse_with(&text, Path::new(".")).unwrap_err().to_string()
    };
    let key = |param: &str, keys: &str| {
        format!("[[animation.tracks]]\nparam = \"{param}\"\nkeys = [{keys}]\n")
    };
    let e = err(&key("focus_distance", "{ frame = 0.5, value = 2 }"), 10);
    assert!(
        e.contains("animation.tracks[0].keys") && e.contains("outside"),
        "{e}"
    );
    let e = err(
        &key("focus_distance", "{ frame = 1, value = [1, 2, 3] }"),
        10,
    );
    assert!(
        e.contains("takes numbers") || e.contains("keys take numbers"),
        "{e}"
    );
    let e = err(
        &format!(
            "{}{}",
            key("focus_distance", "{ frame = 1, value = 2 }"),
            key("focus_point", "{ frame = 1, value = [0, 1, 3] }")
        ),
        10,
    );
    assert!(e.contains("not both"), "{e}");
    let e = err(
        &key(
            "focus_distance",
            "{ frame = 5, value = 2 }, { frame = 3, value = 4 }",
        ),
        10,
    );
    assert!(e.contains("increasing"), "{e}");
    let e = err(
        &key(
            "focus_distance",
            "{ frame = 1, value = 2 }, { frame = 10, value = -1 }",
        ),
        10,
    );
    assert!(
        e.contains("at animation frame 7:") && e.contains("must be > 0"),
        "{e}"
    );
    let e = err("", 0);
    assert!(e.contains("animation.frames"), "{e}");
    let e = err(
        &key(
            "vfov",
            "{ time = 0.0, value = 40 }, { time = 1.0, value = 200 }",
        ),
        30,
    );
    assert!(
        e.contains("vfov") && e.contains("at animation frame"),
        "{e}"
    );
}

/// Sum of squared differences between neighbouring pixels' luminance inside a rectangle:
/// high when the region is sharp.
fn gradient_energy(s: &rackfocus_core::Scene, frame: u32, x0: u32, y0: u32, w: u32, h: u32) -> f64 {
    let r = Region {
        x0,
        y0,
        width: w,
        height: h,
        s0: 0,
        s1: 16,
    };
    let (film, _) = render_region(s, frame, &r, None);
    let lum: Vec<f64> = film
        .pixels
        .iter()
        .map(|p| {
            let m = p.mean();
            0.2126 * m[0] as f64 + 0.7152 * m[1] as f64 + 0.0722 * m[2] as f64
        })
        .collect();
    let at = |x: u32, y: u32| lum[(y * w + x) as usize];
    let mut e = 0.0;
    for y in 0..h - 1 {
        for x in 0..w - 1 {
            e += (at(x + 1, y) - at(x, y)).powi(2) + (at(x, y + 1) - at(x, y)).powi(2);
        }
    }
    e
}

#[test]
fn each_subject_is_sharpest_where_the_focus_reaches_it() {
    let s = parse(&example());
    // The red sphere (near) and the blue one (far), boxes around their silhouettes in the
    // 320x180 frame.
    let frames = [1, 8, 16, 24, 32, 40, 48];
    let red: Vec<f64> = frames
        .iter()
        .map(|&k| gradient_energy(&s, k, 10, 60, 110, 110))
        .collect();
    let blue: Vec<f64> = frames
        .iter()
        .map(|&k| gradient_energy(&s, k, 175, 30, 90, 90))
        .collect();
    let argmax = |v: &[f64]| {
        v.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| frames[i])
            .unwrap()
    };
    assert_eq!(argmax(&red), 1, "red energy by frame {red:?}");
    assert_eq!(argmax(&blue), 48, "blue energy by frame {blue:?}");
    assert!(
        red[0] > 2.0 * red[6] && blue[6] > 2.0 * blue[0],
        "{red:?} {blue:?}"
    );
}

#[test]
fn a_focus_pull_from_the_command_line_replaces_the_focus_track() {
    let ov = Overrides {
        frames: Some(5),
        focus_pull: Some((8.0, 2.0, rackfocus_core::track::Interp::Linear)),
        ..Default::default()
    };
    let s = with_overrides(&example(), &ov);
    let f: Vec<f32> = (1..=5).map(|k| s.camera_for(k).focus_distance).collect();
    assert_eq!(f, [8.0, 6.5, 5.0, 3.5, 2.0]);
    // A still scene needs --frames to become a pull.
    let still = "[camera]\nlook_from = [0, 1, 0]\nlook_at = [0, 1, 5]\nlens_radius = 0.1\n\
                 [environment]\nradiance = [1, 1, 1]\n";
    let mut ov = ov;
    ov.frames = None;
    let e = parse_scene(
        Path::new("t.toml"),
        still.as_bytes(),
        &ov,
        &|p| std::fs::read(p),
        Path::new("."),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--frames"), "{e}");
    ov.frames = Some(3);
    assert_eq!(with_overrides(still, &ov).camera_for(3).focus_distance, 2.0);
}

#[test]
fn fixed_noise_reuses_frame_one_pattern_and_per_frame_does_not() {
    // A track that changes nothing: any difference between frames is the sample pattern.
    let text = |noise: &str| {
        format!(
            "{BASE}[materials.grey]\ntype = \"diffuse\"\nalbedo = [0.5, 0.5, 0.5]\n\
             [[shapes]]\ntype = \"sphere\"\ncenter = [0, 1, 4]\nradius = 1\nmaterial = \"grey\"\n\
             [animation]\nframes = 2\nnoise = \"{noise}\"\n\
             [[animation.tracks]]\nparam = \"vfov\"\nkeys = [{{ frame = 1, value = 45 }}]\n"
        )
    };
    let r = Region {
        x0: 0,
        y0: 0,
        width: 32,
        height: 24,
        s0: 0,
        s1: 4,
    };
    let fixed = parse(&text("fixed"));
    let per = parse(&text("per-frame"));
    let f = |s: &rackfocus_core::Scene, k| render_region(s, k, &r, None).0.digest();
    assert!(f(&fixed, 1) == f(&fixed, 2));
    assert!(f(&per, 1) != f(&per, 2));
    assert!(f(&per, 1) == f(&fixed, 1));
}
