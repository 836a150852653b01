//! The coordinator's state machine: worker sessions, leases, dispatch, backups and the
//! merging of results.
//!
//! All of it sits behind one mutex in the service and is synchronous: each operation is a
//! short bookkeeping step (a result's bytes are decoded and checked before the lock is
//! taken; nothing here is O(units)). Time is passed in as milliseconds of the coordinator's
//! monotonic clock, so the rules can be tested without waiting.
//!
//! Who may report what: a worker registers and gets a session (an id and an unguessable
//! secret, for this coordinator run). Every lease is recorded in the session that got it,
//! with its attempt number; a result is merged only when it names a lease its session holds.
//! A session whose worker stops heartbeating or whose stream closes *lapses*: its leases go
//! back to the queue, but its results still count (a late result of a lapsed lease is
//! merged if the unit is open, else compared with the merged one), until it is forgotten
//! after [`LAPSED_SESSION_LEASES`] lease timeouts.

use crate::job::{Job, JobState};
use rackfocus_core::film::Film;
use rackfocus_proto::v1;
use std::collections::{BTreeMap, BTreeSet};
use tokio::sync::mpsc;

/// The sending half of a worker's `Work` stream.
pub type UnitSender = mpsc::Sender<Result<v1::WorkUnit, tonic::Status>>;

/// A lapsed session is forgotten after this many lease timeouts.
pub const LAPSED_SESSION_LEASES: u64 = 10;
/// Longest worker name, build id and failure message kept.
pub const MAX_NAME_BYTES: usize = 256;
pub const MAX_MESSAGE_BYTES: usize = 2048;
/// Sessions (live and lapsed) the coordinator keeps at once.
pub const MAX_SESSIONS: usize = 4096;
/// Backup leases a unit may get.
const MAX_BACKUPS: u32 = 2;

/// One unit given to one session.
#[derive(Clone, Copy, Debug)]
pub struct Lease {
    pub attempt: u32,
    pub granted_ms: u64,
    /// False once the session lapsed or the unit was given back: the unit no longer counts
    /// this session among its holders, but the session's result is still recognised.
    pub live: bool,
    /// This lease passed its deadline and asked for a backup (once).
    pub backed_up: bool,
}

#[derive(Debug)]
pub struct Worker {
    pub name: String,
    pub threads: u32,
    pub build_id: String,
    /// False for a worker of another build admitted under `allow_mixed_builds`.
    pub reproducible: bool,
    /// Units this session may hold at once: from its threads, whatever it asked for.
    pub cap: u32,
    pub last_heartbeat_ms: u64,
    /// The session's secret; the token is `run.worker.secret`.
    pub secret: [u8; 32],
    /// Leases given to this session and not yet answered, by (job, unit). Live ones are the
    /// session's share of `Open::holders`; all of them count against `cap`, so a worker
    /// that never reports stops getting units.
    pub leases: BTreeMap<(u64, u64), Lease>,
    /// The open `Work` stream, with a stream number: a stream that closes after a newer
    /// one opened must not take the newer one's leases with it.
    pub stream: Option<(u64, UnitSender)>,
    pub stats: v1::WorkerStats,
    /// When the session lapsed (heartbeats stopped or its stream closed).
    pub lapsed_ms: Option<u64>,
}

/// Counters shown by `status`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Counters {
    pub accepted: u64,
    pub duplicate: u64,
    pub rejected: u64,
    pub violations: u64,
    pub leases_expired: u64,
    pub refused: u64,
    pub backups: u64,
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
#[derive(Clone, Debug)]
pub struct UnitShape {
    pub region: rackfocus_core::Region,
    pub frame: u32,
    pub aovs: rackfocus_core::film::Aovs,
    pub scene_hash: String,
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
    /// The session is not one of this run's (never issued, forgotten, or a token of an
    /// earlier coordinator run).
    #[error("{0}")]
    NoSession(String),
    /// The session holds no lease that this result answers.
    #[error("{0}")]
    NoLease(String),
}

