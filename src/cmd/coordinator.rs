//! `rackfocus coordinator`: serve the farm until SIGINT or SIGTERM.

use super::client::{block_on, init_logging_as, interrupted, LogFormat};
use anyhow::{Context, Result};
use rackfocus_coordinator::{defaults, Config};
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
    /// Serve the live view (jobs, workers, the frame filling in) on this address: a web
    /// page; with tokens it asks for a client token, with TLS it is served over TLS.
    #[arg(long, value_name = "ADDR")]
    http: Option<String>,
    /// Write the live view's address to this file (atomically) once listening.
    #[arg(long, value_name = "FILE", requires = "http")]
    http_address_file: Option<PathBuf>,
    /// Where finished frames are written: DIR/job-N/frame_0001.exr.
    #[arg(long, default_value = defaults::OUTPUT_DIR)]
    output_dir: PathBuf,
    /// Seconds without a heartbeat after which a worker's leases lapse.
    #[arg(long, default_value_t = defaults::LEASE_TIMEOUT_SECS)]
    lease_timeout: f64,
    /// Seconds between a worker's heartbeats.
    #[arg(long, default_value_t = defaults::HEARTBEAT_INTERVAL_SECS)]
    heartbeat_interval: f64,
    /// Default tile edge in pixels of jobs that do not choose.
    #[arg(long, default_value_t = defaults::TILE)]
    tile: u32,
    /// Default samples per unit of jobs that do not choose.
    #[arg(long, default_value_t = defaults::SAMPLES_PER_UNIT)]
    samples_per_unit: u32,
    /// Failures a unit may report before its job fails.
    #[arg(long, default_value_t = defaults::MAX_UNIT_FAILURES)]
    max_unit_failures: u32,
    /// Where the coordinator keeps its durable state (jobs, job ids, merge progress, scene
    /// bundles), so a restart resumes every unfinished job [default: OUTPUT_DIR/.rackfocus-state].
    #[arg(long, value_name = "DIR")]
    state_dir: Option<PathBuf>,
    /// Seconds between checkpoints of merge progress: after a crash, at most the units
    /// merged since the last one are traced again.
    #[arg(long, default_value_t = defaults::CHECKPOINT_INTERVAL_SECS)]
    checkpoint_interval: f64,
    /// Start a new state although the state database is missing or empty while the output
    /// folder holds job folders (their frames stay; new jobs get higher ids). Without it
    /// such a start is refused, nothing touched.
    #[arg(long)]
    fresh_state: bool,
    /// Finished, failed and cancelled jobs to keep (the most recent); older ones are
    /// forgotten, their frames stay in the output folder.
    #[arg(long, default_value_t = defaults::KEEP_FINISHED)]
    keep_finished: usize,
    /// Refuse jobs of more units than this (tiles x sample ranges x frames).
    #[arg(long, default_value_t = defaults::MAX_JOB_UNITS)]
    max_job_units: u64,
    /// Refuse jobs of more frames than this.
    #[arg(long, default_value_t = defaults::MAX_JOB_FRAMES)]
    max_job_frames: usize,
    /// Memory the coordinator plans for, e.g. 4G or 512M: the films of frames being merged
    /// take at most a third of it, and a job whose one frame would not fit is refused.
    #[arg(long, default_value = "4G", value_parser = parse_size)]
    max_memory: u64,
    /// Seconds an uploaded scene that no job uses is kept.
    #[arg(long, default_value_t = defaults::UPLOAD_TTL_SECS)]
    upload_ttl: f64,
    /// Bytes of uploaded scenes no job uses yet, in all, e.g. 4G: an upload past it is
    /// refused (RESOURCE_EXHAUSTED) until jobs use them or they expire (--upload-ttl).
    #[arg(long, default_value = "4G", value_parser = parse_size)]
    max_pending_uploads: u64,
    /// The same, for one client (its token; its address on a farm without tokens).
    #[arg(long, default_value = "2G", value_parser = parse_size)]
    max_pending_uploads_per_client: u64,
    /// gRPC connections kept open at once; at the cap a new one is still accepted and the
    /// one least worth keeping is closed (one that sent nothing, else an idle one)
    /// [default: the descriptor limit less 256].
    #[arg(long, value_name = "N")]
    max_connections: Option<usize>,
    /// A lease past this multiple of its job's median lease-to-result time (and past
    /// --lease-timeout) is also given to another worker; the first result wins, the second
    /// is compared with it.
    #[arg(long, default_value_t = defaults::BACKUP_FACTOR)]
    backup_factor: f64,
    /// Fraction of units traced a second time on another worker and compared bit for bit
    /// (every new worker's first units are checked too); a worker that disagrees with two
    /// others is quarantined. 0 turns checks off, 1 checks every unit.
    #[arg(long, default_value_t = defaults::VERIFY_FRACTION)]
    verify_fraction: f64,
    /// Accept workers of another build; the jobs they work on are marked not reproducible.
    #[arg(long)]
    allow_mixed_builds: bool,
    #[command(flatten)]
    access: super::access::ServerAccessArgs,
    /// Log level (`RACKFOCUS_LOG` overrides).
    #[arg(long, default_value = "info")]
    log: String,
    /// Log lines as text or as JSON objects, one a line.
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
    #[command(flatten)]
    metrics: super::metrics::MetricsArgs,
}

