//! A worker's life: connect, register, hold the work stream, trace, report, heartbeat;
//! start over with backoff when the coordinator goes away or forgets us.

use crate::metrics::Metrics;
use crate::scenes::Scenes;
use crate::{Config, WorkerError};
use rackfocus_core::adaptive::Mask;
use rackfocus_core::render::render_region_masked;
use rackfocus_proto::access::{self, FarmClient};
use rackfocus_proto::v1::{self, report_response::Outcome};
use rackfocus_proto::{encode_film, PROTOCOL_VERSION};
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::task::JoinSet;
use tonic::Code;

/// What a worker did, for its exit line and `status`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Summary {
    pub units_done: u64,
    pub samples: u64,
    pub rays: u64,
    pub scenes_fetched: u64,
    pub scenes_built: u64,
    pub trace_seconds: f64,
    pub duplicates: u64,
    pub conflicts: u64,
    pub failures: u64,
    /// Units traced, delivered or not (a coordinator that died before a result arrived
    /// has it traced again elsewhere).
    pub units_traced: u64,
}

struct Shared {
    pool: rayon::ThreadPool,
    scenes: Scenes,
    m: Arc<Metrics>,
}

impl Shared {
    fn stats(&self) -> v1::WorkerStats {
        let m = &self.m;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        v1::WorkerStats {
            units_done: get(&m.units),
            samples: get(&m.samples),
            rays: get(&m.rays),
            scenes_fetched: get(&m.scenes_fetched),
            scenes_built: get(&m.scenes_built),
            trace_seconds: get(&m.trace_nanos) as f64 * 1e-9,
            units_traced: get(&m.traced),
        }
    }
    fn summary(&self) -> Summary {
        let s = self.stats();
        Summary {
            units_done: s.units_done,
            samples: s.samples,
            rays: s.rays,
            scenes_fetched: s.scenes_fetched,
            scenes_built: s.scenes_built,
            trace_seconds: s.trace_seconds,
            duplicates: self.m.duplicates.load(Ordering::Relaxed),
            conflicts: self.m.conflicts.load(Ordering::Relaxed),
            failures: self.m.failures.load(Ordering::Relaxed),
            units_traced: s.units_traced,
        }
    }
}

/// Shows the worker as registered for as long as its session lasts.
struct Registered(Arc<Metrics>);

impl Registered {
    fn new(m: &Arc<Metrics>) -> Registered {
        m.registered.store(1, Ordering::Relaxed);
        Registered(m.clone())
    }
}

impl Drop for Registered {
    fn drop(&mut self) {
        self.0.registered.store(0, Ordering::Relaxed);
    }
}

/// Counts a unit as held from when it arrives until its task ends, however it ends.
struct Held(Arc<Metrics>);

impl Held {
    fn new(m: &Arc<Metrics>) -> Held {
        m.held.fetch_add(1, Ordering::Relaxed);
        Held(m.clone())
    }
}

