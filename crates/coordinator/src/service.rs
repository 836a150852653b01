//! The gRPC service. Handlers check what arrives, take the state's lock for a short
//! bookkeeping step, and turn every error into a `tonic::Status` here, at the edge.

use crate::job::{JobOverrides, JobState, Plan, Preview};
use crate::state::{new_job, FrameReady, ReportError, State};
use crate::{Config, CoordinatorError};
use rackfocus_core::scene::format::Tonemap;
use rackfocus_proto::v1::render_farm_server::{RenderFarm, RenderFarmServer};
use rackfocus_proto::v1::{self, report_response::Outcome};
use rackfocus_proto::{
    chunks, decode_film, unit_digest, Assembler, SceneBundleExt, MAX_MESSAGE_BYTES, MAX_TILE,
    PROTOCOL_VERSION,
};
use std::collections::HashMap;
use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::{Request, Response, Status, Streaming};

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

/// The coordinator service. Cheap to clone: everything is shared.
#[derive(Clone)]
pub struct Farm {
    state: Arc<Mutex<State>>,
    /// Encoded scene bundles by their SHA-256.
    scenes: Arc<Mutex<HashMap<String, Arc<Vec<u8>>>>>,
    config: Arc<Config>,
    clock: Instant,
    /// Turns true when the coordinator stops; long-lived streams watch it.
    stopping: watch::Receiver<bool>,
    stop: Arc<watch::Sender<bool>>,
}

fn lock(m: &Mutex<State>) -> MutexGuard<'_, State> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Farm {
    pub fn new(config: Config) -> Self {
        let (stop, stopping) = watch::channel(false);
        Farm {
            state: Arc::new(Mutex::new(State::new(config.max_lease_losses))),
            scenes: Arc::default(),
            config: Arc::new(config),
            clock: Instant::now(),
            stopping,
            stop: Arc::new(stop),
        }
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

    /// Serves on `listener` until `shutdown`, with gRPC health checking.
    pub async fn serve(
        self,
        listener: tokio::net::TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), CoordinatorError> {
        let (reporter, health) = tonic_health::server::health_reporter();
        reporter.set_serving::<RenderFarmServer<Farm>>().await;
        let reaper = {
            let farm = self.clone();
            let mut stopping = self.stopping.clone();
            tokio::spawn(async move {
                let timeout = farm.config.lease_timeout.as_millis() as u64;
                let tick = (farm.config.lease_timeout / 8)
                    .clamp(Duration::from_millis(20), Duration::from_millis(250));
                let mut iv = tokio::time::interval(tick);
                loop {
                    tokio::select! {
                        _ = iv.tick() => {}
                        _ = stopping.changed() => break,
                    }
                    let now = farm.now();
                    farm.state().expire(timeout, now);
                }
            })
        };
        let svc = RenderFarmServer::new(self.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener);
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
        tokio::select! {
            r = &mut server => { r?; }
            _ = shutdown => {
                tracing::info!("shutting down: closing the work streams");
                reporter.set_not_serving::<RenderFarmServer<Farm>>().await;
                self.state().shut_down();
                let _ = self.stop.send(true);
                let _ = graceful_tx.send(());
                if tokio::time::timeout(Duration::from_secs(5), &mut server).await.is_err() {
                    tracing::warn!("connections still open after 5 s; stopping anyway");
                }
            }
        }
        reaper.abort();
        Ok(())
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
}

fn frame_path(dir: &std::path::Path, job: u64, frame: u32, ext: &str) -> PathBuf {
    dir.join(format!("job-{job}"))
        .join(format!("frame_{frame:04}.{ext}"))
}

fn write_frame_files(dir: &std::path::Path, r: &FrameReady) -> Result<PathBuf, String> {
    let exr = frame_path(dir, r.job, r.number, "exr");
    if let Some(d) = exr.parent() {
        std::fs::create_dir_all(d).map_err(|e| format!("{}: {e}", d.display()))?;
    }
    rackfocus_core::output::write_exr(&exr, &r.film, &r.meta).map_err(|e| e.to_string())?;
    if let Some(p) = r.preview {
        let png = frame_path(dir, r.job, r.number, "png");
        rackfocus_core::output::write_png(&png, &r.film, p.exposure, p.tonemap)
            .map_err(|e| e.to_string())?;
    }
    Ok(exr)
}

/// A worker's `Work` stream. Dropping it (the worker's connection closed, or the worker was
/// forgotten and its sender dropped) takes the worker's leases back at once.
struct WorkStream {
    rx: ReceiverStream<Result<v1::WorkUnit, Status>>,
    farm: Farm,
    worker: u64,
    session: u64,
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
        self.farm.state().detach(self.worker, self.session, now);
    }
}

