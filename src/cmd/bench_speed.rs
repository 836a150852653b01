//! `rackfocus bench speed`: samples per CPU-second, samples per second, rays per sample and
//! peak memory of whole `render --json` processes, run several times with the thread counts
//! interleaved round by round (a shared machine drifts; interleaving spreads the drift over
//! every arm), reported as median, minimum and maximum. Every run must write the same image.

use anyhow::{bail, Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

#[derive(clap::Args)]
pub struct SpeedBenchArgs {
    /// Scene (default: scenes/spheres-dof.toml).
    #[arg(default_value = "scenes/spheres-dof.toml")]
    scene: PathBuf,
    /// Runs of each thread count (the median is reported, with the range).
    #[arg(long, default_value_t = 9)]
    runs: usize,
    /// Thread counts, comma-separated: one arm each.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    threads: Vec<usize>,
    #[arg(long)]
    spp: Option<u32>,
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    /// Markdown report.
    #[arg(short, long, default_value = "speed.md")]
    output: PathBuf,
}

/// A scratch folder for the runs' images, removed when the bench ends, failed or not.
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> Result<TempDir> {
        let p = std::env::temp_dir().join(format!("rackfocus-bench-speed-{}", std::process::id()));
        std::fs::create_dir_all(&p).with_context(|| format!("creating {}", p.display()))?;
        Ok(TempDir(p))
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// What one `render --json` run reported.
struct Run {
    samples_per_cpu_second: f64,
    samples_per_second: f64,
    rays_per_sample: f64,
    peak_rss_bytes: f64,
    digest: String,
    size: (u64, u64, u64),
}

fn field(j: &serde_json::Value, key: &str) -> Result<f64> {
    j.get(key)
        .and_then(|v| v.as_f64())
        .with_context(|| format!("render --json has no number `{key}`"))
}

fn run_once(args: &[String], dir: &Path) -> Result<Run> {
    let exe = std::env::current_exe()?;
    let o = Command::new(exe)
        .args(args)
        .current_dir(dir)
        .output()
        .context("running rackfocus render")?;
    if !o.status.success() {
        bail!("{args:?} failed: {}", String::from_utf8_lossy(&o.stderr));
    }
    let j: serde_json::Value = serde_json::from_slice(&o.stdout)
        .with_context(|| format!("{args:?} did not print one JSON object"))?;
    let samples = field(&j, "samples")?;
    if samples <= 0.0 {
        bail!("{args:?} traced no samples");
    }
    Ok(Run {
        samples_per_cpu_second: field(&j, "samples_per_cpu_second")?,
        samples_per_second: field(&j, "samples_per_second")?,
        rays_per_sample: field(&j, "rays")? / samples,
        peak_rss_bytes: field(&j, "peak_rss_bytes")?,
        digest: j["image_digest"].as_str().unwrap_or_default().to_string(),
        size: (
            field(&j, "width")? as u64,
            field(&j, "height")? as u64,
            field(&j, "spp")? as u64,
        ),
    })
}

/// Median, minimum and maximum.
fn spread(v: &[f64]) -> (f64, f64, f64) {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    (s[s.len() / 2], s[0], s[s.len() - 1])
}

/// "4.7 M (4.1-5.2)": millions with one decimal, as the README quotes them.
fn millions(v: &[f64]) -> String {
    let (m, lo, hi) = spread(v);
    format!("{:.1} M ({:.1}-{:.1})", m / 1e6, lo / 1e6, hi / 1e6)
}

pub fn run(a: SpeedBenchArgs) -> Result<()> {
    if a.runs == 0 || a.threads.is_empty() || a.threads.contains(&0) {
        bail!("--runs must be at least 1 and --threads a list of counts of at least 1");
    }
    let scene = std::fs::canonicalize(&a.scene)
        .with_context(|| format!("{}: cannot open the scene", a.scene.display()))?;
    let tmp = TempDir::new()?;
    let args = |t: usize| {
        let mut v = vec![
            "render".to_string(),
            scene.to_string_lossy().to_string(),
            "--json".into(),
            "--threads".into(),
            t.to_string(),
            "-o".into(),
            "x.exr".into(),
        ];
        for (flag, value) in [
            ("--spp", a.spp),
            ("--width", a.width),
            ("--height", a.height),
        ] {
            if let Some(n) = value {
                v.extend([flag.to_string(), n.to_string()]);
            }
        }
        v
    };
    let mut runs: Vec<Vec<Run>> = a.threads.iter().map(|_| Vec::new()).collect();
    for round in 0..a.runs {
        // The arms' order rotates, so no arm always runs first on a cooler machine.
        for k in 0..a.threads.len() {
            let arm = (round + k) % a.threads.len();
            let r = run_once(&args(a.threads[arm]), tmp.path())?;
            eprintln!(
                "run {} threads {}: {:.2} M samples per CPU-second",
                round + 1,
                a.threads[arm],
                r.samples_per_cpu_second / 1e6
            );
            runs[arm].push(r);
        }
    }
    let first = &runs[0][0];
    if let Some(r) = runs.iter().flatten().find(|r| r.digest != first.digest) {
        bail!(
            "two runs wrote different images ({} and {}): the renderer is not deterministic",
            first.digest,
            r.digest
        );
    }
    let md = report(&a, &runs);
    rackfocus_core::output::write_atomic(&a.output, |t| {
        std::fs::write(t, &md).map_err(|e| e.to_string())
    })?;
    print!("{md}");
    Ok(())
}

fn report(a: &SpeedBenchArgs, runs: &[Vec<Run>]) -> String {
    let (w, h, spp) = runs[0][0].size;
    let mut md = format!(
        "# Render speed\n\n`rackfocus render {} --json` at {w}x{h}, {spp} spp, as whole \
         processes (scene loading and the EXR included); {} runs of each thread count, \
         interleaved. Median (minimum-maximum). Every run wrote the same image.\n\n\
         | threads | samples per CPU-second | samples per second (wall) | rays per sample | peak memory |\n\
         |---|---|---|---|---|\n",
        a.scene.display(),
        a.runs
    );
    for (t, rs) in a.threads.iter().zip(runs) {
        let pick = |f: fn(&Run) -> f64| rs.iter().map(f).collect::<Vec<f64>>();
        let (rss, rss_lo, rss_hi) = spread(&pick(|r| r.peak_rss_bytes));
        let mib = |b: f64| b / (1024.0 * 1024.0);
        let _ = writeln!(
            md,
            "| {t} | {} | {} | {:.3} | {:.1} MiB ({:.1}-{:.1}) |",
            millions(&pick(|r| r.samples_per_cpu_second)),
            millions(&pick(|r| r.samples_per_second)),
            spread(&pick(|r| r.rays_per_sample)).0,
            mib(rss),
            mib(rss_lo),
            mib(rss_hi)
        );
    }
    md
}
