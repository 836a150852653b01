//! `rackfocus submit`: send a scene to a coordinator, follow the job, write the frame here.

use super::client::{self, block_on, interrupted, Client, Submission};
use super::image_args::ImageArgs;
use anyhow::{bail, Result};
use rackfocus_bundle::SceneBundleExt;
use rackfocus_proto::v1::{self, SceneBundle};
use rackfocus_proto::MAX_TILE;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How a job is split, on `submit` and `cluster`.
#[derive(clap::Args, Clone, Debug)]
pub struct SplitArgs {
    /// Tile edge in pixels (default: the coordinator's, 32). Does not change the image.
    #[arg(long, default_value_t = 0)]
    pub tile: u32,
    /// Samples per pixel per unit (default: the coordinator's, 64). Does not change the
    /// image.
    #[arg(long, default_value_t = 0)]
    pub samples_per_unit: u32,
    /// Print a JSON summary on stdout when done.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct SubmitArgs {
    /// Scene file (TOML, or pbrt-v4 by its `.pbrt` extension).
    scene: PathBuf,
    #[command(flatten)]
    image: ImageArgs,
    #[command(flatten)]
    split: SplitArgs,
    /// The coordinator's URL.
    #[arg(
        long,
        env = "RACKFOCUS_COORDINATOR",
        default_value = "http://127.0.0.1:7878"
    )]
    coordinator: String,
    /// Print the job id and return at once; the frames stay on the coordinator.
    #[arg(long)]
    detach: bool,
    /// Seconds to keep trying to reach the coordinator, at the start and whenever it goes
    /// away while the job runs (a restarted coordinator resumes the job).
    #[arg(long, default_value_t = 60.0)]
    connect_timeout: f64,
    #[command(flatten)]
    access: super::access::AccessArgs,
}

/// Ctrl-C or SIGTERM ended the command (exit code 130).
#[derive(Debug, thiserror::Error)]
#[error("interrupted")]
pub struct Interrupted;

/// Loads the scene here (so a scene that does not load is refused before anything is
/// sent) and prepares the job.
pub fn prepare(
    scene: &std::path::Path,
    image: &ImageArgs,
    split: &SplitArgs,
) -> Result<Submission> {
    if split.tile > MAX_TILE {
        bail!(
            "--tile: {} pixels is more than the limit of {MAX_TILE}",
            split.tile
        );
    }
    let (bundle, loaded, warnings) =
        SceneBundle::collect(scene, &image.overrides(), &image.load_options())?;
    for w in &warnings {
        eprintln!("{w}");
    }
    let (output, png) = image.outputs(scene, &loaded)?;
    let request = v1::SubmitRequest {
        scene_hash: String::new(),
        overrides: Some(rackfocus_bundle::overrides_to_wire(&image.overrides())),
        frames: vec![image.frame],
        tile: split.tile,
        samples_per_unit: split.samples_per_unit,
        png: png.is_some(),
        exposure: image.exposure,
        tonemap: image.tonemap.clone().unwrap_or_default(),
        exr_compression: image.exr_compression.clone().unwrap_or_default(),
    };
    Ok(Submission {
        bundle,
        request,
        output,
        png,
    })
}

/// Submits and, unless detached, follows the job and writes its frame. Ctrl-C cancels
/// the job.
pub async fn drive(
    client: &mut Client,
    reach: &client::Reach,
    s: &Submission,
    split: &SplitArgs,
    detach: bool,
    extra: serde_json::Value,
) -> Result<()> {
    let t0 = Instant::now();
    let job = client::submit(client, reach, s).await?;
    if detach {
        println!("{}", job.job_id);
        return Ok(());
    }
    let progress = tokio::select! {
        p = client::watch(client, reach, job.job_id, split.json) => p?,
        _ = interrupted() => {
            let _ = client.cancel(v1::CancelRequest { job_id: job.job_id }).await;
            return Err(Interrupted.into());
        }
    };
    let frame = s.request.frames[0];
    client::fetch_frame(client, reach, job.job_id, frame, false, &s.output).await?;
    if let Some(p) = &s.png {
        client::fetch_frame(client, reach, job.job_id, frame, true, p).await?;
    }
    let seconds = t0.elapsed().as_secs_f64();
    if split.json {
        let mut v = serde_json::json!({
            "job": job.job_id,
            "output": s.output.display().to_string(),
            "units": job.units,
            "seconds": seconds,
            "samples": progress.samples_done,
            "samples_per_second": progress.samples_done as f64 / seconds.max(1e-9),
            "reproducible": progress.reproducible,
        });
        if let (Some(m), Some(e)) = (v.as_object_mut(), extra.as_object()) {
            m.extend(e.clone());
        }
        println!("{v}");
    } else {
        eprintln!(
            "job {}: {} units, {:.2} s ({:.2} Msamples/s){} -> {}",
            job.job_id,
            job.units,
            seconds,
            progress.samples_done as f64 / seconds.max(1e-9) / 1e6,
            if progress.reproducible {
                ""
            } else {
                ", NOT reproducible (workers of another build took part)"
            },
            s.output.display()
        );
    }
    Ok(())
}

pub fn run(a: SubmitArgs) -> Result<()> {
    let s = prepare(&a.scene, &a.image, &a.split)?;
    let reach = client::Reach {
        url: a.coordinator.clone(),
        patience: Duration::from_secs_f64(a.connect_timeout.clamp(0.0, 1e6)),
        access: a.access.load()?,
    };
    block_on(async move {
        let mut c = client::connect(&reach, reach.patience).await?;
        drive(
            &mut c,
            &reach,
            &s,
            &a.split,
            a.detach,
            serde_json::json!({}),
        )
        .await
    })?
}