impl Drop for Held {
    fn drop(&mut self) {
        self.0.held.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Doubling waits with jitter, reset after a successful registration.
struct Backoff {
    next: Duration,
    max: Duration,
}

impl Backoff {
    fn new(max: Duration) -> Self {
        Backoff {
            next: Duration::from_millis(100),
            max,
        }
    }
    fn step(&mut self) -> Duration {
        let d = self.next;
        self.next = (self.next * 2).min(self.max);
        // Jitter so that a farm's workers do not reconnect in lockstep.
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|t| t.subsec_nanos())
            .unwrap_or(0);
        d + d.mul_f64((nanos % 1000) as f64 / 4000.0)
    }
    fn reset(&mut self) {
        self.next = Duration::from_millis(100);
    }
}

pub async fn run(
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<Summary, WorkerError> {
    let endpoint = config
        .access
        .endpoint(&config.coordinator)
        .map_err(|e| WorkerError::BadUrl(e.to_string()))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.threads)
        .thread_name(|i| format!("rackfocus-trace-{i}"))
        .build()
        .map_err(|e| WorkerError::Threads {
            threads: config.threads,
            message: e.to_string(),
        })?;
    let threads = pool.current_num_threads() as u32;
    let m = config.metrics.clone();
    m.threads.store(threads as i64, Ordering::Relaxed);
    let shared = Arc::new(Shared {
        pool,
        scenes: Scenes::new(config.scene_cache, m.clone()),
        m,
    });
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        shutdown.await;
        let _ = stop_tx.send(true);
    });
    let mut backoff = Backoff::new(config.max_backoff);
    loop {
        if *stop_rx.borrow() {
            break;
        }
        let channel = match endpoint.connect().await {
            Ok(c) => c,
            Err(e) => {
                let chain = rackfocus_proto::error_chain(&e);
                let ca = config.access.ca_pem.is_some();
                let why = access::explain_connect_error(&config.coordinator, &chain, ca);
                if access::is_tls_verdict(&chain) {
                    return Err(WorkerError::Connect {
                        url: config.coordinator.clone(),
                        message: why,
                    });
                }
                let wait = backoff.step();
                tracing::warn!(
                    "cannot reach the coordinator at {}: {why}; retrying in {:.1} s",
                    config.coordinator,
                    wait.as_secs_f64()
                );
                if sleep_or_stop(wait, &stop_rx).await {
                    break;
                }
                continue;
            }
        };
        let client = config.access.client(channel);
        match session(
            &config,
            threads,
            client,
            &shared,
            stop_rx.clone(),
            &mut backoff,
        )
        .await
        {
            Ok(()) => {}
            Err(SessionEnd::Refused(m)) => return Err(WorkerError::Refused(m)),
            Err(SessionEnd::Lost(m)) if access::is_tls_verdict(&m) => {
                return Err(WorkerError::Connect {
                    url: config.coordinator.clone(),
                    message: m,
                });
            }
            Err(SessionEnd::Lost(m)) => {
                if access::speaks_tls(&config.coordinator).await {
                    return Err(WorkerError::Connect {
                        url: config.coordinator.clone(),
                        message: access::PLAINTEXT_TO_TLS.into(),
                    });
                }
                let wait = backoff.step();
                tracing::warn!("{m}; reconnecting in {:.1} s", wait.as_secs_f64());
                if sleep_or_stop(wait, &stop_rx).await {
                    break;
                }
            }
        }
    }
    Ok(shared.summary())
}

/// Sleeps; true if the worker was told to stop meanwhile.
async fn sleep_or_stop(d: Duration, stop: &tokio::sync::watch::Receiver<bool>) -> bool {
    let mut stop = stop.clone();
    if *stop.borrow() {
        return true;
    }
    tokio::select! {
        _ = tokio::time::sleep(d) => *stop.borrow(),
        _ = stop.changed() => true,
    }
}

enum SessionEnd {
    Refused(String),
    Lost(String),
}