/// A byte size: a number with an optional K, M, G or T suffix (powers of 1024).
pub(crate) fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let (num, mul) = match t.chars().last().map(|c| c.to_ascii_uppercase()) {
        Some('K') => (&t[..t.len() - 1], 1u64 << 10),
        Some('M') => (&t[..t.len() - 1], 1 << 20),
        Some('G') => (&t[..t.len() - 1], 1 << 30),
        Some('T') => (&t[..t.len() - 1], 1 << 40),
        _ => (t, 1),
    };
    let n: f64 = num
        .parse()
        .map_err(|_| format!("{s:?} is not a size such as 4G, 512M or 1000000"))?;
    let bytes = n * mul as f64;
    if !(bytes.is_finite() && bytes >= (1 << 20) as f64 && bytes < 2f64.powi(60)) {
        return Err(format!("{s:?}: give at least 1M"));
    }
    Ok(bytes as u64)
}

fn seconds(flag: &str, s: f64) -> Result<Duration> {
    if !(s.is_finite() && s > 0.0 && s < 1e6) {
        anyhow::bail!("{flag} must be a positive number of seconds, not {s}");
    }
    Ok(Duration::from_secs_f64(s))
}

/// The coordinator's configuration as the flags give it (the flags' defaults are
/// `Config::default()`'s; a test holds the two together).
fn config(a: &CoordinatorArgs) -> Result<Config> {
    Ok(Config {
        lease_timeout: seconds("--lease-timeout", a.lease_timeout)?,
        heartbeat_interval: seconds("--heartbeat-interval", a.heartbeat_interval)?,
        tile: a.tile,
        samples_per_unit: a.samples_per_unit,
        max_unit_failures: a.max_unit_failures.max(1),
        output_dir: a.output_dir.clone(),
        state_dir: a.state_dir.clone(),
        checkpoint_interval: seconds("--checkpoint-interval", a.checkpoint_interval)?,
        keep_finished: a.keep_finished,
        max_job_units: a.max_job_units.max(1),
        max_job_frames: a.max_job_frames.max(1),
        max_memory: a.max_memory,
        upload_ttl: seconds("--upload-ttl", a.upload_ttl)?,
        backup_factor: a.backup_factor,
        allow_mixed_builds: a.allow_mixed_builds,
        tokens: a.access.tokens()?,
        tls: a.access.tls()?,
        insecure: a.access.insecure,
        verify_fraction: a.verify_fraction,
        max_pending_uploads: a.max_pending_uploads,
        max_pending_uploads_per_client: a.max_pending_uploads_per_client,
        max_connections: a.max_connections.unwrap_or(0),
        fresh_state: a.fresh_state,
        ..Config::default()
    })
}