/// The rules the state enforces, from the configuration.
#[derive(Clone, Copy, Debug)]
pub struct Rules {
    /// A unit whose workers die this many times fails its job (a unit that crashes every
    /// worker it meets must not take the farm down one worker at a time).
    pub max_lease_losses: u32,
    pub lease_timeout_ms: u64,
    /// A lease passes its deadline after this multiple of the job's median lease-to-result
    /// time (never sooner than the lease timeout); then the unit is also given elsewhere.
    pub backup_factor: f64,
    /// Films of frames being merged may take this many bytes together (one frame always
    /// may, so a job that was accepted always progresses).
    pub frame_budget: u64,
}

impl Default for Rules {
    fn default() -> Self {
        Rules {
            max_lease_losses: 10,
            lease_timeout_ms: 10_000,
            backup_factor: 4.0,
            frame_budget: 2 << 30,
        }
    }
}

#[derive(Debug, Default)]
pub struct State {
    pub workers: BTreeMap<u64, Worker>,
    pub jobs: BTreeMap<u64, Job>,
    pub counters: Counters,
    /// This coordinator run; tokens and leases of another run are refused.
    pub run_id: u64,
    pub rules: Rules,
    /// Bytes of the films (and bitsets) of frames being merged.
    pub open_bytes: u64,
    /// Units merged since the last checkpoint was taken, and those of the checkpoint being
    /// written: together, what a crash now would have traced again.
    pub merged_since_checkpoint: u64,
    pub merged_in_checkpoint: u64,
    next_worker: u64,
    next_stream: u64,
    pub shutting_down: bool,
}

