//! The client side of the farm, shared by `submit`, `cluster` and `status`: reaching the
//! coordinator with backoff, uploading a scene bundle, submitting, watching progress and
//! fetching finished frames.

use anyhow::{anyhow, bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rackfocus_core::output::write_atomic;
use rackfocus_proto::v1::render_farm_client::RenderFarmClient;
use rackfocus_proto::v1::{self, fetch_frame_request::Kind, SceneBundle};
use rackfocus_proto::{chunks, Assembler, SceneBundleExt, MAX_MESSAGE_BYTES};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use tonic::transport::{Channel, Endpoint};

pub type Client = RenderFarmClient<Channel>;

/// Connects, retrying with backoff for up to `patience`.
pub async fn connect(url: &str, patience: Duration) -> Result<Client> {
    let endpoint = Endpoint::from_shared(url.to_string())
        .map_err(|e| {
            anyhow!("--coordinator {url}: not an address ({e}); expected http://HOST:PORT")
        })?
        .connect_timeout(Duration::from_secs(3))
        .tcp_nodelay(true);
    let start = Instant::now();
    let mut wait = Duration::from_millis(100);
    loop {
        match endpoint.connect().await {
            Ok(ch) => {
                return Ok(RenderFarmClient::new(ch)
                    .max_decoding_message_size(MAX_MESSAGE_BYTES)
                    .max_encoding_message_size(MAX_MESSAGE_BYTES))
            }
            Err(e) => {
                let why = rackfocus_proto::error_chain(&e);
                if start.elapsed() + wait > patience {
                    bail!(
                        "cannot reach the coordinator at {url}: {why} (gave up after {:.0} s)",
                        start.elapsed().as_secs_f64()
                    );
                }
                eprintln!(
                    "rackfocus: cannot reach the coordinator at {url}: {why}; retrying in {:.1} s",
                    wait.as_secs_f64()
                );
                tokio::time::sleep(wait).await;
                wait = (wait * 2).min(Duration::from_secs(5));
            }
        }
    }
}

/// A coordinator's refusal, as a user reads it.
pub fn status_error(what: &str, s: tonic::Status) -> anyhow::Error {
    anyhow!("{what}: {}", s.message())
}

/// What `submit` and `cluster` send, with the local checks done.
pub struct Submission {
    pub bundle: SceneBundle,
    pub request: v1::SubmitRequest,
    pub output: PathBuf,
    pub png: Option<PathBuf>,
}

/// Uploads the bundle and submits the job; returns the coordinator's answer.
pub async fn submit(client: &mut Client, s: &Submission) -> Result<v1::SubmitResponse> {
    let bytes = s.bundle.encode();
    let up = client
        .upload_scene(tokio_stream::iter(chunks(&bytes)))
        .await
        .map_err(|e| status_error("uploading the scene", e))?
        .into_inner();
    let mut req = s.request.clone();
    req.scene_hash = up.scene_hash;
    let r = client
        .submit(req)
        .await
        .map_err(|e| status_error("the coordinator refused the job", e))?
        .into_inner();
    for w in &r.warnings {
        eprintln!("{w}");
    }
    Ok(r)
}

/// Follows a job to its end with a progress bar; returns its final progress.
pub async fn watch(client: &mut Client, job: u64, quiet: bool) -> Result<v1::JobProgress> {
    let mut stream = client
        .watch(v1::WatchRequest { job_id: job })
        .await
        .map_err(|e| status_error("watching the job", e))?
        .into_inner();
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {percent:>3}% {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut last = None;
    while let Some(p) = stream
        .message()
        .await
        .map_err(|e| status_error("watching the job", e))?
    {
        bar.set_length(p.samples_total.max(1));
        bar.set_position(p.samples_done);
        bar.set_message(format!(
            "{}/{} units, {:.2} Msamples/s, {} workers, frames {}/{}, ETA {:.0} s",
            p.units_done,
            p.units_total,
            p.samples_per_second / 1e6,
            p.workers,
            p.frames_done,
            p.frames_total,
            p.eta_seconds
        ));
        let end = matches!(
            v1::JobState::try_from(p.state),
            Ok(v1::JobState::Done | v1::JobState::Failed | v1::JobState::Cancelled)
        );
        last = Some(p);
        if end {
            break;
        }
    }
    bar.finish_and_clear();
    let p = last.ok_or_else(|| anyhow!("the coordinator closed the progress stream"))?;
    match v1::JobState::try_from(p.state) {
        Ok(v1::JobState::Done) => Ok(p),
        Ok(v1::JobState::Failed) => bail!("job {job} failed: {}", p.error),
        Ok(v1::JobState::Cancelled) => bail!("job {job} was cancelled"),
        _ => bail!(
            "the coordinator stopped before job {job} finished ({}/{} units done)",
            p.units_done,
            p.units_total
        ),
    }
}

/// Fetches a finished frame and writes it atomically to `path`.
pub async fn fetch_frame(
    client: &mut Client,
    job: u64,
    frame: u32,
    png: bool,
    path: &Path,
) -> Result<()> {
    let kind = if png { Kind::Png } else { Kind::Exr };
    let mut stream = client
        .fetch_frame(v1::FetchFrameRequest {
            job_id: job,
            frame,
            kind: kind as i32,
        })
        .await
        .map_err(|e| status_error("fetching the frame", e))?
        .into_inner();
    let mut asm = Assembler::new(format!("frame {frame}"), u64::MAX);
    while let Some(c) = stream
        .message()
        .await
        .map_err(|e| status_error("fetching the frame", e))?
    {
        asm.push(&c)?;
    }
    let bytes = asm.finish()?;
    write_atomic(path, |tmp| {
        std::fs::write(tmp, &bytes).map_err(|e| e.to_string())
    })
    .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Runs a future on a fresh runtime (the commands are synchronous at the top).
pub fn block_on<F: std::future::Future>(f: F) -> Result<F::Output> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    Ok(rt.block_on(f))
}

/// Resolves on SIGINT or SIGTERM.
pub async fn interrupted() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Logging for the long-running commands: `RACKFOCUS_LOG` (e.g. `debug`), else `level`.
pub fn init_logging(level: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("RACKFOCUS_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .try_init();
}
