//! `rackfocus bench error`: run time against error. Renders a scene at several budgets
//! (samples per pixel or seconds) with each sampler, measures wall and CPU time and the
//! error against a reference, and writes `results.csv`, `error-vs-time.svg` (RMSE),
//! `relmse-vs-time.svg` (relative MSE, the error adaptive sampling's threshold targets) and
//! `README.md`.
//!
//! The reference, when not given, is rendered once as two halves with seeds of its own
//! (independent of the measured renders), cached by scene hash and settings; the
//! difference of the halves estimates the reference's own noise, which the report states so
//! nobody reads it as error.

use super::resources::cpu_seconds;
use anyhow::{bail, Context, Result};
use rackfocus_core::adaptive::RELATIVE_MSE_EPSILON;
use rackfocus_core::film::Film;
use rackfocus_core::output::{read_exr_file, write_atomic, write_exr};
use rackfocus_core::sampling::SamplerKind;
use rackfocus_core::{render, RenderOptions, Scene};
use rackfocus_scene::{load_scene_with, LoadOptions, Overrides};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Subcommand)]
pub enum BenchCommand {
    /// Run time against error (RMSE, relative MSE, mean absolute error) at several budgets.
    Error(ErrorArgs),
    /// Numerical stability: spheres-dof under extreme focus and aperture, moved far from
    /// the origin and scaled; writes a Markdown table.
    Stress(StressArgs),
    /// The farm's overhead: `cluster` against `render` on the same scene, and wall time
    /// against the worker count.
    Cluster(super::bench_cluster::ClusterBenchArgs),
    /// A focus pull on a local farm: frames per second, and what each worker loaded.
    Animate(super::bench_animate::AnimateBenchArgs),
    /// Render speed: samples per CPU-second, rays per sample and peak memory of whole
    /// `render` processes, several interleaved runs per thread count, with their spread.
    Speed(super::bench_speed::SpeedBenchArgs),
    /// A farm left running with its edges hit on purpose: kill -9 of the coordinator
    /// every few minutes, a liar, a full output disk, connection and registration floods;
    /// every frame compared with `render`, memory and descriptors read.
    Soak(super::bench_soak::SoakArgs),
}

