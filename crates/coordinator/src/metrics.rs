//! The coordinator's Prometheus metrics. What the state already counts (jobs, units,
//! results, leases, checks, workers) is read from it at scrape time, under its lock, so
//! nothing is counted twice; what only the service sees (RPC latency, bytes on the wire,
//! state-store writes) is measured here as it happens. Serving them over HTTP is the
//! caller's business: [`crate::Farm::register_metrics`] adds them to a registry.
//!
//! Label values are bounded: RPC methods are the service's own names (anything else is
//! `other`), job states are five, and worker names are at most 256 bytes for at most 4096
//! sessions, as the state admits them.

use crate::job::JobState;
use crate::state::State;
use prometheus_client::encoding::{DescriptorEncoder, EncodeMetric};
use prometheus_client::metrics::counter::{ConstCounter, Counter};
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::ConstGauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use std::sync::{Arc, Mutex};

/// The farm's RPCs, whose latency is measured by name.
const METHODS: [&str; 13] = [
    "Register",
    "Work",
    "Heartbeat",
    "Report",
    "ReportFailure",
    "Leave",
    "FetchScene",
    "UploadScene",
    "Submit",
    "Watch",
    "FetchFrame",
    "Cancel",
    "Status",
];

/// An RPC's method name from its path (`Health.Check` and `Health.Watch` for health
/// checking), or `other`: a label value from a bounded set.
pub fn method_label(path: &str) -> &'static str {
    let (service, method) = path
        .trim_start_matches('/')
        .split_once('/')
        .unwrap_or(("", ""));
    match service {
        "rackfocus.v1.RenderFarm" => METHODS.iter().find(|m| **m == method).copied(),
        "grpc.health.v1.Health" => match method {
            "Check" => Some("Health.Check"),
            "Watch" => Some("Health.Watch"),
            _ => None,
        },
        _ => None,
    }
    .unwrap_or("other")
}

/// What the service measures as it runs.
#[derive(Debug)]
pub struct ServiceMetrics {
    /// Seconds from a request's arrival to its response (for a streaming response, to the
    /// start of the stream), by method.
    pub rpc_seconds: Family<Vec<(String, String)>, Histogram>,
    /// Bytes read from and written to accepted connections (TLS included).
    pub bytes_received: Counter,
    pub bytes_sent: Counter,
    /// Seconds a write to the state store took (checkpoints and cancellations).
    pub store_write_seconds: Histogram,
}

impl Default for ServiceMetrics {
    fn default() -> Self {
        ServiceMetrics {
            rpc_seconds: Family::new_with_constructor(|| {
                Histogram::new(exponential_buckets(0.0001, 4.0, 10))
            }),
            bytes_received: Counter::default(),
            bytes_sent: Counter::default(),
            store_write_seconds: Histogram::new(exponential_buckets(0.0005, 4.0, 10)),
        }
    }
}

impl ServiceMetrics {
    pub fn observe_rpc(&self, path: &str, seconds: f64) {
        let labels = vec![("method".to_string(), method_label(path).to_string())];
        self.rpc_seconds.get_or_create(&labels).observe(seconds);
    }
}

/// Reads the state's counters and gauges at each scrape.
pub struct StateCollector {
    pub state: Arc<Mutex<State>>,
    pub clock: std::time::Instant,
}

impl std::fmt::Debug for StateCollector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("StateCollector")
    }
}

