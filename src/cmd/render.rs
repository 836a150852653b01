//! `rackfocus render`: one process, all cores, one frame.

use super::image_args::ImageArgs;
use super::resources::{cpu_seconds, peak_rss_bytes};
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rackfocus_core::output::{
    preview_rgb8, render_metadata, write_exr_as, write_exr_means, write_png, write_png_rgb8,
    ExrCompression, Metadata,
};
use rackfocus_core::scene::Tonemap;
use rackfocus_core::{render, render_bands, Film, FrameMeans, RenderOptions, Scene};
use rackfocus_scene::load_scene_with;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct RenderArgs {
    /// Scene file (TOML, or pbrt-v4 by its `.pbrt` extension).
    scene: PathBuf,
    #[command(flatten)]
    image: ImageArgs,
    /// Render threads (default: one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Tile edge in pixels (does not change the image).
    #[arg(long, default_value_t = 16)]
    tile: u32,
    /// Print a JSON summary on stdout when done.
    #[arg(long)]
    json: bool,
    /// Also write the samples each pixel took as a heat-map PNG (most useful with
    /// --noise-threshold: one colour step per doubling from --min-spp to --spp).
    #[arg(long, value_name = "FILE.png")]
    png_spp: Option<PathBuf>,
    /// Trace one sample and print its address and value: `X,Y,SAMPLE` (as pbrt-v4's
    /// --debugstart), then exit without writing images.
    #[arg(long, value_name = "X,Y,SAMPLE")]
    debug_sample: Option<String>,
}

pub fn run(a: RenderArgs) -> Result<()> {
    if a.image.frame == 0 {
        bail!("--frame counts from 1");
    }
    if a.tile == 0 {
        bail!("--tile must be at least 1 pixel");
    }
    let (ov, opts) = (a.image.overrides(), a.image.load_options());
    let (scene, warnings) = load_scene_with(&a.scene, &ov, &opts)?;
    for w in &warnings {
        eprintln!("{w}");
    }
    if let Some(spec) = &a.debug_sample {
        return debug_sample(&scene, a.image.frame, spec);
    }
    let (output, png) = a.image.outputs(&a.scene, &scene)?;
    if let Some(p) = &a.png_spp {
        super::image_args::check_ext(p, "png", "--png-spp")?;
        super::image_args::check_dir(p, "--png-spp")?;
    }
    let set = &scene.settings;
    let total = set.width as u64 * set.height as u64 * set.spp as u64;
    let opts = RenderOptions {
        threads: a.threads,
        tile: a.tile,
        frame: a.image.frame,
        s0: 0,
        s1: set.spp as u64,
    };
    let progress = Arc::new(AtomicU64::new(0));
    // The watcher redraws the bar every 100 ms and stops as soon as the render ends (the
    // sender is dropped), not at its next tick: a short render does not wait for it.
    let (done, ticks) = std::sync::mpsc::channel::<()>();
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {percent:>3}% {msg} ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let watcher = {
        let (progress, bar) = (progress.clone(), bar.clone());
        std::thread::spawn(move || {
            let start = Instant::now();
            while let Err(RecvTimeoutError::Timeout) =
                ticks.recv_timeout(Duration::from_millis(100))
            {
                let n = progress.load(Ordering::Relaxed);
                bar.set_position(n);
                let rate = n as f64 / start.elapsed().as_secs_f64().max(1e-9);
                bar.set_message(format!("{:.2} Msamples/s", rate / 1e6));
            }
        })
    };
    let cpu0 = cpu_seconds();
    let t0 = Instant::now();
    let result = render_frame(&scene, &opts, Some(&progress), a.png_spp.is_some(), a.json);
    let seconds = t0.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    drop(done);
    let _ = watcher.join();
    bar.finish_and_clear();
    let (frame, stats) = result?;
    let (invalid, saturated, pixels) = frame.counts();
    // Hashing a whole film's sums is work only --json asks for.
    let digest = a.json.then(|| frame.digest());

    let meta = render_metadata(&a.scene.display().to_string(), &scene, a.image.frame);
    let compression = super::image_args::exr_compression(a.image.exr_compression.as_deref());
    let preview = png.as_ref().map(|p| (p.as_path(), a.image.preview(&scene)));
    let pool = writer_pool(a.threads)?;
    let min_spp = set.adaptive.map_or(set.spp, |ad| ad.min_spp) as u64;
    let sample_map = a.png_spp.as_deref().map(|p| (p, min_spp, set.spp as u64));
    let exr = (output.as_path(), &meta, compression);
    pool.install(|| write_outputs(frame, exr, preview, sample_map))?;
    if a.json {
        let v = serde_json::json!({
            "scene": a.scene.display().to_string(),
            "output": output.display().to_string(),
            "seconds": seconds,
            "cpu_seconds": cpu,
            "spp": set.spp,
            "mean_spp": stats.samples as f64 / pixels.max(1) as f64,
            "noise_threshold": set.adaptive.map_or(0.0, |ad| ad.threshold),
            "width": set.width,
            "height": set.height,
            "threads": if a.threads == 0 { rayon::current_num_threads() } else { a.threads },
            "samples": stats.samples,
            "rays": stats.rays,
            "samples_per_second": stats.samples as f64 / seconds,
            "samples_per_cpu_second": stats.samples as f64 / cpu.max(1e-9),
            "rays_per_second": stats.rays as f64 / seconds,
            "invalid_samples": invalid,
            "saturated_samples": saturated,
            "peak_rss_bytes": peak_rss_bytes(),
            "scene_hash": scene.hash_hex(),
            "image_digest": digest.unwrap_or_default().iter().map(|b| format!("{b:02x}")).collect::<String>(),
        });
        println!("{v}");
    } else {
        eprintln!(
            "rendered {}x{} at {} spp in {:.2} s ({:.2} Msamples/s) -> {}",
            set.width,
            set.height,
            set.spp,
            seconds,
            stats.samples as f64 / seconds / 1e6,
            output.display()
        );
        if invalid > 0 {
            eprintln!("warning: {invalid} samples were NaN or infinite and counted as black");
        }
    }
    Ok(())
}

