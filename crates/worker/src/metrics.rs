//! A worker's counters, kept live: sent to the coordinator in every heartbeat, returned as
//! the [`crate::Summary`] when the worker exits, and read by a Prometheus scrape
//! (`rackfocus worker --metrics-listen`) through the [`Collector`] below.

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeMetric};
use prometheus_client::metrics::counter::ConstCounter;
use prometheus_client::metrics::gauge::ConstGauge;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};

/// Shared by the worker and whoever reads its metrics: give the same `Arc` to
/// [`crate::Config::metrics`] and to a registry.
#[derive(Debug, Default)]
pub struct Metrics {
    pub(crate) units: AtomicU64,
    pub(crate) samples: AtomicU64,
    pub(crate) rays: AtomicU64,
    pub(crate) duplicates: AtomicU64,
    pub(crate) conflicts: AtomicU64,
    pub(crate) failures: AtomicU64,
    pub(crate) trace_nanos: AtomicU64,
    /// Units traced, whether or not their result could be delivered.
    pub(crate) traced: AtomicU64,
    pub(crate) scenes_fetched: AtomicU64,
    pub(crate) scenes_built: AtomicU64,
    /// Units received and not yet reported.
    pub(crate) held: AtomicI64,
    /// 1 while registered with a coordinator.
    pub(crate) registered: AtomicI64,
    pub(crate) threads: AtomicI64,
}

fn get(a: &AtomicU64) -> u64 {
    a.load(Ordering::Relaxed)
}

impl Collector for Metrics {
    fn encode(&self, mut e: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let counters = [
            ("units_done", "Units traced and reported", get(&self.units)),
            (
                "units_traced",
                "Units traced, delivered or not",
                get(&self.traced),
            ),
            (
                "samples",
                "Samples traced in reported units (rate() gives samples per second)",
                get(&self.samples),
            ),
            ("rays", "Rays traced in reported units", get(&self.rays)),
            (
                "results_duplicate",
                "Reports the coordinator already had",
                get(&self.duplicates),
            ),
            (
                "results_conflict",
                "Reports whose bits differed from the coordinator's",
                get(&self.conflicts),
            ),
            (
                "unit_failures",
                "Units that could not be traced (reported as failures)",
                get(&self.failures),
            ),
            (
                "scenes_fetched",
                "Scene bundles fetched from the coordinator",
                get(&self.scenes_fetched),
            ),
            (
                "scenes_built",
                "Scenes parsed and built",
                get(&self.scenes_built),
            ),
        ];
        for (name, help, v) in counters {
            let c = ConstCounter::new(v);
            c.encode(e.encode_descriptor(name, help, None, c.metric_type())?)?;
        }
        let t = ConstCounter::new(get(&self.trace_nanos) as f64 * 1e-9);
        t.encode(e.encode_descriptor(
            "trace_seconds",
            "Seconds spent tracing reported units, summed over threads",
            None,
            t.metric_type(),
        )?)?;
        let gauges = [
            (
                "units_held",
                "Units received and not yet reported",
                &self.held,
            ),
            (
                "registered",
                "1 while registered with a coordinator",
                &self.registered,
            ),
            ("threads", "Tracing threads", &self.threads),
        ];
        for (name, help, v) in gauges {
            let g = ConstGauge::new(v.load(Ordering::Relaxed));
            g.encode(e.encode_descriptor(name, help, None, g.metric_type())?)?;
        }
        Ok(())
    }
}
