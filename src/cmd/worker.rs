//! `rackfocus worker`: trace units for a coordinator until SIGINT or SIGTERM.

use super::client::{block_on, init_logging, interrupted};
use anyhow::Result;

#[derive(clap::Args)]
pub struct WorkerArgs {
    /// The coordinator's URL.
    #[arg(long, default_value = "http://127.0.0.1:7878")]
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
}

pub fn run(a: WorkerArgs) -> Result<()> {
    init_logging(&a.log);
    let mut config = rackfocus_worker::Config::new(a.coordinator.clone());
    config.threads = a.threads;
    config.capacity = a.capacity;
    config.access = a.access.load()?;
    if let Some(n) = &a.name {
        config.name = n.clone();
    }
    let s = block_on(rackfocus_worker::run(config, interrupted()))??;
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
        eprintln!(
            "worker: {} units, {} samples in {:.2} s of tracing; {} scene fetches, {} builds",
            s.units_done, s.samples, s.trace_seconds, s.scenes_fetched, s.scenes_built
        );
    }
    Ok(())
}