pub fn run(a: CoordinatorArgs) -> Result<()> {
    init_logging_as(&a.log, a.log_format);
    let config = config(&a)?;
    if a.max_connections == Some(0) {
        anyhow::bail!("--max-connections must be at least 1");
    }
    if config.tile == 0 || config.tile > rackfocus_proto::MAX_TILE {
        anyhow::bail!("--tile must be 1..={}", rackfocus_proto::MAX_TILE);
    }
    if !(a.backup_factor.is_finite() && a.backup_factor >= 1.0) {
        anyhow::bail!(
            "--backup-factor must be a number of at least 1, not {}",
            a.backup_factor
        );
    }
    if !(0.0..=1.0).contains(&a.verify_fraction) {
        anyhow::bail!(
            "--verify-fraction must be a number from 0 to 1, not {}",
            a.verify_fraction
        );
    }
    if config.samples_per_unit == 0 {
        anyhow::bail!("--samples-per-unit must be at least 1");
    }
    // An exposed farm is refused before anything is opened.
    let addrs: Vec<std::net::SocketAddr> = std::net::ToSocketAddrs::to_socket_addrs(&a.listen)
        .with_context(|| format!("--listen {}: not an address", a.listen))?
        .collect();
    for addr in &addrs {
        config.check_exposure(*addr)?;
    }
    // The state is opened before the port: a bad state folder fails fast, exit 2, untouched.
    block_on(async move {
        let stop = interrupted();
        let farm = rackfocus_coordinator::Farm::open(config.clone())?;
        if let Some(m) = a.metrics.bind().await? {
            let mut registry = prometheus_client::registry::Registry::with_prefix("rackfocus");
            farm.register_metrics(&mut registry);
            super::metrics::register_process(&mut registry);
            m.serve(registry);
        }
        if let Some(addr) = &a.http {
            let l = tokio::net::TcpListener::bind(addr)
                .await
                .with_context(|| format!("--http {addr}: cannot listen"))?;
            let local = l.local_addr()?;
            config.check_exposure(local)?;
            if let Some(f) = &a.http_address_file {
                rackfocus_core::output::write_atomic(f, |tmp| {
                    std::fs::write(tmp, format!("{local}\n")).map_err(|e| e.to_string())
                })?;
            }
            let scheme = if config.tls.is_some() {
                "https"
            } else {
                "http"
            };
            tracing::info!("live view on {scheme}://{local}/");
            let view = farm.clone();
            tokio::spawn(async move {
                if let Err(e) = view.serve_web(l).await {
                    tracing::error!("the live view stopped: {e}");
                }
            });
        }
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
            "coordinator listening on {}://{addr}{}, frames go to {}",
            if config.tls.is_some() {
                "https"
            } else {
                "http"
            },
            match (&config.tokens, &config.tls) {
                (Some(_), Some(t)) if t.client_ca_pem.is_some() => " (tokens, mutual TLS)",
                (Some(_), Some(_)) => " (tokens, TLS)",
                (Some(_), None) => " (tokens)",
                (None, Some(_)) => " (TLS, no tokens)",
                (None, None) => " (open: no tokens, no TLS)",
            },
            config.output_dir.display()
        );
        farm.serve(listener, stop).await?;
        Ok(())
    })?
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        a: CoordinatorArgs,
    }

    /// The flags' defaults are written beside the flags and in `Config::default()`: a
    /// coordinator started with no flags must get the library's defaults.
    #[test]
    fn the_flags_defaults_are_configs_defaults() {
        let got = config(&Cli::parse_from(["coordinator"]).a).unwrap();
        let want = Config::default();
        assert_eq!(got.lease_timeout, want.lease_timeout);
        assert_eq!(got.heartbeat_interval, want.heartbeat_interval);
        assert_eq!(got.tile, want.tile);
        assert_eq!(got.samples_per_unit, want.samples_per_unit);
        assert_eq!(got.max_unit_failures, want.max_unit_failures);
        assert_eq!(got.output_dir, want.output_dir);
        assert_eq!(got.state_dir, want.state_dir);
        assert_eq!(got.checkpoint_interval, want.checkpoint_interval);
        assert_eq!(got.keep_finished, want.keep_finished);
        assert_eq!(got.max_job_units, want.max_job_units);
        assert_eq!(got.max_job_frames, want.max_job_frames);
        assert_eq!(got.max_memory, want.max_memory);
        assert_eq!(got.upload_ttl, want.upload_ttl);
        assert_eq!(got.backup_factor, want.backup_factor);
        assert_eq!(got.allow_mixed_builds, want.allow_mixed_builds);
        assert_eq!(got.insecure, want.insecure);
        assert_eq!(got.verify_fraction, want.verify_fraction);
        assert_eq!(got.max_pending_uploads, want.max_pending_uploads);
        assert_eq!(
            got.max_pending_uploads_per_client,
            want.max_pending_uploads_per_client
        );
        assert_eq!(got.max_connections, want.max_connections);
        assert_eq!(got.fresh_state, want.fresh_state);
        assert!(got.tokens.is_none() && got.tls.is_none());
    }
}