#[derive(clap::Args)]
pub struct StressArgs {
    /// Report file.
    #[arg(short, long, default_value = "stress.md")]
    output: PathBuf,
    /// Samples per pixel of each render.
    #[arg(long, default_value_t = 16)]
    spp: u32,
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

#[derive(clap::Args)]
pub struct ErrorArgs {
    scene: PathBuf,
    /// A reference image (EXR of the same size); default: render and cache one.
    #[arg(long, value_name = "REF.exr", conflicts_with = "reference_spp")]
    reference: Option<PathBuf>,
    /// Samples per pixel of the rendered reference.
    #[arg(long, default_value_t = 1024)]
    reference_spp: u32,
    /// Budgets in samples per pixel, comma-separated.
    #[arg(long, value_delimiter = ',', conflicts_with = "seconds")]
    spp: Option<Vec<u32>>,
    /// Budgets in seconds of wall time, comma-separated (the spp is chosen from a 1-spp
    /// timing and the actual time recorded).
    #[arg(long, value_delimiter = ',')]
    seconds: Option<Vec<f64>>,
    /// Samplers to compare, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "sobol,independent")]
    sampler: Vec<String>,
    /// Adaptive budgets beside the uniform ones: noise thresholds, comma-separated (each
    /// sampler renders once per threshold, up to --adaptive-max-spp samples a pixel).
    #[arg(long, value_delimiter = ',', value_parser = super::image_args::parse_threshold)]
    noise_threshold: Option<Vec<f64>>,
    /// The most samples a pixel takes in the adaptive renders.
    #[arg(long, default_value_t = 2048)]
    adaptive_max_spp: u32,
    /// Samples every pixel takes before adaptive sampling's first decision.
    #[arg(long, default_value_t = rackfocus_core::adaptive::DEFAULT_MIN_SPP)]
    min_spp: u32,
    /// Report folder.
    #[arg(short, long, default_value = "report")]
    output: PathBuf,
    #[arg(long, default_value_t = 0)]
    threads: usize,
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    /// Where rendered references are cached.
    #[arg(long, value_name = "DIR")]
    cache: Option<PathBuf>,
}

pub fn run(c: BenchCommand) -> Result<()> {
    match c {
        BenchCommand::Error(a) => error(a),
        BenchCommand::Stress(a) => stress(a),
        BenchCommand::Cluster(a) => super::bench_cluster::run(a),
        BenchCommand::Animate(a) => super::bench_animate::run(a),
        BenchCommand::Speed(a) => super::bench_speed::run(a),
        BenchCommand::Soak(a) => super::bench_soak::run(a),
    }
}

struct Measured {
    /// The sampler, with "+adaptive" for adaptive renders (one line each in the plot).
    sampler: String,
    /// Uniform: the samples per pixel; adaptive: the most a pixel may take.
    spp: u32,
    threshold: f64,
    mean_spp: f64,
    /// Mean of all channels of all pixels (bias shows as a shift).
    mean: f64,
    seconds: f64,
    cpu_seconds: f64,
    rmse: f64,
    relmse: f64,
    mae: f64,
}

fn render_film(scene: &Scene, spp: u32, threads: usize) -> Result<(Film, f64, f64)> {
    let opts = RenderOptions {
        threads,
        tile: 16,
        frame: 1,
        s0: 0,
        s1: spp as u64,
    };
    let cpu0 = cpu_seconds();
    let t0 = Instant::now();
    let (film, _) = render(scene, &opts, None, None)?;
    Ok((film, t0.elapsed().as_secs_f64(), cpu_seconds() - cpu0))
}

/// (rmse, relative mse, mean absolute error) of interleaved RGB against a reference.
fn errors(img: &[f32], reference: &[f32]) -> (f64, f64, f64) {
    let n = img.len().max(1) as f64;
    let (mut se, mut rel, mut ae) = (0.0, 0.0, 0.0);
    for (a, r) in img.iter().zip(reference) {
        let d = *a as f64 - *r as f64;
        se += d * d;
        rel += d * d / ((*r as f64) * (*r as f64) + RELATIVE_MSE_EPSILON);
        ae += d.abs();
    }
    ((se / n).sqrt(), rel / n, ae / n)
}

fn parse_sampler(s: &str) -> Result<SamplerKind> {
    Ok(match s {
        "sobol" => SamplerKind::Sobol,
        "independent" => SamplerKind::Independent,
        other => bail!("--sampler {other}: expected sobol or independent"),
    })
}

fn error(a: ErrorArgs) -> Result<()> {
    let ov = Overrides {
        width: a.width,
        height: a.height,
        spp: None,
        seed: a.seed,
        frames: None,
        focus_pull: None,
        ..Default::default()
    };
    let opts = LoadOptions {
        format: None,
        strict: false,
    };
    let (mut scene, warnings) = load_scene_with(&a.scene, &ov, &opts)?;
    // The reference and the uniform budgets sample every pixel alike, whatever the scene's
    // `[sampler]` says; the adaptive budgets come from --noise-threshold.
    scene.settings.adaptive = None;
    for w in &warnings {
        eprintln!("{w}");
    }
    let samplers: Vec<(String, SamplerKind)> = a
        .sampler
        .iter()
        .map(|s| parse_sampler(s).map(|k| (s.clone(), k)))
        .collect::<Result<_>>()?;
    if a.reference_spp == 0 {
        bail!("--reference-spp must be at least 1");
    }
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("creating {}", a.output.display()))?;

    let (reference, ref_noise, ref_desc) = reference_for(&a, &scene)?;
    let rows = measure(&a, &scene, &samplers, &reference)?;
    let reference_mean =
        reference.iter().map(|&v| v as f64).sum::<f64>() / reference.len().max(1) as f64;
    let reference = (ref_noise, ref_desc.as_str(), reference_mean);
    write_report(&a, &scene, &samplers, &rows, reference)?;
    eprintln!(
        "wrote {}/results.csv, error-vs-time.svg, relmse-vs-time.svg, README.md",
        a.output.display()
    );
    Ok(())
}

