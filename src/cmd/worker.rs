//! `rackfocus worker`: trace units for a coordinator until SIGINT or SIGTERM.

use super::client::{block_on, init_logging_as, interrupted, LogFormat};
use anyhow::Result;

#[derive(clap::Args)]
pub struct WorkerArgs {
    /// The coordinator's URL.
    #[arg(
        long,
        env = "RACKFOCUS_COORDINATOR",
        default_value = "http://127.0.0.1:7878"
    )]
    coordinator: String,
    /// Tracing threads (default: one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Name shown by `status` (default: host name and process id).
    #[arg(long)]
    name: Option<String>,
    /// Units held at once (default: twice the threads).
    #[arg(long, default_value_t = 0)]
    capacity: u32,
    /// Print the worker's totals as JSON on stdout when it exits.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    access: super::access::AccessArgs,
    /// Log level (`RACKFOCUS_LOG` overrides).
    #[arg(long, default_value = "info")]
    log: String,
    /// Log lines as text or as JSON objects, one a line.
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
    #[command(flatten)]
    metrics: super::metrics::MetricsArgs,
}

pub fn run(a: WorkerArgs) -> Result<()> {
    init_logging_as(&a.log, a.log_format);
    let mut config = rackfocus_worker::Config::new(a.coordinator.clone());
    config.threads = a.threads;
    config.capacity = a.capacity;
    config.access = a.access.load()?;
    if let Some(n) = &a.name {
        if let Some((i, c)) = n
            .char_indices()
            .find(|&(_, c)| rackfocus_proto::text::unprintable(c))
        {
            anyhow::bail!(
                "--name holds the control character U+{:04X} at byte {i}: names are printed in \
                 logs, status and metrics, and may hold none",
                c as u32
            );
        }
        config.name = n.clone();
    }
    let metrics = a.metrics.clone();
    let s = block_on(async move {
        let stop = interrupted();
        if let Some(m) = metrics.bind().await? {
            let mut registry =
                prometheus_client::registry::Registry::with_prefix("rackfocus_worker");
            registry.register_collector(Box::new(config.metrics.clone()));
            super::metrics::register_process(&mut registry);
            m.serve(registry);
        }
        rackfocus_worker::run(config, stop)
            .await
            .map_err(anyhow::Error::from)
    })??;
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "units_done": s.units_done,
                "samples": s.samples,
                "rays": s.rays,
                "scenes_fetched": s.scenes_fetched,
                "scenes_built": s.scenes_built,
                "trace_seconds": s.trace_seconds,
                "duplicates": s.duplicates,
                "conflicts": s.conflicts,
                "failures": s.failures,
                "units_traced": s.units_traced,
            })
        );
    } else {
        // One write for the whole line: eprintln! writes it in pieces, and workers that share
        // a stderr (a local farm's) would interleave them mid-line.
        let line = format!(
            "worker: {} units, {} samples in {:.2} s of tracing; {} scene fetches, {} builds\n",
            s.units_done, s.samples, s.trace_seconds, s.scenes_fetched, s.scenes_built
        );
        let _ = std::io::Write::write_all(&mut std::io::stderr(), line.as_bytes());
    }
    Ok(())
}
