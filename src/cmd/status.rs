//! `rackfocus status`: the farm at a glance.

use super::client::{self, block_on};
use anyhow::Result;
use rackfocus_proto::v1;
use std::time::Duration;

#[derive(clap::Args)]
pub struct StatusArgs {
    /// The coordinator's URL.
    #[arg(
        long,
        env = "RACKFOCUS_COORDINATOR",
        default_value = "http://127.0.0.1:7878"
    )]
    coordinator: String,
    /// Print the whole status as JSON.
    #[arg(long)]
    json: bool,
    /// Seconds to keep trying to reach the coordinator.
    #[arg(long, default_value_t = 5.0)]
    connect_timeout: f64,
    #[command(flatten)]
    access: super::access::AccessArgs,
    /// Jobs to list, the most recent (default: the coordinator's, 100; at most 1000).
    #[arg(long, default_value_t = 0)]
    jobs: u32,
    /// List only jobs older than this id (the `jobs_next_before` of a previous page).
    #[arg(long, value_name = "JOB_ID", default_value_t = 0)]
    before: u64,
}

fn state_name(s: i32) -> &'static str {
    match v1::JobState::try_from(s) {
        Ok(v1::JobState::Queued) => "queued",
        Ok(v1::JobState::Running) => "running",
        Ok(v1::JobState::Done) => "done",
        Ok(v1::JobState::Failed) => "failed",
        Ok(v1::JobState::Cancelled) => "cancelled",
        _ => "unknown",
    }
}

fn quarantine_json(q: &v1::Quarantine) -> serde_json::Value {
    serde_json::json!({
        "job": q.job_id, "unit": q.unit_id,
        "digest": rackfocus_proto::hex(&q.digest), "agreed_digest": rackfocus_proto::hex(&q.agreed_digest),
        "units_retraced": q.units_retraced,
        "frames_at_risk": q.frames_at_risk.iter()
            .map(|f| serde_json::json!({"job": f.job_id, "frame": f.frame}))
            .collect::<Vec<_>>(),
    })
}

pub fn run(a: StatusArgs) -> Result<()> {
    let reach = client::Reach {
        url: a.coordinator.clone(),
        patience: Duration::from_secs_f64(a.connect_timeout.clamp(0.0, 1e6)),
        access: a.access.load()?,
    };
    let req = v1::StatusRequest {
        max_jobs: a.jobs,
        jobs_before: a.before,
    };
    let st = block_on(async move {
        let mut c = client::connect(&reach, reach.patience).await?;
        client::retry(&mut c, &reach, "status", |mut c| async move {
            c.status(req).await.map(|r| r.into_inner())
        })
        .await
    })??;
    if a.json {
        print_json(&st);
    } else {
        print_text(&st);
    }
    Ok(())
}

fn print_json(st: &v1::StatusResponse) {
    let workers: Vec<_> = st
        .workers
        .iter()
        .map(|w| {
            let s = w.stats.unwrap_or_default();
            serde_json::json!({
                "id": w.worker_id, "name": w.name, "threads": w.threads,
                "build": w.build_id, "units_in_flight": w.units_in_flight,
                "units_done": s.units_done, "samples": s.samples,
                "scenes_fetched": s.scenes_fetched, "scenes_built": s.scenes_built,
                "seconds_since_heartbeat": w.seconds_since_heartbeat,
                "quarantined": w.quarantined,
                "quarantine": w.quarantine.as_ref().map(quarantine_json),
            })
        })
        .collect();
    let jobs: Vec<_> = st
        .jobs
        .iter()
        .map(|j| {
            let p = j.progress.clone().unwrap_or_default();
            serde_json::json!({
                "id": p.job_id, "scene": j.scene, "state": state_name(p.state),
                "units_done": p.units_done, "units_total": p.units_total,
                "units_in_flight": j.units_in_flight, "frames_done": p.frames_done,
                "frames_total": p.frames_total, "error": p.error,
                "reproducible": p.reproducible,
                "output_blocked": p.output_blocked, "output_error": p.output_error,
            })
        })
        .collect();
    println!(
        "{}",
        serde_json::json!({
            "build": st.build_id, "protocol_version": st.protocol_version,
            "workers": workers, "jobs": jobs, "units_in_flight": st.units_in_flight,
            "results_accepted": st.results_accepted,
            "results_duplicate": st.results_duplicate,
            "results_rejected": st.results_rejected,
            "determinism_violations": st.determinism_violations,
            "leases_expired": st.leases_expired,
            "jobs_total": st.jobs_total,
            "jobs_next_before": st.jobs_next_before,
            "run_id": st.run_id,
            "results_refused": st.results_refused,
            "backup_leases": st.backup_leases,
            "units_not_checkpointed": st.units_not_checkpointed,
            "verify_fraction": st.verify_fraction,
            "checks_passed": st.checks_passed,
            "checks_failed": st.checks_failed,
            "checks_pending": st.checks_pending,
            "units_retraced": st.units_retraced,
        })
    );
}