/// One registration. Returns Ok when told to stop (after finishing its units and leaving).
async fn session(
    config: &Config,
    threads: u32,
    client: FarmClient,
    shared: &Arc<Shared>,
    mut stop: tokio::sync::watch::Receiver<bool>,
    backoff: &mut Backoff,
) -> Result<(), SessionEnd> {
    let capacity = if config.capacity == 0 {
        2 * threads
    } else {
        config.capacity
    };
    let reg = client
        .clone()
        .register(v1::RegisterRequest {
            name: config.name.clone(),
            threads,
            protocol_version: PROTOCOL_VERSION,
            build_id: config.build_id.clone(),
            capacity,
        })
        .await
        .map_err(|s| match s.code() {
            // Asking again would be refused again (a name the coordinator will not print
            // is one).
            Code::FailedPrecondition
            | Code::Unauthenticated
            | Code::PermissionDenied
            | Code::InvalidArgument => SessionEnd::Refused(s.message().to_string()),
            _ => SessionEnd::Lost(format!(
                "registering failed: {}",
                access::explain_connect_error(
                    &config.coordinator,
                    &access::status_chain(&s),
                    config.access.ca_pem.is_some()
                )
            )),
        })?
        .into_inner();
    let id = reg.worker_id;
    let token: Arc<str> = reg.session_token.clone().into();
    backoff.reset();
    let _registered = Registered::new(&shared.m);
    tracing::info!(
        worker = id,
        threads,
        "registered with {}{}",
        config.coordinator,
        if reg.reproducible {
            ""
        } else {
            " (another build: its jobs are marked not reproducible)"
        }
    );
    let mut units = client
        .clone()
        .work(v1::WorkRequest {
            worker_id: id,
            session_token: token.to_string(),
        })
        .await
        .map_err(|s| SessionEnd::Lost(format!("opening the work stream failed: {}", s.message())))?
        .into_inner();

    // Heartbeats on their own task: tracing never delays them.
    let (lost_tx, mut lost_rx) = tokio::sync::mpsc::channel::<String>(1);
    let heart = {
        let client = client.clone();
        let shared = shared.clone();
        let token = token.clone();
        let every = Duration::from_millis(reg.heartbeat_interval_ms.max(50) as u64);
        let lease = Duration::from_millis(reg.lease_timeout_ms as u64);
        tokio::spawn(async move {
            let mut iv = tokio::time::interval(every);
            let mut last_ok = Instant::now();
            loop {
                iv.tick().await;
                let r = client
                    .clone()
                    .heartbeat(v1::HeartbeatRequest {
                        worker_id: id,
                        stats: Some(shared.stats()),
                        session_token: token.to_string(),
                    })
                    .await;
                match r {
                    Ok(_) => last_ok = Instant::now(),
                    Err(s) if s.code() == Code::NotFound => {
                        let _ = lost_tx.send(s.message().to_string()).await;
                        return;
                    }
                    Err(s) if last_ok.elapsed() > lease => {
                        let _ = lost_tx
                            .send(format!("heartbeats failing: {}", s.message()))
                            .await;
                        return;
                    }
                    Err(_) => {}
                }
            }
        })
    };

    let mut tasks = JoinSet::new();
    let end = loop {
        tokio::select! {
            _ = stop.changed() => break Ok(()),
            m = lost_rx.recv() => break Err(SessionEnd::Lost(m.unwrap_or_default())),
            u = units.message() => match u {
                Ok(Some(unit)) => {
                    let held = Held::new(&shared.m);
                    let work = trace_and_report(client.clone(), shared.clone(), id, token.clone(), unit);
                    tasks.spawn(async move {
                        work.await;
                        drop(held);
                    });
                }
                Ok(None) => break Err(SessionEnd::Lost("the coordinator closed the work stream".into())),
                Err(s) => break Err(SessionEnd::Lost(format!("work stream: {}", s.message()))),
            },
            Some(_) = tasks.join_next(), if !tasks.is_empty() => {}
        }
    };
    if end.is_ok() {
        // Told to stop: finish the units already received and report them, with the work
        // stream still open so the coordinator does not take them back meanwhile.
        let n = tasks.len();
        if n > 0 {
            tracing::info!(worker = id, "finishing {n} units before leaving");
        }
        while tasks.join_next().await.is_some() {}
        // Units that arrived after we stopped reading go back to the queue here.
        let _ = client
            .clone()
            .leave(v1::LeaveRequest {
                worker_id: id,
                session_token: token.to_string(),
            })
            .await;
        drop(units);
    } else {
        drop(units);
        // Lost: whatever is still tracing reports if it can (a late result is still merged
        // when its unit is open).
        tasks.detach_all();
    }
    heart.abort();
    end
}

/// Tells the coordinator why a unit could not be traced (it counts towards the unit's
/// failure limit).
async fn report_failure(
    client: &FarmClient,
    shared: &Shared,
    worker: u64,
    token: &str,
    unit: &v1::WorkUnit,
    message: String,
) {
    shared.m.failures.fetch_add(1, Ordering::Relaxed);
    tracing::error!(job = unit.job_id, unit = unit.unit_id, "{message}");
    let _ = client
        .clone()
        .report_failure(v1::UnitFailure {
            worker_id: worker,
            job_id: unit.job_id,
            unit_id: unit.unit_id,
            attempt: unit.attempt,
            message,
            session_token: token.to_string(),
            run_id: unit.run_id,
        })
        .await;
}

