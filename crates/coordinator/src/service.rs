//! The gRPC service. Handlers check what arrives, take the state's lock for a short
//! bookkeeping step, and turn every error into a `tonic::Status` here, at the edge.

use crate::job::{frame_bytes, Job, JobOverrides, JobSpec, Plan, Preview};
use crate::scenes::{valid_hash, Scenes};
use crate::state::{bounded, FrameReady, ReportError, Rules, State, MAX_NAME_BYTES, MAX_SESSIONS};
use crate::store::Store;
use crate::{checkpoint, Config, CoordinatorError};
use rackfocus_core::scene::format::Tonemap;
use rackfocus_proto::v1::render_farm_server::{RenderFarm, RenderFarmServer};
use rackfocus_proto::v1::{self, report_response::Outcome};
use rackfocus_proto::{
    decode_film, unit_digest, Assembler, SceneBundleExt, CHUNK_BYTES, MAX_MESSAGE_BYTES, MAX_TILE,
    PROTOCOL_VERSION,
};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch, Semaphore};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::{Request, Response, Status, Streaming};

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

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
}

fn lock(m: &Mutex<State>) -> MutexGuard<'_, State> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The highest `N` of the `job-N` folders in the output folder.
fn highest_job_dir(dir: &Path) -> std::io::Result<u64> {
    let mut max = 0;
    for e in std::fs::read_dir(dir)? {
        let name = e?.file_name();
        if let Some(n) = name
            .to_str()
            .and_then(|s| s.strip_prefix("job-"))
            .and_then(|n| n.parse::<u64>().ok())
        {
            max = max.max(n);
        }
    }
    Ok(max)
}

fn frame_path(dir: &Path, job: u64, frame: u32, ext: &str) -> PathBuf {
    dir.join(format!("job-{job}"))
        .join(format!("frame_{frame:04}.{ext}"))
}

