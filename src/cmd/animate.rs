//! `rackfocus animate`: every frame of a scene's animation, here or on a farm, as
//! `DIR/frame_0001.exr` and so on with PNG previews, then a contact sheet and an animated
//! preview. A frame already in DIR whose settings hash (in its EXR metadata) matches is
//! skipped, so an interrupted animation resumes where it stopped. Each frame is the same
//! file `rackfocus render --frame K` writes.

use super::client::{self, block_on, interrupted};
use super::cluster::LocalFarm;
use super::image_args::{load_options, preview};
use super::submit::Interrupted;
use anyhow::{bail, Context, Result};
use rackfocus_bundle::SceneBundleExt;
use rackfocus_core::output::{read_exr_attribute, render_metadata, settings_hash, write_atomic};
use rackfocus_core::scene::Tonemap;
use rackfocus_core::{RenderOptions, Scene};
use rackfocus_proto::v1::{self, SceneBundle};
use rackfocus_scene::Overrides;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(clap::Args)]
pub struct AnimateArgs {
    /// Scene file with an `[animation]` section.
    scene: PathBuf,
    /// Folder for the frames (created if missing).
    #[arg(short, long, value_name = "DIR")]
    output: PathBuf,
    /// Retime the animation to N frames.
    #[arg(long, value_name = "N")]
    frames: Option<u32>,
    #[command(flatten)]
    pull: super::image_args::PullArgs,
    #[arg(long)]
    spp: Option<u32>,
    /// Adaptive sampling: a pixel stops once its relative standard error is below T.
    #[arg(long, value_name = "T", value_parser = super::image_args::parse_threshold)]
    noise_threshold: Option<f64>,
    /// Samples every pixel takes before adaptive sampling's first decision (default 32).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    min_spp: Option<u32>,
    /// Trace light at sampled wavelengths instead of as RGB (overrides `[render] spectral`).
    #[arg(long)]
    spectral: bool,
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    /// PNG preview exposure in stops.
    #[arg(long, allow_hyphen_values = true)]
    exposure: Option<f32>,
    #[arg(long, value_parser = ["clamp", "filmic"])]
    tonemap: Option<String>,
    /// The EXRs' lossless compression: none, rle, zips, zip or piz [default: zip].
    #[arg(long, value_name = "NAME", value_parser = super::image_args::EXR_COMPRESSIONS)]
    exr_compression: Option<String>,
    #[arg(long, value_parser = ["toml", "pbrt"])]
    format: Option<String>,
    #[arg(long)]
    strict: bool,
    /// Render threads when rendering here (default: one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Render on a local farm of N worker processes.
    #[arg(long, conflicts_with = "coordinator")]
    workers: Option<u32>,
    /// Render on this coordinator's farm.
    #[arg(long)]
    coordinator: Option<String>,
    /// Tile edge and samples per unit on a farm (defaults: the coordinator's).
    #[arg(long, default_value_t = 0)]
    tile: u32,
    #[arg(long, default_value_t = 0)]
    samples_per_unit: u32,
    /// Seconds to keep trying to reach the coordinator, at the start and whenever it goes
    /// away while the job runs.
    #[arg(long, default_value_t = 60.0)]
    connect_timeout: f64,
    #[command(flatten)]
    access: super::access::AccessArgs,
    /// Skip the contact sheet and the animated preview.
    #[arg(long)]
    no_preview: bool,
}

impl AnimateArgs {
    /// Whether the frames are rendered in this process (no farm named or started here).
    pub fn renders_here(&self) -> bool {
        self.workers.is_none() && self.coordinator.is_none()
    }
}

fn frame_path(dir: &Path, k: u32, ext: &str) -> PathBuf {
    dir.join(format!("frame_{k:04}.{ext}"))
}

