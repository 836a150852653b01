//! `rackfocus bench error` and `rackfocus diff`.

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
    let md = std::fs::read_to_string(dir.path().join("rep/README.md")).unwrap();
    assert!(md.contains("| sobol+adaptive | 64 | 0.05 |"), "{md}");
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