impl Farm {
    /// Opens the state folder and the output folder, and restores every kept job.
    pub fn open(config: Config) -> Result<Farm, CoordinatorError> {
        let out = &config.output_dir;
        let out_err = |source| CoordinatorError::OutputDir {
            path: out.clone(),
            source,
        };
        std::fs::create_dir_all(out).map_err(out_err)?;
        let floor = highest_job_dir(out).map_err(out_err)? + 1;
        let state_dir = config.state_dir();
        let (store, run_id) = Store::open(&state_dir, &config.build_id)?;
        let scenes = Scenes::open(state_dir.join("scenes"), config.upload_ttl).map_err(|e| {
            crate::StoreError::Dir {
                path: state_dir.clone(),
                message: format!("scenes folder: {e}"),
            }
        })?;
        let rules = Rules {
            max_lease_losses: config.max_lease_losses,
            lease_timeout_ms: config.lease_timeout.as_millis() as u64,
            backup_factor: config.backup_factor,
            frame_budget: config.frame_budget(),
        };
        let mut state = State::new(rules, run_id);
        for stored in store.load()? {
            let id = stored.spec.id;
            let job =
                crate::store::restore_job(stored, |n| frame_path(out, id, n, "exr").is_file());
            for f in &job.frames {
                if f.merge.is_some() {
                    state.open_bytes += frame_bytes(&job.spec.layout, job.spec.aovs);
                }
            }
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
        })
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
        let snap = checkpoint::take(&mut self.state(), self.config.keep_finished);
        if snap.is_empty() {
            self.state().merged_in_checkpoint = 0;
            return Duration::ZERO;
        }
        let t0 = Instant::now();
        let store = self.store.clone();
        let (snap, r) = tokio::task::spawn_blocking(move || {
            let r = store.write(&snap);
            (snap, r)
        })
        .await
        .expect("the checkpoint task does not panic");
        let mut st = self.state();
        match r {
            Ok(()) => st.merged_in_checkpoint = 0,
            Err(e) => {
                tracing::error!("checkpoint failed (retried at the next one): {e}");
                checkpoint::unwrite(&mut st, &snap);
            }
        }
        t0.elapsed()
    }

    /// Serves on `listener` until `shutdown`, with gRPC health checking.
    pub async fn serve(
        self,
        listener: tokio::net::TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), CoordinatorError> {
        let (reporter, health) = tonic_health::server::health_reporter();
        reporter.set_serving::<RenderFarmServer<Farm>>().await;
        let reaper = self.spawn_reaper();
        let checkpointer = self.spawn_checkpointer();
        let svc = RenderFarmServer::new(self.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        // Small answers go out at once: with Nagle's algorithm an answer can wait ~40 ms
        // for the client's delayed acknowledgement of the previous one.
        let incoming = tokio_stream::StreamExt::map(
            tokio_stream::wrappers::TcpListenerStream::new(listener),
            |s| {
                s.inspect(|s| {
                    let _ = s.set_nodelay(true);
                })
            },
        );
        let (graceful_tx, graceful_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tonic::transport::Server::builder()
            .http2_keepalive_interval(Some(Duration::from_secs(5)))
            .http2_keepalive_timeout(Some(Duration::from_secs(10)))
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
    /// writing never takes more than a tenth of the time).
    fn spawn_checkpointer(&self) -> tokio::task::JoinHandle<()> {
        let farm = self.clone();
        tokio::spawn(async move {
            let mut wait = farm.config.checkpoint_interval;
            loop {
                tokio::time::sleep(wait).await;
                let took = farm.checkpoint().await;
                wait = farm.config.checkpoint_interval.max(took * 10);
            }
        })
    }

    fn write_frame(&self, ready: FrameReady) {
        let farm = self.clone();
        tokio::task::spawn_blocking(move || {
            let result = write_frame_files(&farm.config.output_dir, &ready);
            match &result {
                Ok(p) => tracing::info!(
                    job = ready.job,
                    frame = ready.number,
                    "wrote {}",
                    p.display()
                ),
                Err(e) => tracing::error!(job = ready.job, frame = ready.number, "{e}"),
            }
            let now = farm.now();
            farm.state()
                .frame_written(ready.job, ready.frame_index, result.map(|_| ()), now);
        });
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

    /// The session a worker RPC names, checked against its `worker_id` field.
    fn session(&self, token: &str, worker_id: u64, live: bool) -> Result<u64, Status> {
        let id = self
            .state()
            .session(token, live)
            .map_err(|e| report_status(e))?;
        if worker_id != 0 && worker_id != id {
            return Err(Status::permission_denied(format!(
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

/// Writes the PNG (if asked for), then the EXR: an EXR on disk means the frame is complete.
/// An EXR already there is never replaced.
fn write_frame_files(dir: &Path, r: &FrameReady) -> Result<PathBuf, String> {
    let exr = frame_path(dir, r.job, r.number, "exr");
    if let Some(d) = exr.parent() {
        std::fs::create_dir_all(d).map_err(|e| format!("{}: {e}", d.display()))?;
    }
    if exr.exists() {
        return Err(format!(
            "{} already exists; a finished frame is never overwritten",
            exr.display()
        ));
    }
    if let Some(p) = r.preview {
        let png = frame_path(dir, r.job, r.number, "png");
        rackfocus_core::output::write_png(&png, &r.film, p.exposure, p.tonemap)
            .map_err(|e| e.to_string())?;
    }
    rackfocus_core::output::write_exr(&exr, &r.film, &r.meta).map_err(|e| e.to_string())?;
    Ok(exr)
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

fn report_status(e: ReportError) -> Status {
    match e {
        ReportError::UnknownJob(_) | ReportError::UnknownUnit { .. } => {
            Status::not_found(e.to_string())
        }
        ReportError::Mismatch(_) => Status::invalid_argument(e.to_string()),
        ReportError::NoSession(m) => Status::failed_precondition(m),
        ReportError::NoLease(m) => Status::permission_denied(m),
    }
}

/// Checks a result against its unit and decodes its sums; nothing is merged yet.
fn check_result(
    r: &v1::UnitResult,
    shape: &crate::state::UnitShape,
) -> Result<rackfocus_core::Film, ReportError> {
    let g = shape.region;
    let tile = r.tile.unwrap_or_default();
    let bad = |m: String| Err(ReportError::Mismatch(m));
    if r.scene_hash != shape.scene_hash {
        return Err(ReportError::NoLease(format!(
            "the result was traced from scene {:?}; unit {} of job {} is of scene {}",
            bounded(&r.scene_hash, 80),
            r.unit_id,
            r.job_id,
            shape.scene_hash
        )));
    }
    if r.frame != shape.frame
        || (tile.x0, tile.y0, tile.width, tile.height) != (g.x0, g.y0, g.width, g.height)
        || (r.s0, r.s1) != (g.s0, g.s1)
    {
        return bad(format!(
            "frame {} tile {}x{} at {},{} samples {}..{}; the unit is frame {} tile {}x{} at {},{} samples {}..{}",
            r.frame, tile.width, tile.height, tile.x0, tile.y0, r.s0, r.s1,
            shape.frame, g.width, g.height, g.x0, g.y0, g.s0, g.s1
        ));
    }
    if !r.trace_seconds.is_finite() || r.trace_seconds < 0.0 {
        return bad(format!("trace_seconds is {}", r.trace_seconds));
    }
    let film = decode_film(
        g.x0,
        g.y0,
        g.width,
        g.height,
        shape.aovs,
        &r.pixel_sums,
        &r.aov_sums,
    )
    .map_err(|e| ReportError::Mismatch(e.to_string()))?;
    let n = g.s1 - g.s0;
    if let Some((i, p)) = film.pixels.iter().enumerate().find(|(_, p)| p.count != n) {
        return bad(format!(
            "pixel ({}, {}) has {} samples, the unit has {n}",
            g.x0 + i as u32 % g.width,
            g.y0 + i as u32 / g.width,
            p.count
        ));
    }
    let invalid: u64 = film.pixels.iter().map(|p| p.invalid).sum();
    if invalid != r.invalid_samples {
        return bad(format!(
            "invalid_samples says {} but the sums hold {invalid}",
            r.invalid_samples
        ));
    }
    Ok(film)
}

/// The submit request's own fields, checked (the scene is checked by loading it).
fn check_submit(r: &v1::SubmitRequest, config: &Config) -> Result<(Plan, Option<Tonemap>), Status> {
    let tile = if r.tile == 0 { config.tile } else { r.tile };
    if tile > MAX_TILE {
        return Err(Status::invalid_argument(format!(
            "tile: {tile} pixels is more than the limit of {MAX_TILE}"
        )));
    }
    let spu = if r.samples_per_unit == 0 {
        config.samples_per_unit
    } else {
        r.samples_per_unit
    };
    let frames = if r.frames.is_empty() {
        vec![1]
    } else {
        r.frames.clone()
    };
    if frames.len() > config.max_job_frames {
        return Err(Status::invalid_argument(format!(
            "frames: {} frames is more than --max-job-frames {}",
            frames.len(),
            config.max_job_frames
        )));
    }
    if frames.contains(&0) {
        return Err(Status::invalid_argument(
            "frames: frame numbers count from 1",
        ));
    }
    let mut sorted = frames.clone();
    sorted.sort_unstable();
    if sorted.windows(2).any(|w| w[0] == w[1]) {
        return Err(Status::invalid_argument("frames: a frame is listed twice"));
    }
    let tonemap = match r.tonemap.as_str() {
        "" => None,
        "clamp" => Some(Tonemap::Clamp),
        "filmic" => Some(Tonemap::Filmic),
        t => {
            return Err(Status::invalid_argument(format!(
                "tonemap: {:?} is neither clamp nor filmic",
                bounded(t, 40)
            )))
        }
    };
    if r.exposure.is_some_and(|e| !e.is_finite()) {
        return Err(Status::invalid_argument(
            "exposure must be a finite number of stops",
        ));
    }
    if let Some(o) = &r.overrides {
        if o.focus_from.is_some() != o.focus_to.is_some() {
            return Err(Status::invalid_argument(
                "overrides: a focus pull needs both focus_from and focus_to",
            ));
        }
        if !o.ease.is_empty() && rackfocus_core::animation::Interp::parse(&o.ease).is_none() {
            return Err(Status::invalid_argument(format!(
                "overrides: ease {:?} is none of step, linear, smooth, monotone",
                bounded(&o.ease, 40)
            )));
        }
    }
    let plan = Plan {
        frames,
        tile,
        samples_per_unit: spu,
        preview: None,
    };
    Ok((plan, tonemap))
}

/// Refuses a job that would pass the coordinator's limits, naming the flag that raises it.
fn check_size(spec: &JobSpec, config: &Config) -> Result<(), Status> {
    let l = &spec.layout;
    let units = l.units_per_frame() as u128 * spec.frames.len() as u128;
    if units > config.max_job_units as u128 {
        return Err(Status::resource_exhausted(format!(
            "the job has {units} units ({} tiles x {} sample ranges x {} frames), more than \
             --max-job-units {} allows; raise it, or use larger --samples-per-unit or --tile",
            l.tiles(),
            l.ranges(),
            spec.frames.len(),
            config.max_job_units
        )));
    }
    let bytes = frame_bytes(l, spec.aovs);
    if bytes > config.frame_budget() {
        return Err(Status::resource_exhausted(format!(
            "one frame of this job needs {} MiB while it is merged, more than a third of \
             --max-memory {} MiB; raise --max-memory, or render a smaller image",
            bytes >> 20,
            config.max_memory >> 20
        )));
    }
    Ok(())
}

#[tonic::async_trait]
impl RenderFarm for Farm {
    async fn register(
        &self,
        req: Request<v1::RegisterRequest>,
    ) -> Result<Response<v1::RegisterResponse>, Status> {
        let r = req.into_inner();
        if r.protocol_version != PROTOCOL_VERSION {
            return Err(Status::failed_precondition(format!(
                "worker speaks protocol version {}, this coordinator speaks {PROTOCOL_VERSION}",
                r.protocol_version
            )));
        }
        if r.name.len() > MAX_NAME_BYTES || r.build_id.len() > MAX_NAME_BYTES {
            return Err(Status::invalid_argument(format!(
                "name and build_id may have at most {MAX_NAME_BYTES} bytes"
            )));
        }
        let same_build = r.build_id == self.config.build_id;
        if !same_build && !self.config.allow_mixed_builds {
            return Err(Status::failed_precondition(format!(
                "worker build {} differs from the coordinator's build {}: two builds may trace \
                 a sample differently, which would break bit-identical renders; run the same \
                 build, or start the coordinator with --allow-mixed-builds to accept it and \
                 mark its jobs as not reproducible",
                r.build_id, self.config.build_id
            )));
        }
        let mut secret = [0u8; 32];
        getrandom::fill(&mut secret)
            .map_err(|e| Status::internal(format!("the system's random source: {e}")))?;
        let now = self.now();
        let mut st = self.state();
        if st.workers.len() >= MAX_SESSIONS {
            return Err(Status::resource_exhausted(format!(
                "the coordinator already keeps {MAX_SESSIONS} worker sessions"
            )));
        }
        let (id, token, cap) = st.register(&r, same_build, secret, now);
        let run_id = st.run_id;
        drop(st);
        tracing::info!(worker = id, name = %r.name, threads = r.threads, "worker registered");
        Ok(Response::new(v1::RegisterResponse {
            worker_id: id,
            heartbeat_interval_ms: self.config.heartbeat_interval.as_millis() as u32,
            lease_timeout_ms: self.config.lease_timeout.as_millis() as u32,
            reproducible: same_build,
            session_token: token,
            run_id,
            max_units: cap,
        }))
    }

    type WorkStream = BoxStream<v1::WorkUnit>;

    async fn work(
        &self,
        req: Request<v1::WorkRequest>,
    ) -> Result<Response<Self::WorkStream>, Status> {
        let r = req.into_inner();
        let worker = self.session(&r.session_token, r.worker_id, true)?;
        let cap = self
            .state()
            .workers
            .get(&worker)
            .map(|w| w.cap as usize)
            .ok_or_else(|| Status::not_found(format!("no worker {worker}; register first")))?;
        let (tx, rx) = mpsc::channel(cap);
        let now = self.now();
        let stream = self
            .state()
            .attach(worker, tx, now)
            .ok_or_else(|| Status::not_found(format!("no worker {worker}; register first")))?;
        Ok(Response::new(Box::pin(WorkStream {
            rx: ReceiverStream::new(rx),
            farm: self.clone(),
            worker,
            stream,
        })))
    }

    async fn heartbeat(
        &self,
        req: Request<v1::HeartbeatRequest>,
    ) -> Result<Response<v1::HeartbeatResponse>, Status> {
        let r = req.into_inner();
        // NOT_FOUND tells the worker to register again (its session lapsed, or this is a
        // new coordinator run).
        let worker = self
            .session(&r.session_token, r.worker_id, true)
            .map_err(|s| match s.code() {
                tonic::Code::FailedPrecondition => {
                    Status::not_found(format!("worker {}: {}", r.worker_id, s.message()))
                }
                _ => s,
            })?;
        let now = self.now();
        self.state().heartbeat(worker, r.stats, now);
        Ok(Response::new(v1::HeartbeatResponse {}))
    }

    async fn report(
        &self,
        req: Request<v1::UnitResult>,
    ) -> Result<Response<v1::ReportResponse>, Status> {
        let r = req.into_inner();
        let session = self.state().session(&r.session_token, false);
        let worker = match session {
            Ok(w) if r.worker_id == 0 || r.worker_id == w => w,
            Ok(w) => {
                let e = ReportError::NoLease(format!(
                    "worker_id {} is not the session's worker {w}",
                    r.worker_id
                ));
                return Err(self.refuse(e, &r));
            }
            Err(e) => return Err(self.refuse(e, &r)),
        };
        let run = self.state().run_id;
        if r.run_id != run {
            let e = ReportError::NoSession(format!(
                "the lease is of coordinator run {}, this is run {run}",
                r.run_id
            ));
            return Err(self.refuse(e, &r));
        }
        let shape = self.state().unit_shape(r.job_id, r.unit_id);
        let checked = shape.and_then(|s| check_result(&r, &s));
        let film = match checked {
            Ok(f) => f,
            Err(e) => return Err(self.refuse(e, &r)),
        };
        let digest = unit_digest(&r.pixel_sums, &r.aov_sums);
        let now = self.now();
        let accepted = self
            .state()
            .accept(worker, r.job_id, r.unit_id, r.attempt, &film, digest, now);
        let (outcome, ready) = accepted.map_err(|e| self.refuse(e, &r))?;
        if let Some(ready) = ready {
            self.write_frame(ready);
        }
        Ok(Response::new(v1::ReportResponse {
            outcome: outcome as i32,
        }))
    }

    async fn report_failure(
        &self,
        req: Request<v1::UnitFailure>,
    ) -> Result<Response<v1::ReportResponse>, Status> {
        let r = req.into_inner();
        let worker = self.session(&r.session_token, r.worker_id, false)?;
        if r.run_id != self.state().run_id {
            return Err(Status::failed_precondition(
                "the lease is of an earlier coordinator run",
            ));
        }
        let now = self.now();
        self.state()
            .fail_unit(
                worker,
                r.job_id,
                r.unit_id,
                r.attempt,
                &r.message,
                self.config.max_unit_failures,
                now,
            )
            .map_err(|e| report_status(e))?;
        Ok(Response::new(v1::ReportResponse {
            outcome: Outcome::Dropped as i32,
        }))
    }

    async fn leave(
        &self,
        req: Request<v1::LeaveRequest>,
    ) -> Result<Response<v1::LeaveResponse>, Status> {
        let r = req.into_inner();
        let id = self.session(&r.session_token, r.worker_id, false)?;
        let now = self.now();
        self.state().remove_worker(id, now);
        tracing::info!(worker = id, "worker left");
        Ok(Response::new(v1::LeaveResponse {}))
    }

    type FetchSceneStream = BoxStream<v1::Chunk>;

    async fn fetch_scene(
        &self,
        req: Request<v1::FetchSceneRequest>,
    ) -> Result<Response<Self::FetchSceneStream>, Status> {
        let r = req.into_inner();
        self.session(&r.session_token, 0, false)?;
        let path = self
            .scenes
            .file(&r.scene_hash)
            .ok_or_else(|| Status::not_found(format!("no scene {}", bounded(&r.scene_hash, 80))))?;
        Ok(Response::new(Box::pin(file_chunks(path))))
    }

    async fn upload_scene(
        &self,
        req: Request<Streaming<v1::Chunk>>,
    ) -> Result<Response<v1::UploadSceneResponse>, Status> {
        let _permit = self
            .loads
            .acquire()
            .await
            .map_err(|_| Status::unavailable("the coordinator is shutting down"))?;
        let mut stream = req.into_inner();
        let mut asm = Assembler::new("scene bundle", self.config.max_scene_bytes);
        while let Some(c) = stream.message().await? {
            asm.push(&c)
                .map_err(|e| Status::invalid_argument(e.to_string()))?;
        }
        let bytes = asm
            .finish()
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
        let scenes = self.scenes.clone();
        let hash = tokio::task::spawn_blocking(move || {
            let bundle: v1::SceneBundle = prost::Message::decode(bytes.as_slice())
                .map_err(|e| Status::invalid_argument(format!("scene bundle: {e}")))?;
            drop(bytes);
            // Stored in canonical form, so the hash is the same whoever encoded it.
            let canonical = bundle.encode();
            let hash = rackfocus_proto::hash_hex(&canonical);
            scenes
                .put(&hash, &canonical)
                .map_err(|e| Status::internal(format!("storing the scene: {e}")))?;
            Ok::<_, Status>(hash)
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))??;
        Ok(Response::new(v1::UploadSceneResponse { scene_hash: hash }))
    }

    async fn submit(
        &self,
        req: Request<v1::SubmitRequest>,
    ) -> Result<Response<v1::SubmitResponse>, Status> {
        let r = req.into_inner();
        let (mut plan, tonemap) = check_submit(&r, &self.config)?;
        if !valid_hash(&r.scene_hash) {
            return Err(Status::invalid_argument(
                "scene_hash: not the SHA-256 hex digest UploadScene answers",
            ));
        }
        let _permit = self
            .loads
            .acquire()
            .await
            .map_err(|_| Status::unavailable("the coordinator is shutting down"))?;
        let ov = JobOverrides::from_wire(r.overrides.as_ref());
        let scenes = self.scenes.clone();
        let hash = r.scene_hash.clone();
        // Loading builds the BVH: off the async threads.
        let loaded = tokio::task::spawn_blocking(move || {
            let bytes = scenes.get(&hash).ok_or_else(|| {
                Status::not_found(format!(
                    "no scene {hash} (never uploaded, or unused for longer than the upload \
                     time-to-live); upload it again"
                ))
            })?;
            let bundle: v1::SceneBundle = prost::Message::decode(bytes.as_slice())
                .map_err(|e| Status::invalid_argument(format!("scene bundle: {e}")))?;
            let (scene, warnings) = bundle
                .load(&ov.to_core())
                .map_err(|e| Status::invalid_argument(e.to_string()))?;
            Ok::<_, Status>((bounded(&bundle.name, 4096), scene, warnings))
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))?;
        let (name, scene, warnings) = loaded?;
        let set = &scene.settings;
        plan.preview = r.png.then(|| Preview {
            exposure: r.exposure.unwrap_or(set.exposure),
            tonemap: tonemap.unwrap_or(set.tonemap),
        });
        let mut spec = JobSpec::new(0, r.scene_hash.clone(), name, ov, &scene, &plan);
        drop(scene);
        check_size(&spec, &self.config)?;
        spec.id = self.new_job_id()?;
        let id = spec.id;
        let units = spec.units_total();
        let frames = spec.frames.len() as u32;
        let store = self.store.clone();
        let spec = tokio::task::spawn_blocking(move || store.insert_job(&spec).map(|()| spec))
            .await
            .map_err(|e| Status::internal(e.to_string()))?
            .map_err(|e| Status::internal(e.to_string()))?;
        let now = self.now();
        let mut st = self.state();
        st.add_job(Job::new(spec));
        st.dispatch(now);
        drop(st);
        tracing::info!(job = id, units, frames, "job submitted");
        Ok(Response::new(v1::SubmitResponse {
            job_id: id,
            units,
            frames,
            warnings,
        }))
    }

    type WatchStream = BoxStream<v1::JobProgress>;

    async fn watch(
        &self,
        req: Request<v1::WatchRequest>,
    ) -> Result<Response<Self::WatchStream>, Status> {
        let id = req.into_inner().job_id;
        if !self.state().jobs.contains_key(&id) {
            return Err(Status::not_found(format!("no job {id}")));
        }
        let (tx, rx) = mpsc::channel(4);
        let farm = self.clone();
        let mut stopping = self.stopping.clone();
        tokio::spawn(async move {
            let mut iv = tokio::time::interval(Duration::from_millis(200));
            loop {
                tokio::select! {
                    _ = iv.tick() => {}
                    _ = stopping.changed() => {
                        let _ = tx.send(Err(Status::unavailable("the coordinator is shutting down"))).await;
                        return;
                    }
                }
                let now = farm.now();
                let p = {
                    let st = farm.state();
                    let workers = st.workers_on(id);
                    st.jobs.get(&id).map(|j| j.progress(now, workers))
                };
                let Some(p) = p else { return };
                let end = matches!(
                    v1::JobState::try_from(p.state),
                    Ok(v1::JobState::Done | v1::JobState::Failed | v1::JobState::Cancelled)
                );
                if tx.send(Ok(p)).await.is_err() || end {
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    type FetchFrameStream = BoxStream<v1::Chunk>;

    async fn fetch_frame(
        &self,
        req: Request<v1::FetchFrameRequest>,
    ) -> Result<Response<Self::FetchFrameStream>, Status> {
        let r = req.into_inner();
        let png = r.kind == v1::fetch_frame_request::Kind::Png as i32;
        let path = self.frame_path(r.job_id, r.frame, if png { "png" } else { "exr" });
        {
            let st = self.state();
            let job = st.jobs.get(&r.job_id).ok_or_else(|| {
                Status::not_found(format!(
                    "no job {} (never submitted, or finished and forgotten: see \
                     --keep-finished; its frames stay in {})",
                    r.job_id,
                    path.parent().unwrap_or(Path::new(".")).display()
                ))
            })?;
            let fi = job
                .spec
                .frames
                .iter()
                .position(|&f| f == r.frame)
                .ok_or_else(|| {
                    Status::not_found(format!("job {} has no frame {}", r.job_id, r.frame))
                })?;
            if !job.frames[fi].written {
                return Err(Status::failed_precondition(format!(
                    "frame {} of job {} is not finished",
                    r.frame, r.job_id
                )));
            }
            if png && job.spec.preview.is_none() {
                return Err(Status::not_found(format!(
                    "job {} was submitted without PNG previews",
                    r.job_id
                )));
            }
        }
        if !path.is_file() {
            return Err(Status::internal(format!("{} is missing", path.display())));
        }
        Ok(Response::new(Box::pin(file_chunks(path))))
    }

    async fn cancel(
        &self,
        req: Request<v1::CancelRequest>,
    ) -> Result<Response<v1::CancelResponse>, Status> {
        let id = req.into_inner().job_id;
        let now = self.now();
        let row = {
            let mut st = self.state();
            if !st.cancel(id, now) {
                return Err(Status::not_found(format!("no job {id}")));
            }
            checkpoint::job_row(&st, id)
        };
        // Written at once: a cancelled job must not come back after a crash.
        if let Some(row) = row {
            let store = self.store.clone();
            let snap = crate::store::Snapshot {
                jobs: vec![row],
                ..Default::default()
            };
            tokio::task::spawn_blocking(move || store.write(&snap))
                .await
                .map_err(|e| Status::internal(e.to_string()))?
                .map_err(|e| Status::internal(e.to_string()))?;
        }
        Ok(Response::new(v1::CancelResponse {}))
    }

    async fn status(
        &self,
        req: Request<v1::StatusRequest>,
    ) -> Result<Response<v1::StatusResponse>, Status> {
        let q = req.into_inner();
        let now = self.now();
        let st = self.state();
        let workers = st
            .workers
            .iter()
            .filter(|(_, w)| w.lapsed_ms.is_none())
            .map(|(&id, w)| v1::WorkerInfo {
                worker_id: id,
                name: w.name.clone(),
                threads: w.threads,
                build_id: w.build_id.clone(),
                units_in_flight: w.leases.values().filter(|l| l.live).count() as u32,
                stats: Some(w.stats),
                seconds_since_heartbeat: now.saturating_sub(w.last_heartbeat_ms) as f64 / 1000.0,
            })
            .collect();
        let limit = match q.max_jobs as usize {
            0 => STATUS_JOBS,
            n => n.min(STATUS_JOBS_MAX),
        };
        let before = if q.jobs_before == 0 {
            u64::MAX
        } else {
            q.jobs_before
        };
        let mut page: Vec<&Job> = st
            .jobs
            .range(..before)
            .rev()
            .take(limit)
            .map(|(_, j)| j)
            .collect();
        let next = match page.last() {
            Some(j) if st.jobs.range(..j.id()).next().is_some() => j.id(),
            _ => 0,
        };
        page.reverse();
        let jobs = page
            .into_iter()
            .map(|j| {
                let mut progress = j.progress(now, st.workers_on(j.id()));
                // Bounded: the frame list of a long animation stays in Watch.
                progress.completed_frames.clear();
                v1::JobInfo {
                    progress: Some(progress),
                    scene: j.spec.scene_name.clone(),
                    units_in_flight: st.units_in_flight_of(j.id()),
                }
            })
            .collect();
        let c = st.counters;
        Ok(Response::new(v1::StatusResponse {
            build_id: self.config.build_id.clone(),
            protocol_version: PROTOCOL_VERSION,
            workers,
            jobs,
            units_in_flight: st.units_in_flight(),
            results_accepted: c.accepted,
            results_duplicate: c.duplicate,
            results_rejected: c.rejected,
            determinism_violations: c.violations,
            leases_expired: c.leases_expired,
            jobs_total: st.jobs.len() as u64,
            jobs_next_before: next,
            run_id: st.run_id,
            results_refused: c.refused,
            backup_leases: c.backups,
            units_not_checkpointed: st.merged_since_checkpoint + st.merged_in_checkpoint,
        }))
    }
}

/// A file as a stream of chunks, read a chunk at a time (a scene bundle or a frame may be
/// large; neither is held whole in memory).
fn file_chunks(path: PathBuf) -> impl Stream<Item = Result<v1::Chunk, Status>> + Send {
    let (tx, rx) = mpsc::channel(2);
    tokio::task::spawn_blocking(move || {
        use std::io::Read;
        let fail = |e: std::io::Error| Status::internal(format!("{}: {e}", path.display()));
        let mut f = match std::fs::File::open(&path) {
            Ok(f) => f,
            Err(e) => {
                let _ = tx.blocking_send(Err(fail(e)));
                return;
            }
        };
        let total = f.metadata().map(|m| m.len()).unwrap_or(0);
        let mut offset = 0u64;
        loop {
            let mut buf = vec![0u8; CHUNK_BYTES.min((total - offset) as usize)];
            if let Err(e) = f.read_exact(&mut buf) {
                let _ = tx.blocking_send(Err(fail(e)));
                return;
            }
            let n = buf.len() as u64;
            let c = v1::Chunk {
                offset,
                total,
                data: buf.into(),
            };
            if tx.blocking_send(Ok(c)).is_err() {
                return;
            }
            offset += n;
            if offset >= total {
                return;
            }
        }
    });
    ReceiverStream::new(rx)
}
