//! The gRPC service. Handlers check what arrives, take the state's lock for a short
//! bookkeeping step, and turn every error into a `tonic::Status` here, at the edge.
//!
//! - `mod.rs`: the `Farm` (opening the state, serving, the reaper and checkpoint tasks).
//! - `rpc`: the `RenderFarm` handlers.
//! - `auth`: the tower layer that checks every request's token and role.
//! - `checks`: what a result or a submit must satisfy before the state sees it.
//! - `conns`: every accepted connection, its greeting, the cap on them and who is closed
//!   at it; each request as its connection's activity; the cap on health watches.
//! - `tls`: the TLS acceptor both listeners use.
//! - `files`: frame files, job folders, files streamed in chunks.
//! - `observe`: RPC latency and bytes on the wire, for the metrics.
//! - `web`: the live view.

mod auth;
mod conns;
mod files;
mod observe;
mod rpc;
mod tls;
mod validate;
mod web;

pub use auth::Tokens;
use files::{frame_path, highest_job_dir, write_frame_files};
use validate::report_status;

use crate::metrics::{ServiceMetrics, StateCollector};
use crate::scenes::Scenes;
use crate::state::{FrameReady, ReportError, Rules, State};
use crate::store::Store;
use crate::{checkpoint, Config, CoordinatorError};
use rackfocus_proto::v1;
use rackfocus_proto::v1::render_farm_server::RenderFarmServer;
use rackfocus_proto::MAX_MESSAGE_BYTES;
use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::sync::{watch, Semaphore};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::Status;

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

/// HTTP/2 streams one connection may have open at once (a worker needs a handful; more
/// wait on the client's side).
const MAX_STREAMS_PER_CONNECTION: u32 = 100;

/// Longest wait between two tries of a frame that could not be written.
const WRITE_RETRY_MAX: Duration = Duration::from_secs(10);

/// Jobs a `Status` answer lists unless asked for fewer, and at most.
const STATUS_JOBS: usize = 100;
const STATUS_JOBS_MAX: usize = 1000;

/// The coordinator service. Cheap to clone: everything is shared.
#[derive(Clone)]
pub struct Farm {
    state: Arc<Mutex<State>>,
    store: Arc<Store>,
    scenes: Arc<Scenes>,
    config: Arc<Config>,
    clock: Instant,
    /// Lowest job id the output folder allows (above every `job-N` folder found there).
    id_floor: Arc<Mutex<u64>>,
    /// Uploads and scene checks held in memory at once.
    loads: Arc<Semaphore>,
    /// Turns true when the coordinator stops; long-lived streams watch it.
    stopping: watch::Receiver<bool>,
    stop: Arc<watch::Sender<bool>>,
    metrics: Arc<ServiceMetrics>,
    /// The live view: on once `serve_web` runs; pictures of the last frames written.
    web_on: Arc<std::sync::atomic::AtomicBool>,
    recent: Arc<web::RecentFrames>,
    /// Held by the one store write in progress, from taking its snapshot to acting on its
    /// commit: writes reach the store in the order their snapshots were taken.
    writing: Arc<Mutex<()>>,
    /// Wakes the checkpointer before its interval: a quarantine waits for its commit, and
    /// a frame that could not be written is stored whole.
    urgent: Arc<tokio::sync::Notify>,
    /// Wakes the decider: an adaptive stage is complete and waits to be decided.
    decide: Arc<tokio::sync::Notify>,
    /// The gRPC listener's connections, and the health watches open.
    conns: Arc<conns::Conns>,
    health_watches: Arc<std::sync::atomic::AtomicUsize>,
}

