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
//! - `job`: a job's frames and units, planning and progress (plain, serialisable data).
//! - `state`: the state machine: workers, leases, dispatch, merging, failures.
//! - `service`: the tonic service, where errors become `tonic::Status`.

mod job;
mod service;
mod state;

pub use job::{Job, JobOverrides, JobState, Plan, Preview, Unit, UnitState};
pub use service::Farm;
pub use state::{Counters, State};

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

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
    /// Admit workers of another build and mark the jobs they touch as not reproducible.
    pub allow_mixed_builds: bool,
    /// Largest scene bundle accepted.
    pub max_scene_bytes: u64,
    /// The build this coordinator (and every worker it admits) runs.
    pub build_id: String,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            lease_timeout: Duration::from_secs(10),
            heartbeat_interval: Duration::from_secs(1),
            tile: 32,
            samples_per_unit: 64,
            max_unit_failures: 3,
            max_lease_losses: 10,
            output_dir: PathBuf::from("rackfocus-jobs"),
            allow_mixed_builds: false,
            max_scene_bytes: 1 << 30,
            build_id: rackfocus_core::build_id().to_string(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CoordinatorError {
    #[error("output folder {path}: {source}")]
    OutputDir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("gRPC server: {0}")]
    Transport(#[from] tonic::transport::Error),
}

/// Serves the farm on `listener` until `shutdown` completes, then ends every open stream
/// and returns (after at most a few seconds' grace for open connections).
pub async fn run(
    listener: tokio::net::TcpListener,
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), CoordinatorError> {
    std::fs::create_dir_all(&config.output_dir).map_err(|source| CoordinatorError::OutputDir {
        path: config.output_dir.clone(),
        source,
    })?;
    let farm = Farm::new(config);
    farm.serve(listener, shutdown).await
}