pub fn run(a: AnimateArgs) -> Result<()> {
    let ov = Overrides {
        width: a.width,
        height: a.height,
        spp: a.spp,
        seed: a.seed,
        frames: a.frames,
        focus_pull: a.pull.focus_pull(),
        noise_threshold: a.noise_threshold,
        min_spp: a.min_spp,
        spectral: a.spectral.then_some(true),
    };
    let opts = load_options(a.format.as_deref(), a.strict);
    let (bundle, scene, warnings) = SceneBundle::collect(&a.scene, &ov, &opts)?;
    for w in &warnings {
        eprintln!("{w}");
    }
    if scene.frame_cameras.is_empty() {
        bail!(
            "{}: the scene has no [animation] section (render a still with `rackfocus render`)",
            a.scene.display()
        );
    }
    if a.exposure.is_some_and(|e| !e.is_finite()) {
        bail!("--exposure must be a finite number of stops");
    }
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("-o {}: cannot create the folder", a.output.display()))?;
    let (exposure, tonemap) = preview(a.exposure, a.tonemap.as_deref(), &scene);
    let frames = scene.settings.frames;
    let name = a.scene.display().to_string();
    // Resume: frames on disk with the same settings hash are done.
    let todo: Vec<u32> = (1..=frames)
        .filter(|&k| {
            let p = frame_path(&a.output, k, "exr");
            let done = read_exr_attribute(&p, "settings_hash")
                .is_some_and(|h| h == settings_hash(&scene, k))
                && frame_path(&a.output, k, "png").exists();
            !done
        })
        .collect();
    eprintln!(
        "{frames} frames, {} to render, {} already in {}",
        todo.len(),
        frames as usize - todo.len(),
        a.output.display()
    );
    if !todo.is_empty() {
        if a.renders_here() {
            local(&a, &scene, &name, &todo, exposure, tonemap)?;
        } else {
            farm(&a, &bundle, &ov, &todo, exposure)?;
        }
    }
    if !a.no_preview {
        let sheet = a.output.join("contact-sheet.png");
        contact_sheet(&a.output, frames, &sheet)?;
        let preview = animated_preview(&a.output, frames, scene.settings.fps)?;
        eprintln!(
            "contact sheet {}, preview {}",
            sheet.display(),
            preview.display()
        );
    }
    Ok(())
}

fn local(
    a: &AnimateArgs,
    scene: &Scene,
    name: &str,
    todo: &[u32],
    exposure: f32,
    tonemap: Tonemap,
) -> Result<()> {
    let pool = super::render::writer_pool(a.threads)?;
    let compression = super::image_args::exr_compression(a.exr_compression.as_deref());
    for &k in todo {
        let opts = RenderOptions {
            threads: a.threads,
            tile: 16,
            frame: k,
            s0: 0,
            s1: scene.settings.spp as u64,
        };
        let (frame, _) = super::render::render_frame(scene, &opts, None, false, false)?;
        let (exr, png) = (
            frame_path(&a.output, k, "exr"),
            frame_path(&a.output, k, "png"),
        );
        let meta = render_metadata(name, scene, k);
        pool.install(|| {
            super::render::write_outputs(
                frame,
                (exr.as_path(), &meta, compression),
                Some((png.as_path(), (exposure, tonemap))),
                None,
            )
        })?;
        eprintln!("frame {k} -> {}", exr.display());
    }
    Ok(())
}

/// One job for every frame still to do; frames are fetched as they complete.
fn farm(
    a: &AnimateArgs,
    bundle: &SceneBundle,
    ov: &Overrides,
    todo: &[u32],
    exposure: f32,
) -> Result<()> {
    let request = v1::SubmitRequest {
        scene_hash: String::new(),
        overrides: Some(rackfocus_bundle::overrides_to_wire(ov)),
        frames: todo.to_vec(),
        tile: a.tile,
        samples_per_unit: a.samples_per_unit,
        png: true,
        exposure: a.exposure.map(|_| exposure),
        tonemap: a.tonemap.clone().unwrap_or_default(),
        exr_compression: a.exr_compression.clone().unwrap_or_default(),
    };
    let sub = client::Submission {
        bundle: bundle.clone(),
        request,
        output: PathBuf::new(),
        png: None,
    };
    block_on(async move {
        // The farm named, or a local one.
        let local = match &a.workers {
            Some(n) if a.coordinator.is_none() => Some(
                LocalFarm::start(
                    (*n).max(1),
                    0,
                    Duration::from_secs(10),
                    rackfocus_coordinator::defaults::VERIFY_FRACTION,
                )
                .await?,
            ),
            _ => None,
        };
        let (url, access) = match (&a.coordinator, &local) {
            (Some(u), _) => (u.clone(), a.access.load()?),
            (None, Some(f)) => (f.url.clone(), f.access.clone()),
            (None, None) => unreachable!("farm() is called with a farm"),
        };
        let reach = client::Reach {
            url: url.clone(),
            patience: Duration::from_secs_f64(a.connect_timeout.clamp(0.0, 1e6)),
            access,
        };
        let result = async {
            let mut c = client::connect(&reach, reach.patience).await?;
            let job = client::submit(&mut c, &reach, &sub).await?;
            tokio::select! {
                r = follow(&mut c, &reach, job.job_id, &a.output) => r,
                _ = interrupted() => {
                    let _ = c.cancel(v1::CancelRequest { job_id: job.job_id }).await;
                    Err(Interrupted.into())
                }
            }
        }
        .await;
        if let Some(f) = local {
            f.stop().await;
        }
        result
    })?
}