/// Compares two secrets in time that does not depend on where they differ.
fn same_secret(a: &[u8; 32], b: &[u8; 32]) -> bool {
    let mut d = 0u8;
    for (x, y) in a.iter().zip(b) {
        d |= x ^ y;
    }
    std::hint::black_box(d) == 0
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn unhex32(s: &str) -> Option<[u8; 32]> {
    if s.len() != 64 {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(out)
}

/// Cuts a client's string to `max` bytes on a character boundary.
pub fn bounded(s: &str, max: usize) -> String {
    if s.len() <= max {
        return s.to_string();
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}…", &s[..end])
}

impl State {
    pub fn new(rules: Rules, run_id: u64) -> Self {
        State {
            rules,
            run_id,
            ..State::default()
        }
    }

    /// Adds a session; returns its worker id and token. `secret` comes from the system's
    /// random source (the service draws it).
    pub fn register(
        &mut self,
        req: &v1::RegisterRequest,
        reproducible: bool,
        secret: [u8; 32],
        now: u64,
    ) -> (u64, String, u32) {
        self.next_worker += 1;
        let id = self.next_worker;
        let threads = req.threads.clamp(1, 1024);
        let cap = req.capacity.clamp(1, 2 * threads);
        self.workers.insert(
            id,
            Worker {
                name: req.name.clone(),
                threads,
                build_id: req.build_id.clone(),
                reproducible,
                cap,
                last_heartbeat_ms: now,
                secret,
                leases: BTreeMap::new(),
                stream: None,
                stats: v1::WorkerStats::default(),
                lapsed_ms: None,
            },
        );
        (id, format!("{}.{id}.{}", self.run_id, hex(&secret)), cap)
    }

    /// The worker whose session `token` names. A lapsed session still authenticates (its
    /// results count) unless `live` is asked for.
    pub fn session(&self, token: &str, live: bool) -> Result<u64, ReportError> {
        let no = |m: &str| Err(ReportError::NoSession(m.to_string()));
        if token.is_empty() {
            return no("no session token: register first");
        }
        let mut parts = token.splitn(3, '.');
        let (Some(run), Some(id), Some(secret)) = (parts.next(), parts.next(), parts.next()) else {
            return no("malformed session token");
        };
        if run.parse::<u64>().ok() != Some(self.run_id) {
            return no("the session belongs to an earlier coordinator run; register again");
        }
        let (Some(id), Some(secret)) = (id.parse::<u64>().ok(), unhex32(secret)) else {
            return no("malformed session token");
        };
        match self.workers.get(&id) {
            Some(w) if same_secret(&w.secret, &secret) => {
                if live && w.lapsed_ms.is_some() {
                    no("the session lapsed (missed heartbeats or a closed work stream); register again")
                } else {
                    Ok(id)
                }
            }
            _ => no("unknown session (forgotten, or never registered); register again"),
        }
    }

    pub fn live_sessions(&self) -> usize {
        self.workers
            .values()
            .filter(|w| w.lapsed_ms.is_none())
            .count()
    }

    /// Attaches a worker's `Work` stream; returns its stream number.
    pub fn attach(&mut self, worker: u64, tx: UnitSender, now: u64) -> Option<u64> {
        self.next_stream += 1;
        let n = self.next_stream;
        let w = self.workers.get_mut(&worker)?;
        w.stream = Some((n, tx));
        w.last_heartbeat_ms = now;
        self.dispatch(now);
        Some(n)
    }

    /// The worker's stream `n` closed: its session lapses and its leases go back at once.
    pub fn detach(&mut self, worker: u64, n: u64, now: u64) {
        let current = self
            .workers
            .get(&worker)
            .and_then(|w| w.stream.as_ref())
            .is_some_and(|(s, _)| *s == n);
        if current {
            tracing::info!(
                worker,
                "worker's connection closed; its leases return to the queue"
            );
            self.lapse(worker, now);
            self.dispatch(now);
        }
    }

    pub fn heartbeat(&mut self, worker: u64, stats: Option<v1::WorkerStats>, now: u64) {
        if let Some(w) = self.workers.get_mut(&worker) {
            w.last_heartbeat_ms = now;
            if let Some(s) = stats {
                w.stats = s;
            }
        }
    }

    /// The session stops getting units; the units only it held are queued again.
    fn lapse(&mut self, worker: u64, now: u64) {
        let Some(w) = self.workers.get_mut(&worker) else {
            return;
        };
        w.stream = None;
        w.lapsed_ms.get_or_insert(now);
        let live: Vec<(u64, u64)> = w
            .leases
            .iter_mut()
            .filter(|(_, l)| l.live)
            .map(|(k, l)| {
                l.live = false;
                *k
            })
            .collect();
        for (job, unit) in live {
            self.release(job, unit, now);
        }
    }

    /// A worker leaves cleanly: it is forgotten and its remaining units are queued again.
    pub fn remove_worker(&mut self, worker: u64, now: u64) {
        self.lapse(worker, now);
        if let Some(w) = self.workers.remove(&worker) {
            self.forget_leases(w.leases.keys());
        }
        self.dispatch(now);
    }

    /// Lease entries that will never be answered (their session is gone).
    fn forget_leases<'a>(&mut self, leases: impl Iterator<Item = &'a (u64, u64)>) {
        for (job_id, unit) in leases {
            if let Some(job) = self.jobs.get_mut(job_id) {
                settle(job, *unit);
            }
        }
    }

    /// A live lease of the unit ended without a result.
    fn release(&mut self, job_id: u64, unit: u64, now: u64) {
        let Some(job) = self.jobs.get_mut(&job_id) else {
            return;
        };
        let merged = job.state.is_terminal() || job.is_merged(unit);
        let Some(o) = job.open.get_mut(&unit) else {
            return;
        };
        o.holders = o.holders.saturating_sub(1);
        if o.holders > 0 || merged || o.done.is_some() {
            return;
        }
        o.losses += 1;
        let losses = o.losses;
        if !o.queued {
            o.queued = true;
            job.retry.push_front(unit);
        }
        if losses > self.rules.max_lease_losses {
            let msg = unit_message(job, unit, &format!("lost its worker {losses} times"));
            self.open_bytes -= job.finish(JobState::Failed, Some(msg), now);
        }
    }

    /// Sessions whose last heartbeat is older than the lease timeout lapse; lapsed ones
    /// are forgotten after a while; leases past their deadline get a backup.
    pub fn expire(&mut self, now: u64) {
        let timeout = self.rules.lease_timeout_ms;
        let dead: Vec<u64> = self
            .workers
            .iter()
            .filter(|(_, w)| {
                w.lapsed_ms.is_none() && now.saturating_sub(w.last_heartbeat_ms) > timeout
            })
            .map(|(&id, _)| id)
            .collect();
        for &id in &dead {
            let n = self.workers[&id].leases.values().filter(|l| l.live).count() as u64;
            tracing::warn!(
                worker = id,
                leases = n,
                "worker missed its heartbeats; leases expired"
            );
            self.counters.leases_expired += n;
            self.lapse(id, now);
        }
        let forget = timeout.saturating_mul(LAPSED_SESSION_LEASES);
        let gone: Vec<u64> = self
            .workers
            .iter()
            .filter(|(_, w)| w.lapsed_ms.is_some_and(|t| now.saturating_sub(t) > forget))
            .map(|(&id, _)| id)
            .collect();
        for id in gone {
            if let Some(w) = self.workers.remove(&id) {
                self.forget_leases(w.leases.keys());
            }
        }
        self.backups(now);
        self.dispatch(now);
    }

    /// Queues a backup of every unit whose live leases all passed their deadline.
    fn backups(&mut self, now: u64) {
        let mut overdue = Vec::new();
        for w in self.workers.values_mut() {
            for (&(job_id, unit), l) in w.leases.iter_mut() {
                if !l.live || l.backed_up {
                    continue;
                }
                let Some(job) = self.jobs.get(&job_id) else {
                    continue;
                };
                let Some(median) = job.median_latency() else {
                    continue;
                };
                let deadline = (median as f64 * self.rules.backup_factor) as u64;
                if now.saturating_sub(l.granted_ms) > deadline.max(self.rules.lease_timeout_ms) {
                    l.backed_up = true;
                    overdue.push((job_id, unit));
                }
            }
        }
        for (job_id, unit) in overdue {
            let job = self.jobs.get_mut(&job_id).expect("looked up above");
            if job.state.is_terminal() || job.is_merged(unit) {
                continue;
            }
            let Some(o) = job.open.get_mut(&unit) else {
                continue;
            };
            if o.queued || o.backups >= MAX_BACKUPS {
                continue;
            }
            o.backups += 1;
            o.queued = true;
            job.retry.push_front(unit);
            self.counters.backups += 1;
            tracing::info!(
                job = job_id,
                unit,
                "lease past its deadline: a backup is queued"
            );
        }
    }

    pub fn add_job(&mut self, job: Job) {
        self.jobs.insert(job.id(), job);
    }

    /// Gives queued units to every live session with room, oldest job first.
    pub fn dispatch(&mut self, now: u64) {
        if self.shutting_down {
            return;
        }
        let ids: Vec<u64> = self.workers.keys().copied().collect();
        for wid in ids {
            loop {
                let w = &self.workers[&wid];
                if w.stream.is_none() || w.lapsed_ms.is_some() || w.leases.len() as u32 >= w.cap {
                    break;
                }
                let Some((job_id, unit)) = self.next_unit(wid) else {
                    break;
                };
                if !self.grant(wid, job_id, unit, now) {
                    break;
                }
            }
        }
    }

    /// Sends `unit` to the worker; false (and the unit queued again) if its stream is full
    /// or gone.
    fn grant(&mut self, wid: u64, job_id: u64, unit: u64, now: u64) -> bool {
        let run = self.run_id;
        let job = self
            .jobs
            .get_mut(&job_id)
            .expect("next_unit returns a live job");
        let o = job.open.entry(unit).or_default();
        o.attempts += 1;
        o.holders += 1;
        o.outstanding += 1;
        o.queued = false;
        let attempt = o.attempts;
        if job.state == JobState::Queued {
            job.state = JobState::Running;
            job.dirty = true;
        }
        job.started_ms.get_or_insert(now);
        let msg = job.work_unit(unit, attempt, run);
        let w = self.workers.get_mut(&wid).expect("a listed worker");
        if !w.reproducible && job.reproducible {
            tracing::warn!(
                job = job_id,
                worker = wid,
                "a worker of another build joined: the job is not reproducible"
            );
            job.reproducible = false;
            job.dirty = true;
        }
        let sent = w
            .stream
            .as_ref()
            .is_some_and(|(_, tx)| tx.try_send(Ok(msg)).is_ok());
        if sent {
            w.leases.insert(
                (job_id, unit),
                Lease {
                    attempt,
                    granted_ms: now,
                    live: true,
                    backed_up: false,
                },
            );
            return true;
        }
        // The stream is full or gone: undo, and stop feeding this worker.
        let o = job.open.get_mut(&unit).expect("inserted above");
        o.attempts -= 1;
        o.holders -= 1;
        o.outstanding -= 1;
        o.queued = true;
        job.retry.push_front(unit);
        w.stream = None;
        false
    }

    /// The next unit for worker `wid`: units to give out again first (never one this
    /// worker already holds), then the job's cursor. Opening a frame's film waits while
    /// the films in flight fill the budget.
    fn next_unit(&mut self, wid: u64) -> Option<(u64, u64)> {
        let held = &self.workers[&wid].leases;
        for (&id, job) in self.jobs.iter_mut() {
            if job.state.is_terminal() {
                continue;
            }
            let mut i = 0;
            while i < job.retry.len() {
                let u = job.retry[i];
                let stale = job.is_merged(u) || job.open.get(&u).is_none_or(|o| !o.queued);
                if stale {
                    job.retry.remove(i);
                } else if held.contains_key(&(id, u)) {
                    i += 1;
                } else {
                    job.retry.remove(i);
                    return Some((id, u));
                }
            }
            if let Some(u) = next_from_cursor(job, &mut self.open_bytes, self.rules.frame_budget) {
                return Some((id, u));
            }
        }
        None
    }

    /// Looks a result's unit up for the checks made before the lock is taken again.
    pub fn unit_shape(&self, job: u64, unit: u64) -> Result<UnitShape, ReportError> {
        let j = self.jobs.get(&job).ok_or(ReportError::UnknownJob(job))?;
        let (fi, region) = j
            .locate(unit)
            .ok_or(ReportError::UnknownUnit { job, unit })?;
        Ok(UnitShape {
            region,
            frame: j.spec.frames[fi],
            aovs: j.spec.aovs,
            scene_hash: j.spec.scene_hash.clone(),
        })
    }

    /// Takes the session's lease that a result or failure answers.
    fn take_lease(
        &mut self,
        worker: u64,
        job_id: u64,
        unit: u64,
        attempt: u32,
    ) -> Result<Lease, ReportError> {
        let w = self
            .workers
            .get_mut(&worker)
            .ok_or_else(|| ReportError::NoSession("unknown session".into()))?;
        match w.leases.get(&(job_id, unit)) {
            Some(l) if l.attempt == attempt => Ok(w.leases.remove(&(job_id, unit)).expect("found")),
            Some(l) => Err(ReportError::NoLease(format!(
                "this session holds attempt {} of unit {unit} of job {job_id}, not attempt {attempt}",
                l.attempt
            ))),
            None => Err(ReportError::NoLease(format!(
                "this session holds no lease on unit {unit} of job {job_id}"
            ))),
        }
    }

    /// Merges a checked result from the session of `worker`. Returns the outcome and, when
    /// the result completed a frame, the frame to write.
    #[allow(clippy::too_many_arguments)]
    pub fn accept(
        &mut self,
        worker: u64,
        job_id: u64,
        unit: u64,
        attempt: u32,
        film: &Film,
        digest: [u8; 16],
        now: u64,
    ) -> Result<(v1::report_response::Outcome, Option<FrameReady>), ReportError> {
        use v1::report_response::Outcome;
        let lease = self.take_lease(worker, job_id, unit, attempt)?;
        let w = self.workers.get_mut(&worker).expect("take_lease found it");
        if w.lapsed_ms.is_none() {
            // A worker delivering results is alive: a report counts as a heartbeat.
            w.last_heartbeat_ms = now;
        }
        let job = self
            .jobs
            .get_mut(&job_id)
            .ok_or(ReportError::UnknownJob(job_id))?;
        job.record_latency(now.saturating_sub(lease.granted_ms));
        let merged = job.is_merged(unit);
        let terminal = job.state.is_terminal();
        let done = job.open.get(&unit).and_then(|o| o.done);
        if lease.live {
            if let Some(o) = job.open.get_mut(&unit) {
                o.holders = o.holders.saturating_sub(1);
            }
        }
        settle(job, unit);
        let outcome = if terminal {
            Outcome::Dropped
        } else if merged {
            match done {
                Some(d) if d == digest => {
                    self.counters.duplicate += 1;
                    Outcome::Duplicate
                }
                Some(_) => {
                    self.counters.violations += 1;
                    tracing::error!(
                        job = job_id,
                        unit,
                        worker,
                        "determinism violation: a second result for this unit has different bits; \
                         the first is kept"
                    );
                    Outcome::Conflict
                }
                // The frame is already written and its digests released.
                None => Outcome::Dropped,
            }
        } else {
            self.counters.accepted += 1;
            self.merged_since_checkpoint += 1;
            let ready = merge(job, unit, film, digest, &mut self.open_bytes);
            if ready.is_some() {
                self.open_bytes = self
                    .open_bytes
                    .saturating_sub(crate::job::frame_bytes(&job.spec.layout, job.spec.aovs));
            }
            self.dispatch(now);
            return Ok((Outcome::Accepted, ready));
        };
        self.dispatch(now);
        Ok((outcome, None))
    }

    /// A worker could not trace a unit. After `max_failures` the job fails with the
    /// worker's reason; before that the unit is queued again.
    #[allow(clippy::too_many_arguments)]
    pub fn fail_unit(
        &mut self,
        worker: u64,
        job_id: u64,
        unit: u64,
        attempt: u32,
        message: &str,
        max_failures: u32,
        now: u64,
    ) -> Result<(), ReportError> {
        let lease = self.take_lease(worker, job_id, unit, attempt)?;
        let message = bounded(message, MAX_MESSAGE_BYTES);
        let job = self
            .jobs
            .get_mut(&job_id)
            .ok_or(ReportError::UnknownJob(job_id))?;
        let merged = job.state.is_terminal() || job.is_merged(unit);
        settle(job, unit);
        let Some(o) = job.open.get_mut(&unit) else {
            return Ok(());
        };
        if lease.live {
            o.holders = o.holders.saturating_sub(1);
        }
        o.failures += 1;
        o.last_error = Some(message.clone());
        let failures = o.failures;
        tracing::warn!(
            job = job_id,
            unit,
            worker,
            failures,
            "unit failed: {message}"
        );
        if !merged && o.holders == 0 && !o.queued {
            o.queued = true;
            job.retry.push_front(unit);
        }
        if failures >= max_failures && !job.state.is_terminal() {
            let msg = unit_message(
                job,
                unit,
                &format!("failed {failures} times; last: {message}"),
            );
            self.open_bytes =
                self.open_bytes
                    .saturating_sub(job.finish(JobState::Failed, Some(msg), now));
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
                f.dirty = true;
                job.completed_frames
                    .push(job.spec.frames[frame_index as usize]);
                job.dirty = true;
                let upf = job.spec.layout.units_per_frame();
                let lo = frame_index as u64 * upf;
                job.open.retain(|&u, _| u < lo || u >= lo + upf);
                if job.frames.iter().all(|f| f.written) {
                    self.open_bytes =
                        self.open_bytes
                            .saturating_sub(job.finish(JobState::Done, None, now));
                }
            }
            Err(e) => {
                let freed = job.finish(JobState::Failed, Some(e), now);
                self.open_bytes = self.open_bytes.saturating_sub(freed);
            }
        }
    }

    pub fn cancel(&mut self, job_id: u64, now: u64) -> bool {
        match self.jobs.get_mut(&job_id) {
            Some(j) => {
                let freed = j.finish(JobState::Cancelled, Some("cancelled".into()), now);
                self.open_bytes = self.open_bytes.saturating_sub(freed);
                true
            }
            None => false,
        }
    }

    /// Live sessions currently holding a unit of the job.
    pub fn workers_on(&self, job_id: u64) -> u32 {
        self.workers
            .values()
            .filter(|w| {
                w.leases
                    .range((job_id, 0)..=(job_id, u64::MAX))
                    .any(|(_, l)| l.live)
            })
            .count() as u32
    }

    pub fn units_in_flight_of(&self, job_id: u64) -> u32 {
        self.workers
            .values()
            .map(|w| {
                w.leases
                    .range((job_id, 0)..=(job_id, u64::MAX))
                    .filter(|(_, l)| l.live)
                    .count() as u32
            })
            .sum()
    }

    pub fn units_in_flight(&self) -> u64 {
        self.workers
            .values()
            .map(|w| w.leases.values().filter(|l| l.live).count() as u64)
            .sum()
    }

    /// Scene hashes that jobs kept here still use.
    pub fn scenes_in_use(&self) -> BTreeSet<String> {
        self.jobs
            .values()
            .map(|j| j.spec.scene_hash.clone())
            .collect()
    }

    /// Ends every work stream: the coordinator is stopping.
    pub fn shut_down(&mut self) {
        self.shutting_down = true;
        for w in self.workers.values_mut() {
            w.stream = None;
        }
    }
}

