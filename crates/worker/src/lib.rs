//! # rackfocus-worker
//!
//! The render-farm worker. It registers with a coordinator, keeps one `Work` stream open,
//! traces each unit (a tile of a frame and a range of sample indices) with
//! `rackfocus_core::render_region` on a rayon pool kept off the async runtime, so a
//! heartbeat never waits behind tracing, and reports the exact sums. Scenes are fetched by
//! content hash once and kept parsed, with their BVH, for every unit and frame of them.
//!
//! ```no_run
//! # async fn example() -> Result<(), rackfocus_worker::WorkerError> {
//! let config = rackfocus_worker::Config::new("http://127.0.0.1:7878");
//! let summary = rackfocus_worker::run(config, async {
//!     let _ = tokio::signal::ctrl_c().await;
//! })
//! .await?;
//! eprintln!("traced {} units", summary.units_done);
//! # Ok(()) }
//! ```
//!
//! # Layout
//! - `metrics`: the worker's live counters, also a Prometheus collector.
//! - `scenes`: the scene cache (fetch once per hash, build once per hash and overrides).
//! - `session`: one registration: the work stream, heartbeats, tracing and reporting.

mod metrics;
mod scenes;
mod session;

use std::future::Future;
use std::time::Duration;

pub use metrics::Metrics;
pub use session::Summary;

/// How the worker runs.
#[derive(Clone, Debug)]
pub struct Config {
    /// The coordinator's URL, `http://HOST:PORT` or `https://HOST:PORT` (TLS).
    pub coordinator: String,
    /// The name shown in `status` (default: host name and process id).
    pub name: String,
    /// Tracing threads; 0 means one per core.
    pub threads: usize,
    /// Units to hold at once; 0 means twice the threads (one tracing, one waiting, each).
    pub capacity: u32,
    /// Longest wait between attempts to reach the coordinator.
    pub max_backoff: Duration,
    /// Parsed scenes kept (the oldest is dropped beyond it).
    pub scene_cache: usize,
    /// The build this worker states at registration.
    pub build_id: String,
    /// Its token and TLS material.
    pub access: rackfocus_proto::access::ClientAccess,
    /// Its counters, live (share the `Arc` with a metrics registry to read them).
    pub metrics: std::sync::Arc<Metrics>,
}

impl Config {
    pub fn new(coordinator: impl Into<String>) -> Self {
        let host = std::fs::read_to_string("/etc/hostname")
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|_| "worker".into());
        Config {
            coordinator: coordinator.into(),
            name: format!("{host}-{}", std::process::id()),
            threads: 0,
            capacity: 0,
            max_backoff: Duration::from_secs(5),
            scene_cache: 4,
            build_id: rackfocus_core::build_id().to_string(),
            access: Default::default(),
            metrics: Default::default(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WorkerError {
    #[error("{0}")]
    BadUrl(String),
    #[error("cannot connect to the coordinator at {url}: {message}")]
    Connect { url: String, message: String },
    #[error("the coordinator refused this worker: {0}")]
    Refused(String),
    #[error("cannot start {threads} tracing threads: {message}")]
    Threads { threads: usize, message: String },
}

/// Works for the coordinator until `shutdown` completes, reconnecting with backoff when it
/// is away. On shutdown the units already received are finished and reported, the
/// worker leaves, and the totals are returned.
pub async fn run(
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<Summary, WorkerError> {
    session::run(config, shutdown).await
}
