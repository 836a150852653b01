//! Motion blur: a moving instance or camera is traced at each sample's time over the
//! shutter; an end of the interval is exactly the still there; any split of the work, here
//! or on a farm, gives `render`'s bits; and pbrt-v4's `ActiveTransform` scenes render as
//! pbrt-v4 renders them.

use crate::util::*;
use std::path::Path;

/// A grey ball (an object placed by an instance) crossing the view from left to right
/// before a bright sky, seen through a small lens.
const BALL: &str = r#"[camera]
look_from = [0, 0, -4]
look_at = [0, 0, 0]
vfov = 40
lens_radius = 0.02
focus_distance = 4

[image]
width = 32
height = 24
spp = 64

[environment]
radiance = [1, 1, 1]

[materials.grey]
type = "diffuse"
albedo = [0.2, 0.2, 0.2]

[[objects.ball.shapes]]
type = "sphere"
center = [0, 0, 0]
radius = 0.4
material = "grey"

[[instances]]
object = "ball"
matrix = [[1, 0, 0, -0.8], [0, 1, 0, 0], [0, 0, 1, 0]]
"#;

const END: &str = "matrix_end = [[1, 0, 0, 0.8], [0, 1, 0, 0], [0, 0, 1, 0]]\n";

/// An image's pixels as bits (the EXR's header names the scene, so files differ by more).
fn pixels(p: &Path) -> Vec<[u32; 3]> {
    read_rgb(p).iter().map(|c| c.map(f32::to_bits)).collect()
}

/// Renders `scene` (written as `name.toml`) to `name.exr`: its pixels' bits.
fn render(dir: &Path, name: &str, scene: &str, extra: &[&str]) -> Vec<[u32; 3]> {
    let p = write(dir, &format!("{name}.toml"), scene);
    let out = format!("{name}.exr");
    let mut args = vec!["render", p.to_str().unwrap(), "-o", &out];
    args.extend_from_slice(extra);
    let o = run(&args, dir);
    assert!(o.status.success(), "{name}: {}", stderr(&o));
    assert!(!stderr(&o).contains("warning"), "{name}: {}", stderr(&o));
    pixels(&dir.join(out))
}

/// `BALL` with the ball at x (a still).
fn ball_at(x: f64) -> String {
    BALL.replace("0, -0.8]", &format!("0, {x}]"))
}

/// The mean over each column of an image `width` wide.
fn columns(img: &[[f32; 3]], width: usize) -> Vec<f64> {
    let rows = img.len() / width;
    (0..width)
        .map(|x| (0..rows).map(|y| img[y * width + x][1] as f64).sum::<f64>() / rows as f64)
        .collect()
}

#[test]
fn a_moving_ball_is_the_mean_of_its_stills_and_the_shutters_ends_are_the_stills_there() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let moving = format!("{BALL}{END}");
    // Shut at either end, the moving ball is the still there, bit for bit.
    let shut = |at: &str| {
        moving.replace(
            "focus_distance = 4",
            &format!("focus_distance = 4\nshutter = [{at}, {at}]"),
        )
    };
    assert!(render(d, "open0", &shut("0"), &[]) == render(d, "still0", &ball_at(-0.8), &[]));
    assert!(render(d, "open1", &shut("1"), &[]) == render(d, "still1", &ball_at(0.8), &[]));
    // Open over [0, 1]: the mean of the ball's stills at the times between, column by column
    // (the ball's blur is a horizontal smear; 16 stills at 32 spp against 512 spp).
    render(d, "blur", &moving, &["--spp", "512"]);
    let blur = columns(&read_rgb(&d.join("blur.exr")), 32);
    let mut mean = vec![0.0; 32];
    for k in 0..16 {
        let x = -0.8 + 1.6 * (k as f64 + 0.5) / 16.0;
        render(
            d,
            "s",
            &ball_at(x),
            &["--spp", "32", "--seed", &k.to_string()],
        );
        for (m, c) in mean
            .iter_mut()
            .zip(columns(&read_rgb(&d.join("s.exr")), 32))
        {
            *m += c / 16.0;
        }
    }
    let darkest = blur.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(
        darkest < 0.92,
        "the ball is not in the blurred image: {blur:?}"
    );
    for (x, (b, m)) in blur.iter().zip(&mean).enumerate() {
        assert!(
            (b - m).abs() < 0.03,
            "column {x}: {b} blurred, {m} the stills' mean"
        );
    }
    // And it is not a still: the blur spreads the ball's darkness over more columns.
    let dark = |c: &[f64]| c.iter().filter(|v| **v < 0.95).count();
    let still = columns(&read_rgb(&d.join("still0.exr")), 32);
    assert!(dark(&blur) > dark(&still) + 4, "{blur:?} against {still:?}");
}