/// The next never-given-out unit of the job that is not merged (after a restart, merged
/// units lie ahead of the cursor), opening its frame if the budget allows.
fn next_from_cursor(job: &mut Job, open_bytes: &mut u64, budget: u64) -> Option<u64> {
    let upf = job.spec.layout.units_per_frame();
    let total = job.spec.units_total();
    while job.cursor < total {
        let fi = (job.cursor / upf) as usize;
        let f = &job.frames[fi];
        if f.written || f.sealed {
            job.cursor = (fi as u64 + 1) * upf;
            continue;
        }
        if let Some((_, bits)) = &f.merge {
            let i = job.cursor % upf;
            // Whole words of merged units are skipped at once.
            if i % 64 == 0 && bits.0[(i / 64) as usize] == u64::MAX {
                job.cursor += 64;
                continue;
            }
            if bits.get(i) || job.open.contains_key(&job.cursor) {
                job.cursor += 1;
                continue;
            }
        } else {
            let need = crate::job::frame_bytes(&job.spec.layout, job.spec.aovs);
            if *open_bytes > 0 && *open_bytes + need > budget {
                return None;
            }
            *open_bytes += job.open_frame(fi);
        }
        let u = job.cursor;
        job.cursor += 1;
        return Some(u);
    }
    None
}