/// The reference image (a given EXR, or a cached high-spp render of the scene), its own
/// noise (for a render: from its two halves) and how the report describes it.
fn reference_for(a: &ErrorArgs, scene: &Scene) -> Result<(Vec<f32>, Option<f64>, String)> {
    let (w, h) = (scene.settings.width, scene.settings.height);
    Ok(match &a.reference {
        Some(p) => {
            let (rw, rh, px) = read_exr_file(p)?;
            if (rw as u32, rh as u32) != (w, h) {
                bail!(
                    "--reference {} is {rw}x{rh}; the scene renders {w}x{h}",
                    p.display()
                );
            }
            (
                px.iter()
                    .flat_map(|v| [v.x, v.y, v.z])
                    .collect::<Vec<f32>>(),
                None,
                format!("`{}`", p.display()),
            )
        }
        None => {
            let cache = a
                .cache
                .clone()
                .unwrap_or_else(|| PathBuf::from("target/rackfocus-cache"));
            std::fs::create_dir_all(&cache)
                .with_context(|| format!("creating {}", cache.display()))?;
            let key = format!(
                "{}-{w}x{h}-{}spp-depth{}",
                &scene.hash_hex()[..16],
                a.reference_spp,
                scene.settings.max_depth
            );
            let (r, noise) = cached_reference(scene, &cache, &key, a.reference_spp, a.threads)?;
            (
                r,
                Some(noise),
                format!(
                    "{} spp (two halves with their own seeds, cached as `{}`)",
                    a.reference_spp,
                    cache.join(format!("ref-{key}.exr")).display()
                ),
            )
        }
    })
}

/// Writes results.csv, error-vs-time.svg and README.md into the output folder.
fn write_report(
    a: &ErrorArgs,
    scene: &Scene,
    samplers: &[(String, SamplerKind)],
    rows: &[Measured],
    reference: (Option<f64>, &str, f64),
) -> Result<()> {
    let (ref_noise, ref_desc, reference_mean) = reference;
    let (w, h) = (scene.settings.width, scene.settings.height);
    let mut csv = String::from(
        "sampler,spp,seconds,cpu_seconds,rmse,relmse,mae,noise_threshold,mean_spp,mean\n",
    );
    for r in rows {
        let _ = writeln!(
            csv,
            "{},{},{:.6},{:.6},{:.8},{:.8},{:.8},{},{:.2},{:.8}",
            r.sampler,
            r.spp,
            r.seconds,
            r.cpu_seconds,
            r.rmse,
            r.relmse,
            r.mae,
            r.threshold,
            r.mean_spp,
            r.mean
        );
    }
    write_text(&a.output.join("results.csv"), &csv)?;
    write_text(
        &a.output.join("error-vs-time.svg"),
        &svg(rows, ref_noise, Metric::Rmse),
    )?;
    write_text(
        &a.output.join("relmse-vs-time.svg"),
        &svg(rows, None, Metric::RelMse),
    )?;
    let mut md = format!(
        "# Run time against error: `{}`\n\n{w}x{h}, path depth {}, {} thread(s). Reference: {ref_desc}.\n",
        a.scene.display(),
        scene.settings.max_depth,
        if a.threads == 0 { "all".to_string() } else { a.threads.to_string() },
    );
    if let Some(n) = ref_noise {
        let _ = writeln!(md, "The reference's own noise is RMSE {n:.6}: errors near it are the reference's, not the render's.");
    }
    let _ = writeln!(md, "The reference's image mean is {reference_mean:.6}.");
    md.push_str("\n![RMSE against CPU time](error-vs-time.svg) ![relative MSE against CPU time](relmse-vs-time.svg)\n\n| sampler | spp | threshold | mean spp | seconds | CPU seconds | RMSE | relative MSE | mean abs error | image mean |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for r in rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.1} | {:.3} | {:.3} | {:.6} | {:.6} | {:.6} | {:.6} |",
            r.sampler,
            r.spp,
            r.threshold,
            r.mean_spp,
            r.seconds,
            r.cpu_seconds,
            r.rmse,
            r.relmse,
            r.mae,
            r.mean
        );
    }
    for (name, _) in samplers {
        adaptive_summary(&mut md, rows, name, reference_mean);
    }
    md.push_str("\nRegenerate with `rackfocus bench error` and the same arguments.\n");
    write_text(&a.output.join("README.md"), &md)?;
    Ok(())
}

