//! The coordinator's state machine: workers, leases, dispatch and the merging of results.
//!
//! All of it sits behind one mutex in the service and is synchronous: each operation is a
//! short bookkeeping step (a result's bytes are decoded and checked before the lock is
//! taken). Time is passed in as milliseconds of the coordinator's monotonic clock, so the
//! rules can be tested without waiting.

use crate::job::{Job, JobState, Plan, UnitState};
use rackfocus_core::film::Film;
use rackfocus_proto::v1;
use std::collections::{BTreeMap, BTreeSet};
use tokio::sync::mpsc;

/// The sending half of a worker's `Work` stream.
pub type UnitSender = mpsc::Sender<Result<v1::WorkUnit, tonic::Status>>;

#[derive(Debug)]
pub struct Worker {
    pub name: String,
    pub threads: u32,
    pub build_id: String,
    /// False for a worker of another build admitted under `allow_mixed_builds`.
    pub reproducible: bool,
    pub capacity: u32,
    pub last_heartbeat_ms: u64,
    /// Units given to this worker and not yet reported, as (job, unit). Guards the
    /// worker's share of `Unit::holders`.
    pub leases: BTreeSet<(u64, u32)>,
    /// The open `Work` stream, with a session number: a stream that closes after a newer
    /// one opened must not take the newer one's leases with it.
    pub stream: Option<(u64, UnitSender)>,
    pub stats: v1::WorkerStats,
}

/// Counters shown by `status`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Counters {
    pub accepted: u64,
    pub duplicate: u64,
    pub rejected: u64,
    pub violations: u64,
    pub leases_expired: u64,
}

/// A frame whose every unit is merged, to be written outside the lock.
#[derive(Debug)]
pub struct FrameReady {
    pub job: u64,
    pub frame_index: u32,
    pub number: u32,
    pub film: Film,
    pub meta: rackfocus_core::output::Metadata,
    pub preview: Option<crate::job::Preview>,
}

/// What the checks before the lock need to know of a unit.
#[derive(Clone, Copy, Debug)]
pub struct UnitShape {
    pub region: rackfocus_core::Region,
    pub frame: u32,
    pub aovs: rackfocus_core::film::Aovs,
    pub attempts: u32,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[non_exhaustive]
pub enum ReportError {
    #[error("no job {0}")]
    UnknownJob(u64),
    #[error("job {job} has no unit {unit}")]
    UnknownUnit { job: u64, unit: u64 },
    #[error("result does not fit its unit: {0}")]
    Mismatch(String),
}

#[derive(Debug, Default)]
pub struct State {
    pub workers: BTreeMap<u64, Worker>,
    pub jobs: BTreeMap<u64, Job>,
    pub counters: Counters,
    next_worker: u64,
    next_job: u64,
    next_session: u64,
    pub shutting_down: bool,
    /// A unit whose workers die this many times fails its job (a unit that crashes every
    /// worker it meets must not take the farm down one worker at a time).
    pub max_lease_losses: u32,
}

impl State {
    pub fn new(max_lease_losses: u32) -> Self {
        State {
            max_lease_losses,
            ..State::default()
        }
    }

    pub fn register(&mut self, req: &v1::RegisterRequest, reproducible: bool, now: u64) -> u64 {
        self.next_worker += 1;
        let id = self.next_worker;
        self.workers.insert(
            id,
            Worker {
                name: req.name.clone(),
                threads: req.threads,
                build_id: req.build_id.clone(),
                reproducible,
                capacity: req.capacity.clamp(1, 1024),
                last_heartbeat_ms: now,
                leases: BTreeSet::new(),
                stream: None,
                stats: v1::WorkerStats::default(),
            },
        );
        id
    }

    /// Attaches a worker's `Work` stream; returns its session number.
    pub fn attach(&mut self, worker: u64, tx: UnitSender, now: u64) -> Option<u64> {
        self.next_session += 1;
        let session = self.next_session;
        let w = self.workers.get_mut(&worker)?;
        w.stream = Some((session, tx));
        w.last_heartbeat_ms = now;
        self.dispatch(now);
        Some(session)
    }