/// The threads an EXR is compressed on: as many as the frame was rendered on.
pub(super) fn writer_pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("starting the threads that write the EXR")
}

/// Writes the EXR (path, metadata, compression), the PNG preview (path, exposure and tone
/// map) and the sample map (path, least and most samples a pixel takes) a render asked for.
pub(super) fn write_outputs(
    frame: Frame,
    (output, meta, compression): (&Path, &Metadata, ExrCompression),
    preview: Option<(&Path, (f32, Tonemap))>,
    sample_map: Option<(&Path, u64, u64)>,
) -> Result<()> {
    match frame {
        Frame::Whole(film) => {
            write_exr_as(output, &film, meta, compression).context("writing the EXR")?;
            if let Some((p, (exposure, tonemap))) = preview {
                write_png(p, &film, exposure, tonemap).context("writing the PNG")?;
            }
            if let Some((p, min, max)) = sample_map {
                let map = rackfocus_core::output::sample_map_rgb8(&film, min, max);
                write_png_rgb8(p, film.width, film.height, &map)
                    .context("writing the sample map")?;
            }
        }
        Frame::Means(means) => {
            let (w, h) = (means.width, means.height);
            let bytes = preview.map(|(p, (e, t))| (p, preview_rgb8(&means, e, t)));
            write_exr_means(output, means, meta, compression).context("writing the EXR")?;
            if let Some((p, bytes)) = bytes {
                write_png_rgb8(p, w, h, &bytes).context("writing the PNG")?;
            }
        }
    }
    Ok(())
}

/// A rendered frame: the whole film where something needs its sums (adaptive sampling's
/// error channel, the auxiliary outputs, the sample map), else only its means, put together
/// band by band so the sums of the whole frame (96 bytes a pixel) are never held at once.
pub(super) enum Frame {
    Whole(Film),
    Means(FrameMeans),
}

impl Frame {
    /// The frame's invalid and saturated samples, and its pixels.
    fn counts(&self) -> (u64, u64, usize) {
        match self {
            Frame::Whole(f) => (f.invalid_samples(), f.saturated_samples(), f.pixels.len()),
            Frame::Means(m) => (m.invalid_samples(), m.saturated_samples(), m.spp.len()),
        }
    }

    /// The digest of the frame's sums (`Film::digest`, however the frame was kept); for a
    /// frame that [`render_frame`] was asked to digest.
    fn digest(&self) -> [u8; 32] {
        match self {
            Frame::Whole(f) => f.digest(),
            Frame::Means(m) => m.digest(),
        }
    }
}

pub(super) fn render_frame(
    scene: &Scene,
    opts: &RenderOptions,
    progress: Option<&AtomicU64>,
    sample_map: bool,
    digest: bool,
) -> Result<(Frame, rackfocus_core::RenderStats)> {
    let set = &scene.settings;
    if set.adaptive.is_some() || set.aovs.any() || sample_map {
        let (film, stats) = render(scene, opts, progress, None)?;
        return Ok((Frame::Whole(film), stats));
    }
    let (cx, cy, cw, ch) = set.crop.unwrap_or((0, 0, set.width, set.height));
    let mut means = if digest {
        FrameMeans::new(cx, cy, cw, ch)
    } else {
        FrameMeans::without_digest(cx, cy, cw, ch)
    };
    let stats = render_bands(scene, opts, progress, None, &mut |band| {
        means.add_band(&band)
    })?;
    Ok((Frame::Means(means), stats))
}

fn debug_sample(scene: &rackfocus_core::Scene, frame: u32, spec: &str) -> Result<()> {
    let parts: Vec<&str> = spec.split(',').collect();
    let parse = |s: &str| s.trim().parse::<u64>().ok();
    let (Some(x), Some(y), Some(s)) = (
        parts.first().and_then(|v| parse(v)),
        parts.get(1).and_then(|v| parse(v)),
        parts.get(2).and_then(|v| parse(v)),
    ) else {
        bail!("--debug-sample {spec}: expected X,Y,SAMPLE (three non-negative integers)");
    };
    let set = &scene.settings;
    if x >= set.width as u64 || y >= set.height as u64 {
        bail!(
            "--debug-sample {spec}: pixel outside the {}x{} image",
            set.width,
            set.height
        );
    }
    let (v, st) = rackfocus_core::integrator::trace_sample(scene, frame, x as u32, y as u32, s);
    println!(
        "{}",
        serde_json::json!({
            "frame": frame, "x": x, "y": y, "sample": s,
            "radiance": [v.radiance.x, v.radiance.y, v.radiance.z],
            "depth": v.depth, "rays": st.rays,
            "valid": v.radiance.is_finite(),
        })
    );
    Ok(())
}