/// The measured renders: each sampler at each uniform budget, then at each threshold.
fn measure(
    a: &ErrorArgs,
    scene: &Scene,
    samplers: &[(String, SamplerKind)],
    reference: &[f32],
) -> Result<Vec<Measured>> {
    let mut rows: Vec<Measured> = Vec::new();
    let mut record = |name: String, spp: u32, threshold: f64, s: &Scene| -> Result<()> {
        let (film, seconds, cpu) = render_film(s, spp, a.threads)?;
        let rgb = film.rgb();
        let (rmse, relmse, mae) = errors(&rgb, reference);
        let samples: u64 = film.pixels.iter().map(|p| p.count).sum();
        let mean_spp = samples as f64 / film.pixels.len().max(1) as f64;
        let mean = rgb.iter().map(|&v| v as f64).sum::<f64>() / rgb.len().max(1) as f64;
        eprintln!("{name:>20} {spp:>6} spp (mean {mean_spp:.1}) {cpu:>8.3} CPU s  rmse {rmse:.6}");
        rows.push(Measured {
            sampler: name,
            spp,
            threshold,
            mean_spp,
            mean,
            seconds,
            cpu_seconds: cpu,
            rmse,
            relmse,
            mae,
        });
        Ok(())
    };
    for (name, kind) in samplers {
        let mut s = scene.clone();
        s.settings.sampler = *kind;
        let budgets: Vec<u32> = match (&a.spp, &a.seconds) {
            (Some(v), _) => v.clone(),
            (None, Some(secs)) => {
                let (_, t1, _) = render_film(&s, 1, a.threads)?;
                secs.iter()
                    .map(|&t| ((t / t1.max(1e-6)).round() as u32).max(1))
                    .collect()
            }
            (None, None) => vec![1, 4, 16, 64, 256],
        };
        for spp in budgets {
            if spp == 0 {
                bail!("--spp: budgets must be at least 1");
            }
            record(name.clone(), spp, 0.0, &s)?;
        }
        for &t in a.noise_threshold.iter().flatten().filter(|&&t| t > 0.0) {
            let mut s = s.clone();
            s.settings.spp = a.adaptive_max_spp.max(1);
            s.settings.adaptive = Some(rackfocus_core::adaptive::Adaptive {
                threshold: t,
                min_spp: a.min_spp.clamp(1, s.settings.spp),
            });
            record(format!("{name}+adaptive"), s.settings.spp, t, &s)?;
        }
    }
    Ok(rows)
}

/// An error measure of a render: what the report's summaries and plots compare.
#[derive(Clone, Copy, PartialEq)]
enum Metric {
    Rmse,
    RelMse,
}

impl Metric {
    fn of(self, m: &Measured) -> f64 {
        match self {
            Metric::Rmse => m.rmse,
            Metric::RelMse => m.relmse,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Metric::Rmse => "RMSE",
            Metric::RelMse => "relative MSE",
        }
    }
}

/// Where the adaptive renders of a sampler reach the error of one of its uniform renders.
struct Reach {
    /// The uniform render's error.
    target: f64,
    /// The adaptive CPU time there, as a fraction of the uniform render's.
    fraction: f64,
    /// The adaptive mean absolute error and image mean there.
    mae: f64,
    mean: f64,
    /// Even the cheapest adaptive render is below the target: the figures are its own,
    /// the fraction an upper bound.
    bound: bool,
}