#[test]
fn a_moving_camera_is_the_still_camera_at_either_end_of_the_shutter() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The camera turns (its eye stays: render space is centred on the eye at time 0, so a
    // still elsewhere would be another space's arithmetic).
    let end = "\n[camera.motion_end]\nlook_from = [0, 0, -4]\nlook_at = [0.3, 0.1, 0]\nup = [0.1, 1, 0]\n";
    let at = |s: &str| {
        let text = ball_at(0.0).replace(
            "focus_distance = 4",
            &format!("focus_distance = 4\nshutter = [{s}, {s}]"),
        );
        let (head, tail) = text.split_once("\n[image]").unwrap();
        format!("{head}{end}\n[image]{tail}")
    };
    assert!(render(d, "m0", &at("0"), &[]) == render(d, "c0", &ball_at(0.0), &[]));
    let still_end = ball_at(0.0).replace(
        "look_at = [0, 0, 0]\n",
        "look_at = [0.3, 0.1, 0]\nup = [0.1, 1, 0]\n",
    );
    assert!(render(d, "m1", &at("1"), &[]) == render(d, "c1", &still_end, &[]));
    // Over the interval the image is neither end's.
    let blur = render(
        d,
        "mb",
        &at("0").replace("shutter = [0, 0]", "shutter = [0, 1]"),
        &[],
    );
    assert!(blur != pixels(&d.join("c0.exr")));
    assert!(blur != pixels(&d.join("c1.exr")));
}

#[test]
fn motion_blur_is_renders_bits_on_any_split_here_and_on_a_farm() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let scene = format!("{BALL}{END}").replace(
        "focus_distance = 4",
        "focus_distance = 4\n\n[camera.motion_end]\nlook_from = [0.2, 0, -4]\nlook_at = [0, 0, 0]",
    );
    let want = render(d, "one", &scene, &["--threads", "1", "--tile", "32"]);
    assert!(render(d, "two", &scene, &["--threads", "2", "--tile", "5"]) == want);
    let p = d.join("one.toml");
    let o = run(
        &[
            "cluster",
            p.to_str().unwrap(),
            "--workers",
            "2",
            "--tile",
            "7",
            "--samples-per-unit",
            "5",
            "-o",
            "farm.exr",
        ],
        d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        pixels(&d.join("farm.exr")) == want,
        "the farm's frame differs"
    );
}

/// `scenes/focus-pull.toml` with a dolly (look_from moves 1.5 forward over the animation).
fn dolly(shutter: &str) -> String {
    let text = std::fs::read_to_string(repo().join("scenes/focus-pull.toml")).unwrap();
    let track = "\n[[animation.tracks]]\nparam = \"look_from\"\ninterpolation = \"linear\"\n\
                 keys = [{ frame = 1, value = [0, 1, 0] }, { frame = 48, value = [0, 1, 1.5] }]\n";
    let text = text.replace("fps = 24\n", &format!("fps = 24\n{shutter}"));
    let (head, tail) = text.split_once("\n[materials.ground]").unwrap();
    format!("{head}{track}\n[materials.ground]{tail}")
}

#[test]
fn an_animations_shutter_blurs_each_frame_as_render_and_the_farm_do() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let scene = write(d, "dolly.toml", &dolly("shutter = 0.5\n"));
    let size = [
        "--frames", "3", "--width", "48", "--height", "27", "--spp", "8",
    ];
    for (out, extra) in [("here", vec![]), ("farm", vec!["--workers", "2"])] {
        let mut args = vec![
            "animate",
            scene.to_str().unwrap(),
            "-o",
            out,
            "--no-preview",
        ];
        args.extend_from_slice(&size);
        args.extend_from_slice(&extra);
        let o = run(&args, d);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    }
    let still = write(d, "still.toml", &dolly(""));
    for k in 1..=3u32 {
        let kk = k.to_string();
        let mut args = vec![
            "render",
            scene.to_str().unwrap(),
            "--frame",
            &kk,
            "-o",
            "r.exr",
        ];
        args.extend_from_slice(&size);
        let o = run(&args, d);
        assert!(o.status.success(), "{}", stderr(&o));
        let want = pixels(&d.join("r.exr"));
        for out in ["here", "farm"] {
            let got = pixels(&d.join(format!("{out}/frame_{k:04}.exr")));
            assert!(
                got == want,
                "{out} frame {k} differs from render --frame {k}"
            );
        }
        // Without the shutter the frame is a still, and another image; except the last
        // frame, whose camera stays where the dolly ends.
        args[1] = still.to_str().unwrap();
        args[5] = "s.exr";
        let o = run(&args, d);
        assert!(o.status.success(), "{}", stderr(&o));
        let same = pixels(&d.join("s.exr")) == want;
        assert_eq!(
            same,
            k == 3,
            "frame {k}: the shutter changed nothing or the end moved"
        );
    }
}