/// What one scrape reads from the state, taken under the lock and encoded after it.
#[derive(Default)]
struct Reading {
    jobs: [(&'static str, i64); 5],
    units_queued: i64,
    units_leased: i64,
    units_not_checkpointed: i64,
    checks_pending: i64,
    frames_output_blocked: i64,
    counters: crate::state::Counters,
    workers: Vec<WorkerReading>,
}

/// A live session, labelled by its name and id (names need not be unique).
struct WorkerReading {
    labels: [(&'static str, LabelText); 2],
    samples: u64,
    units_done: u64,
    in_flight: i64,
    since_heartbeat: f64,
}

/// A label value from a client (a worker's name), escaped as the text exposition formats
/// require (`\\`, `\"`, `\n`): prometheus-client writes label values as given, and a
/// name holding a quote could otherwise close the label and add series of its own.
#[derive(Clone, Debug, Hash, PartialEq, Eq)]
struct LabelText(String);

impl prometheus_client::encoding::EncodeLabelValue for LabelText {
    fn encode(
        &self,
        e: &mut prometheus_client::encoding::LabelValueEncoder,
    ) -> Result<(), std::fmt::Error> {
        use std::fmt::Write;
        for c in self.0.chars() {
            match c {
                '\\' => e.write_str("\\\\")?,
                '"' => e.write_str("\\\"")?,
                '\n' => e.write_str("\\n")?,
                c => e.write_char(c)?,
            }
        }
        Ok(())
    }
}

fn state_name(s: JobState) -> usize {
    match s {
        JobState::Queued => 0,
        JobState::Running => 1,
        JobState::Done => 2,
        JobState::Failed => 3,
        JobState::Cancelled => 4,
    }
}

impl StateCollector {
    fn read(&self) -> Reading {
        let st = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let now = self.clock.elapsed().as_millis() as u64;
        let mut r = Reading {
            jobs: [
                ("queued", 0),
                ("running", 0),
                ("done", 0),
                ("failed", 0),
                ("cancelled", 0),
            ],
            ..Default::default()
        };
        for job in st.jobs.values() {
            r.jobs[state_name(job.state)].1 += 1;
            if !job.state.is_terminal() {
                let left = job.spec.units_total().saturating_sub(job.units_done);
                let held = st.units_in_flight_of(job.id()) as u64;
                r.units_queued += left.saturating_sub(held) as i64;
            }
        }
        r.units_leased = st.units_in_flight() as i64;
        r.units_not_checkpointed = st.units_not_checkpointed() as i64;
        r.checks_pending = st.checks_pending() as i64;
        r.frames_output_blocked = st.frames_blocked() as i64;
        r.counters = st.counters;
        for (id, w) in st.workers.iter().filter(|(_, w)| w.lapsed_ms.is_none()) {
            r.workers.push(WorkerReading {
                labels: [
                    ("worker", LabelText(w.name.clone())),
                    ("worker_id", LabelText(id.to_string())),
                ],
                samples: w.stats.samples,
                units_done: w.stats.units_done,
                in_flight: w.leases.values().filter(|l| l.live).count() as i64,
                since_heartbeat: now.saturating_sub(w.last_heartbeat_ms) as f64 / 1000.0,
            });
        }
        r
    }
}

fn counter(e: &mut DescriptorEncoder, name: &str, help: &str, v: u64) -> std::fmt::Result {
    let c = ConstCounter::new(v);
    c.encode(e.encode_descriptor(name, help, None, c.metric_type())?)
}

fn gauge(e: &mut DescriptorEncoder, name: &str, help: &str, v: i64) -> std::fmt::Result {
    let g = ConstGauge::new(v);
    g.encode(e.encode_descriptor(name, help, None, g.metric_type())?)
}

impl prometheus_client::collector::Collector for StateCollector {
    fn encode(&self, mut e: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let r = self.read();
        let g = ConstGauge::new(0i64);
        let mut jobs = e.encode_descriptor("jobs", "Jobs kept, by state", None, g.metric_type())?;
        for (state, n) in r.jobs {
            ConstGauge::new(n).encode(jobs.encode_family(&[("state", state)])?)?;
        }
        gauge(
            &mut e,
            "units_queued",
            "Units of unfinished jobs not yet merged nor held by a worker",
            r.units_queued,
        )?;
        gauge(
            &mut e,
            "units_leased",
            "Units held by workers now",
            r.units_leased,
        )?;
        gauge(
            &mut e,
            "units_not_checkpointed",
            "Units merged since the last checkpoint reached the state store",
            r.units_not_checkpointed,
        )?;
        gauge(
            &mut e,
            "checks_pending",
            "Checked units waiting for their second result",
            r.checks_pending,
        )?;
        gauge(
            &mut e,
            "frames_output_blocked",
            "Finished frames whose file could not be written yet (kept, and tried again)",
            r.frames_output_blocked,
        )?;
        gauge(
            &mut e,
            "workers",
            "Workers with a live session",
            r.workers.len() as i64,
        )?;
        let c = r.counters;
        counter(
            &mut e,
            "units_merged",
            "Results accepted and merged into their frame",
            c.accepted,
        )?;
        counter(
            &mut e,
            "units_retried",
            "Units queued again after a lost lease or a failure",
            c.retried,
        )?;
        counter(
            &mut e,
            "lease_losses",
            "Leases that lapsed without a result",
            c.leases_expired,
        )?;
        counter(
            &mut e,
            "results_duplicate",
            "Results for units already merged, with the same bits",
            c.duplicate,
        )?;
        counter(
            &mut e,
            "results_rejected",
            "Malformed results, or results for units that do not exist",
            c.rejected,
        )?;
        counter(
            &mut e,
            "results_refused",
            "Results that fit no lease of this run",
            c.refused,
        )?;
        counter(
            &mut e,
            "determinism_violations",
            "Results for merged units whose bits differ",
            c.violations,
        )?;
        counter(
            &mut e,
            "backup_leases",
            "Units given to a second worker past their deadline",
            c.backups,
        )?;
        counter(
            &mut e,
            "checks_passed",
            "Checked units whose two results agreed",
            c.checks_passed,
        )?;
        counter(
            &mut e,
            "checks_failed",
            "Checked units whose results disagreed",
            c.checks_failed,
        )?;
        counter(
            &mut e,
            "units_retraced",
            "Units traced again because a quarantined worker had contributed them",
            c.units_retraced,
        )?;
        self.encode_workers(&mut e, &r.workers)
    }
}

impl StateCollector {
    fn encode_workers(
        &self,
        e: &mut DescriptorEncoder,
        workers: &[WorkerReading],
    ) -> std::fmt::Result {
        let c = ConstCounter::new(0u64);
        let g = ConstGauge::new(0i64);
        let mut samples = e.encode_descriptor(
            "session_samples",
            "Samples a worker has traced (rate() gives its samples per second)",
            None,
            c.metric_type(),
        )?;
        for w in workers {
            ConstCounter::new(w.samples).encode(samples.encode_family(&w.labels)?)?;
        }
        let mut units = e.encode_descriptor(
            "session_units_done",
            "Units a worker has reported",
            None,
            c.metric_type(),
        )?;
        for w in workers {
            ConstCounter::new(w.units_done).encode(units.encode_family(&w.labels)?)?;
        }
        let mut held = e.encode_descriptor(
            "session_units_in_flight",
            "Units a worker holds now",
            None,
            g.metric_type(),
        )?;
        for w in workers {
            ConstGauge::new(w.in_flight).encode(held.encode_family(&w.labels)?)?;
        }
        let mut beat = e.encode_descriptor(
            "session_seconds_since_heartbeat",
            "Seconds since a worker's last heartbeat",
            None,
            g.metric_type(),
        )?;
        for w in workers {
            ConstGauge::new(w.since_heartbeat).encode(beat.encode_family(&w.labels)?)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpc_labels_are_the_services_own_method_names() {
        assert_eq!(method_label("/rackfocus.v1.RenderFarm/Report"), "Report");
        assert_eq!(method_label("/grpc.health.v1.Health/Check"), "Health.Check");
        assert_eq!(method_label("/rackfocus.v1.RenderFarm/Watch"), "Watch");
        assert_eq!(method_label("/rackfocus.v1.RenderFarm/Nope"), "other");
        assert_eq!(method_label("/evil.Service/Report"), "other");
        assert_eq!(method_label(""), "other");
        assert_eq!(method_label(&format!("/{}", "x".repeat(10_000))), "other");
    }

    #[test]
    fn label_values_are_escaped() {
        use prometheus_client::encoding::text::encode;
        use prometheus_client::metrics::family::Family;
        use prometheus_client::metrics::gauge::Gauge;
        let f = Family::<[(&'static str, LabelText); 1], Gauge>::default();
        let labels = [("worker", LabelText("a\"} 1\nforged{x=\"\\".into()))];
        f.get_or_create(&labels).set(3);
        let mut r = prometheus_client::registry::Registry::default();
        r.register("g", "g", f);
        let mut out = String::new();
        encode(&mut out, &r).unwrap();
        assert!(
            out.contains(r#"g{worker="a\"} 1\nforged{x=\"\\"} 3"#),
            "{out}"
        );
        assert!(!out.lines().any(|l| l.starts_with("forged")), "{out}");
    }
}