/// What the adaptive renders of `sampler` cost to reach the error (by `metric`) its
/// uniform render at `spp` reached: CPU time and mean absolute error interpolated log-log
/// along the adaptive curve, the image mean linearly. `None` without such renders or when
/// no adaptive render reaches that error.
fn reach(rows: &[Measured], sampler: &str, spp: u32, metric: Metric) -> Option<Reach> {
    let u = rows.iter().find(|m| m.sampler == sampler && m.spp == spp)?;
    let name = format!("{sampler}+adaptive");
    let mut pts: Vec<&Measured> = rows
        .iter()
        .filter(|m| m.sampler == name && metric.of(m) > 0.0 && m.cpu_seconds > 0.0 && m.mae > 0.0)
        .collect();
    pts.sort_by(|a, b| metric.of(b).total_cmp(&metric.of(a)));
    let target = metric.of(u);
    let at = |m: &Measured, bound| Reach {
        target,
        fraction: m.cpu_seconds / u.cpu_seconds,
        mae: m.mae,
        mean: m.mean,
        bound,
    };
    if let Some(first) = pts.first().filter(|m| metric.of(m) <= target) {
        return Some(at(first, true));
    }
    let lt = target.ln();
    for w in pts.windows(2) {
        let (e0, e1) = (metric.of(w[0]).ln(), metric.of(w[1]).ln());
        if e0 >= lt && lt >= e1 && e0 > e1 {
            let f = (e0 - lt) / (e0 - e1);
            let log_lerp = |a: f64, b: f64| (a.ln() + (b.ln() - a.ln()) * f).exp();
            return Some(Reach {
                target,
                fraction: log_lerp(w[0].cpu_seconds, w[1].cpu_seconds) / u.cpu_seconds,
                mae: log_lerp(w[0].mae, w[1].mae),
                mean: w[0].mean + (w[1].mean - w[0].mean) * f,
                bound: false,
            });
        }
    }
    None
}

/// The report's summary of adaptive against uniform: the RMSE line of uniform 256 spp,
/// and by relative MSE (the error the threshold targets) a row for every uniform budget.
fn adaptive_summary(md: &mut String, rows: &[Measured], sampler: &str, reference_mean: f64) {
    if !rows
        .iter()
        .any(|m| m.sampler == format!("{sampler}+adaptive"))
    {
        return;
    }
    if let Some(r) = reach(rows, sampler, 256, Metric::Rmse) {
        let (bound, how) = if r.bound {
            ("at most ", "its cheapest render is already below it")
        } else {
            ("", "interpolated between thresholds")
        };
        let _ = writeln!(
            md,
            "\n{sampler}: adaptive reaches uniform 256 spp's RMSE {:.6} in {bound}{:.3} of its CPU time ({how}).",
            r.target, r.fraction,
        );
    }
    let _ = writeln!(
        md,
        "\n{sampler}, by relative MSE (the error the threshold targets): where adaptive first reaches each uniform render's, interpolated between thresholds (\"at most\": its cheapest render is already below it).\n\n| uniform spp | its relative MSE | adaptive CPU time, of uniform's | mean abs error, adaptive / uniform | adaptive image mean, against the reference's |\n|---|---|---|---|---|"
    );
    let mut budgets: Vec<&Measured> = rows.iter().filter(|m| m.sampler == sampler).collect();
    budgets.sort_by_key(|m| m.spp);
    for u in budgets {
        let Some(r) = reach(rows, sampler, u.spp, Metric::RelMse) else {
            let _ = writeln!(md, "| {} | {:.6} | not reached | | |", u.spp, u.relmse);
            continue;
        };
        let shift = if reference_mean > 0.0 {
            format!("{:+.3}%", 100.0 * (r.mean / reference_mean - 1.0))
        } else {
            format!("{:.6} (the reference is black)", r.mean)
        };
        let _ = writeln!(
            md,
            "| {} | {:.6} | {}{:.3} | {:.3} | {shift} |",
            u.spp,
            r.target,
            if r.bound { "at most " } else { "" },
            r.fraction,
            r.mae / u.mae,
        );
    }
}

fn write_text(p: &Path, text: &str) -> Result<()> {
    write_atomic(p, |tmp| {
        std::fs::write(tmp, text).map_err(|e| e.to_string())
    })?;
    Ok(())
}