    /// The worker's stream of `session` closed: it loses its leases at once.
    pub fn detach(&mut self, worker: u64, session: u64, now: u64) {
        let current = self
            .workers
            .get(&worker)
            .and_then(|w| w.stream.as_ref())
            .is_some_and(|(s, _)| *s == session);
        if current {
            tracing::info!(
                worker,
                "worker's connection closed; its leases return to the queue"
            );
            self.remove_worker(worker, now);
        }
    }

    pub fn heartbeat(&mut self, worker: u64, stats: Option<v1::WorkerStats>, now: u64) -> bool {
        match self.workers.get_mut(&worker) {
            Some(w) => {
                w.last_heartbeat_ms = now;
                if let Some(s) = stats {
                    w.stats = s;
                }
                true
            }
            None => false,
        }
    }

    /// Forgets a worker; the units only it held go back to the front of their queues.
    pub fn remove_worker(&mut self, worker: u64, now: u64) {
        let Some(w) = self.workers.remove(&worker) else {
            return;
        };
        for (job, unit) in w.leases {
            self.release(job, unit, now);
        }
        self.dispatch(now);
    }

    fn release(&mut self, job_id: u64, unit: u32, now: u64) {
        let Some(job) = self.jobs.get_mut(&job_id) else {
            return;
        };
        let u = &mut job.units[unit as usize];
        u.holders = u.holders.saturating_sub(1);
        if u.holders > 0 || !matches!(u.state, UnitState::Leased) {
            return;
        }
        u.state = UnitState::Pending;
        u.losses += 1;
        let losses = u.losses;
        if job.state.is_terminal() {
            return;
        }
        job.queue.push_front(unit);
        if losses > self.max_lease_losses {
            let msg = format!(
                "unit {unit} (frame {}, tile at {},{}) lost its worker {losses} times",
                job.frames[job.units[unit as usize].frame as usize].number,
                job.units[unit as usize].region.x0,
                job.units[unit as usize].region.y0
            );
            job.finish(JobState::Failed, Some(msg), now);
        }
    }

    /// Workers whose last heartbeat is older than the lease timeout lose their leases.
    pub fn expire(&mut self, lease_timeout_ms: u64, now: u64) -> usize {
        let dead: Vec<u64> = self
            .workers
            .iter()
            .filter(|(_, w)| now.saturating_sub(w.last_heartbeat_ms) > lease_timeout_ms)
            .map(|(&id, _)| id)
            .collect();
        for &id in &dead {
            let n = self.workers[&id].leases.len() as u64;
            tracing::warn!(
                worker = id,
                leases = n,
                "worker missed its heartbeats; leases expired"
            );
            self.counters.leases_expired += n;
            self.remove_worker(id, now);
        }
        dead.len()
    }

    pub fn add_job(&mut self, make: impl FnOnce(u64) -> Job) -> u64 {
        self.next_job += 1;
        let id = self.next_job;
        self.jobs.insert(id, make(id));
        id
    }

    /// Gives queued units to every worker with room, oldest job first.
    pub fn dispatch(&mut self, now: u64) {
        if self.shutting_down {
            return;
        }
        let ids: Vec<u64> = self.workers.keys().copied().collect();
        for wid in ids {
            loop {
                let w = &self.workers[&wid];
                if w.stream.is_none() || w.leases.len() as u32 >= w.capacity {
                    break;
                }
                let Some((job_id, unit)) = self.next_unit() else {
                    return;
                };
                let job = self
                    .jobs
                    .get_mut(&job_id)
                    .expect("next_unit returns a live job");
                let u = &mut job.units[unit as usize];
                u.attempts += 1;
                u.holders += 1;
                u.state = UnitState::Leased;
                if job.state == JobState::Queued {
                    job.state = JobState::Running;
                }
                job.started_ms.get_or_insert(now);
                let msg = job.work_unit(unit);
                let w = self.workers.get_mut(&wid).expect("worker listed above");
                if !w.reproducible && job.reproducible {
                    tracing::warn!(
                        job = job_id,
                        worker = wid,
                        "a worker of another build joined: the job is not reproducible"
                    );
                    job.reproducible = false;
                }
                let sent = w
                    .stream
                    .as_ref()
                    .is_some_and(|(_, tx)| tx.try_send(Ok(msg)).is_ok());
                if sent {
                    w.leases.insert((job_id, unit));
                } else {
                    // The stream is full or gone: undo, and stop feeding this worker.
                    let u = &mut job.units[unit as usize];
                    u.attempts -= 1;
                    u.holders -= 1;
                    if u.holders == 0 {
                        u.state = UnitState::Pending;
                    }
                    job.queue.push_front(unit);
                    w.stream = None;
                    break;
                }
            }
        }
    }