/// Watches the job and writes each frame as soon as the coordinator has it; rides out a
/// coordinator restart (the job resumes from its durable state).
async fn follow(c: &mut client::Client, reach: &client::Reach, job: u64, dir: &Path) -> Result<()> {
    let mut watcher = client::Watcher::new(c.clone(), reach, job);
    let mut fetched = std::collections::BTreeSet::new();
    loop {
        let p = watcher.next().await?;
        for &k in &p.completed_frames {
            if !fetched.insert(k) {
                continue;
            }
            client::fetch_frame(c, reach, job, k, false, &frame_path(dir, k, "exr")).await?;
            client::fetch_frame(c, reach, job, k, true, &frame_path(dir, k, "png")).await?;
            eprintln!("frame {k} -> {}", frame_path(dir, k, "exr").display());
        }
        if client::ended(&p) {
            return client::outcome(&p);
        }
    }
}

/// Every frame's preview, scaled down, in a grid of up to 8 columns.
fn contact_sheet(dir: &Path, frames: u32, out: &Path) -> Result<()> {
    let thumbs: Vec<image::RgbImage> = (1..=frames)
        .map(|k| {
            let p = frame_path(dir, k, "png");
            let img = image::open(&p).with_context(|| format!("reading {}", p.display()))?;
            let w = img.width().min(240);
            let h = (img.height() as u64 * w as u64 / img.width().max(1) as u64).max(1) as u32;
            Ok(image::imageops::resize(
                &img.to_rgb8(),
                w,
                h,
                image::imageops::FilterType::Triangle,
            ))
        })
        .collect::<Result<_>>()?;
    let (tw, th) = (thumbs[0].width(), thumbs[0].height());
    let cols = frames.min(8);
    let rows = frames.div_ceil(cols);
    let mut sheet = image::RgbImage::from_pixel(
        cols * (tw + 4) + 4,
        rows * (th + 4) + 4,
        image::Rgb([24, 24, 24]),
    );
    for (i, t) in thumbs.iter().enumerate() {
        let (c, r) = (i as u32 % cols, i as u32 / cols);
        image::imageops::replace(
            &mut sheet,
            t,
            (4 + c * (tw + 4)) as i64,
            (4 + r * (th + 4)) as i64,
        );
    }
    write_atomic(out, |tmp| sheet.save(tmp).map_err(|e| e.to_string()))?;
    Ok(())
}

/// MP4 through ffmpeg when it is installed, else an animated GIF written here.
fn animated_preview(dir: &Path, frames: u32, fps: f64) -> Result<PathBuf> {
    let have_ffmpeg = std::process::Command::new("ffmpeg")
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success());
    if have_ffmpeg {
        let out = dir.join("preview.mp4");
        let tmp = dir.join(".preview.tmp.mp4");
        let o = std::process::Command::new("ffmpeg")
            .args([
                "-y",
                "-loglevel",
                "error",
                "-framerate",
                &fps.to_string(),
                "-i",
            ])
            .arg(dir.join("frame_%04d.png"))
            .args([
                "-vf",
                "pad=ceil(iw/2)*2:ceil(ih/2)*2",
                "-pix_fmt",
                "yuv420p",
            ])
            .arg(&tmp)
            .output()
            .context("running ffmpeg")?;
        if !o.status.success() {
            let _ = std::fs::remove_file(&tmp);
            bail!(
                "ffmpeg failed: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            );
        }
        std::fs::rename(&tmp, &out)?;
        return Ok(out);
    }
    let out = dir.join("preview.gif");
    let delay = image::Delay::from_numer_denom_ms((1000.0 / fps).round() as u32, 1);
    write_atomic(&out, |tmp| {
        let f = std::fs::File::create(tmp).map_err(|e| e.to_string())?;
        let mut enc = image::codecs::gif::GifEncoder::new(std::io::BufWriter::new(f));
        enc.set_repeat(image::codecs::gif::Repeat::Infinite)
            .map_err(|e| e.to_string())?;
        for k in 1..=frames {
            let img = image::open(frame_path(dir, k, "png")).map_err(|e| e.to_string())?;
            enc.encode_frame(image::Frame::from_parts(img.to_rgba8(), 0, 0, delay))
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    })?;
    Ok(out)
}