/// Renders (or reads from the cache) the reference: two halves with seeds of their own,
/// merged exactly; returns the interleaved RGB and the estimated RMSE noise of the merge.
fn cached_reference(
    scene: &Scene,
    cache: &Path,
    key: &str,
    spp: u32,
    threads: usize,
) -> Result<(Vec<f32>, f64)> {
    let exr = cache.join(format!("ref-{key}.exr"));
    let meta = cache.join(format!("ref-{key}.noise"));
    if let (Ok((_, _, px)), Ok(noise)) = (read_exr_file(&exr), std::fs::read_to_string(&meta)) {
        if let Ok(n) = noise.trim().parse::<f64>() {
            eprintln!("reference from the cache: {}", exr.display());
            return Ok((px.iter().flat_map(|v| [v.x, v.y, v.z]).collect(), n));
        }
    }
    eprintln!("rendering the reference at {spp} spp (cached afterwards) ...");
    let half = (spp / 2).max(1);
    let mut halves = Vec::new();
    for k in 0..2u64 {
        let mut s = scene.clone();
        // Seeds far from any a user would pick for the measured renders.
        s.settings.seed = scene.settings.seed ^ (0x5eed_0000_0000_0000 + k);
        halves.push(render_film(&s, half, threads)?.0);
    }
    let (rmse_halves, _, _) = errors(&halves[0].rgb(), &halves[1].rgb());
    let mut merged = halves[0].clone();
    merged.merge(&halves[1]);
    // Each half's error is rmse_halves / sqrt(2); the mean of two halves has half the variance.
    let noise = rmse_halves / 2.0;
    write_exr(
        &exr,
        &merged,
        &vec![("reference_spp".into(), (2 * half).to_string())],
    )?;
    write_text(&meta, &format!("{noise}\n"))?;
    Ok((merged.rgb(), noise))
}

/// A log-log plot of an error (by `metric`) against CPU time, one line per sampler
/// (adaptive ones apart), written by hand (no font or plotting library needed);
/// `ref_noise`, an RMSE, is drawn as a line.
fn svg(rows: &[Measured], ref_noise: Option<f64>, metric: Metric) -> String {
    let (w, h, l, r, t, b) = (640.0, 420.0, 70.0, 150.0, 30.0, 50.0);
    let pts: Vec<(f64, f64)> = rows
        .iter()
        .filter(|m| m.cpu_seconds > 0.0 && metric.of(m) > 0.0)
        .map(|m| (m.cpu_seconds.log10(), metric.of(m).log10()))
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in &pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if let Some(n) = ref_noise.filter(|n| *n > 0.0) {
        y0 = y0.min(n.log10());
    }
    if pts.is_empty() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let (x0, x1, y0, y1) = (
        x0.floor(),
        x1.ceil().max(x0.floor() + 1.0),
        y0.floor(),
        y1.ceil().max(y0.floor() + 1.0),
    );
    let px = |x: f64| l + (x - x0) / (x1 - x0) * (w - l - r);
    let py = |y: f64| t + (y1 - y) / (y1 - y0) * (h - t - b);
    let mut s = format!("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n");
    for e in (x0 as i32)..=(x1 as i32) {
        let x = px(e as f64);
        let _ = writeln!(s, "<line x1=\"{x}\" y1=\"{t}\" x2=\"{x}\" y2=\"{}\" stroke=\"#ddd\"/><text x=\"{x}\" y=\"{}\" text-anchor=\"middle\">1e{e}</text>", h - b, h - b + 18.0);
    }
    for e in (y0 as i32)..=(y1 as i32) {
        let y = py(e as f64);
        let _ = writeln!(s, "<line x1=\"{l}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#ddd\"/><text x=\"{}\" y=\"{}\" text-anchor=\"end\">1e{e}</text>", w - r, l - 6.0, y + 4.0);
    }
    let _ = writeln!(s, "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">CPU seconds</text><text x=\"16\" y=\"{}\" transform=\"rotate(-90 16 {})\" text-anchor=\"middle\">{}</text>", (l + w - r) / 2.0, h - 10.0, h / 2.0, h / 2.0, metric.name());
    if let Some(n) = ref_noise.filter(|n| *n > 0.0) {
        let y = py(n.log10());
        let _ = writeln!(s, "<line x1=\"{l}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#999\" stroke-dasharray=\"4 3\"/><text x=\"{}\" y=\"{}\" fill=\"#666\">reference noise</text>", w - r, w - r + 6.0, y + 4.0);
    }
    let colours = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"];
    let mut names: Vec<&str> = rows.iter().map(|m| m.sampler.as_str()).collect();
    names.dedup();
    for (k, name) in names.iter().enumerate() {
        let c = colours[k % colours.len()];
        let line: Vec<String> = rows
            .iter()
            .filter(|m| m.sampler == *name && m.cpu_seconds > 0.0 && metric.of(m) > 0.0)
            .map(|m| {
                format!(
                    "{:.1},{:.1}",
                    px(m.cpu_seconds.log10()),
                    py(metric.of(m).log10())
                )
            })
            .collect();
        let _ = writeln!(
            s,
            "<polyline fill=\"none\" stroke=\"{c}\" stroke-width=\"2\" points=\"{}\"/>",
            line.join(" ")
        );
        for p in &line {
            let (x, y) = p.split_once(',').unwrap_or(("0", "0"));
            let _ = writeln!(s, "<circle cx=\"{x}\" cy=\"{y}\" r=\"3\" fill=\"{c}\"/>");
        }
        let ly = t + 20.0 * (k as f64 + 1.0);
        let _ = writeln!(s, "<line x1=\"{}\" y1=\"{ly}\" x2=\"{}\" y2=\"{ly}\" stroke=\"{c}\" stroke-width=\"2\"/><text x=\"{}\" y=\"{}\">{name}</text>", w - r + 8.0, w - r + 30.0, w - r + 36.0, ly + 4.0);
    }
    s.push_str("</svg>\n");
    s
}