    fn next_unit(&mut self) -> Option<(u64, u32)> {
        for (&id, job) in self.jobs.iter_mut() {
            if job.state.is_terminal() {
                continue;
            }
            while let Some(u) = job.queue.pop_front() {
                if job.units[u as usize].state == UnitState::Pending {
                    return Some((id, u));
                }
            }
        }
        None
    }

    /// Looks a result's unit up for the checks made before the lock is taken again.
    pub fn unit_shape(&self, job: u64, unit: u64) -> Result<UnitShape, ReportError> {
        let j = self.jobs.get(&job).ok_or(ReportError::UnknownJob(job))?;
        let u = usize::try_from(unit)
            .ok()
            .and_then(|i| j.units.get(i))
            .ok_or(ReportError::UnknownUnit { job, unit })?;
        Ok(UnitShape {
            region: u.region,
            frame: j.frames[u.frame as usize].number,
            aovs: j.aovs,
            attempts: u.attempts,
        })
    }

    /// Merges a checked result. Returns the outcome and, when the result completed a
    /// frame, the frame to write.
    pub fn accept(
        &mut self,
        worker: u64,
        job_id: u64,
        unit: u32,
        film: &Film,
        digest: [u8; 16],
        now: u64,
    ) -> (v1::report_response::Outcome, Option<FrameReady>) {
        use v1::report_response::Outcome;
        if let Some(w) = self.workers.get_mut(&worker) {
            // A worker delivering results is alive: a report counts as a heartbeat.
            w.last_heartbeat_ms = now;
            if w.leases.remove(&(job_id, unit)) {
                if let Some(j) = self.jobs.get_mut(&job_id) {
                    let u = &mut j.units[unit as usize];
                    u.holders = u.holders.saturating_sub(1);
                }
            }
        }
        let Some(job) = self.jobs.get_mut(&job_id) else {
            return (Outcome::Dropped, None);
        };
        let u = &mut job.units[unit as usize];
        if let UnitState::Done { digest: d } = u.state {
            self.dispatch(now);
            return if d == digest {
                self.counters.duplicate += 1;
                (Outcome::Duplicate, None)
            } else {
                self.counters.violations += 1;
                tracing::error!(
                    job = job_id,
                    unit,
                    worker,
                    "determinism violation: a second result for this unit has different bits"
                );
                (Outcome::Conflict, None)
            };
        }
        if job.state.is_terminal() {
            // A unit of a failed or cancelled job: nothing to merge into.
            if u.holders == 0 {
                u.state = UnitState::Pending;
            }
            self.dispatch(now);
            return (Outcome::Dropped, None);
        }
        // Open (leased, or pending after its worker was lost): this result closes it,
        // whichever attempt it came from.
        u.state = UnitState::Done { digest };
        let fi = u.frame as usize;
        let samples = u.region.width as u64 * u.region.height as u64 * (u.region.s1 - u.region.s0);
        job.units_done += 1;
        job.samples_done += samples;
        self.counters.accepted += 1;
        let (rx, ry, rw, rh) = job.rect;
        let aovs = job.aovs;
        let frame = &mut job.frames[fi];
        frame
            .film
            .get_or_insert_with(|| Film::new(rx, ry, rw, rh, aovs))
            .merge(film);
        frame.remaining -= 1;
        let ready = if frame.remaining == 0 {
            Some(FrameReady {
                job: job_id,
                frame_index: fi as u32,
                number: frame.number,
                film: frame.film.take().expect("allocated above"),
                meta: frame.meta.clone(),
                preview: job.preview,
            })
        } else {
            None
        };
        self.dispatch(now);
        (Outcome::Accepted, ready)
    }