#[test]
fn bad_motion_is_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let moving = format!("{BALL}{END}");
    let cam = |extra: &str| {
        moving.replace(
            "focus_distance = 4",
            &format!("focus_distance = 4\n{extra}"),
        )
    };
    let singular = format!("{BALL}matrix_end = [[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]\n");
    let cases = [
        (cam("shutter = [1, 0]"), "camera.shutter", "after it closes"),
        (cam("shutter = [0, nan]"), "camera.shutter", "finite"),
        (singular, "instances[0].matrix_end", "singular"),
        (dolly("shutter = 1.5\n"), "animation.shutter", "0 to 1"),
        (
            dolly("").replace("focus_distance = 2", "focus_distance = 2\n[camera.motion_end]\nlook_from = [0, 1, 1]\nlook_at = [0, 1, 5]"),
            "camera.motion_end",
            "animation.shutter",
        ),
        (
            cam("[camera.motion_end]\nlook_from = [0, 0, -4]\nlook_at = [0, 0, -4]"),
            "camera.motion_end.look_at",
            "no view direction",
        ),
    ];
    for (text, field, why) in cases {
        let p = write(d, "bad.toml", &text);
        let o = run(&["render", p.to_str().unwrap(), "-o", "bad.exr"], d);
        assert_eq!(o.status.code(), Some(2), "{field}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains(field) && e.contains(why),
            "`{field}`, `{why}` in {e}"
        );
        assert!(!d.join("bad.exr").exists());
    }
}

/// A pbrt-v4 scene: `world` after a camera looking down +z at the origin.
fn pbrt(dir: &Path, head: &str, world: &str) -> std::path::PathBuf {
    let text = format!(
        "LookAt 0 0 -4  0 0 0  0 1 0\n{head}Camera \"perspective\" \"float fov\" [40]\n\
         Film \"rgb\" \"integer xresolution\" [32] \"integer yresolution\" [24]\n\
         Sampler \"zsobol\" \"integer pixelsamples\" [16]\nWorldBegin\n\
         LightSource \"infinite\" \"rgb L\" [1 1 1]\n{world}"
    );
    write(dir, "m.pbrt", &text)
}