/// The spheres-dof scene (320x240 in the file; 96x72 here), moved by `o` and scaled by `k`
/// about the origin, camera included.
fn spheres_text(o: f64, k: f64, lens: f64, focus: f64, spp: u32, seed: u64) -> String {
    let p = |x: f64, y: f64, z: f64| format!("[{}, {}, {}]", x * k + o, y * k + o, z * k + o);
    let mut t = format!(
        "[camera]\nlook_from = {}\nlook_at = {}\nvfov = 45\nlens_radius = {}\nfocus_distance = {}\n[image]\nwidth = 96\nheight = 72\nspp = {spp}\nseed = {seed}\n[render]\nmax_depth = 5\n[environment]\nradiance = [1, 1, 1]\n",
        p(0.0, 1.0, 0.0),
        p(0.0, 1.0, 5.0),
        lens * k,
        focus * k
    );
    let spheres = [
        ((0.0, -1000.0, 0.0), 1000.0, [0.5, 0.5, 0.5]),
        ((-1.2, 0.5, 2.5), 0.5, [0.8, 0.2, 0.2]),
        ((1.0, 0.3, 3.5), 0.3, [0.9, 0.9, 0.9]),
        ((0.0, 1.0, 5.0), 1.0, [0.2, 0.7, 0.2]),
        ((2.0, 0.75, 8.0), 0.75, [0.2, 0.3, 0.8]),
        ((-2.5, 1.0, 12.0), 1.0, [0.8, 0.7, 0.2]),
    ];
    for (i, (c, r, a)) in spheres.iter().enumerate() {
        t += &format!(
            "[materials.m{i}]\ntype = \"diffuse\"\nalbedo = [{}, {}, {}]\n[[shapes]]\ntype = \"sphere\"\ncenter = {}\nradius = {}\nmaterial = \"m{i}\"\n",
            a[0], a[1], a[2], p(c.0, c.1, c.2), r * k
        );
    }
    t
}

