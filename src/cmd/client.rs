//! The client side of the farm, shared by `submit`, `cluster` and `status`: reaching the
//! coordinator with backoff, uploading a scene bundle, submitting, watching progress and
//! fetching finished frames.

use anyhow::{anyhow, bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rackfocus_bundle::SceneBundleExt;
use rackfocus_core::output::write_atomic;
use rackfocus_proto::access::{self, ClientAccess, FarmClient};
use rackfocus_proto::v1::{self, fetch_frame_request::Kind, SceneBundle};
use rackfocus_proto::{chunks, Assembler};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub type Client = FarmClient;

/// Connects, retrying with backoff for up to `patience`. A TLS verdict (a certificate the
/// CA did not sign, a client certificate the coordinator requires) is not retried.
pub async fn connect(reach: &Reach, patience: Duration) -> Result<Client> {
    let url = &reach.url;
    let endpoint = reach
        .access
        .endpoint(url)
        .map_err(|e| anyhow!("--coordinator: {e}"))?;
    let start = Instant::now();
    let mut wait = Duration::from_millis(100);
    loop {
        match endpoint.connect().await {
            Ok(ch) => return Ok(reach.access.client(ch)),
            Err(e) => {
                let chain = rackfocus_proto::error_chain(&e);
                let why = access::explain_connect_error(url, &chain, reach.access.ca_pem.is_some());
                if access::is_tls_verdict(&chain) {
                    bail!("cannot connect to the coordinator at {url}: {why}");
                }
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
    anyhow!("{what}: {}", explain_status(&s))
}

/// A failed call's error, as [`status_error`]; a failure the transport may have caused
/// (a cancelled or reset stream, whatever its wording) at an `http://` URL is first told
/// apart from a TLS coordinator, which answers plaintext with a TLS alert.
pub async fn call_error(reach: &Reach, what: &str, s: tonic::Status) -> anyhow::Error {
    use tonic::Code::*;
    let transport = matches!(
        s.code(),
        Unknown | Unavailable | Cancelled | Internal | DeadlineExceeded | Aborted
    );
    if transport && access::speaks_tls(&reach.url).await {
        return anyhow!("{what}: {}: {}", reach.url, access::PLAINTEXT_TO_TLS);
    }
    status_error(what, s)
}

/// A refusal's message, with what a transport failure may mean (a TLS coordinator
/// reached over http://, say).
pub fn explain_status(s: &tonic::Status) -> String {
    if s.code() == tonic::Code::Unknown || s.code() == tonic::Code::Unavailable {
        return access::explain_connect_error("", &access::status_chain(s), false);
    }
    s.message().to_string()
}

/// What `submit` and `cluster` send, with the local checks done.
pub struct Submission {
    pub bundle: SceneBundle,
    pub request: v1::SubmitRequest,
    pub output: PathBuf,
    pub png: Option<PathBuf>,
}

/// Uploads the bundle and submits the job; returns the coordinator's answer.
pub async fn submit(
    client: &mut Client,
    reach: &Reach,
    s: &Submission,
) -> Result<v1::SubmitResponse> {
    let bytes = s.bundle.encode();
    let up = match client
        .upload_scene(tokio_stream::iter(chunks(&bytes)))
        .await
    {
        Ok(r) => r.into_inner(),
        Err(e) => return Err(call_error(reach, "uploading the scene", e).await),
    };
    let mut req = s.request.clone();
    req.scene_hash = up.scene_hash;
    let r = match client.submit(req).await {
        Ok(r) => r.into_inner(),
        Err(e) => return Err(call_error(reach, "the coordinator refused the job", e).await),
    };
    for w in &r.warnings {
        eprintln!("{w}");
    }
    Ok(r)
}

/// Where the coordinator is, and how long to keep trying when it is away.
#[derive(Clone, Debug)]
pub struct Reach {
    pub url: String,
    pub patience: Duration,
    /// The token and TLS files it is reached with.
    pub access: ClientAccess,
}

/// Whether a failed call is worth trying again: the coordinator is away or restarting
/// (not: it answered that the request is wrong).
pub fn transient(s: &tonic::Status) -> bool {
    use tonic::Code::*;
    !matches!(
        s.code(),
        NotFound
            | InvalidArgument
            | PermissionDenied
            | Unauthenticated
            | FailedPrecondition
            | ResourceExhausted
            | Unimplemented
            | AlreadyExists
            | OutOfRange
    )
}

/// Rides out a coordinator that is away: waits with backoff and reconnects, for at most
/// `Reach::patience` since it was last heard from.
struct Outage<'a> {
    reach: &'a Reach,
    since: Option<Instant>,
    wait: Duration,
}

/// `why`, with a hint where a TLS connection made without a client certificate dropped.
/// Under TLS 1.3 a coordinator that requires client certificates (--client-ca) refuses the
/// caller after the handshake; its alert can be lost to a write that races it, and the
/// caller then sees only a broken pipe or a cancelled stream.
fn client_cert_hint(reach: &Reach, why: &str) -> String {
    let lower = why.to_ascii_lowercase();
    let dropped = ["broken pipe", "connection reset", "operation was canceled"]
        .iter()
        .any(|s| lower.contains(s));
    if reach.url.starts_with("https://") && reach.access.identity.is_none() && dropped {
        format!(
            "{why}; if the coordinator requires client certificates (--client-ca), give \
             --tls-cert and --tls-key"
        )
    } else {
        why.to_string()
    }
}

impl<'a> Outage<'a> {
    fn new(reach: &'a Reach) -> Self {
        Outage {
            reach,
            since: None,
            wait: Duration::from_millis(100),
        }
    }
    fn heard(&mut self) {
        if self.since.take().is_some() {
            eprintln!("rackfocus: the coordinator at {} is back", self.reach.url);
        }
        self.wait = Duration::from_millis(100);
    }
    /// Waits, then replaces `client` with a fresh connection if one can be had; an error
    /// once the coordinator has been away for longer than the patience.
    async fn lost(&mut self, client: &mut Client, why: &str) -> Result<()> {
        let why = &client_cert_hint(self.reach, why);
        if access::is_tls_verdict(why) {
            bail!(
                "the coordinator at {} refused the connection: {why}",
                self.reach.url
            );
        }
        if self.since.is_none() && access::speaks_tls(&self.reach.url).await {
            bail!("{}: {}", self.reach.url, access::PLAINTEXT_TO_TLS);
        }
        let since = *self.since.get_or_insert_with(|| {
            eprintln!(
                "rackfocus: lost the coordinator at {} ({why}); reconnecting for up to {:.0} s",
                self.reach.url,
                self.reach.patience.as_secs_f64()
            );
            Instant::now()
        });
        if since.elapsed() >= self.reach.patience {
            bail!(
                "the coordinator at {} has been unreachable for {:.0} s ({why})",
                self.reach.url,
                since.elapsed().as_secs_f64()
            );
        }
        tokio::time::sleep(self.wait).await;
        self.wait = (self.wait * 2).min(Duration::from_secs(2));
        if let Ok(c) = connect(self.reach, Duration::ZERO).await {
            *client = c;
        }
        Ok(())
    }
}

/// A job's progress reports, reconnecting (and watching the same job again) when the
/// coordinator goes away and comes back, as after a restart.
pub struct Watcher<'a> {
    client: Client,
    outage: Outage<'a>,
    job: u64,
    stream: Option<tonic::Streaming<v1::JobProgress>>,
}

impl<'a> Watcher<'a> {
    pub fn new(client: Client, reach: &'a Reach, job: u64) -> Self {
        Watcher {
            client,
            outage: Outage::new(reach),
            job,
            stream: None,
        }
    }

    /// The next report; an error when the job is unknown or the coordinator stayed away.
    pub async fn next(&mut self) -> Result<v1::JobProgress> {
        loop {
            let stream = match &mut self.stream {
                Some(s) => s,
                None => match self
                    .client
                    .watch(v1::WatchRequest { job_id: self.job })
                    .await
                {
                    Ok(s) => self.stream.insert(s.into_inner()),
                    Err(s) if transient(&s) => {
                        self.outage
                            .lost(&mut self.client, &explain_status(&s))
                            .await?;
                        continue;
                    }
                    Err(s) => return Err(status_error("watching the job", s)),
                },
            };
            let why = match stream.message().await {
                Ok(Some(p)) => {
                    self.outage.heard();
                    return Ok(p);
                }
                Ok(None) => "the progress stream closed".to_string(),
                Err(s) if transient(&s) => explain_status(&s),
                Err(s) => return Err(status_error("watching the job", s)),
            };
            self.stream = None;
            self.outage.lost(&mut self.client, &why).await?;
        }
    }
}

/// Whether the job has ended (done, failed or cancelled).
pub fn ended(p: &v1::JobProgress) -> bool {
    matches!(
        v1::JobState::try_from(p.state),
        Ok(v1::JobState::Done | v1::JobState::Failed | v1::JobState::Cancelled)
    )
}

/// The job's end as a result: Ok for done, the reason otherwise.
pub fn outcome(p: &v1::JobProgress) -> Result<()> {
    match v1::JobState::try_from(p.state) {
        Ok(v1::JobState::Done) => Ok(()),
        Ok(v1::JobState::Failed) => bail!("job {} failed: {}", p.job_id, p.error),
        Ok(v1::JobState::Cancelled) => bail!("job {} was cancelled", p.job_id),
        _ => bail!(
            "job {} is not finished ({}/{} units done)",
            p.job_id,
            p.units_done,
            p.units_total
        ),
    }
}

/// Follows a job to its end with a progress bar; returns its final progress.
pub async fn watch(
    client: &Client,
    reach: &Reach,
    job: u64,
    quiet: bool,
) -> Result<v1::JobProgress> {
    let mut watcher = Watcher::new(client.clone(), reach, job);
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {percent:>3}% {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let p = loop {
        let p = match watcher.next().await {
            Ok(p) => p,
            Err(e) => {
                bar.finish_and_clear();
                return Err(e);
            }
        };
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
        if ended(&p) {
            break p;
        }
    };
    bar.finish_and_clear();
    outcome(&p)?;
    Ok(p)
}

async fn fetch_bytes(
    client: &mut Client,
    job: u64,
    frame: u32,
    kind: Kind,
) -> Result<std::result::Result<Vec<u8>, tonic::Status>> {
    let mut stream = match client
        .fetch_frame(v1::FetchFrameRequest {
            job_id: job,
            frame,
            kind: kind as i32,
        })
        .await
    {
        Ok(s) => s.into_inner(),
        Err(s) => return Ok(Err(s)),
    };
    let mut asm = Assembler::new(format!("frame {frame}"), u64::MAX);
    loop {
        match stream.message().await {
            Ok(Some(c)) => asm.push(&c)?,
            Ok(None) => return Ok(Ok(asm.finish()?)),
            Err(s) => return Ok(Err(s)),
        }
    }
}

/// Fetches a finished frame and writes it atomically to `path`, riding out a coordinator
/// that restarts meanwhile.
pub async fn fetch_frame(
    client: &mut Client,
    reach: &Reach,
    job: u64,
    frame: u32,
    png: bool,
    path: &Path,
) -> Result<()> {
    let kind = if png { Kind::Png } else { Kind::Exr };
    let mut outage = Outage::new(reach);
    let bytes = loop {
        match fetch_bytes(client, job, frame, kind).await? {
            Ok(b) => break b,
            Err(s) if transient(&s) => outage.lost(client, &explain_status(&s)).await?,
            Err(s) => return Err(status_error("fetching the frame", s)),
        }
    };
    write_atomic(path, |tmp| {
        std::fs::write(tmp, &bytes).map_err(|e| e.to_string())
    })
    .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// A unary call, tried again while the coordinator is away (for at most the patience).
pub async fn retry<T, F, Fut>(
    client: &mut Client,
    reach: &Reach,
    what: &str,
    mut call: F,
) -> Result<T>
where
    F: FnMut(Client) -> Fut,
    Fut: std::future::Future<Output = std::result::Result<T, tonic::Status>>,
{
    let mut outage = Outage::new(reach);
    loop {
        match call(client.clone()).await {
            Ok(t) => return Ok(t),
            Err(s) if transient(&s) => outage.lost(client, &explain_status(&s)).await?,
            Err(s) => return Err(call_error(reach, what, s).await),
        }
    }
}

/// Runs a future on a fresh runtime (the commands are synchronous at the top).
pub fn block_on<F: std::future::Future>(f: F) -> Result<F::Output> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    Ok(rt.block_on(f))
}

/// Resolves on SIGINT or SIGTERM. The handlers are installed when this is called, not
/// when the future is first polled: a command calls it before it announces itself (an
/// address file, a log line), so a signal sent the moment it is seen ends it cleanly
/// rather than by the default action. Call it inside the runtime.
pub fn interrupted() -> impl std::future::Future<Output = ()> + Send + 'static {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let term = signal(SignalKind::terminate());
        let int = signal(SignalKind::interrupt());
        async move {
            match (term, int) {
                (Ok(mut term), Ok(mut int)) => {
                    tokio::select! {
                        _ = int.recv() => {}
                        _ = term.recv() => {}
                    }
                }
                _ => {
                    let _ = tokio::signal::ctrl_c().await;
                }
            }
        }
    }
    #[cfg(not(unix))]
    {
        async move {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

/// Logging for the long-running commands: `RACKFOCUS_LOG` (e.g. `debug`), else `level`.
pub fn init_logging(level: &str) {
    init_logging_as(level, LogFormat::Text);
}

/// How log lines are written on stderr.
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LogFormat {
    /// For people: a line of text per event.
    #[default]
    Text,
    /// For log collectors: one JSON object per line (timestamp, level, fields, message).
    Json,
}

pub fn init_logging_as(level: &str, format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("RACKFOCUS_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false);
    let _ = match format {
        LogFormat::Text => builder
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .try_init(),
        LogFormat::Json => builder
            .json()
            .flatten_event(true)
            .with_current_span(false)
            .try_init(),
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dropped_tls_connection_without_a_client_certificate_names_the_flags() {
        let reach = |url: &str, identity: bool| Reach {
            url: url.to_string(),
            patience: Duration::from_secs(1),
            access: ClientAccess {
                identity: identity.then(|| (b"cert".to_vec(), b"key".to_vec())),
                ..ClientAccess::default()
            },
        };
        let pipe = "transport error: stream closed because of a broken pipe";
        let hinted = client_cert_hint(&reach("https://farm:7000", false), pipe);
        assert!(hinted.starts_with(pipe) && hinted.contains("--tls-cert and --tls-key"));
        let cancelled =
            client_cert_hint(&reach("https://farm:7000", false), "operation was canceled");
        assert!(cancelled.contains("--client-ca"));
        // With a certificate given, over plaintext, or for other failures: as it was.
        for (url, identity, why) in [
            ("https://farm:7000", true, pipe),
            ("http://farm:7000", false, pipe),
            ("https://farm:7000", false, "connection refused"),
        ] {
            assert_eq!(client_cert_hint(&reach(url, identity), why), why);
        }
    }
}