fn print_text(st: &v1::StatusResponse) {
    println!(
        "coordinator build {} (protocol {}): {} workers, {} units in flight",
        st.build_id,
        st.protocol_version,
        st.workers.len(),
        st.units_in_flight
    );
    println!(
        "results: {} accepted, {} duplicate, {} rejected, {} refused (no lease); determinism violations: {}; leases expired: {}; backups: {}",
        st.results_accepted,
        st.results_duplicate,
        st.results_rejected,
        st.results_refused,
        st.determinism_violations,
        st.leases_expired,
        st.backup_leases
    );
    println!(
        "checks (fraction {}): {} passed, {} failed, {} pending; {} units traced again after a quarantine",
        st.verify_fraction, st.checks_passed, st.checks_failed, st.checks_pending, st.units_retraced
    );
    // What the coordinator relays from its peers is printed as data (a name cannot add a
    // line or drive the terminal).
    let show = |s: &str| rackfocus_proto::text::printable(s, 4096);
    for w in &st.workers {
        let s = w.stats.unwrap_or_default();
        println!(
            "  worker {} {:<24} {} threads, {} in flight, {} units done, {} scene fetches, {} builds{}",
            w.worker_id, show(&w.name), w.threads, w.units_in_flight, s.units_done, s.scenes_fetched, s.scenes_built,
            if w.quarantined { ", quarantined" } else { "" }
        );
        if let Some(q) = w.quarantine.as_ref().filter(|_| w.quarantined) {
            println!(
                "    quarantined: unit {} of job {} gave {} where two others agree on {}; {} units traced again{}",
                q.unit_id,
                q.job_id,
                rackfocus_proto::hex(&q.digest),
                rackfocus_proto::hex(&q.agreed_digest),
                q.units_retraced,
                if q.frames_at_risk.is_empty() {
                    String::new()
                } else {
                    format!(
                        "; frames written before it was caught, to render again: {}",
                        q.frames_at_risk
                            .iter()
                            .map(|f| format!("job {} frame {}", f.job_id, f.frame))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                }
            );
        }
    }
    for j in &st.jobs {
        let p = j.progress.clone().unwrap_or_default();
        println!(
            "  job {} {:<9} {}/{} units, frames {}/{}  {}{}{}",
            p.job_id,
            state_name(p.state),
            p.units_done,
            p.units_total,
            p.frames_done,
            p.frames_total,
            show(&j.scene),
            if p.error.is_empty() {
                String::new()
            } else {
                format!(" ({})", show(&p.error))
            },
            if p.output_blocked {
                format!(
                    "; output blocked, the frame is kept and tried again: {}",
                    show(&p.output_error)
                )
            } else {
                String::new()
            }
        );
    }
    if st.jobs_next_before != 0 {
        println!(
            "  ({} jobs kept; older ones: --before {})",
            st.jobs_total, st.jobs_next_before
        );
    }
}
