//! # rackfocus-coordinator
//!
//! The render-farm coordinator. It keeps a queue of jobs, splits each frame into tiles and
//! seeded sample ranges (units), leases units to workers over gRPC, merges the exact
//! partial sums that come back in whatever order they arrive, and writes each frame's EXR
//! (and PNG preview) atomically once its last unit is merged. Because the sums are integers
//! and every sample is addressed by (seed, frame, pixel, sample index), the frame is
//! bit-identical to a single-process render however the work was split or retried.
//!
//! ```no_run
//! # async fn example() -> Result<(), Box<dyn std::error::Error>> {
//! let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
//! let config = rackfocus_coordinator::Config::default();
//! rackfocus_coordinator::run(listener, config, async {
//!     let _ = tokio::signal::ctrl_c().await;
//! })
//! .await?;
//! # Ok(()) }
//! ```
//!
//! # Layout
//! - `defaults` (here): the configuration's defaults, which the binary's flags read too.
//! - `job`: a job's frames and how they split into units (arithmetic, never a list), its
//!   merge progress (plain data).
//! - `state`: the state machine: dispatch, merging, failures; `state::sessions`: worker
//!   sessions, their leases, lapses and backups; `state::verify`: results checked against
//!   other workers', quarantines and the units they put in question; `state::stages`:
//!   adaptive sampling's stage boundaries, decided off the lock.
//! - `store`: the durable state (SQLite): job ids, jobs, finished frames, checkpoints.
//! - `scenes`: scene bundles on disk by content hash, and their expiry.
//! - `sums`: a frame's exact sums tile by tile, each tile shared, so a checkpoint takes
//!   them without copying a film under the lock.
//! - `checkpoint`: the periodic snapshot of the state into the store, what takes effect once
//!   it is committed (quarantines), and eviction of old finished jobs.
//! - `model`: the crash-anywhere model: a farm played on the state and the store alone,
//!   with crashes after any event (for its test and the `model` bench).
//! - `metrics`: the Prometheus metrics: the state's counters read at scrape time, the
//!   service's RPC latency, bytes and store writes.
//! - `service`: the tonic service, where errors become `tonic::Status` (`rpc` the handlers,
//!   `validate` what results and submits must satisfy (before anything is merged: not the
//!   re-tracing checks of `state::verify`), `files` frame files and chunked reads,
//!   `conns` every accepted connection and the caps that keep strangers from exhausting
//!   them, `tls` the listeners' TLS, `auth` tokens and roles, `observe` RPC latency and bytes
//!   and logs, `web` the live view).

mod checkpoint;
mod job;
mod metrics;
#[doc(hidden)]
pub mod model;
mod scenes;
mod service;
mod state;
mod store;
mod sums;

pub use job::{frame_bytes, Job, JobSpec, JobState, Layout, Plan, Preview};
pub use service::{Farm, Tokens};
pub use state::{Counters, Rules, State, MAX_SESSIONS};
pub use store::StoreError;

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

/// The configuration's defaults, written once: `Config::default()` and the
/// `rackfocus coordinator` flags both read them. (The byte sizes are written as the flags
/// show them, "4G", beside `Config::default()`'s values; a test of the binary holds the
/// two together.)
pub mod defaults {
    pub const LEASE_TIMEOUT_SECS: f64 = 10.0;
    pub const HEARTBEAT_INTERVAL_SECS: f64 = 1.0;
    pub const TILE: u32 = 32;
    pub const SAMPLES_PER_UNIT: u32 = 64;
    pub const MAX_UNIT_FAILURES: u32 = 3;
    pub const OUTPUT_DIR: &str = "rackfocus-jobs";
    pub const CHECKPOINT_INTERVAL_SECS: f64 = 2.0;
    pub const KEEP_FINISHED: usize = 100;
    pub const MAX_JOB_UNITS: u64 = 100_000_000;
    pub const MAX_JOB_FRAMES: usize = 100_000;
    pub const UPLOAD_TTL_SECS: f64 = 3600.0;
    pub const BACKUP_FACTOR: f64 = 4.0;
    /// See docs/security.md for the measurement behind it.
    pub const VERIFY_FRACTION: f64 = 0.02;
}