fn report_status(e: ReportError) -> Status {
    match e {
        ReportError::UnknownJob(_) | ReportError::UnknownUnit { .. } => {
            Status::not_found(e.to_string())
        }
        ReportError::Mismatch(_) => Status::invalid_argument(e.to_string()),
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
    if r.attempt == 0 || r.attempt > shape.attempts {
        return bad(format!(
            "attempt {} was never given out (last is {})",
            r.attempt, shape.attempts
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
        let now = self.now();
        let id = self.state().register(&r, same_build, now);
        tracing::info!(worker = id, name = %r.name, threads = r.threads, "worker registered");
        Ok(Response::new(v1::RegisterResponse {
            worker_id: id,
            heartbeat_interval_ms: self.config.heartbeat_interval.as_millis() as u32,
            lease_timeout_ms: self.config.lease_timeout.as_millis() as u32,
            reproducible: same_build,
        }))
    }

    type WorkStream = BoxStream<v1::WorkUnit>;

    async fn work(
        &self,
        req: Request<v1::WorkRequest>,
    ) -> Result<Response<Self::WorkStream>, Status> {
        let worker = req.into_inner().worker_id;
        let cap = self
            .state()
            .workers
            .get(&worker)
            .map(|w| w.capacity as usize)
            .ok_or_else(|| Status::not_found(format!("no worker {worker}; register first")))?;
        let (tx, rx) = mpsc::channel(cap);
        let now = self.now();
        let session = self
            .state()
            .attach(worker, tx, now)
            .ok_or_else(|| Status::not_found(format!("no worker {worker}; register first")))?;
        Ok(Response::new(Box::pin(WorkStream {
            rx: ReceiverStream::new(rx),
            farm: self.clone(),
            worker,
            session,
        })))
    }

    async fn heartbeat(
        &self,
        req: Request<v1::HeartbeatRequest>,
    ) -> Result<Response<v1::HeartbeatResponse>, Status> {
        let r = req.into_inner();
        let now = self.now();
        if self.state().heartbeat(r.worker_id, r.stats, now) {
            Ok(Response::new(v1::HeartbeatResponse {}))
        } else {
            Err(Status::not_found(format!(
                "worker {} is not registered (its leases lapsed or the coordinator restarted); register again",
                r.worker_id
            )))
        }
    }

    async fn report(
        &self,
        req: Request<v1::UnitResult>,
    ) -> Result<Response<v1::ReportResponse>, Status> {
        let r = req.into_inner();
        let shape = self.state().unit_shape(r.job_id, r.unit_id);
        let checked = shape.and_then(|s| check_result(&r, &s));
        let film = match checked {
            Ok(f) => f,
            Err(e) => {
                self.state().counters.rejected += 1;
                tracing::warn!(
                    worker = r.worker_id,
                    job = r.job_id,
                    unit = r.unit_id,
                    "result rejected: {e}"
                );
                return Err(report_status(e));
            }
        };
        let digest = unit_digest(&r.pixel_sums, &r.aov_sums);
        let now = self.now();
        let (outcome, ready) =
            self.state()
                .accept(r.worker_id, r.job_id, r.unit_id as u32, &film, digest, now);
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
        let unit = u32::try_from(r.unit_id).map_err(|_| Status::not_found("no such unit"))?;
        let now = self.now();
        self.state()
            .fail_unit(
                r.worker_id,
                r.job_id,
                unit,
                &r.message,
                self.config.max_unit_failures,
                now,
            )
            .map_err(report_status)?;
        Ok(Response::new(v1::ReportResponse {
            outcome: Outcome::Dropped as i32,
        }))
    }

    async fn leave(
        &self,
        req: Request<v1::LeaveRequest>,
    ) -> Result<Response<v1::LeaveResponse>, Status> {
        let id = req.into_inner().worker_id;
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
        let hash = req.into_inner().scene_hash;
        let bytes = self
            .scenes
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&hash)
            .cloned()
            .ok_or_else(|| Status::not_found(format!("no scene {hash}")))?;
        Ok(Response::new(Box::pin(tokio_stream::iter(
            chunks(&bytes).into_iter().map(Ok),
        ))))
    }

    async fn upload_scene(
        &self,
        req: Request<Streaming<v1::Chunk>>,
    ) -> Result<Response<v1::UploadSceneResponse>, Status> {
        let mut stream = req.into_inner();
        let mut asm = Assembler::new("scene bundle", self.config.max_scene_bytes);
        while let Some(c) = stream.message().await? {
            asm.push(&c)
                .map_err(|e| Status::invalid_argument(e.to_string()))?;
        }
        let bytes = asm
            .finish()
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
        let bundle: v1::SceneBundle = prost::Message::decode(bytes.as_slice())
            .map_err(|e| Status::invalid_argument(format!("scene bundle: {e}")))?;
        // Stored in canonical form, so the hash is the same whoever encoded it.
        let canonical = bundle.encode();
        let hash = rackfocus_proto::hash_hex(&canonical);
        self.scenes
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(hash.clone(), Arc::new(canonical));
        Ok(Response::new(v1::UploadSceneResponse { scene_hash: hash }))
    }

    async fn submit(
        &self,
        req: Request<v1::SubmitRequest>,
    ) -> Result<Response<v1::SubmitResponse>, Status> {
        let r = req.into_inner();
        let bytes = self
            .scenes
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&r.scene_hash)
            .cloned()
            .ok_or_else(|| {
                Status::not_found(format!("no scene {}; upload it first", r.scene_hash))
            })?;
        let tile = if r.tile == 0 {
            self.config.tile
        } else {
            r.tile
        };
        if tile > MAX_TILE {
            return Err(Status::invalid_argument(format!(
                "tile: {tile} pixels is more than the limit of {MAX_TILE}"
            )));
        }
        let spu = if r.samples_per_unit == 0 {
            self.config.samples_per_unit
        } else {
            r.samples_per_unit
        };
        let frames = if r.frames.is_empty() {
            vec![1]
        } else {
            r.frames.clone()
        };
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
                    "tonemap: {t:?} is neither clamp nor filmic"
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
                    o.ease
                )));
            }
        }
        let ov = JobOverrides::from_wire(r.overrides.as_ref());
        let hash = r.scene_hash.clone();
        // Loading builds the BVH: off the async threads.
        let loaded = tokio::task::spawn_blocking(move || {
            let bundle: v1::SceneBundle = prost::Message::decode(bytes.as_slice())
                .map_err(|e| format!("scene bundle: {e}"))?;
            let (scene, warnings) = bundle.load(&ov.to_core()).map_err(|e| e.to_string())?;
            Ok::<_, String>((bundle.name, scene, warnings))
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))?;
        let (name, scene, warnings) = loaded.map_err(Status::invalid_argument)?;
        let set = &scene.settings;
        let plan = Plan {
            frames: frames.clone(),
            tile,
            samples_per_unit: spu,
            preview: r.png.then(|| Preview {
                exposure: r.exposure.unwrap_or(set.exposure),
                tonemap: tonemap.unwrap_or(set.tonemap),
            }),
        };
        let now = self.now();
        let mut st = self.state();
        let id = new_job(&mut st, hash, name, ov, &scene, &plan);
        let units = st.jobs[&id].units.len() as u64;
        st.dispatch(now);
        drop(st);
        tracing::info!(job = id, units, frames = frames.len(), "job submitted");
        Ok(Response::new(v1::SubmitResponse {
            job_id: id,
            units,
            frames: frames.len() as u32,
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
                let end = JobState::is_terminal(match v1::JobState::try_from(p.state) {
                    Ok(v1::JobState::Done) => JobState::Done,
                    Ok(v1::JobState::Failed) => JobState::Failed,
                    Ok(v1::JobState::Cancelled) => JobState::Cancelled,
                    _ => JobState::Running,
                });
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
        {
            let st = self.state();
            let job = st
                .jobs
                .get(&r.job_id)
                .ok_or_else(|| Status::not_found(format!("no job {}", r.job_id)))?;
            let f = job
                .frames
                .iter()
                .find(|f| f.number == r.frame)
                .ok_or_else(|| {
                    Status::not_found(format!("job {} has no frame {}", r.job_id, r.frame))
                })?;
            if !f.written {
                return Err(Status::failed_precondition(format!(
                    "frame {} of job {} is not finished",
                    r.frame, r.job_id
                )));
            }
            if png && job.preview.is_none() {
                return Err(Status::not_found(format!(
                    "job {} was submitted without PNG previews",
                    r.job_id
                )));
            }
        }
        let path = self.frame_path(r.job_id, r.frame, if png { "png" } else { "exr" });
        let bytes = tokio::fs::read(&path)
            .await
            .map_err(|e| Status::internal(format!("{}: {e}", path.display())))?;
        Ok(Response::new(Box::pin(tokio_stream::iter(
            chunks(&bytes).into_iter().map(Ok),
        ))))
    }

    async fn cancel(
        &self,
        req: Request<v1::CancelRequest>,
    ) -> Result<Response<v1::CancelResponse>, Status> {
        let id = req.into_inner().job_id;
        let now = self.now();
        if self.state().cancel(id, now) {
            Ok(Response::new(v1::CancelResponse {}))
        } else {
            Err(Status::not_found(format!("no job {id}")))
        }
    }

    async fn status(
        &self,
        _req: Request<v1::StatusRequest>,
    ) -> Result<Response<v1::StatusResponse>, Status> {
        let now = self.now();
        let st = self.state();
        let workers = st
            .workers
            .iter()
            .map(|(&id, w)| v1::WorkerInfo {
                worker_id: id,
                name: w.name.clone(),
                threads: w.threads,
                build_id: w.build_id.clone(),
                units_in_flight: w.leases.len() as u32,
                stats: Some(w.stats),
                seconds_since_heartbeat: now.saturating_sub(w.last_heartbeat_ms) as f64 / 1000.0,
            })
            .collect();
        let jobs = st
            .jobs
            .values()
            .map(|j| v1::JobInfo {
                progress: Some(j.progress(now, st.workers_on(j.id))),
                scene: j.scene_name.clone(),
                units_in_flight: st
                    .workers
                    .values()
                    .map(|w| w.leases.iter().filter(|(jj, _)| *jj == j.id).count() as u32)
                    .sum(),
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
        }))
    }
}