fn stress(a: StressArgs) -> Result<()> {
    let build = |text: String| -> Result<Scene> {
        Ok(rackfocus_scene::parse_scene(
            Path::new("stress.toml"),
            text.as_bytes(),
            &Overrides::default(),
            &|_| Err(std::io::Error::other("no files")),
            Path::new("."),
        )?)
    };
    let base = render_film(
        &build(spheres_text(0.0, 1.0, 0.1, 5.0, a.spp, 0))?,
        a.spp,
        a.threads,
    )?
    .0;
    let other = render_film(
        &build(spheres_text(0.0, 1.0, 0.1, 5.0, a.spp, 1))?,
        a.spp,
        a.threads,
    )?
    .0;
    let (pair, _, _) = errors(&base.rgb(), &other.rgb());
    let noise = pair / 2f64.sqrt();
    let mut md = format!("# Numerical stability: spheres-dof\n\n96x72, {} spp. The render's own noise (from two seeds): RMSE {noise:.6}. \"Growth\" is the RMSE against the untransformed render (same seed) relative to that noise.\n\n| case | invalid samples | saturated | RMSE vs untransformed | growth |\n|---|---|---|---|---|\n", a.spp);
    let mut total_invalid = 0;
    let mut cases: Vec<(String, String, bool)> = Vec::new();
    for f in [1e-3, 1.0, 1e3, 1e7] {
        cases.push((
            format!("focus distance {f:e}"),
            spheres_text(0.0, 1.0, 0.1, f, a.spp, 0),
            false,
        ));
    }
    for l in [0.0, 1.0, 10.0, 100.0] {
        cases.push((
            format!("lens radius {l} (scene ~20 units)"),
            spheres_text(0.0, 1.0, l, 5.0, a.spp, 0),
            false,
        ));
    }
    for o in [1e3, 1e5, 1e6, 1e7] {
        cases.push((
            format!("moved by {o:e}"),
            spheres_text(o, 1.0, 0.1, 5.0, a.spp, 0),
            true,
        ));
    }
    for k in [1e-4, 1e-2, 1e2, 1e4] {
        cases.push((
            format!("scaled by {k:e}"),
            spheres_text(0.0, k, 0.1, 5.0, a.spp, 0),
            true,
        ));
    }
    for (name, text, compare) in cases {
        let f = render_film(&build(text)?, a.spp, a.threads)?.0;
        total_invalid += f.invalid_samples();
        let (cmp, growth) = if compare {
            let (e, _, _) = errors(&f.rgb(), &base.rgb());
            (format!("{e:.3e}"), format!("{:.3}%", 100.0 * e / noise))
        } else {
            ("-".into(), "-".into())
        };
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {cmp} | {growth} |",
            f.invalid_samples(),
            f.saturated_samples()
        );
        eprintln!("{name}: invalid {}, {cmp}", f.invalid_samples());
    }
    let _ = writeln!(
        md,
        "\nInvalid (NaN or infinite) samples in all: {total_invalid}."
    );
    write_text(&a.output, &md)?;
    eprintln!("wrote {}", a.output.display());
    if total_invalid > 0 {
        bail!("{total_invalid} invalid samples");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(sampler: &str, spp: u32, cpu: f64, relmse: f64, mae: f64, mean: f64) -> Measured {
        Measured {
            sampler: sampler.into(),
            spp,
            threshold: 0.0,
            mean_spp: spp as f64,
            mean,
            seconds: cpu / 2.0,
            cpu_seconds: cpu,
            rmse: relmse.sqrt(),
            relmse,
            mae,
        }
    }

    #[test]
    fn adaptive_reaches_a_uniform_error_where_its_curve_crosses_it() {
        let mut rows = vec![
            row("sobol", 256, 10.0, 1e-4, 0.01, 1.0),
            row("sobol+adaptive", 1024, 2.0, 4e-4, 0.02, 0.9),
            row("sobol+adaptive", 1024, 8.0, 2.5e-5, 0.005, 1.1),
        ];
        // Half way along the log of the error: the CPU time and MAE half way along theirs.
        let r = reach(&rows, "sobol", 256, Metric::RelMse).unwrap();
        assert!(!r.bound);
        assert!((r.fraction - 0.4).abs() < 1e-12, "{}", r.fraction);
        assert!((r.mae - 0.01).abs() < 1e-12 && (r.mean - 1.0).abs() < 1e-12);
        // By RMSE the same point (the square root halves both logs).
        let r = reach(&rows, "sobol", 256, Metric::Rmse).unwrap();
        assert!((r.fraction - 0.4).abs() < 1e-12, "{}", r.fraction);
        // The cheapest adaptive render already below: its own figures, as a bound.
        rows[1].relmse = 5e-5;
        rows[2].relmse = 1e-5;
        let r = reach(&rows, "sobol", 256, Metric::RelMse).unwrap();
        assert!(r.bound && r.fraction == 0.2 && r.mae == 0.02);
        // Never reached, or no adaptive renders: nothing.
        rows[1].relmse = 3e-4;
        rows[2].relmse = 2e-4;
        assert!(reach(&rows, "sobol", 256, Metric::RelMse).is_none());
        assert!(reach(&rows[..1], "sobol", 256, Metric::RelMse).is_none());
    }
}