/// How the coordinator runs. Every listener and limit is configurable.
#[derive(Clone, Debug)]
pub struct Config {
    /// A lease lapses when its worker has not sent a heartbeat for this long.
    pub lease_timeout: Duration,
    /// How often workers are asked to send heartbeats.
    pub heartbeat_interval: Duration,
    /// Default tile edge and samples per unit of a job that does not choose.
    pub tile: u32,
    pub samples_per_unit: u32,
    /// Failures a unit may report before its job fails with the worker's reason.
    pub max_unit_failures: u32,
    /// Times a unit may lose its worker (crash, hang) before its job fails.
    pub max_lease_losses: u32,
    /// Where finished frames are written: `DIR/job-N/frame_0001.exr`.
    pub output_dir: PathBuf,
    /// Where the durable state lives; `None`: `OUTPUT_DIR/.rackfocus-state`.
    pub state_dir: Option<PathBuf>,
    /// At most this long between checkpoints of merge progress (longer only while a
    /// checkpoint's own write takes over a tenth of it). A crash loses at most the units
    /// merged since the last one: they are traced again.
    pub checkpoint_interval: Duration,
    /// Finished, failed and cancelled jobs kept (the most recent); older ones are forgotten
    /// (their frames stay on disk).
    pub keep_finished: usize,
    /// Largest job, in units (tiles x sample ranges x frames).
    pub max_job_units: u64,
    /// Most frames one job may ask for.
    pub max_job_frames: usize,
    /// Memory the coordinator may plan for: the films of frames being merged take at most
    /// a third of it (a checkpoint copies them; scene checks need the rest).
    pub max_memory: u64,
    /// Uploaded scenes that no job uses are deleted after this long.
    pub upload_ttl: Duration,
    /// A lease gets a backup after this multiple of its job's median lease-to-result time
    /// (never before `lease_timeout`).
    pub backup_factor: f64,
    /// Admit workers of another build and mark the jobs they touch as not reproducible.
    pub allow_mixed_builds: bool,
    /// Largest scene bundle accepted.
    pub max_scene_bytes: u64,
    /// Bytes of uploaded scenes that no kept job uses, in all and from one client (its
    /// token, or its address without tokens): an upload past either is refused
    /// (RESOURCE_EXHAUSTED) until jobs use them or they expire (`upload_ttl`).
    pub max_pending_uploads: u64,
    pub max_pending_uploads_per_client: u64,
    /// The build this coordinator (and every worker it admits) runs.
    pub build_id: String,
    /// Tokens every request must carry (by role); `None`: anyone who can connect may call.
    pub tokens: Option<Tokens>,
    /// TLS on the listener; `None`: plaintext.
    pub tls: Option<ServerTls>,
    /// Serve a non-loopback address without tokens and TLS.
    pub insecure: bool,
    /// Fraction of units traced twice on different workers and compared (besides every
    /// new worker's first units); 0 turns checking off, 1 checks every unit.
    pub verify_fraction: f64,
    /// Connections the gRPC listener keeps open at once; at the cap the one least worth
    /// keeping is closed (see docs/security.md). 0: from the descriptor limit.
    pub max_connections: usize,
    /// Start a new state although the state database is missing or empty and the output
    /// folder holds job folders (their frames stay; new jobs get higher ids). Without it
    /// such a start is refused: the jobs' state was lost, or the folder is the wrong one.
    pub fresh_state: bool,
}

/// The coordinator's certificate and key, and (for mutual TLS) the CA its callers'
/// certificates must be signed by. All PEM.
#[derive(Clone)]
pub struct ServerTls {
    pub cert_pem: Vec<u8>,
    pub key_pem: Vec<u8>,
    /// When set, every caller must present a certificate this CA signed.
    pub client_ca_pem: Option<Vec<u8>>,
}

impl std::fmt::Debug for ServerTls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "ServerTls {{ mutual: {} }}",
            self.client_ca_pem.is_some()
        )
    }
}

