//! `rackfocus bench error`, `bench stress`, `bench speed` and `rackfocus diff`.

use crate::util::*;

/// Adaptive budgets beside uniform ones: their own line in the plot, their mean spp in the
/// CSV, and the cost fraction in the report.
#[test]
fn bench_error_compares_adaptive_budgets() {
    let (dir, scene) = minimal_scene();
    let o = run(
        &[
            "bench",
            "error",
            &scene,
            "--sampler",
            "sobol",
            "--spp",
            "4,256",
            "--noise-threshold",
            "0.5,0.05",
            "--adaptive-max-spp",
            "64",
            "--reference-spp",
            "64",
            "-o",
            "rep",
            "--cache",
            "cache",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(dir.path().join("rep/results.csv")).unwrap();
    let adaptive: Vec<Vec<&str>> = csv
        .lines()
        .filter(|l| l.starts_with("sobol+adaptive,"))
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(adaptive.len(), 2, "{csv}");
    for r in &adaptive {
        assert_eq!(r[1], "64", "the maximum spp: {r:?}");
        let mean: f64 = r[8].parse().unwrap();
        assert!((1.0..=64.0).contains(&mean), "mean spp {mean}");
    }
    let svg = std::fs::read_to_string(dir.path().join("rep/error-vs-time.svg")).unwrap();
    assert_eq!(
        svg.matches("<polyline").count(),
        2,
        "uniform and adaptive lines"
    );
    assert!(svg.contains("CPU seconds"));
    let rel = std::fs::read_to_string(dir.path().join("rep/relmse-vs-time.svg")).unwrap();
    assert!(rel.contains("relative MSE") && rel.matches("<polyline").count() == 2);
    let md = std::fs::read_to_string(dir.path().join("rep/README.md")).unwrap();
    assert!(md.contains("| sobol+adaptive | 64 | 0.05 |"), "{md}");
    // By relative MSE, a row for each uniform budget: the cost fraction where adaptive
    // reaches it, or that it does not.
    assert!(md.contains("by relative MSE"), "{md}");
    for spp in [4, 256] {
        let row = md
            .lines()
            .find(|l| l.starts_with(&format!("| {spp} | ")))
            .unwrap_or_else(|| panic!("no row for uniform {spp}: {md}"));
        assert!(
            row.contains("not reached") || row.ends_with("% |") || row.ends_with("black) |"),
            "{row}"
        );
    }
}

#[test]
fn bench_error_writes_csv_plot_and_table() {
    let (dir, scene) = minimal_scene();
    let o = run(
        &[
            "bench",
            "error",
            &scene,
            "--spp",
            "1,4",
            "--reference-spp",
            "16",
            "-o",
            "rep",
            "--cache",
            "cache",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(dir.path().join("rep/results.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("sampler,spp,seconds,cpu_seconds,rmse,relmse,mae,noise_threshold,mean_spp,mean")
    );
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    assert_eq!(rows.len(), 4, "two samplers x two budgets: {csv}");
    // More samples, less error, for each sampler.
    for pair in rows.chunks(2) {
        let e1: f64 = pair[0][4].parse().unwrap();
        let e4: f64 = pair[1][4].parse().unwrap();
        assert!(e4 < e1, "{pair:?}");
    }
    let svg = std::fs::read_to_string(dir.path().join("rep/error-vs-time.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.matches("<polyline").count() == 2);
    let md = std::fs::read_to_string(dir.path().join("rep/README.md")).unwrap();
    assert!(
        md.contains("reference's own noise") && md.contains("| sobol | 4 |"),
        "{md}"
    );
    // The reference is cached: a second run does not render it again.
    let o = run(
        &[
            "bench",
            "error",
            &scene,
            "--spp",
            "1",
            "--reference-spp",
            "16",
            "-o",
            "rep2",
            "--cache",
            "cache",
        ],
        dir.path(),
    );
    assert!(
        stderr(&o).contains("reference from the cache"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn diff_exit_codes() {
    let (dir, scene) = minimal_scene();
    for (out, seed) in [("a.exr", "1"), ("b.exr", "1"), ("c.exr", "2")] {
        assert!(
            run(&["render", &scene, "-o", out, "--seed", seed], dir.path())
                .status
                .success()
        );
    }
    let same = run(&["diff", "a.exr", "b.exr"], dir.path());
    assert_eq!(same.status.code(), Some(0));
    assert_eq!(stdout(&same).trim(), "bit-identical");
    let differ = run(&["diff", "a.exr", "c.exr"], dir.path());
    assert_eq!(differ.status.code(), Some(1));
    assert!(stdout(&differ).contains("rmse"));
    assert!(run(
        &["render", &scene, "-o", "d.exr", "--width", "8"],
        dir.path()
    )
    .status
    .success());
    let size = run(&["diff", "a.exr", "d.exr"], dir.path());
    assert_eq!(size.status.code(), Some(2));
    assert!(stderr(&size).contains("24x16"), "{}", stderr(&size));
    let missing = run(&["diff", "a.exr", "nope.exr"], dir.path());
    assert_eq!(missing.status.code(), Some(2));
    assert!(stderr(&missing).contains("nope.exr"));
}

#[test]
fn bench_stress_reports_no_invalid_samples() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(&["bench", "stress", "-o", "s.md", "--spp", "1"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let md = std::fs::read_to_string(dir.path().join("s.md")).unwrap();
    assert!(
        md.contains("| moved by 1e7 | 0 |")
            && md.contains("Invalid (NaN or infinite) samples in all: 0."),
        "{md}"
    );
}

/// Whole `render --json` processes per thread count, with the median and range of each
/// figure, and the same image from every run.
#[test]
fn bench_speed_reports_each_thread_count_with_its_spread() {
    let (dir, scene) = minimal_scene();
    let args = [
        "bench",
        "speed",
        &scene,
        "--runs",
        "3",
        "--threads",
        "1,2",
        "--spp",
        "2",
        "--width",
        "24",
        "--height",
        "16",
        "-o",
        "speed.md",
    ];
    let o = run(&args, dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let md = std::fs::read_to_string(dir.path().join("speed.md")).unwrap();
    assert!(
        md.contains("at 24x16, 2 spp") && md.contains("3 runs of each"),
        "{md}"
    );
    let rows: Vec<Vec<&str>> = md
        .lines()
        .filter(|l| l.starts_with("| 1 |") || l.starts_with("| 2 |"))
        .map(|l| l.split('|').map(str::trim).collect())
        .collect();
    assert_eq!(rows.len(), 2, "{md}");
    for r in &rows {
        // "0.4 M (0.3-0.5)": a median within its range.
        let nums: Vec<f64> = r[2]
            .split(|c: char| !(c.is_ascii_digit() || c == '.'))
            .filter_map(|s| s.parse().ok())
            .collect();
        assert!(
            nums.len() == 3 && nums[1] <= nums[0] && nums[0] <= nums[2],
            "{r:?}"
        );
        assert!(r[4].parse::<f64>().unwrap() > 1.0, "rays per sample: {r:?}");
        assert!(r[5].ends_with(')') && r[5].contains(" MiB ("), "{r:?}");
    }
    assert_eq!(stdout(&o), md);
    for (bad, why) in [("--runs", "0"), ("--threads", "0")] {
        let o = run(&["bench", "speed", &scene, bad, why], dir.path());
        assert!(!o.status.success());
        assert!(
            stderr(&o).contains("--runs must be at least 1"),
            "{}",
            stderr(&o)
        );
    }
    let o = run(&["bench", "speed", "missing.toml"], dir.path());
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("missing.toml: cannot open the scene"),
        "{}",
        stderr(&o)
    );
}

/// A focus pull on a local farm against the same frames rendered here: both timed, the
/// frames compared file by file, and each worker's loads reported.
#[test]
fn bench_animate_checks_the_farms_frames_against_the_local_ones() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo().join("scenes/focus-pull.toml");
    let args = [
        "bench",
        "animate",
        scene.to_str().unwrap(),
        "--frames",
        "2",
        "--width",
        "32",
        "--height",
        "18",
        "--workers",
        "2",
    ];
    let o = run(&args, dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(
        out.starts_with("2 frames of ") && out.contains("at 32x18: farm of 2 workers"),
        "{out}"
    );
    assert!(out.contains("frames identical"), "{out}");
    assert_eq!(
        out.lines().filter(|l| l.starts_with("  worker:")).count(),
        2,
        "{out}"
    );
    let o = run(&["bench", "animate", "missing.toml"], dir.path());
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("missing.toml: cannot open the scene"),
        "{}",
        stderr(&o)
    );
}
