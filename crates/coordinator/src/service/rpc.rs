//! The `RenderFarm` handlers: workers' calls, then clients'.

use super::files::file_chunks;
use super::validate::{report_status, validate_result, validate_size, validate_submit};
use super::{BoxStream, Farm, WorkStream, STATUS_JOBS, STATUS_JOBS_MAX};
use crate::checkpoint;
use crate::job::{Job, JobSpec, Preview};
use crate::scenes::valid_hash;
use crate::state::{bounded, check_name, ReportError, MAX_SESSIONS};
use rackfocus_bundle::SceneBundleExt;
use rackfocus_proto::v1::render_farm_server::RenderFarm;
use rackfocus_proto::v1::{self, report_response::Outcome};
use rackfocus_proto::{unit_digest, Assembler, PROTOCOL_VERSION};
use std::path::Path;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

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
        check_name("name", &r.name)
            .and_then(|_| check_name("build_id", &r.build_id))
            .map_err(Status::invalid_argument)?;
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
        if st.workers.len() >= MAX_SESSIONS && !st.make_room() {
            return Err(Status::resource_exhausted(format!(
                "the coordinator already keeps {MAX_SESSIONS} worker sessions, all of them \
                 working or quarantined"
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
        let worker = self
            .session(&r.session_token, r.worker_id, true)
            .map_err(report_status)?;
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
            .map_err(report_status)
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
        let worker = self
            .session(&r.session_token, r.worker_id, false)
            .map_err(|e| self.refuse(e, &r))?;
        let run = self.state().run_id;
        if r.run_id != run {
            let e = ReportError::NoSession(format!(
                "the lease is of coordinator run {}, this is run {run}",
                r.run_id
            ));
            return Err(self.refuse(e, &r));
        }
        let shape = self.state().unit_shape(r.job_id, r.unit_id);
        let checked = shape.and_then(|s| validate_result(&r, &s));
        let film = match checked {
            Ok(f) => f,
            Err(e) => return Err(self.refuse(e, &r)),
        };
        let digest = unit_digest(&r.pixel_sums, &r.aov_sums);
        let now = self.now();
        let accepted = {
            let mut st = self.state();
            let a = st.accept(worker, r.job_id, r.unit_id, r.attempt, &film, digest, now);
            self.commit_soon(&st, r.job_id);
            a
        };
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
        let worker = self
            .session(&r.session_token, r.worker_id, false)
            .map_err(report_status)?;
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
            .map_err(report_status)?;
        Ok(Response::new(v1::ReportResponse {
            outcome: Outcome::Dropped as i32,
        }))
    }

    async fn leave(
        &self,
        req: Request<v1::LeaveRequest>,
    ) -> Result<Response<v1::LeaveResponse>, Status> {
        let r = req.into_inner();
        let id = self
            .session(&r.session_token, r.worker_id, false)
            .map_err(report_status)?;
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
        self.session(&r.session_token, 0, false)
            .map_err(report_status)?;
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
        let client = client_key(&req);
        let mut stream = req.into_inner();
        let mut asm = Assembler::new("scene bundle", self.config.max_scene_bytes);
        while let Some(c) = stream.message().await? {
            asm.push(&c)
                .map_err(|e| Status::invalid_argument(e.to_string()))?;
        }
        let bytes = asm
            .finish()
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
        let farm = self.clone();
        let hash = tokio::task::spawn_blocking(move || {
            let bundle: v1::SceneBundle = prost::Message::decode(bytes.as_slice())
                .map_err(|e| Status::invalid_argument(format!("scene bundle: {e}")))?;
            drop(bytes);
            // Stored in canonical form, so the hash is the same whoever encoded it.
            let canonical = bundle.encode();
            let hash = rackfocus_proto::hash_hex(&canonical);
            // Checked once the hash is known: the same bytes again store nothing.
            if !farm.scenes.has(&hash) {
                farm.upload_room(&client, canonical.len() as u64)?;
            }
            farm.scenes
                .put(&hash, &canonical, &client)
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
        let (mut plan, tonemap) = validate_submit(&r, &self.config)?;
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
        let ov = r
            .overrides
            .as_ref()
            .map(rackfocus_bundle::overrides_from_wire)
            .unwrap_or_default();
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
                .load(&ov)
                .map_err(|e| Status::invalid_argument(e.to_string()))?;
            Ok::<_, Status>((bounded(&bundle.name, 4096), scene, cap_warnings(warnings)))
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
        validate_size(&spec, &self.config)?;
        // The id, its folder and the job's row: disk and database work, off the async threads.
        let farm = self.clone();
        let spec = tokio::task::spawn_blocking(move || {
            spec.id = farm.new_job_id()?;
            farm.store
                .insert_job(&spec)
                .map_err(|e| Status::internal(e.to_string()))?;
            Ok::<_, Status>(spec)
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))??;
        let (id, units, frames) = (spec.id, spec.units_total(), spec.frames.len() as u32);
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
                    st.jobs
                        .get(&id)
                        .map(|j| (j.progress(now, workers), j.state.is_terminal()))
                };
                let Some((p, end)) = p else { return };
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
            let snap = crate::store::Snapshot {
                jobs: vec![row],
                ..Default::default()
            };
            self.write_store(snap)
                .await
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
            .filter(|(_, w)| w.lapsed_ms.is_none() || w.quarantined.is_some())
            .map(|(&id, w)| v1::WorkerInfo {
                worker_id: id,
                name: w.name.clone(),
                threads: w.threads,
                build_id: w.build_id.clone(),
                units_in_flight: w.leases.values().filter(|l| l.live).count() as u32,
                stats: Some(w.stats),
                seconds_since_heartbeat: now.saturating_sub(w.last_heartbeat_ms) as f64 / 1000.0,
                quarantined: w.quarantined.is_some(),
                quarantine: w.quarantined.as_ref().map(|e| v1::Quarantine {
                    job_id: e.job,
                    unit_id: e.unit,
                    digest: e.digest.to_vec(),
                    agreed_digest: e.agreed.to_vec(),
                    frames_at_risk: e
                        .frames_at_risk
                        .iter()
                        .map(|&(job_id, frame)| v1::FrameRef { job_id, frame })
                        .collect(),
                    units_retraced: e.units_retraced,
                }),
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
            units_not_checkpointed: st.units_not_checkpointed(),
            verify_fraction: st.rules.verify_fraction,
            checks_passed: c.checks_passed,
            checks_failed: c.checks_failed,
            checks_pending: st.checks_pending(),
            units_retraced: c.units_retraced,
        }))
    }
}

/// Who an upload counts against: its bearer token (by a hash of it) when the farm has
/// tokens, else its address.
fn client_key<T>(req: &Request<T>) -> String {
    let token = req
        .metadata()
        .get("authorization")
        .and_then(|v| rackfocus_proto::access::bearer_token(v.as_bytes()));
    if let Some(t) = token {
        return format!("token {:016x}", xxhash_rust::xxh3::xxh3_64(t.as_bytes()));
    }
    match req
        .extensions()
        .get::<super::conns::ConnInfo>()
        .and_then(|c| c.remote)
    {
        Some(a) => format!("address {}", a.ip()),
        None => "unknown".to_string(),
    }
}

impl Farm {
    /// Refuses an upload of `incoming` bytes that would take the pending uploads (bundles
    /// no kept job uses) over their caps, in all or for this client.
    fn upload_room(&self, client: &str, incoming: u64) -> Result<(), Status> {
        let in_use = self.state().scenes_in_use();
        let p = self.scenes.pending(&in_use, client);
        let c = &self.config;
        let over = |have: u64, cap: u64, flag: &str, whose: &str| {
            Status::resource_exhausted(format!(
                "uploads no job uses yet take {have} bytes{whose}, and {incoming} more would pass \
                 {flag} {cap}; submit jobs with the scenes uploaded, or wait: unused uploads \
                 are deleted after --upload-ttl ({} s)",
                c.upload_ttl.as_secs()
            ))
        };
        if p.client + incoming > c.max_pending_uploads_per_client {
            return Err(over(
                p.client,
                c.max_pending_uploads_per_client,
                "--max-pending-uploads-per-client",
                " from this client",
            ));
        }
        if p.total + incoming > c.max_pending_uploads {
            return Err(over(
                p.total,
                c.max_pending_uploads,
                "--max-pending-uploads",
                "",
            ));
        }
        Ok(())
    }
}

/// Warnings a submit answers with: a hostile scene can make millions, a message holds few.
const MAX_WARNINGS: usize = 100;

fn cap_warnings(mut w: Vec<String>) -> Vec<String> {
    if w.len() > MAX_WARNINGS {
        let more = w.len() - MAX_WARNINGS;
        w.truncate(MAX_WARNINGS);
        w.push(format!("... and {more} more warnings"));
    }
    for s in &mut w {
        *s = bounded(s, 1024);
    }
    w
}