/// Traces one unit on the pool and reports it (or why it could not be traced).
async fn trace_and_report(
    client: FarmClient,
    shared: Arc<Shared>,
    worker: u64,
    token: Arc<str>,
    unit: v1::WorkUnit,
) {
    let ov = unit.overrides.clone().unwrap_or_default();
    let scene = match shared
        .scenes
        .get(&client, &unit.scene_hash, &token, &ov)
        .await
    {
        Ok(Ok(s)) => s,
        Ok(Err(message)) => {
            let message = format!("cannot load the scene: {message}");
            report_failure(&client, &shared, worker, &token, &unit, message).await;
            return;
        }
        Err(s) => {
            // Transport trouble: the lease lapses or the stream closes, and the unit is
            // given out again.
            tracing::warn!(job = unit.job_id, "cannot fetch the scene: {}", s.message());
            return;
        }
    };
    let tile = unit.tile.unwrap_or_default();
    let region = rackfocus_core::Region {
        x0: tile.x0,
        y0: tile.y0,
        width: tile.width,
        height: tile.height,
        s0: unit.s0,
        s1: unit.s1.max(unit.s0),
    };
    let mask = if unit.pixel_mask.is_empty() {
        None
    } else {
        match Mask::from_tile_bytes(&unit.pixel_mask, tile.width, tile.height) {
            Some(m) => Some(m),
            None => {
                let message = format!(
                    "the unit's pixel mask has {} bytes (or stray bits); a {}x{} tile needs {}",
                    unit.pixel_mask.len(),
                    tile.width,
                    tile.height,
                    (tile.width as u64 * tile.height as u64).div_ceil(8)
                );
                report_failure(&client, &shared, worker, &token, &unit, message).await;
                return;
            }
        }
    };
    let (tx, rx) = tokio::sync::oneshot::channel();
    let frame = unit.frame;
    let scene2 = scene.clone();
    shared.pool.spawn(move || {
        let t0 = Instant::now();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            render_region_masked(&scene2, frame, &region, mask.as_ref(), None)
        }));
        let _ = tx.send((r, t0.elapsed()));
    });
    let Ok((traced, took)) = rx.await else {
        return;
    };
    shared.m.traced.fetch_add(1, Ordering::Relaxed);
    let (film, stats) = match traced {
        Ok(x) => x,
        Err(_) => {
            let message = format!(
                "tracing panicked (frame {frame}, tile {}x{} at {},{}, samples {}..{}); \
                 replay one sample with `rackfocus render --frame {frame} --debug-sample {},{},{}`",
                region.width,
                region.height,
                region.x0,
                region.y0,
                region.s0,
                region.s1,
                region.x0,
                region.y0,
                region.s0
            );
            report_failure(&client, &shared, worker, &token, &unit, message).await;
            return;
        }
    };
    let (pixel_sums, aov_sums) = encode_film(&film);
    let result = v1::UnitResult {
        worker_id: worker,
        job_id: unit.job_id,
        unit_id: unit.unit_id,
        attempt: unit.attempt,
        frame,
        tile: Some(tile),
        s0: region.s0,
        s1: region.s1,
        pixel_sums: pixel_sums.into(),
        aov_sums: aov_sums.into(),
        invalid_samples: film.invalid_samples(),
        rays: stats.rays,
        trace_seconds: took.as_secs_f64(),
        session_token: token.to_string(),
        run_id: unit.run_id,
        scene_hash: unit.scene_hash.clone(),
    };
    deliver(&client, &shared, &unit, result, stats.samples, took).await;
}

/// Reports a traced unit, retrying briefly when it cannot be delivered (after that the
/// lease lapses and the unit is traced again elsewhere), and counts it once delivered.
async fn deliver(
    client: &FarmClient,
    shared: &Shared,
    unit: &v1::WorkUnit,
    result: v1::UnitResult,
    samples: u64,
    took: Duration,
) {
    let mut wait = Duration::from_millis(100);
    for _ in 0..5 {
        match client.clone().report(result.clone()).await {
            Ok(r) => {
                match r.into_inner().outcome() {
                    Outcome::Accepted | Outcome::Dropped => {}
                    Outcome::Duplicate => {
                        shared.m.duplicates.fetch_add(1, Ordering::Relaxed);
                    }
                    Outcome::Conflict => {
                        shared.m.conflicts.fetch_add(1, Ordering::Relaxed);
                        tracing::error!(
                            job = unit.job_id,
                            unit = unit.unit_id,
                            "the coordinator holds different bits for this unit"
                        );
                    }
                    Outcome::Unspecified => {}
                }
                shared.m.units.fetch_add(1, Ordering::Relaxed);
                shared.m.samples.fetch_add(samples, Ordering::Relaxed);
                shared.m.rays.fetch_add(result.rays, Ordering::Relaxed);
                shared
                    .m
                    .trace_nanos
                    .fetch_add(took.as_nanos() as u64, Ordering::Relaxed);
                return;
            }
            Err(s)
                if matches!(
                    s.code(),
                    Code::InvalidArgument
                        | Code::NotFound
                        | Code::FailedPrecondition
                        | Code::PermissionDenied
                ) =>
            {
                tracing::error!(
                    job = unit.job_id,
                    unit = unit.unit_id,
                    "result refused: {}",
                    s.message()
                );
                return;
            }
            Err(_) => {
                tokio::time::sleep(wait).await;
                wait *= 2;
            }
        }
    }
}