/// Adds a result's sums to its frame; the frame, when this was its last unit.
fn merge(
    job: &mut Job,
    unit: u64,
    film: &Film,
    digest: [u8; 16],
    open_bytes: &mut u64,
) -> Option<FrameReady> {
    let upf = job.spec.layout.units_per_frame();
    let (fi, region) = job.locate(unit).expect("checked before the lock");
    let samples = region.width as u64 * region.height as u64 * (region.s1 - region.s0);
    job.units_done += 1;
    job.samples_done += samples;
    if let Some(o) = job.open.get_mut(&unit) {
        if o.outstanding > 0 {
            // Another lease is still out: keep the digest to compare its result with.
            o.done = Some(digest);
        } else {
            job.open.remove(&unit);
        }
    }
    if job.frames[fi].merge.is_none() {
        // Given out before a restart whose checkpoint held no film for this frame.
        *open_bytes += job.open_frame(fi);
    }
    let f = &mut job.frames[fi];
    let (acc, bits) = f.merge.as_mut().expect("opened above");
    acc.merge(film);
    bits.set(unit % upf);
    f.merged += 1;
    f.dirty = true;
    if f.merged < upf {
        return None;
    }
    f.sealed = true;
    let (film, _) = f.merge.take().expect("present");
    Some(FrameReady {
        job: job.id(),
        frame_index: fi as u32,
        number: job.spec.frames[fi],
        film,
        meta: job.spec.metas[fi].clone(),
        preview: job.spec.preview,
    })
}

/// One lease of the unit is answered (or will never be): forget the unit's record once it
/// is merged and no lease is left that could bring a second result.
fn settle(job: &mut Job, unit: u64) {
    let merged = job.is_merged(unit);
    if let Some(o) = job.open.get_mut(&unit) {
        o.outstanding = o.outstanding.saturating_sub(1);
        if o.outstanding == 0 && merged {
            job.open.remove(&unit);
        }
    }
}

fn unit_message(job: &Job, unit: u64, what: &str) -> String {
    match job.locate(unit) {
        Some((fi, r)) => format!(
            "unit {unit} (frame {}, tile at {},{}) {what}",
            job.spec.frames[fi], r.x0, r.y0
        ),
        None => format!("unit {unit} {what}"),
    }
}