#[test]
fn pbrt_motion_directives_are_read_and_bad_ones_named_by_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A sphere moving under ActiveTransform converts to a moving instance, with the bits.
    let world = "AttributeBegin\nActiveTransform EndTime\nTranslate 1 0 0\nActiveTransform All\n\
                 Shape \"sphere\" \"float radius\" [0.5]\nAttributeEnd\n";
    let p = pbrt(d, "", world);
    let o = run(&["convert", p.to_str().unwrap(), "-o", "m.toml"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let toml = std::fs::read_to_string(d.join("m.toml")).unwrap();
    assert!(toml.contains("matrix_end"), "{toml}");
    for (input, out) in [(p.to_str().unwrap(), "a.exr"), ("m.toml", "b.exr")] {
        let o = run(&["render", input, "--strict", "-o", out], d);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let o = run(&["diff", "a.exr", "b.exr"], d);
    assert!(stdout(&o).contains("bit-identical"), "{}", stdout(&o));
    let cases = [
        ("", "ActiveTransform Sometimes\n", 7, "StartTime"),
        ("TransformTimes 1 0\n", "", 2, "later than the start"),
        ("", "TransformTimes 0 1\n", 7, "before WorldBegin"),
        (
            "",
            "ActiveTransform EndTime\nTranslate 1 0 0\nAreaLightSource \"diffuse\"\n\
             Shape \"sphere\"\n",
            10,
            "Animated area lights",
        ),
    ];
    for (head, world, line, why) in cases {
        let p = pbrt(d, head, world);
        let o = run(&["render", p.to_str().unwrap(), "-o", "bad.exr"], d);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{why}: {e}");
        assert!(
            e.contains(&format!("m.pbrt:{line}")) && e.contains(why),
            "line {line}, `{why}` in {e}"
        );
        assert!(!d.join("bad.exr").exists());
    }
    // A light under two transforms stays at the start's: a warning naming the line, an
    // error under --strict.
    let p = pbrt(
        d,
        "",
        "ActiveTransform EndTime\nTranslate 1 0 0\nLightSource \"point\" \"rgb I\" [1 1 1]\n",
    );
    let o = run(&["render", p.to_str().unwrap(), "-o", "warned.exr"], d);
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains("m.pbrt:9") && e.contains("lights cannot move"),
        "{e}"
    );
    let o = run(
        &["render", p.to_str().unwrap(), "--strict", "-o", "bad.exr"],
        d,
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(!d.join("bad.exr").exists());
    // pbrt-v4 drops a mirror from a moving transform between its ends (docs/pbrt-v4.md):
    // a mirrored camera or shape that moves is warned of, naming its line.
    let head = "Scale -1 1 1\nActiveTransform EndTime\nTranslate 1 0 0\nActiveTransform All\n";
    let world = "AttributeBegin\nScale 1 -1 1\nActiveTransform EndTime\nTranslate 1 0 0\n\
                 Shape \"sphere\"\nAttributeEnd\n";
    let p = pbrt(d, head, world);
    let o = run(&["render", p.to_str().unwrap(), "-o", "mirrored.exr"], d);
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    for line in [6, 15] {
        let at = format!("m.pbrt:{line}: warning");
        assert!(
            e.lines().any(|l| l.contains(&at) && l.contains("mirror")),
            "line {line}: {e}"
        );
    }
    // Unmirrored, the same motion is not warned of.
    let p = pbrt(d, &head[13..], &world.replace("Scale 1 -1 1\n", ""));
    let o = run(
        &["render", p.to_str().unwrap(), "--strict", "-o", "plain.exr"],
        d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn killeroo_moving_matches_pbrt_v4s_render_of_it() {
    // pbrt-v4-scenes' killeroo-moving: two killeroos under ActiveTransform, one sweeping
    // across the frame. pbrt-v4 rendered it at 256x256 and 1024 spp (docs/accuracy/motion.sh);
    // here 64 spp: two seeds measured 100% of the 12x12 blocks within 5% and channel means
    // within 0.3% of pbrt-v4's, where the still (the shutter shut at the start) has 60%.
    let Some(data) = shared_data() else {
        return;
    };
    let reference = repo().join("docs/accuracy/motion/killeroo-moving-pbrt-v4-256x256-1024spp.exr");
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let killeroos = data.join("scenes/killeroos");
    std::os::unix::fs::symlink(killeroos.join("geometry"), d.join("geometry")).unwrap();
    let text = std::fs::read_to_string(killeroos.join("killeroo-moving.pbrt")).unwrap();
    let text = text
        .replace(
            "\"integer yresolution\" [ 1024 ]",
            "\"integer yresolution\" [ 256 ]",
        )
        .replace(
            "\"integer xresolution\" [ 1024 ]",
            "\"integer xresolution\" [ 256 ]",
        );
    assert_eq!(
        text.matches("[ 256 ]").count(),
        2,
        "the shipped file's resolution moved"
    );
    let scene = write(d, "km.pbrt", &text);
    assert_matches(
        render_against(d, &scene, &["--spp", "64"], &reference),
        "killeroo-moving",
    );
}

#[test]
fn a_moving_camera_matches_pbrt_v4s_render_of_it() {
    // scenes/moving-camera.pbrt: the camera slides and turns over part of the interval (the
    // shutter open from 0.1 to 0.8), past a ball that rises and turns. pbrt-v4 rendered it at
    // 1024 spp (docs/accuracy/motion.sh); here 256: 100% of the 12x12 blocks within 5% and
    // channel means within 0.1% measured, where the still at the shutter's opening has 75%.
    let reference = repo().join("docs/accuracy/motion/moving-camera-pbrt-v4-96x72-1024spp.exr");
    let dir = tempfile::tempdir().unwrap();
    let scene = repo().join("scenes/moving-camera.pbrt");
    let got = render_against(dir.path(), &scene, &["--spp", "256"], &reference);
    assert_matches(got, "moving-camera");
}

#[test]
fn moving_instances_count_three_times_against_the_memory_budget() {
    // A moving instance keeps its motion and its end's placement besides its own (768
    // bytes, three triangles' worth): 2000 of them pass a budget of 4096 triangles still
    // and are refused, naming the field, moving.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let many = |end: &str| {
        let mut s = BALL.split("[[instances]]").next().unwrap().to_string();
        for k in 0..2000 {
            let x = k as f64 * 0.01;
            s += &format!(
                "[[instances]]\nobject = \"ball\"\nmatrix = [[1, 0, 0, {x}], [0, 1, 0, 0], [0, 0, 1, 5]]\n{end}"
            );
        }
        s
    };
    let still = write(d, "still.toml", &many(""));
    let moving = write(d, "moving.toml", &many(&format!("{END}\n")));
    let budget = ["--max-scene-memory", "1M", "--spp", "1"];
    let mut args = vec!["render", still.to_str().unwrap(), "-o", "still.exr"];
    args.extend_from_slice(&budget);
    let o = run(&args, d);
    assert!(o.status.success(), "{}", stderr(&o));
    args[1] = moving.to_str().unwrap();
    args[3] = "moving.exr";
    let o = run(&args, d);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("instances") && e.contains("--max-scene-memory"),
        "{e}"
    );
    assert!(!d.join("moving.exr").exists());
}
