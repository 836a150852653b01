//! `rackfocus bench cluster`: what the farm costs on this machine, whole processes
//! included. `cluster --workers 2 --threads 1` against `render --threads 2` on the same
//! scene, alternated round by round so both see the same machine, then wall time against
//! the worker count. Every run's image is checked to be the same file as `render`'s.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

#[derive(clap::Args)]
pub struct ClusterBenchArgs {
    /// Scene (default: scenes/spheres-dof.toml).
    #[arg(default_value = "scenes/spheres-dof.toml")]
    scene: PathBuf,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 360)]
    height: u32,
    #[arg(long, default_value_t = 256)]
    spp: u32,
    /// Rounds of the overhead comparison (the median is reported).
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// Worker counts of the scaling table (one thread each).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    workers: Vec<u32>,
    /// Markdown report.
    #[arg(short, long, default_value = "cluster-bench.md")]
    output: PathBuf,
}

fn timed(args: &[String], dir: &Path) -> Result<f64> {
    let exe = std::env::current_exe()?;
    let t = Instant::now();
    let o = Command::new(exe)
        .args(args)
        .current_dir(dir)
        .output()
        .context("running rackfocus")?;
    let secs = t.elapsed().as_secs_f64();
    if !o.status.success() {
        bail!("{args:?} failed: {}", String::from_utf8_lossy(&o.stderr));
    }
    Ok(secs)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

pub fn run(a: ClusterBenchArgs) -> Result<()> {
    if a.rounds == 0 || a.workers.is_empty() {
        bail!("--rounds and --workers must not be empty");
    }
    let scene = std::fs::canonicalize(&a.scene)
        .with_context(|| format!("{}: cannot open the scene", a.scene.display()))?;
    let scene = scene.to_string_lossy().to_string();
    let tmp = std::env::temp_dir().join(format!("rackfocus-bench-cluster-{}", std::process::id()));
    std::fs::create_dir_all(&tmp)?;
    let size = |out: &str| -> Vec<String> {
        [
            "--width",
            &a.width.to_string(),
            "--height",
            &a.height.to_string(),
            "--spp",
            &a.spp.to_string(),
            "-o",
            out,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let render_args = |out: &str| {
        let mut v = vec![
            "render".to_string(),
            scene.clone(),
            "--threads".into(),
            "2".into(),
        ];
        v.extend(size(out));
        v
    };
    let cluster_args = |w: u32, fraction: Option<f64>, out: &str| {
        let mut v = vec![
            "cluster".to_string(),
            scene.clone(),
            "--workers".into(),
            w.to_string(),
            "--threads".into(),
            "1".into(),
        ];
        if let Some(f) = fraction {
            v.extend(["--verify-fraction".to_string(), f.to_string()]);
        }
        v.extend(size(out));
        v
    };
    // Three arms, their order rotated round by round so none always meets a warmer machine:
    // render, cluster (result checks at the default fraction), cluster without checks.
    let arms = [
        render_args("render.exr"),
        cluster_args(2, None, "cluster.exr"),
        cluster_args(2, Some(0.0), "unchecked.exr"),
    ];
    let mut times = [Vec::new(), Vec::new(), Vec::new()];
    for round in 0..a.rounds {
        for k in 0..3 {
            let arm = (round + k) % 3;
            times[arm].push(timed(&arms[arm], &tmp)?);
        }
        for out in ["cluster.exr", "unchecked.exr"] {
            if std::fs::read(tmp.join("render.exr"))? != std::fs::read(tmp.join(out))? {
                bail!("the cluster's image ({out}) differs from render's");
            }
        }
        eprintln!(
            "round {}: render {:.2} s, cluster {:.2} s, cluster without checks {:.2} s",
            round + 1,
            times[0][round],
            times[1][round],
            times[2][round]
        );
    }
    let [mut r, mut c, mut u] = times;
    let (rm, cm, um) = (median(&mut r), median(&mut c), median(&mut u));
    let all = timed(&cluster_args(2, Some(1.0), "checked.exr"), &tmp)?;
    if std::fs::read(tmp.join("render.exr"))? != std::fs::read(tmp.join("checked.exr"))? {
        bail!("the fully checked cluster's image differs from render's");
    }
    let mut rows = Vec::new();
    for &w in &a.workers {
        let out = format!("cluster-{w}.exr");
        let s = timed(&cluster_args(w, None, &out), &tmp)?;
        let same = std::fs::read(tmp.join(&out))? == std::fs::read(tmp.join("render.exr"))?;
        rows.push((w, s, same));
        eprintln!("{w} workers: {s:.2} s");
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut md = format!(
        "# Cluster overhead\n\n`rackfocus bench cluster {} --width {} --height {} --spp {}` on \
         {cores} cores, whole processes timed (start-up, scene load, the coordinator, teardown).\n\n\
         | | median wall time (s) of {} rounds |\n|---|---|\n\
         | `render --threads 2` | {rm:.2} |\n\
         | `cluster --workers 2 --threads 1` | {cm:.2} |\n\
         | ratio | **{:.3}** |\n\n\
         ## Result checks\n\n\
         The cluster above checks results at the default fraction ({frac}: that fraction of \
         units, and every worker's first units, traced twice on different workers and \
         compared bit for bit).\n\n\
         | | wall time (s) |\n|---|---|\n\
         | `cluster ... --verify-fraction 0` (no checks), median | {um:.2} |\n\
         | `cluster ...` (default fraction), median | {cm:.2} |\n\
         | cost of the checks at the default fraction | **{:.3}** |\n\
         | `cluster ... --verify-fraction 1` (every unit twice), one run | {all:.2} ({:.3}) |\n\n\
         ## Worker count (one thread each)\n\n\
         Every image below is the same file as `render`'s, so each run reaches the same \
         error: time to that error is the wall time. With {cores} cores, more than {cores} \
         workers only adds overhead; the table shows the overhead, not a speed-up.\n\n\
         | workers | wall time (s) | vs `render --threads 2` | image identical |\n|---|---|---|---|\n",
        a.scene.display(), a.width, a.height, a.spp, a.rounds, cm / rm, cm / um, all / um,
        frac = rackfocus_coordinator::defaults::VERIFY_FRACTION
    );
    for (w, s, same) in rows {
        md.push_str(&format!(
            "| {w} | {s:.2} | {:.3} | {} |\n",
            s / rm,
            if same { "yes" } else { "NO" }
        ));
    }
    rackfocus_core::output::write_atomic(&a.output, |t| {
        std::fs::write(t, &md).map_err(|e| e.to_string())
    })?;
    let _ = std::fs::remove_dir_all(&tmp);
    print!("{md}");
    Ok(())
}