    /// A worker could not trace a unit. After `max_failures` the job fails with the
    /// worker's reason; before that the unit is queued again.
    pub fn fail_unit(
        &mut self,
        worker: u64,
        job_id: u64,
        unit: u32,
        message: &str,
        max_failures: u32,
        now: u64,
    ) -> Result<(), ReportError> {
        let held = self
            .workers
            .get_mut(&worker)
            .is_some_and(|w| w.leases.remove(&(job_id, unit)));
        let job = self
            .jobs
            .get_mut(&job_id)
            .ok_or(ReportError::UnknownJob(job_id))?;
        let u = job
            .units
            .get_mut(unit as usize)
            .ok_or(ReportError::UnknownUnit {
                job: job_id,
                unit: unit as u64,
            })?;
        if held {
            u.holders = u.holders.saturating_sub(1);
        }
        u.failures += 1;
        u.last_error = Some(message.to_string());
        tracing::warn!(
            job = job_id,
            unit,
            worker,
            failures = u.failures,
            "unit failed: {message}"
        );
        if matches!(u.state, UnitState::Leased) && u.holders == 0 {
            u.state = UnitState::Pending;
            job.queue.push_front(unit);
        }
        if u.failures >= max_failures && !job.state.is_terminal() {
            let frame = job.frames[u.frame as usize].number;
            let msg = format!(
                "unit {unit} (frame {frame}, tile at {},{}) failed {} times; last: {message}",
                u.region.x0, u.region.y0, u.failures
            );
            job.finish(JobState::Failed, Some(msg), now);
        }
        self.dispatch(now);
        Ok(())
    }

    /// Records that a frame was written (or could not be).
    pub fn frame_written(
        &mut self,
        job_id: u64,
        frame_index: u32,
        result: Result<(), String>,
        now: u64,
    ) {
        let Some(job) = self.jobs.get_mut(&job_id) else {
            return;
        };
        match result {
            Ok(()) => {
                let f = &mut job.frames[frame_index as usize];
                f.written = true;
                job.completed_frames.push(f.number);
                if job.frames.iter().all(|f| f.written) {
                    job.finish(JobState::Done, None, now);
                }
            }
            Err(e) => job.finish(JobState::Failed, Some(e), now),
        }
    }

    pub fn cancel(&mut self, job_id: u64, now: u64) -> bool {
        match self.jobs.get_mut(&job_id) {
            Some(j) => {
                j.finish(JobState::Cancelled, Some("cancelled".into()), now);
                true
            }
            None => false,
        }
    }

    /// Workers currently holding a unit of the job.
    pub fn workers_on(&self, job_id: u64) -> u32 {
        self.workers
            .values()
            .filter(|w| w.leases.iter().any(|(j, _)| *j == job_id))
            .count() as u32
    }

    pub fn units_in_flight(&self) -> u64 {
        self.workers.values().map(|w| w.leases.len() as u64).sum()
    }

    /// Ends every work stream: the coordinator is stopping.
    pub fn shut_down(&mut self) {
        self.shutting_down = true;
        for w in self.workers.values_mut() {
            w.stream = None;
        }
    }
}

/// Builds a job from a loaded scene (used by the service and by tests).
pub fn new_job(
    state: &mut State,
    scene_hash: String,
    scene_name: String,
    overrides: crate::job::JobOverrides,
    scene: &rackfocus_core::Scene,
    plan: &Plan,
) -> u64 {
    state.add_job(|id| Job::plan(id, scene_hash, scene_name, overrides, scene, plan))
}