fn lock(m: &Mutex<State>) -> MutexGuard<'_, State> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Farm {
    /// Opens the state folder and the output folder, and restores every kept job.
    pub fn open(config: Config) -> Result<Farm, CoordinatorError> {
        let out = &config.output_dir;
        let out_err = |error| CoordinatorError::OutputDir {
            path: out.clone(),
            error,
        };
        std::fs::create_dir_all(out).map_err(out_err)?;
        let floor = highest_job_dir(out).map_err(out_err)? + 1;
        let state_dir = config.state_dir();
        if floor > 1 && !config.fresh_state {
            crate::store::expect_state(&state_dir, out, floor - 1)?;
        }
        let (store, run_id) = Store::open(&state_dir, &config.build_id)?;
        let scenes = Scenes::open(state_dir.join("scenes"), config.upload_ttl).map_err(|e| {
            crate::StoreError::Dir {
                path: state_dir.clone(),
                message: format!("scenes folder: {e}"),
            }
        })?;
        let mut state = State::new(Rules::from_config(&config), run_id);
        let mut key = [0u8; 8];
        getrandom::fill(&mut key).map_err(|e| crate::StoreError::Dir {
            path: state_dir.clone(),
            message: format!("no randomness for the check key: {e}"),
        })?;
        state.check_key = u64::from_le_bytes(key);
        for stored in store.load()? {
            let id = stored.spec.id;
            let job =
                crate::store::restore_job(stored, |n| frame_path(out, id, n, "exr").is_file());
            if !job.state.is_terminal() {
                tracing::info!(
                    job = id,
                    units_done = job.units_done,
                    units_total = job.spec.units_total(),
                    "resuming job"
                );
            }
            state.add_job(job);
        }
        let (stop, stopping) = watch::channel(false);
        let max_connections = match config.max_connections {
            0 => conns::default_max_connections(),
            n => n,
        };
        Ok(Farm {
            state: Arc::new(Mutex::new(state)),
            store: Arc::new(store),
            scenes: Arc::new(scenes),
            config: Arc::new(config),
            clock: Instant::now(),
            id_floor: Arc::new(Mutex::new(floor)),
            loads: Arc::new(Semaphore::new(2)),
            stopping,
            stop: Arc::new(stop),
            metrics: Arc::new(ServiceMetrics::default()),
            web_on: Default::default(),
            recent: Default::default(),
            writing: Default::default(),
            urgent: Default::default(),
            decide: Default::default(),
            conns: conns::Conns::new(max_connections),
            health_watches: Default::default(),
        })
    }

    /// Adds the farm's metrics to `registry` (names in docs/metrics.md): the state's
    /// counters and gauges, read at each scrape, and the service's RPC latency, bytes and
    /// state-store write times.
    pub fn register_metrics(&self, registry: &mut prometheus_client::registry::Registry) {
        let m = &self.metrics;
        registry.register(
            "rpc_duration_seconds",
            "Seconds from a request's arrival to its response (for streams, to the stream's start), by method",
            m.rpc_seconds.clone(),
        );
        registry.register(
            "received_bytes",
            "Bytes read from accepted connections, TLS included",
            m.bytes_received.clone(),
        );
        registry.register(
            "sent_bytes",
            "Bytes written to accepted connections, TLS included",
            m.bytes_sent.clone(),
        );
        registry.register(
            "store_write_seconds",
            "Seconds a write to the state store took (checkpoints, cancellations)",
            m.store_write_seconds.clone(),
        );
        registry.register_collector(Box::new(StateCollector {
            state: self.state.clone(),
            clock: self.clock,
        }));
        registry.register_collector(Box::new(conns::ConnCollector(self.conns.clone())));
    }

    /// Writes `snap` to the state store on a blocking thread, timing it, in turn with the
    /// checkpoints (for the state changes written at once: cancel).
    async fn write_store(&self, snap: crate::store::Snapshot) -> Result<(), crate::StoreError> {
        let farm = self.clone();
        tokio::task::spawn_blocking(move || {
            let _turn = farm.writing.lock().unwrap_or_else(|e| e.into_inner());
            farm.timed_write(&snap)
        })
        .await
        .expect("the store write task does not panic")
    }

    fn timed_write(&self, snap: &crate::store::Snapshot) -> Result<(), crate::StoreError> {
        let t0 = Instant::now();
        let r = self.store.write(snap);
        self.metrics
            .store_write_seconds
            .observe(t0.elapsed().as_secs_f64());
        r
    }

    fn now(&self) -> u64 {
        self.clock.elapsed().as_millis() as u64
    }

    fn state(&self) -> MutexGuard<'_, State> {
        lock(&self.state)
    }

    /// A snapshot of the state, for tests and tools that run the farm in-process.
    pub fn with_state<R>(&self, f: impl FnOnce(&State) -> R) -> R {
        f(&self.state())
    }

    /// Writes what changed since the last checkpoint; returns how long the write took.
    async fn checkpoint(&self) -> Duration {
        let in_use = self.state().scenes_in_use();
        let scenes = self.scenes.clone();
        let _ = tokio::task::spawn_blocking(move || scenes.expire(&in_use)).await;
        self.checkpoint_only().await
    }

    /// A checkpoint, whole on one blocking thread: from the snapshot to acting on its
    /// commit, so a task that stops waiting cannot leave a commit unacted on.
    async fn checkpoint_only(&self) -> Duration {
        let farm = self.clone();
        tokio::task::spawn_blocking(move || {
            let _turn = farm.writing.lock().unwrap_or_else(|e| e.into_inner());
            let snap = checkpoint::take(&mut farm.state(), farm.config.keep_finished);
            if snap.is_empty() {
                return Duration::ZERO;
            }
            let t0 = Instant::now();
            let r = farm.timed_write(&snap);
            let now = farm.now();
            let mut st = farm.state();
            match r {
                Ok(()) => checkpoint::committed(&mut st, &snap, now),
                Err(e) => {
                    tracing::error!("checkpoint failed (retried at the next one): {e}");
                    checkpoint::unwrite(&mut st, &snap);
                }
            }
            t0.elapsed()
        })
        .await
        .unwrap_or_default()
    }

    /// Serves on `listener` until `shutdown`, with gRPC health checking.
    pub async fn serve(
        self,
        listener: tokio::net::TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), CoordinatorError> {
        self.config.check_exposure(
            listener
                .local_addr()
                .map_err(|e| CoordinatorError::Tls(format!("the listener has no address: {e}")))?,
        )?;
        let (reporter, health) = tonic_health::server::health_reporter();
        reporter.set_serving::<RenderFarmServer<Farm>>().await;
        let reaper = self.spawn_reaper();
        let checkpointer = self.spawn_checkpointer();
        let decider = self.spawn_decider();
        // Frames every unit of which was merged before a restart: written now.
        let complete = self.state().complete_restored();
        for ready in complete {
            self.write_frame(ready);
        }
        let svc = RenderFarmServer::new(self.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let listen = Arc::new(conns::Listen {
            conns: self.conns.clone(),
            tls: match &self.config.tls {
                Some(t) => Some(tls::acceptor(t, b"h2", "TLS")?),
                None => None,
            },
            greeting: conns::Greeting::Http2,
            metrics: self.metrics.clone(),
        });
        // Greeted connections, handed to tonic as they come.
        let (ready_tx, ready_rx) = tokio::sync::mpsc::unbounded_channel::<conns::Conn>();
        let acceptor = tokio::spawn(conns::accept_loop(
            listener,
            listen,
            move |c| {
                let _ = ready_tx.send(c);
            },
            self.stopping.clone(),
        ));
        let incoming = tokio_stream::StreamExt::map(
            tokio_stream::wrappers::UnboundedReceiverStream::new(ready_rx),
            Ok::<_, std::io::Error>,
        );
        let (graceful_tx, graceful_rx) = tokio::sync::oneshot::channel::<()>();
        let tokens = self.config.tokens.clone();
        let activity = conns::ActivityLayer {
            conns: self.conns.clone(),
            watches: self.health_watches.clone(),
        };
        let server = tonic::transport::Server::builder()
            .http2_keepalive_interval(Some(Duration::from_secs(5)))
            .http2_keepalive_timeout(Some(Duration::from_secs(10)))
            .max_concurrent_streams(Some(MAX_STREAMS_PER_CONNECTION))
            .http2_max_header_list_size(Some(64 << 10))
            .layer(observe::TimingLayer(self.metrics.clone()))
            .layer(tower::util::option_layer(
                tokens.map(|t| auth::AuthLayer(Arc::new(t))),
            ))
            .layer(activity)
            .add_service(health)
            .add_service(svc)
            .serve_with_incoming_shutdown(incoming, async {
                let _ = graceful_rx.await;
            });
        tokio::pin!(server);
        let served = tokio::select! {
            r = &mut server => r,
            _ = shutdown => {
                tracing::info!("shutting down: closing the work streams");
                reporter.set_not_serving::<RenderFarmServer<Farm>>().await;
                self.state().shut_down();
                let _ = self.stop.send(true);
                let _ = graceful_tx.send(());
                if tokio::time::timeout(Duration::from_secs(3), &mut server).await.is_err() {
                    tracing::warn!("connections still open after 3 s; stopping anyway");
                }
                Ok(())
            }
        };
        reaper.abort();
        checkpointer.abort();
        decider.abort();
        acceptor.abort();
        // The last checkpoint: a restart resumes from exactly here.
        self.checkpoint().await;
        self.store.close();
        served?;
        Ok(())
    }

    fn spawn_reaper(&self) -> tokio::task::JoinHandle<()> {
        let farm = self.clone();
        let mut stopping = self.stopping.clone();
        tokio::spawn(async move {
            let tick = (farm.config.lease_timeout / 8)
                .clamp(Duration::from_millis(20), Duration::from_millis(250));
            let mut iv = tokio::time::interval(tick);
            loop {
                tokio::select! {
                    _ = iv.tick() => {}
                    _ = stopping.changed() => break,
                }
                let now = farm.now();
                farm.state().expire(now);
            }
        })
    }

    /// Checkpoints every interval, or ten times the last write's duration if longer (so
    /// writing never takes more than a tenth of the time), and at once when woken.
    fn spawn_checkpointer(&self) -> tokio::task::JoinHandle<()> {
        let farm = self.clone();
        tokio::spawn(async move {
            let mut wait = farm.config.checkpoint_interval;
            loop {
                let took = tokio::select! {
                    _ = tokio::time::sleep(wait) => farm.checkpoint().await,
                    _ = farm.urgent.notified() => farm.checkpoint_only().await,
                };
                wait = farm.config.checkpoint_interval.max(took * 10);
            }
        })
    }

    /// After a report of job `job`: wakes the checkpointer when the state has decided
    /// something that waits for the store (a quarantine), and the decider when one of the
    /// job's adaptive stages is complete (other ways a stage completes, a check settled
    /// by another path, wait for the decider's quarter-second look).
    fn commit_soon(&self, st: &State, job: u64) {
        if !st.quarantines_pending.is_empty() {
            self.urgent.notify_one();
        }
        if st.decision_due(job) {
            self.decide.notify_one();
        }
    }

    /// Decides adaptive stage boundaries off the lock (`state::stages`), one at a time, when
    /// woken and every quarter second (whatever completed a stage, it is decided).
    fn spawn_decider(&self) -> tokio::task::JoinHandle<()> {
        let farm = self.clone();
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    _ = farm.decide.notified() => {}
                    _ = tokio::time::sleep(Duration::from_millis(250)) => {}
                }
                loop {
                    let due = farm.state().take_decisions();
                    if due.is_empty() {
                        break;
                    }
                    for d in due {
                        let decided = tokio::task::spawn_blocking(move || d.run())
                            .await
                            .expect("a stage decision does not panic");
                        let now = farm.now();
                        let ready = farm.state().decided(decided, now);
                        if let Some(ready) = ready {
                            farm.write_frame(ready);
                        }
                    }
                }
            }
        })
    }

    /// Writes a complete frame's files, off the async threads. A write that fails does
    /// not fail the job: the film goes back to the state (and, whole, to the store at the
    /// next checkpoint) and the write is tried again, from a quarter second up to every
    /// [`WRITE_RETRY_MAX`], until it succeeds or the job is cancelled.
    fn write_frame(&self, ready: FrameReady) {
        let farm = self.clone();
        tokio::spawn(async move { farm.write_until_done(ready).await });
    }

    async fn write_until_done(&self, mut ready: FrameReady) {
        let (job, fi, number) = (ready.job, ready.frame_index, ready.number);
        let mut wait = Duration::from_millis(250);
        let mut stopping = self.stopping.clone();
        let mut last_error = String::new();
        loop {
            let farm = self.clone();
            let (back, result) = tokio::task::spawn_blocking(move || {
                // The film put together off the lock; its tiles are let go meanwhile, and
                // cut again only if the write fails and the frame waits.
                let tile = ready.film.tile();
                let film = std::mem::take(&mut ready.film).to_film();
                let r = write_frame_files(&farm.config.output_dir, &ready, &film);
                if r.is_ok() && farm.web_on.load(std::sync::atomic::Ordering::Relaxed) {
                    farm.keep_picture(&ready, &film);
                }
                if r.is_err() {
                    ready.film = crate::sums::Sums::from_film(&film, tile);
                }
                (ready, r)
            })
            .await
            .expect("the frame writer does not panic");
            let now = self.now();
            let e = match result {
                Ok(p) => {
                    let mut st = self.state();
                    match st
                        .jobs
                        .get(&job)
                        .and_then(|j| j.frames[fi as usize].blocked.clone())
                    {
                        Some(b) => tracing::info!(
                            job,
                            frame = number,
                            "wrote {} (the output was blocked for {:.0} s, {} failed tries)",
                            p.display(),
                            now.saturating_sub(b.since_ms) as f64 / 1000.0,
                            b.attempts
                        ),
                        None => tracing::info!(job, frame = number, "wrote {}", p.display()),
                    }
                    st.frame_written(job, fi, now);
                    return;
                }
                Err(e) => e,
            };
            let attempts = {
                let mut st = self.state();
                if !st.frame_blocked(back, e.clone(), now) {
                    return;
                }
                st.jobs[&job].frames[fi as usize]
                    .blocked
                    .as_ref()
                    .map_or(1, |b| b.attempts)
            };
            self.urgent.notify_one();
            if e != last_error {
                tracing::error!(
                    job,
                    frame = number,
                    "{e}; the frame is kept and tried again until it can be written"
                );
                last_error = e;
            } else if attempts % 30 == 0 {
                tracing::warn!(
                    job,
                    frame = number,
                    attempts,
                    "still cannot write the frame: {e}"
                );
            }
            tokio::select! {
                _ = tokio::time::sleep(wait) => {}
                _ = stopping.changed() => return,
            }
            wait = (wait * 2).min(WRITE_RETRY_MAX);
            match self.state().take_blocked(job, fi) {
                Some(r) => ready = r,
                None => return,
            }
        }
    }

    /// Keeps a written frame's picture for the live view.
    fn keep_picture(&self, ready: &FrameReady, film: &rackfocus_core::film::Film) {
        let p = ready.preview.unwrap_or(crate::job::Preview {
            exposure: 0.0,
            tonemap: rackfocus_core::scene::Tonemap::Clamp,
        });
        let bytes = rackfocus_core::output::to_srgb8(&film.rgb(), p.exposure, p.tonemap);
        match rackfocus_core::output::png_rgb8(film.width, film.height, &bytes) {
            Ok(png) => self.recent.keep(web::Recent {
                job: ready.job,
                frame: ready.number,
                png: Arc::new(png),
            }),
            Err(e) => tracing::warn!(job = ready.job, "no picture for the live view: {e}"),
        }
    }

    fn frame_path(&self, job: u64, frame: u32, ext: &str) -> PathBuf {
        frame_path(&self.config.output_dir, job, frame, ext)
    }

    /// A job id no one has used: durable in the store, and its `job-N` folder created here
    /// (exclusively, so no other coordinator's frames are ever overwritten).
    fn new_job_id(&self) -> Result<u64, Status> {
        let mut floor = self.id_floor.lock().unwrap_or_else(|e| e.into_inner());
        for _ in 0..1000 {
            let id = self
                .store
                .next_job_id(*floor)
                .map_err(|e| Status::internal(e.to_string()))?;
            *floor = id + 1;
            let dir = self.config.output_dir.join(format!("job-{id}"));
            match std::fs::create_dir(&dir) {
                Ok(()) => return Ok(id),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => {
                    return Err(Status::internal(format!("{}: {e}", dir.display())));
                }
            }
        }
        Err(Status::internal(
            "no free job folder in the output folder after 1000 tries",
        ))
    }

    /// The session a worker RPC names, checked against its `worker_id` field (0: unset).
    fn session(&self, token: &str, worker_id: u64, live: bool) -> Result<u64, ReportError> {
        let id = self.state().session(token, live)?;
        if worker_id != 0 && worker_id != id {
            return Err(ReportError::NoLease(format!(
                "worker_id {worker_id} is not the session's worker {id}"
            )));
        }
        Ok(id)
    }

    fn refuse(&self, e: ReportError, r: &v1::UnitResult) -> Status {
        let mut st = self.state();
        match e {
            ReportError::NoSession(_) | ReportError::NoLease(_) => st.counters.refused += 1,
            _ => st.counters.rejected += 1,
        }
        drop(st);
        tracing::warn!(
            worker = r.worker_id,
            job = r.job_id,
            unit = r.unit_id,
            "result refused: {e}"
        );
        report_status(e)
    }
}

/// A worker's `Work` stream. Dropping it (the worker's connection closed, or the worker was
/// forgotten and its sender dropped) takes the worker's leases back at once.
struct WorkStream {
    rx: ReceiverStream<Result<v1::WorkUnit, Status>>,
    farm: Farm,
    worker: u64,
    stream: u64,
}

impl Stream for WorkStream {
    type Item = Result<v1::WorkUnit, Status>;
    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        Pin::new(&mut self.rx).poll_next(cx)
    }
}

impl Drop for WorkStream {
    fn drop(&mut self) {
        let now = self.farm.now();
        self.farm.state().detach(self.worker, self.stream, now);
    }
}
