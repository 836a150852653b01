//! `rackfocus bench`'s subcommands, and `bench error`: run time against error. It renders a
//! scene at several budgets (samples per pixel or seconds) with each sampler, measures wall
//! and CPU time and the error against a reference, and hands the rows to `bench_report`,
//! which writes `results.csv`, `error-vs-time.svg` (RMSE), `relmse-vs-time.svg` (relative
//! MSE, the error adaptive sampling's threshold targets) and `README.md`.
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
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Subcommand)]
pub enum BenchCommand {
    /// Run time against error (RMSE, relative MSE, mean absolute error) at several budgets.
    Error(ErrorArgs),
    /// Numerical stability: spheres-dof under extreme focus and aperture, moved far from
    /// the origin and scaled; writes a Markdown table.
    Stress(super::bench_stress::StressArgs),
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
pub struct ErrorArgs {
    pub(super) scene: PathBuf,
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
    pub(super) output: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub(super) threads: usize,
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
        BenchCommand::Stress(a) => super::bench_stress::run(a),
        BenchCommand::Cluster(a) => super::bench_cluster::run(a),
        BenchCommand::Animate(a) => super::bench_animate::run(a),
        BenchCommand::Speed(a) => super::bench_speed::run(a),
        BenchCommand::Soak(a) => super::bench_soak::run(a),
    }
}

pub(super) struct Measured {
    /// The sampler, with "+adaptive" for adaptive renders (one line each in the plot).
    pub(super) sampler: String,
    /// Uniform: the samples per pixel; adaptive: the most a pixel may take.
    pub(super) spp: u32,
    pub(super) threshold: f64,
    pub(super) mean_spp: f64,
    /// Mean of all channels of all pixels (bias shows as a shift).
    pub(super) mean: f64,
    pub(super) seconds: f64,
    pub(super) cpu_seconds: f64,
    pub(super) rmse: f64,
    pub(super) relmse: f64,
    pub(super) mae: f64,
}

pub(super) fn render_film(scene: &Scene, spp: u32, threads: usize) -> Result<(Film, f64, f64)> {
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
pub(super) fn errors(img: &[f32], reference: &[f32]) -> (f64, f64, f64) {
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
    super::bench_report::write_report(&a, &scene, &samplers, &rows, reference)?;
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

pub(super) fn write_text(p: &Path, text: &str) -> Result<()> {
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
