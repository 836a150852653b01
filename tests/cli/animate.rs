//! `animate`: every frame is the file `render --frame K` writes, here and on a local farm;
//! an interrupted animation resumes, redoing only missing or stale frames.

use crate::util::{repo, run, stderr};
use std::path::Path;

fn scene() -> String {
    repo()
        .join("scenes/focus-pull.toml")
        .to_string_lossy()
        .into()
}

const SIZE: [&str; 8] = [
    "--frames", "5", "--width", "64", "--height", "36", "--spp", "4",
];

fn animate(dir: &Path, out: &str, extra: &[&str]) -> String {
    let s = scene();
    let mut args = vec!["animate", s.as_str(), "-o", out];
    args.extend_from_slice(&SIZE);
    args.extend_from_slice(extra);
    let o = run(&args, dir);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    stderr(&o)
}

#[test]
fn every_frame_is_the_frame_render_writes_here_and_on_a_farm() {
    let dir = tempfile::tempdir().unwrap();
    animate(dir.path(), "here", &[]);
    animate(dir.path(), "farm", &["--workers", "2", "--no-preview"]);
    for k in 1..=5u32 {
        let r = format!("r{k}.exr");
        let s = scene();
        let kk = k.to_string();
        let mut args = vec!["render", s.as_str(), "--frame", &kk, "-o", &r];
        args.extend_from_slice(&SIZE);
        let o = run(&args, dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
        let want = std::fs::read(dir.path().join(&r)).unwrap();
        for d in ["here", "farm"] {
            let got = std::fs::read(dir.path().join(format!("{d}/frame_{k:04}.exr"))).unwrap();
            assert!(got == want, "{d} frame {k} differs from render --frame {k}");
            assert!(dir.path().join(format!("{d}/frame_{k:04}.png")).exists());
        }
    }
    assert!(dir.path().join("here/contact-sheet.png").exists());
    let previews = ["here/preview.mp4", "here/preview.gif"];
    assert!(previews.iter().any(|p| dir.path().join(p).exists()));
}

#[test]
fn resume_skips_done_frames_and_redoes_missing_or_stale_ones() {
    let dir = tempfile::tempdir().unwrap();
    animate(dir.path(), "f", &["--no-preview"]);
    let e = animate(dir.path(), "f", &["--no-preview"]);
    assert!(e.contains("0 to render, 5 already"), "{e}");
    std::fs::remove_file(dir.path().join("f/frame_0003.exr")).unwrap();
    let e = animate(dir.path(), "f", &["--no-preview"]);
    assert!(e.contains("1 to render") && e.contains("frame 3 ->"), "{e}");
    // Another seed: every frame on disk is stale.
    let e = animate(dir.path(), "f", &["--no-preview", "--seed", "9"]);
    assert!(e.contains("5 to render, 0 already"), "{e}");
}

#[test]
fn a_still_scene_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let still = repo().join("scenes/spheres-dof.toml");
    let o = run(
        &["animate", &still.to_string_lossy(), "-o", "x"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("no [animation] section"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_focus_pull_flag_means_the_same_on_render_and_on_the_cluster() {
    let dir = tempfile::tempdir().unwrap();
    let s = scene();
    let pull = [
        "--focus-from",
        "8",
        "--focus-to",
        "2",
        "--ease",
        "monotone",
        "--frame",
        "2",
    ];
    let mut r = vec!["render", s.as_str(), "-o", "r.exr"];
    r.extend_from_slice(&SIZE);
    r.extend_from_slice(&pull);
    let o = run(&r, dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let mut c = vec![
        "cluster",
        s.as_str(),
        "--workers",
        "2",
        "--threads",
        "1",
        "-o",
        "c.exr",
    ];
    c.extend_from_slice(&SIZE);
    c.extend_from_slice(&pull);
    let o = run(&c, dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (dir.path().join("r.exr"), dir.path().join("c.exr"));
    assert!(std::fs::read(a).unwrap() == std::fs::read(b).unwrap());
    // And it is not the scene's own pull.
    let mut plain = vec!["render", s.as_str(), "-o", "p.exr", "--frame", "2"];
    plain.extend_from_slice(&SIZE);
    assert!(run(&plain, dir.path()).status.success());
    let d = run(&["diff", "r.exr", "p.exr"], dir.path());
    assert_eq!(d.status.code(), Some(1));
}
