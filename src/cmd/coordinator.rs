//! `rackfocus coordinator`: serve the farm until SIGINT or SIGTERM.

use super::client::{block_on, init_logging, interrupted};
use anyhow::{Context, Result};
use rackfocus_coordinator::Config;
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Args)]
pub struct CoordinatorArgs {
    /// Address to listen on (`127.0.0.1:0` picks a free port; see --address-file).
    #[arg(long, default_value = "127.0.0.1:7878")]
    listen: String,
    /// Write the address actually bound to this file (atomically) once listening.
    #[arg(long, value_name = "FILE")]
    address_file: Option<PathBuf>,
    /// Where finished frames are written: DIR/job-N/frame_0001.exr.
    #[arg(long, default_value = "rackfocus-jobs")]
    output_dir: PathBuf,
    /// Seconds without a heartbeat after which a worker's leases lapse.
    #[arg(long, default_value_t = 10.0)]
    lease_timeout: f64,
    /// Seconds between a worker's heartbeats.
    #[arg(long, default_value_t = 1.0)]
    heartbeat_interval: f64,
    /// Default tile edge in pixels of jobs that do not choose.
    #[arg(long, default_value_t = 32)]
    tile: u32,
    /// Default samples per unit of jobs that do not choose.
    #[arg(long, default_value_t = 64)]
    samples_per_unit: u32,
    /// Failures a unit may report before its job fails.
    #[arg(long, default_value_t = 3)]
    max_unit_failures: u32,
    /// Accept workers of another build; the jobs they work on are marked not reproducible.
    #[arg(long)]
    allow_mixed_builds: bool,
    /// Log level (`RACKFOCUS_LOG` overrides).
    #[arg(long, default_value = "info")]
    log: String,
}

fn seconds(flag: &str, s: f64) -> Result<Duration> {
    if !(s.is_finite() && s > 0.0 && s < 1e6) {
        anyhow::bail!("{flag} must be a positive number of seconds, not {s}");
    }
    Ok(Duration::from_secs_f64(s))
}

pub fn run(a: CoordinatorArgs) -> Result<()> {
    init_logging(&a.log);
    let config = Config {
        lease_timeout: seconds("--lease-timeout", a.lease_timeout)?,
        heartbeat_interval: seconds("--heartbeat-interval", a.heartbeat_interval)?,
        tile: a.tile,
        samples_per_unit: a.samples_per_unit,
        max_unit_failures: a.max_unit_failures.max(1),
        output_dir: a.output_dir.clone(),
        allow_mixed_builds: a.allow_mixed_builds,
        ..Config::default()
    };
    if config.tile == 0 || config.tile > rackfocus_proto::MAX_TILE {
        anyhow::bail!("--tile must be 1..={}", rackfocus_proto::MAX_TILE);
    }
    if config.samples_per_unit == 0 {
        anyhow::bail!("--samples-per-unit must be at least 1");
    }
    block_on(async move {
        let listener = tokio::net::TcpListener::bind(&a.listen)
            .await
            .with_context(|| format!("--listen {}: cannot listen", a.listen))?;
        let addr = listener.local_addr()?;
        if let Some(f) = &a.address_file {
            rackfocus_core::output::write_atomic(f, |tmp| {
                std::fs::write(tmp, format!("{addr}\n")).map_err(|e| e.to_string())
            })?;
        }
        tracing::info!(
            "coordinator listening on http://{addr}, frames go to {}",
            config.output_dir.display()
        );
        rackfocus_coordinator::run(listener, config, interrupted()).await?;
        Ok(())
    })?
}
