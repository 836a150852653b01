//! Helpers: a fresh temp dir per test, running the binary, a minimal valid scene.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_rackfocus"))
}

pub fn run(args: &[&str], cwd: &Path) -> Output {
    Command::new(bin())
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("the rackfocus binary runs")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string()
}

/// The one JSON object a `--json` run prints.
pub fn json(o: &Output) -> serde_json::Value {
    serde_json::from_str(stdout(o).trim()).expect("--json prints one JSON object")
}

/// A fresh temp dir holding `s.toml` = [`MINIMAL`]; returns the dir and the scene's path
/// as a string for the command line.
pub fn minimal_scene() -> (tempfile::TempDir, String) {
    let dir = tempfile::tempdir().expect("temp dir");
    let scene = write(dir.path(), "s.toml", MINIMAL);
    (dir, scene.to_string_lossy().to_string())
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `../shared/data`, or `None` with a printed reason.
pub fn shared_data() -> Option<PathBuf> {
    let p = repo().join("../shared/data");
    if p.is_dir() {
        Some(p)
    } else {
        // Written to the stderr handle directly: libtest captures only the print macros,
        // so the reason shows in the test output even when the test passes.
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr(),
            "skipped: {} is absent (a user's clone has no ../shared)",
            p.display()
        );
        None
    }
}

/// A valid scene, small and fast, that tests mutate one line at a time.
pub const MINIMAL: &str = r#"[camera]
look_from = [0, 1, -3]
look_at = [0, 0.5, 0]
up = [0, 1, 0]
vfov = 40
lens_radius = 0.05
focus_distance = 3

[image]
width = 24
height = 16
spp = 4

[environment]
radiance = [1, 1, 1]

[materials.grey]
type = "diffuse"
albedo = [0.5, 0.5, 0.5]

[[shapes]]
type = "sphere"
center = [0, 0.5, 0]
radius = 0.5
material = "grey"
"#;

pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write test file");
    p
}

/// Prints why a test did nothing, where the test output shows it even when it passes.
pub fn skip(why: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "skipped: {why}");
}

/// A program on PATH, or `None` with a printed reason (`why` it is needed).
pub fn tool(name: &str, why: &str) -> Option<PathBuf> {
    let found = std::env::var_os("PATH").and_then(|p| {
        std::env::split_paths(&p)
            .map(|d| d.join(name))
            .find(|f| f.is_file())
    });
    if found.is_none() {
        skip(&format!(
            "{name} is not installed ({why}; .ci/run installs it)"
        ));
    }
    found
}

/// The trimmed contents of a file a process writes once ready (an address file), waiting
/// up to 20 s for it.
pub fn wait_file(p: &Path) -> String {
    let t = std::time::Instant::now();
    loop {
        if let Ok(s) = std::fs::read_to_string(p) {
            return s.trim().to_string();
        }
        assert!(
            t.elapsed() < std::time::Duration::from_secs(20),
            "{} never appeared",
            p.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Polls `f` every 20 ms until it gives a value, and fails naming `what` after `limit`:
/// tests wait for the event they check, never for a fixed time.
pub fn eventually<T>(
    limit: std::time::Duration,
    what: &str,
    mut f: impl FnMut() -> Option<T>,
) -> T {
    let t = std::time::Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t.elapsed() < limit, "after {limit:?}: {what}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// An EXR's R, G and B, pixel by pixel (rows from the top).
pub fn read_rgb(p: &Path) -> Vec<[f32; 3]> {
    let img = exr::prelude::read_first_flat_layer_from_file(p).unwrap();
    let ch = |n: &str| -> Vec<f32> {
        img.layer_data
            .channel_data
            .list
            .iter()
            .find(|c| c.name.to_string() == n)
            .unwrap()
            .sample_data
            .values_as_f32()
            .collect()
    };
    let (r, g, b) = (ch("R"), ch("G"), ch("B"));
    (0..r.len()).map(|i| [r[i], g[i], b[i]]).collect()
}

/// Renders `scene` in `dir` (`render SCENE -o image.exr` and `args`), with no warning, and
/// compares it with `reference`, a file of the project (its absence is a broken checkout,
/// not a reason to skip): the share of 12x12 blocks within 5% of the reference's, and each
/// channel's mean over the reference's.
pub fn render_against(
    dir: &Path,
    scene: &Path,
    args: &[&str],
    reference: &Path,
) -> (f64, [f64; 3]) {
    assert!(
        reference.is_file(),
        "{} is missing: its docs/accuracy script renders it",
        reference.display()
    );
    let mut all = vec!["render", scene.to_str().unwrap(), "-o", "image.exr"];
    all.extend_from_slice(args);
    let o = run(&all, dir);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
    let o = run(
        &["diff", "--json", "image.exr", reference.to_str().unwrap()],
        dir,
    );
    let j: serde_json::Value = serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("diff --json: {e}; its stderr: {}", stderr(&o)));
    let ratio = |c: usize| j["means_a"][c].as_f64().unwrap() / j["means_b"][c].as_f64().unwrap();
    (
        j["blocks_within_5pct"].as_f64().unwrap(),
        [0, 1, 2].map(ratio),
    )
}

/// `render_against`'s figures hold pbrt-v4's bar: at least 95% of the blocks within 5%, and
/// every channel's mean within 1%.
pub fn assert_matches((blocks, means): (f64, [f64; 3]), what: &str) {
    assert!(
        blocks >= 0.95,
        "{what}: {:.1}% of blocks within 5%",
        100.0 * blocks
    );
    for (c, r) in means.iter().enumerate() {
        assert!(
            (r - 1.0).abs() < 0.01,
            "{what}: channel {c} at {r} of the reference's"
        );
    }
}