impl Default for Config {
    fn default() -> Self {
        use defaults as d;
        Config {
            lease_timeout: Duration::from_secs_f64(d::LEASE_TIMEOUT_SECS),
            heartbeat_interval: Duration::from_secs_f64(d::HEARTBEAT_INTERVAL_SECS),
            tile: d::TILE,
            samples_per_unit: d::SAMPLES_PER_UNIT,
            max_unit_failures: d::MAX_UNIT_FAILURES,
            max_lease_losses: 10,
            output_dir: PathBuf::from(d::OUTPUT_DIR),
            state_dir: None,
            checkpoint_interval: Duration::from_secs_f64(d::CHECKPOINT_INTERVAL_SECS),
            keep_finished: d::KEEP_FINISHED,
            max_job_units: d::MAX_JOB_UNITS,
            max_job_frames: d::MAX_JOB_FRAMES,
            max_memory: 4 << 30,
            upload_ttl: Duration::from_secs_f64(d::UPLOAD_TTL_SECS),
            backup_factor: d::BACKUP_FACTOR,
            allow_mixed_builds: false,
            max_scene_bytes: 1 << 30,
            max_pending_uploads: 4 << 30,
            max_pending_uploads_per_client: 2 << 30,
            build_id: rackfocus_core::build_id().to_string(),
            tokens: None,
            tls: None,
            insecure: false,
            verify_fraction: d::VERIFY_FRACTION,
            max_connections: 0,
            fresh_state: false,
        }
    }
}

impl Config {
    pub fn state_dir(&self) -> PathBuf {
        self.state_dir
            .clone()
            .unwrap_or_else(|| self.output_dir.join(".rackfocus-state"))
    }
    /// Refuses to serve `addr` when it is not loopback and the farm is open to anyone who
    /// can reach it (no tokens, or no TLS for them to travel in), unless `insecure`.
    pub fn check_exposure(&self, addr: std::net::SocketAddr) -> Result<(), CoordinatorError> {
        if addr.ip().is_loopback() || self.insecure {
            return Ok(());
        }
        let missing = match (self.tokens.is_some(), self.tls.is_some()) {
            (true, true) => return Ok(()),
            (false, false) => {
                "tokens (--worker-token-file, --client-token-file) and TLS (--tls-cert, --tls-key)"
            }
            (false, true) => "tokens (--worker-token-file, --client-token-file)",
            (true, false) => {
                "TLS (--tls-cert, --tls-key), without which tokens travel in plaintext"
            }
        };
        Err(CoordinatorError::Exposed {
            addr,
            missing: missing.to_string(),
        })
    }

    /// Bytes the films of frames being merged may take together.
    pub fn frame_budget(&self) -> u64 {
        self.max_memory / 3
    }
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CoordinatorError {
    #[error("output folder {path}: {error}")]
    OutputDir {
        path: PathBuf,
        error: std::io::Error,
    },
    /// Printed as the store's own message, once (its source is not repeated).
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(
        "refusing to listen on {addr}: it is not a loopback address and this coordinator has no {missing}; \
         anyone who can reach it could submit jobs and report results. Give them, or pass --insecure \
         to serve it open on a network you trust"
    )]
    Exposed {
        addr: std::net::SocketAddr,
        missing: String,
    },
    #[error("TLS: {0}")]
    Tls(String),
    #[error("gRPC server: {0}")]
    Transport(tonic::transport::Error),
}

impl From<tonic::transport::Error> for CoordinatorError {
    fn from(e: tonic::transport::Error) -> Self {
        CoordinatorError::Transport(e)
    }
}

/// Opens the state (resuming every unfinished job), serves the farm on `listener` until
/// `shutdown` completes, then ends every open stream, writes a last checkpoint and returns
/// (after at most a few seconds' grace for open connections).
pub async fn run(
    listener: tokio::net::TcpListener,
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), CoordinatorError> {
    let farm = Farm::open(config)?;
    farm.serve(listener, shutdown).await
}
