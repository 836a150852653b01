//! The coordinator's state machine: worker sessions, leases, dispatch, backups and the
//! merging of results.
//!
//! All of it sits behind one mutex in the service and is synchronous: each operation is a
//! short bookkeeping step (a result's bytes are decoded and checked before the lock is
//! taken; no operation walks a job's units). What is O(pixels) runs off the lock: a
//! checkpoint shares each frame's tiles instead of copying its film (`crate::sums`: a
//! merge copies one tile at most), an adaptive stage boundary is decided off the lock
//! (`stages`: O(pixels) for the decision; applying it is O(units of the next stage), to
//! mark the tiles whose pixels all stopped, once per stage of a frame), the film is put
//! together by the frame's writer, and the live view reads it in bands. Time is passed in
//! as milliseconds of the coordinator's monotonic clock, so the rules can be tested
//! without waiting.
//!
//! Who may report what: a worker registers and gets a session (an id and an unguessable
//! secret, for this coordinator run). Every lease is recorded in the session that got it,
//! with its attempt number; a result is merged only when it names a lease its session holds.
//! A session whose worker stops heartbeating or whose stream closes *lapses*: its leases go
//! back to the queue, but its results still count (a late result of a lapsed lease is
//! merged if the unit is open, else compared with the merged one), until it is forgotten
//! after [`LAPSED_SESSION_LEASES`] lease timeouts.
//!
//! # What a crash keeps
//!
//! The state is plain data; `checkpoint` copies what changed into the store (`store`) in
//! one transaction, one checkpoint at a time and in the order taken. Each transition is
//! durable at once, at the next checkpoint, or never, and a crash between a transition and
//! its commit cannot make a frame wrong:
//!
//! | transition | durable | a crash before that |
//! |---|---|---|
//! | submit | at once, before the answer | the job was never accepted |
//! | register, heartbeat, lease, backup, lapse, expire, forget | never | sessions and leases belong to a run: a restart refuses every old token and lease, workers register again, units leased then are given out again |
//! | accept, merge | next checkpoint: the frame's film and bitset in one row | the row pairs a film with exactly the units it holds; the units merged since are traced again, to the same bits (at most `units_not_checkpointed`) |
//! | verify vote, held results | never | the unit was not merged: it is traced (and checked) again |
//! | adaptive stage complete, its decision off the lock | never: the row keeps the stage undecided | the restored frame is due again (`add_job`) and decided from the same sums, to the same pixels |
//! | adaptive stage decided | next checkpoint, with the frame's row (stage, pixels, bitset) | the stage is decided again from the same sums |
//! | quarantine: session banned, the units it answered for in question | at once: the frames' rows with those units listed in `suspects` and its row in `quarantines`, in one transaction, before any unit is leased again (`quarantines_pending` holds `dispatch` back); the log line comes after | the store is as it was just before the quarantine, as if the liar were not caught yet: nothing was leased on its account |
//! | check of a unit in question settled | next checkpoint: the frame's row and its suspects, in one transaction (agreed with the merged digest: no longer listed; outvoted it: the frame reset) | the restore finds the unit still listed and checks it again: the frame is never trusted with a result in question |
//! | seal (every unit merged) | the film goes to the writer; the frame's last row stands | that row is restored and the rest traced again |
//! | frame written | its file, renamed into place, is the record; its row at the next checkpoint | a restore takes a frame whose EXR exists as written and never redoes it |
//! | frame blocked (its file could not be written) | next checkpoint, woken at once: the whole film | the restore finds the frame complete and writes it |
//! | cancel | at once, before the answer | the job was not cancelled |
//! | finish (done, failed), evict | next checkpoint | a done job's frames are on disk; a failed job not yet recorded resumes, its frames as exact as ever |
//!
//! `model` plays random sequences of all of these with a crash after any event and checks
//! every frame (see docs/cluster/farm.md for its seed count).

use crate::job::{Job, JobState};
use crate::sums::Sums;
use rackfocus_core::adaptive::Mask;
use rackfocus_core::film::Film;
use rackfocus_proto::v1;
use std::collections::{BTreeMap, BTreeSet};
use tokio::sync::mpsc;

mod sessions;
mod stages;
mod verify;

pub use sessions::{Lease, Worker};
use stages::advance;
pub use stages::Decision;
pub use verify::{Check, Evidence, Quarantined};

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
    pub checks_passed: u64,
    pub checks_failed: u64,
    pub units_retraced: u64,
    /// Units queued to be given out again after a lease was lost or a unit failed.
    pub retried: u64,
}

/// A frame whose every unit is merged, to be written outside the lock.
#[derive(Debug)]
pub struct FrameReady {
    pub job: u64,
    pub frame_index: u32,
    pub number: u32,
    /// The frame's sums, still tile by tile: the writer puts the film together.
    pub film: Sums,
    pub meta: rackfocus_core::output::Metadata,
    pub preview: Option<crate::job::Preview>,
    pub compression: rackfocus_core::output::ExrCompression,
}

/// What the checks before the lock need to know of a unit.
#[derive(Clone, Debug)]
pub struct UnitShape {
    pub region: rackfocus_core::Region,
    pub frame: u32,
    pub aovs: rackfocus_core::film::Aovs,
    pub scene_hash: String,
    /// The pixels an adaptive unit traces: `Some` for the frame's current stage, `None`
    /// for every pixel; `any_of` when the unit is of another stage (a late result, merged
    /// or dropped): each pixel then has either all the unit's samples or none.
    pub mask: Option<Mask>,
    pub any_of: bool,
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
    /// Fraction of units traced twice on different workers (0: no checks at all).
    pub verify_fraction: f64,
}

impl Rules {
    pub fn from_config(c: &crate::Config) -> Self {
        Rules {
            max_lease_losses: c.max_lease_losses,
            lease_timeout_ms: c.lease_timeout.as_millis() as u64,
            backup_factor: c.backup_factor,
            frame_budget: c.frame_budget(),
            verify_fraction: c.verify_fraction,
        }
    }
}

impl Default for Rules {
    fn default() -> Self {
        Rules::from_config(&crate::Config::default())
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
    next_worker: u64,
    next_stream: u64,
    pub shutting_down: bool,
    /// Picks the randomly checked units; drawn at start, never sent.
    pub check_key: u64,
    /// Bytes of results held for checks.
    pub held_bytes: u64,
    /// Quarantines decided and not yet in the store, oldest first: while any is, nothing
    /// is leased (a checkpoint commits them, see the module doc and `checkpoint`).
    pub quarantines_pending: Vec<Quarantined>,
}

/// What the state knows of a unit when a result for it arrives (see `State::accept`).
#[derive(Clone, Copy, Debug)]
struct Standing {
    /// The result no longer matters: its job ended, or its stage was undone.
    terminal: bool,
    /// A result of the unit is merged already.
    merged: bool,
    /// The unit's check is open: results are held until two agree.
    checking: bool,
    /// Its frame is complete (with the writer, or written).
    sealed: bool,
    /// This result is one of those picked for a check.
    check_it: bool,
    /// The merged result's digest, kept while another lease is out.
    done: Option<[u8; 16]>,
    /// The session whose unchecked result was merged (`None` when two agreed).
    merged_by: Option<u64>,
}

/// What is done with a result: its outcome follows from it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Verdict {
    /// Too late to matter (Dropped).
    Drop,
    /// A second result for a merged unit, compared with the kept digest (Duplicate or
    /// Conflict, nobody blamed).
    Compare([u8; 16]),
    /// Counted in the unit's check, with the merged result's digest and session if it
    /// was merged; merged once two agree (Accepted).
    Vote(Option<([u8; 16], Option<u64>)>),
    /// It disagrees with a merged result two sessions agreed on: its session is
    /// quarantined (Conflict).
    Outvoted([u8; 16]),
    /// It disagrees with an unchecked merged result: a check opens and a third result
    /// breaks the tie (Conflict).
    TieBreak(([u8; 16], Option<u64>)),
    /// Merged unchecked (Accepted).
    Merge,
}

impl Standing {
    /// The verdict on a result with `digest`; `checks` when the farm checks results.
    fn verdict(&self, digest: [u8; 16], checks: bool) -> Verdict {
        let prior = self.done.map(|d| (d, self.merged_by));
        if self.terminal {
            return Verdict::Drop;
        }
        if self.checking && !self.sealed {
            return Verdict::Vote(prior);
        }
        if !self.merged {
            return if self.check_it {
                Verdict::Vote(None)
            } else {
                Verdict::Merge
            };
        }
        match self.done {
            // The frame is already written and its digests released.
            None => Verdict::Drop,
            Some(d) if d == digest || self.sealed || !checks => Verdict::Compare(d),
            Some(d) if self.merged_by.is_none() => Verdict::Outvoted(d),
            Some(d) => Verdict::TieBreak((d, self.merged_by)),
        }
    }
}

/// A client's string as it may be printed: control characters escaped, cut to about
/// `max` bytes (see `rackfocus_proto::text`).
pub use rackfocus_proto::text::printable as bounded;
use rackfocus_proto::text::unprintable;

/// Why a worker's name or build id is refused, if it is: too long, or holding a
/// character that would be markup where it is printed.
pub fn check_name(field: &str, s: &str) -> Result<(), String> {
    if s.len() > MAX_NAME_BYTES {
        return Err(format!("{field} may have at most {MAX_NAME_BYTES} bytes"));
    }
    match s.char_indices().find(|&(_, c)| unprintable(c)) {
        Some((i, c)) => Err(format!(
            "{field} holds the control character U+{:04X} at byte {i}; names are printed in \
             logs, status and metrics, and may hold none",
            c as u32
        )),
        None => Ok(()),
    }
}

impl State {
    pub fn new(rules: Rules, run_id: u64) -> Self {
        State {
            rules,
            run_id,
            ..State::default()
        }
    }

    /// Adds a job (new, or restored with frames being merged: their films count towards
    /// the budget).
    pub fn add_job(&mut self, mut job: Job) {
        let open = job.frames.iter().filter(|f| f.merge.is_some()).count() as u64;
        self.open_bytes += open * crate::job::frame_bytes(&job.spec.layout, job.spec.aovs);
        // A restored frame may hold a whole adaptive stage not decided yet: decided again,
        // from the same sums.
        for fi in 0..job.frames.len() {
            advance(&mut job, fi);
        }
        self.jobs.insert(job.id(), job);
    }

    /// Ends a job and returns its films' bytes to the budget.
    pub(crate) fn finish_job(&mut self, id: u64, state: JobState, error: Option<String>, now: u64) {
        self.release_checks(id);
        if let Some(job) = self.jobs.get_mut(&id) {
            let freed = job.finish(state, error, now);
            self.open_bytes = self.open_bytes.saturating_sub(freed);
        }
    }

    /// Gives queued units to every live session with room, oldest job first.
    pub fn dispatch(&mut self, now: u64) {
        // A quarantine not yet durable holds every lease back: a crash now must find the
        // store as it was before the quarantine, with nothing leased on its account.
        if self.shutting_down || !self.quarantines_pending.is_empty() {
            return;
        }
        let ids: Vec<u64> = self.workers.keys().copied().collect();
        let solo = self.workers.values().filter(|w| w.eligible()).count() == 1;
        for wid in ids {
            loop {
                let w = &self.workers[&wid];
                if !w.eligible() || w.leases.len() as u32 >= w.cap {
                    break;
                }
                let fresh = w.cross_checked || !self.checks_full();
                let Some((job_id, unit)) = self.next_unit(wid, solo, fresh) else {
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
        let floor = job.attempt_floor;
        let o = job.open.entry(unit).or_default();
        o.attempts = o.attempts.max(floor) + 1;
        o.holders += 1;
        o.outstanding += 1;
        o.queued = false;
        let attempt = o.attempts;
        job.max_attempt = job.max_attempt.max(attempt);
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
    /// worker already holds, nor one it traced for a check), then (when `fresh`) the
    /// job's cursor. Opening a frame's film waits while
    /// the films in flight fill the budget.
    fn next_unit(&mut self, wid: u64, solo: bool, fresh: bool) -> Option<(u64, u64)> {
        let held = &self.workers[&wid].leases;
        for (&id, job) in self.jobs.iter_mut() {
            if job.state.is_terminal() {
                continue;
            }
            let mut i = 0;
            while i < job.retry.len() {
                let u = job.retry[i];
                // A merged unit is given out again only for its open check (a backup
                // disagreed with the merged result).
                let stale = job.stage_ahead(u)
                    || job
                        .open
                        .get(&u)
                        .is_none_or(|o| !o.queued || (o.check.is_none() && job.is_merged(u)));
                if stale {
                    if let Some(o) = job.open.get_mut(&u) {
                        o.queued = false;
                    }
                    job.retry.remove(i);
                } else if held.contains_key(&(id, u)) || State::voted(job, u, wid, solo) {
                    i += 1;
                } else {
                    job.retry.remove(i);
                    return Some((id, u));
                }
            }
            if !fresh {
                continue;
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
        let l = &j.spec.layout;
        let stage = l.stage_of(unit % l.units_per_frame());
        let f = &j.frames[fi];
        let current = stage == f.stage && stage > 0;
        let mask = f.active.as_ref().filter(|_| current).map(|m| {
            let (x, y, _, _) = l.rect;
            m.sub(region.x0 - x, region.y0 - y, region.width, region.height)
        });
        Ok(UnitShape {
            region,
            frame: j.spec.frames[fi],
            aovs: j.spec.aovs,
            scene_hash: j.spec.scene_hash.clone(),
            mask,
            any_of: stage > 0 && !current,
        })
    }

    /// Merges a checked result from the session of `worker`. Returns the outcome and, when
    /// the result completed a frame, the frame to write.
    ///
    /// In four steps: the lease the result answers is taken (a report sent again gets its
    /// first answer's outcome); the unit's standing is read before anything changes; the
    /// lease's share of the unit is given back; the standing and the digest decide what is
    /// done with the result ([`Verdict`]), which is then done. Nothing is recorded of a
    /// result refused in the first step.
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
        if let Some(d) = self.answered_before(worker, job_id, unit, attempt) {
            // The same report again: its answer was lost on the way back.
            return Ok((self.compare(d, digest, job_id, unit, worker), None));
        }
        // Taken even when the job is gone (evicted): the lease would hold the worker's
        // room for ever.
        let lease = self.take_lease(worker, job_id, unit, attempt)?;
        if !self.jobs.contains_key(&job_id) {
            return Err(ReportError::UnknownJob(job_id));
        }
        self.remember_answer(worker, job_id, unit, attempt, digest);
        self.delivered(worker, now);
        let standing = self.standing(worker, job_id, unit);
        let job = self.jobs.get_mut(&job_id).expect("looked up above");
        job.record_latency(now.saturating_sub(lease.granted_ms));
        if lease.live {
            if let Some(o) = job.open.get_mut(&unit) {
                o.holders = o.holders.saturating_sub(1);
            }
        }
        settle(job, unit);
        let verdict = standing.verdict(digest, self.rules.verify_fraction > 0.0);
        let (outcome, ready) = self.act(verdict, worker, job_id, unit, film, digest, now);
        if let Some(r) = &ready {
            let job = &self.jobs[&r.job];
            self.open_bytes = self
                .open_bytes
                .saturating_sub(crate::job::frame_bytes(&job.spec.layout, job.spec.aovs));
        }
        self.dispatch(now);
        Ok((outcome, ready))
    }

    /// A session delivering results is alive: a report counts as a heartbeat.
    fn delivered(&mut self, worker: u64, now: u64) {
        let w = self.workers.get_mut(&worker).expect("take_lease found it");
        if w.lapsed_ms.is_none() {
            w.last_heartbeat_ms = now;
        }
        w.delivered += 1;
    }

    /// The unit's standing as a result for it arrives, read before the result changes
    /// anything (`settle` may forget the unit's record).
    fn standing(&self, worker: u64, job_id: u64, unit: u64) -> Standing {
        let job = &self.jobs[&job_id];
        let merged = job.is_merged(unit);
        let open = job.open.get(&unit);
        Standing {
            // The job ended, or the result is of an adaptive stage its frame went back
            // before (a reset frame).
            terminal: job.state.is_terminal() || (!merged && job.stage_ahead(unit)),
            merged,
            checking: open.is_some_and(|o| o.check.is_some()),
            sealed: job.locate(unit).is_some_and(|(fi, _)| {
                let f = &job.frames[fi];
                f.sealed || f.written
            }),
            check_it: !merged && self.wants_check(worker, job_id, unit),
            done: open.and_then(|o| o.done),
            merged_by: open.and_then(|o| o.merged_by),
        }
    }

    /// Does what the verdict says with a result whose lease is settled.
    #[allow(clippy::too_many_arguments)]
    fn act(
        &mut self,
        verdict: Verdict,
        worker: u64,
        job_id: u64,
        unit: u64,
        film: &Film,
        digest: [u8; 16],
        now: u64,
    ) -> (v1::report_response::Outcome, Option<FrameReady>) {
        use v1::report_response::Outcome;
        match verdict {
            Verdict::Drop => (Outcome::Dropped, None),
            Verdict::Compare(kept) => (self.compare(kept, digest, job_id, unit, worker), None),
            Verdict::Vote(prior) => {
                self.counters.accepted += 1;
                let ready = self.vote(worker, job_id, unit, film, digest, prior, now);
                (Outcome::Accepted, ready)
            }
            Verdict::Outvoted(kept) => {
                self.counters.violations += 1;
                self.counters.checks_failed += 1;
                let ev = verify::evidence(job_id, unit, digest, kept);
                self.quarantine(worker, ev, now);
                (Outcome::Conflict, None)
            }
            Verdict::TieBreak(prior) => {
                self.counters.violations += 1;
                let ready = self.vote(worker, job_id, unit, film, digest, Some(prior), now);
                (Outcome::Conflict, ready)
            }
            Verdict::Merge => {
                self.counters.accepted += 1;
                let job = self.jobs.get_mut(&job_id).expect("looked up by accept");
                // Without checks no session is ever quarantined: nothing to answer for.
                if self.rules.verify_fraction > 0.0 {
                    let by = BTreeSet::from([worker]);
                    Self::answer_for(&mut self.workers, job, unit, digest, &by);
                }
                let ready = merge(job, unit, film, digest, worker, &mut self.open_bytes);
                if let Some(o) = job.open.get_mut(&unit) {
                    o.merged_by = Some(worker);
                }
                (Outcome::Accepted, ready)
            }
        }
    }

    /// A second result for a merged unit: the same bits are a duplicate, other bits a
    /// determinism violation (the first result is kept, nobody is blamed).
    fn compare(
        &mut self,
        kept: [u8; 16],
        digest: [u8; 16],
        job: u64,
        unit: u64,
        worker: u64,
    ) -> v1::report_response::Outcome {
        use v1::report_response::Outcome;
        if kept == digest {
            self.counters.duplicate += 1;
            return Outcome::Duplicate;
        }
        self.counters.violations += 1;
        tracing::error!(
            job,
            unit,
            worker,
            "determinism violation: a second result for this unit has different bits; the \
             first is kept"
        );
        Outcome::Conflict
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
        let terminal = job.state.is_terminal();
        let merged = job.is_merged(unit);
        settle(job, unit);
        let Some(o) = job.open.get_mut(&unit) else {
            return Ok(());
        };
        // A merged unit is traced again only for its open check (a tie-break that failed).
        let wanted = !terminal && (!merged || o.check.is_some());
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
        if wanted && o.holders == 0 && !o.queued {
            o.queued = true;
            job.retry.push_front(unit);
            self.counters.retried += 1;
        }
        if failures >= max_failures && !job.state.is_terminal() {
            let msg = unit_message(
                job,
                unit,
                &format!("failed {failures} times; last: {message}"),
            );
            self.finish_job(job_id, JobState::Failed, Some(msg), now);
        }
        self.dispatch(now);
        Ok(())
    }

    /// Records that a frame's file is on disk: its film and unit records go.
    pub fn frame_written(&mut self, job_id: u64, frame_index: u32, now: u64) {
        let Some(job) = self.jobs.get_mut(&job_id) else {
            return;
        };
        let f = &mut job.frames[frame_index as usize];
        if f.written {
            return;
        }
        f.written = true;
        f.blocked = None;
        f.backed.clear();
        f.dirty = true;
        job.completed_frames
            .push(job.spec.frames[frame_index as usize]);
        job.dirty = true;
        let upf = job.spec.layout.units_per_frame();
        let lo = frame_index as u64 * upf;
        job.open.retain(|&u, _| u < lo || u >= lo + upf);
        if job.frames.iter().all(|f| f.written) {
            self.finish_job(job_id, JobState::Done, None, now);
        }
    }

    /// A complete frame's file could not be written: its film comes back to the frame
    /// (the next checkpoint stores it whole) and waits to be tried again. The job goes on;
    /// nothing of it fails. Returns false when the job ended meanwhile (a cancel): the
    /// film is dropped.
    pub fn frame_blocked(&mut self, ready: FrameReady, error: String, now: u64) -> bool {
        let Some(job) = self.jobs.get_mut(&ready.job) else {
            return false;
        };
        if job.state.is_terminal() {
            return false;
        }
        let upf = job.spec.layout.units_per_frame();
        let bytes = crate::job::frame_bytes(&job.spec.layout, job.spec.aovs);
        let f = &mut job.frames[ready.frame_index as usize];
        if f.written || f.merge.is_some() {
            return false;
        }
        let b = f.blocked.get_or_insert(crate::job::Blocked {
            error: String::new(),
            since_ms: now,
            attempts: 0,
        });
        b.error = error;
        b.attempts += 1;
        f.merge = Some((ready.film, crate::job::Bits::full(upf)));
        f.dirty = true;
        self.open_bytes += bytes;
        true
    }

    /// A blocked frame's film, to try its write again (`None` once the job ended or the
    /// frame is not waiting).
    pub fn take_blocked(&mut self, job_id: u64, frame_index: u32) -> Option<FrameReady> {
        let job = self.jobs.get_mut(&job_id)?;
        if job.state.is_terminal() {
            return None;
        }
        let fi = frame_index as usize;
        let f = &mut job.frames[fi];
        if f.blocked.is_none() || f.written {
            return None;
        }
        let (film, _) = f.merge.take()?;
        let bytes = crate::job::frame_bytes(&job.spec.layout, job.spec.aovs);
        self.open_bytes = self.open_bytes.saturating_sub(bytes);
        Some(ready_frame(job, fi, film))
    }

    /// Frames restored complete (every unit merged before the crash, the file not
    /// written): sealed, their films taken out to be written.
    pub fn complete_restored(&mut self) -> Vec<FrameReady> {
        let mut out = Vec::new();
        for job in self.jobs.values_mut().filter(|j| !j.state.is_terminal()) {
            for fi in 0..job.frames.len() {
                if let Some(r) = seal_if_complete(job, fi) {
                    let bytes = crate::job::frame_bytes(&job.spec.layout, job.spec.aovs);
                    self.open_bytes = self.open_bytes.saturating_sub(bytes);
                    out.push(r);
                }
            }
        }
        out
    }

    /// Merged units the store does not hold yet: what a crash now would trace again. Per
    /// frame being merged (or sealed and not written), its merged units beyond those of
    /// its row as of the last committed checkpoint.
    pub fn units_not_checkpointed(&self) -> u64 {
        let mut n = 0;
        for job in self.jobs.values().filter(|j| !j.state.is_terminal()) {
            let upf = job.spec.layout.units_per_frame();
            for f in job.frames.iter().filter(|f| !f.written) {
                let merged = if f.sealed { upf } else { f.merged };
                n += merged.saturating_sub(f.stored);
            }
        }
        n
    }

    /// Frames waiting for their file, over every job.
    pub fn frames_blocked(&self) -> u64 {
        self.jobs
            .values()
            .map(|j| j.frames.iter().filter(|f| f.blocked.is_some()).count() as u64)
            .sum()
    }

    pub fn cancel(&mut self, job_id: u64, now: u64) -> bool {
        let known = self.jobs.contains_key(&job_id);
        self.finish_job(job_id, JobState::Cancelled, Some("cancelled".into()), now);
        known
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
        // A stage not decided yet: its units are queued when it is (see `advance`).
        if f.written || f.sealed || job.stage_ahead(job.cursor) {
            job.cursor = (fi as u64 + 1) * upf;
            continue;
        }
        if let Some((_, bits)) = &f.merge {
            let i = job.cursor % upf;
            // Whole words of merged units are skipped at once.
            if i.is_multiple_of(64) && bits.0[(i / 64) as usize] == u64::MAX {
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
    painter: u64,
    open_bytes: &mut u64,
) -> Option<FrameReady> {
    let upf = job.spec.layout.units_per_frame();
    debug_assert!(
        !job.stage_ahead(unit),
        "a unit of an undecided stage is never merged"
    );
    let (fi, _) = job.locate(unit).expect("checked before the lock");
    let samples: u64 = film.pixels.iter().map(|p| p.count).sum();
    job.units_done += 1;
    job.samples_done += samples;
    if let Some(o) = job.open.get_mut(&unit) {
        if o.outstanding > 0 || o.check.is_some() {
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
    let tiles = job.spec.layout.tiles();
    let f = &mut job.frames[fi];
    let (acc, bits) = f.merge.as_mut().expect("opened above");
    acc.add((unit % upf) % tiles, film);
    bits.set(unit % upf);
    if f.painters.is_empty() {
        f.painters = vec![0; tiles as usize];
    }
    if let Some(p) = f.painters.get_mut(((unit % upf) % tiles) as usize) {
        *p = painter;
    }
    f.merged += 1;
    f.dirty = true;
    advance(job, fi);
    seal_if_complete(job, fi)
}

/// The frame to write, when every unit is merged and no check of one is open.
pub(super) fn seal_if_complete(job: &mut Job, fi: usize) -> Option<FrameReady> {
    let upf = job.spec.layout.units_per_frame();
    let f = &mut job.frames[fi];
    if f.merged < upf || f.checks > 0 || f.sealed || f.merge.is_none() {
        return None;
    }
    f.sealed = true;
    let (film, _) = f.merge.take().expect("present");
    f.painters = Vec::new();
    Some(ready_frame(job, fi, film))
}

/// A frame's film with what its file needs.
fn ready_frame(job: &Job, fi: usize, film: Sums) -> FrameReady {
    FrameReady {
        job: job.id(),
        frame_index: fi as u32,
        number: job.spec.frames[fi],
        film,
        meta: job.spec.metas[fi].clone(),
        preview: job.spec.preview,
        compression: job.spec.compression(),
    }
}

/// One lease of the unit is answered (or will never be): forget the unit's record once it
/// is merged and no lease is left that could bring a second result.
fn settle(job: &mut Job, unit: u64) {
    let merged = job.is_merged(unit);
    if let Some(o) = job.open.get_mut(&unit) {
        o.outstanding = o.outstanding.saturating_sub(1);
        if o.outstanding == 0 && merged && o.check.is_none() {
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

/// What the unit tests of the state share: a small job, sessions with streams, results.
#[cfg(test)]
pub(crate) mod fixture {
    use super::*;
    use crate::job::{JobSpec, Layout};
    use rackfocus_core::film::Aovs;

    /// Four 2x2 tiles, two samples a pixel, one sample a unit: 8 units a frame.
    pub const LAYOUT: Layout = Layout {
        rect: (0, 0, 4, 4),
        tile: 2,
        spp: 2,
        samples_per_unit: 1,
        min_spp: 0,
    };
    pub const UNITS: u64 = 8;
    /// Lease timeout of the tests' rules, in ms.
    pub const TIMEOUT: u64 = 1000;

    /// No checks (so results merge at once), a 1 s lease timeout, 3 lost leases allowed.
    pub fn state() -> State {
        let rules = Rules {
            max_lease_losses: 3,
            lease_timeout_ms: TIMEOUT,
            backup_factor: 4.0,
            frame_budget: 1 << 30,
            verify_fraction: 0.0,
        };
        State::new(rules, 7)
    }

    pub fn job(id: u64, frames: usize) -> Job {
        Job::new(JobSpec {
            id,
            scene_hash: "h".into(),
            scene_name: "s".into(),
            overrides: Default::default(),
            layout: LAYOUT,
            aovs: Aovs::default(),
            frames: (1..=frames as u32).collect(),
            metas: vec![Vec::new(); frames],
            preview: None,
            noise_threshold: 0.0,
            exr_compression: String::new(),
        })
    }

    /// A registered session with an open stream of `depth` messages.
    pub struct Session {
        pub id: u64,
        pub token: String,
        pub stream: u64,
        pub rx: mpsc::Receiver<Result<v1::WorkUnit, tonic::Status>>,
    }

    impl Session {
        /// The units sent to it since the last look, as (unit, attempt).
        pub fn sent(&mut self) -> Vec<(u64, u32)> {
            let mut out = Vec::new();
            while let Ok(Ok(u)) = self.rx.try_recv() {
                out.push((u.unit_id, u.attempt));
            }
            out
        }
    }

    pub fn session(st: &mut State, capacity: u32, depth: usize, now: u64) -> Session {
        let req = v1::RegisterRequest {
            threads: 4,
            capacity,
            ..Default::default()
        };
        let secret = [st.workers.len() as u8 + 1; 32];
        let (id, token, _) = st.register(&req, true, secret, now);
        let (tx, rx) = mpsc::channel(depth);
        let stream = st.attach(id, tx, now).expect("registered");
        Session {
            id,
            token,
            stream,
            rx,
        }
    }

    /// A unit's result as an honest worker returns it: the same bits every time.
    pub fn result(unit: u64) -> ([u8; 16], Film) {
        let r = LAYOUT.unit(unit % UNITS);
        let mut f = Film::new(r.x0, r.y0, r.width, r.height, Aovs::default());
        for (i, p) in f.pixels.iter_mut().enumerate() {
            p.count = r.s1 - r.s0;
            p.sum = [100 * (unit + 1) + i as u64, 5, 1];
        }
        ([unit as u8 + 1; 16], f)
    }

    /// Reports an honest result for a lease.
    pub fn report(
        st: &mut State,
        worker: u64,
        (unit, attempt): (u64, u32),
        now: u64,
    ) -> Result<(v1::report_response::Outcome, Option<FrameReady>), ReportError> {
        let (digest, film) = result(unit);
        st.accept(worker, 1, unit, attempt, &film, digest, now)
    }
}

#[cfg(test)]
mod tests {
    use super::fixture::*;
    use super::*;
    use v1::report_response::Outcome;

    #[test]
    fn dispatch_fills_each_session_to_its_cap_and_waits_for_a_pending_quarantine() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 3, 16, 0);
        let mut b = session(&mut st, 2, 16, 0);
        assert_eq!(a.sent(), [(0, 1), (1, 1), (2, 1)]);
        assert_eq!(b.sent(), [(3, 1), (4, 1)]);
        assert_eq!(st.units_in_flight(), 5);
        assert_eq!(st.jobs[&1].state, JobState::Running);
        // While a quarantine is not yet durable, a freed slot is not filled.
        st.quarantines_pending.push(Quarantined {
            worker: 99,
            name: String::new(),
            evidence: verify::evidence(1, 0, [0; 16], [1; 16]),
        });
        report(&mut st, a.id, (0, 1), 10).unwrap();
        assert!(a.sent().is_empty());
        st.quarantines_pending.clear();
        st.dispatch(11);
        assert_eq!(a.sent(), [(5, 1)]);
        // Nor once the coordinator is stopping: results still merge, nothing goes out.
        st.shut_down();
        assert_eq!(
            report(&mut st, b.id, (3, 1), 12).unwrap().0,
            Outcome::Accepted
        );
        assert!(b.sent().is_empty() && st.workers[&b.id].stream.is_none());
    }

    #[test]
    fn a_full_stream_gives_its_unit_back_and_stops_feeding_that_worker() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 3, 1, 0);
        // One message fits; the second unit is undone and the stream dropped.
        assert_eq!(a.sent(), [(0, 1)]);
        assert!(st.workers[&a.id].stream.is_none());
        assert_eq!(st.workers[&a.id].leases.len(), 1);
        let j = &st.jobs[&1];
        assert_eq!(j.retry, [1]);
        assert_eq!((j.open[&1].attempts, j.open[&1].holders), (0, 0));
        // Another session gets that unit first, at attempt 1.
        let mut b = session(&mut st, 1, 4, 1);
        assert_eq!(b.sent(), [(1, 1)]);
    }

    #[test]
    fn the_last_result_seals_the_frame_and_its_file_ends_the_job() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 8, 16, 0);
        let units = a.sent();
        assert_eq!(units.len() as u64, UNITS);
        let bytes = crate::job::frame_bytes(&LAYOUT, Default::default());
        assert_eq!(st.open_bytes, bytes);
        let mut want = Film::new(0, 0, 4, 4, Default::default());
        let mut ready = None;
        for (i, &u) in units.iter().enumerate() {
            want.merge(&result(u.0).1);
            let (outcome, r) = report(&mut st, a.id, u, 5).unwrap();
            assert_eq!(outcome, Outcome::Accepted);
            assert_eq!(r.is_some(), i + 1 == units.len(), "unit {u:?}");
            ready = ready.or(r);
        }
        let ready = ready.unwrap();
        assert_eq!((ready.job, ready.frame_index, ready.number), (1, 0, 1));
        assert_eq!(ready.film.to_film().pixels, want.pixels);
        assert_eq!(st.open_bytes, 0, "a sealed frame's film left the budget");
        assert_eq!(st.counters.accepted, UNITS);
        assert_eq!(st.jobs[&1].state, JobState::Running);
        st.frame_written(1, 0, 6);
        let j = &st.jobs[&1];
        assert_eq!(
            (j.state, j.completed_frames.as_slice()),
            (JobState::Done, &[1][..])
        );
        assert!(j.open.is_empty());
    }

    #[test]
    fn a_report_sent_again_is_a_duplicate_and_other_bits_are_a_violation() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 2, 16, 0);
        let u = a.sent()[0];
        let (d, film) = result(u.0);
        assert_eq!(
            st.accept(a.id, 1, u.0, u.1, &film, d, 1).unwrap().0,
            Outcome::Accepted
        );
        // The answer was lost and the worker sends the same report again.
        assert_eq!(
            st.accept(a.id, 1, u.0, u.1, &film, d, 2).unwrap().0,
            Outcome::Duplicate
        );
        // The same lease answered with other bits: the first is kept, nobody blamed.
        let other = [0xab; 16];
        let o = st.accept(a.id, 1, u.0, u.1, &film, other, 3).unwrap().0;
        assert_eq!(o, Outcome::Conflict);
        assert_eq!((st.counters.duplicate, st.counters.violations), (1, 1));
        assert_eq!(st.jobs[&1].frames[0].merged, 1);
        assert!(st.workers[&a.id].quarantined.is_none());
    }

    #[test]
    fn a_result_needs_the_lease_and_attempt_its_session_holds() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 1, 16, 0);
        let b = session(&mut st, 1, 16, 0);
        let u = a.sent()[0];
        let (d, film) = result(u.0);
        let no_lease = |r: Result<_, ReportError>| matches!(r, Err(ReportError::NoLease(_)));
        assert!(
            no_lease(st.accept(b.id, 1, u.0, u.1, &film, d, 1)),
            "another's lease"
        );
        assert!(
            no_lease(st.accept(a.id, 1, u.0, u.1 + 1, &film, d, 1)),
            "another attempt"
        );
        assert!(
            no_lease(st.accept(a.id, 1, 7, 1, &film, d, 1)),
            "a unit never leased"
        );
        assert!(matches!(
            st.accept(42, 1, u.0, u.1, &film, d, 1),
            Err(ReportError::NoSession(_))
        ));
        assert_eq!(st.counters.accepted, 0);
        // The refusals took nothing: the right report still merges.
        assert_eq!(
            st.accept(a.id, 1, u.0, u.1, &film, d, 2).unwrap().0,
            Outcome::Accepted
        );
        assert!(matches!(
            st.unit_shape(2, 0),
            Err(ReportError::UnknownJob(2))
        ));
        assert!(matches!(
            st.unit_shape(1, UNITS),
            Err(ReportError::UnknownUnit {
                job: 1,
                unit: UNITS
            })
        ));
    }

    #[test]
    fn a_failed_unit_is_traced_again_until_its_failures_fail_the_job() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 1, 16, 0);
        let mut u = a.sent()[0];
        for n in 1..3 {
            st.fail_unit(a.id, 1, u.0, u.1, "out of memory", 3, n)
                .unwrap();
            let again = a.sent();
            assert_eq!(
                again,
                [(u.0, u.1 + 1)],
                "failure {n}: the unit again, next attempt"
            );
            u = again[0];
            assert_eq!(st.jobs[&1].state, JobState::Running);
        }
        st.fail_unit(a.id, 1, u.0, u.1, "out of memory", 3, 9)
            .unwrap();
        let j = &st.jobs[&1];
        assert_eq!(j.state, JobState::Failed);
        let msg = j.error.as_deref().unwrap();
        assert!(
            msg.contains("failed 3 times") && msg.contains("out of memory"),
            "{msg}"
        );
        // Each failure queued the unit again, the last one too (before the job failed).
        assert_eq!(st.counters.retried, 3);
        assert!(a.sent().is_empty(), "nothing of a failed job is given out");
    }

    #[test]
    fn a_cancelled_job_drops_late_results_and_frees_its_films_budget() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 2, 16, 0);
        let units = a.sent();
        assert!(st.open_bytes > 0);
        assert!(st.cancel(1, 1));
        assert!(!st.cancel(5, 1), "an unknown job");
        assert_eq!(st.open_bytes, 0);
        assert_eq!(st.jobs[&1].state, JobState::Cancelled);
        let (outcome, ready) = report(&mut st, a.id, units[0], 2).unwrap();
        assert_eq!((outcome, ready.is_none()), (Outcome::Dropped, true));
        assert_eq!(st.jobs[&1].units_done, 0);
    }

    #[test]
    fn a_frame_that_cannot_be_written_keeps_its_film_until_a_retry_writes_it() {
        let mut st = state();
        st.add_job(job(1, 2));
        let mut a = session(&mut st, 8, 32, 0);
        let mut ready = None;
        for u in a.sent().into_iter().filter(|u| u.0 < UNITS) {
            ready = ready.or(report(&mut st, a.id, u, 1).unwrap().1);
        }
        let ready = ready.expect("frame 1 complete");
        let pixels = ready.film.to_film().pixels;
        let before = st.open_bytes;
        assert!(st.frame_blocked(ready, "disk full".into(), 2));
        assert_eq!(st.frames_blocked(), 1);
        assert!(st.open_bytes > before, "the film is held again");
        let j = &st.jobs[&1];
        let b = j.frames[0].blocked.as_ref().unwrap();
        assert_eq!(
            (b.error.as_str(), b.since_ms, b.attempts),
            ("disk full", 2, 1)
        );
        let again = st.take_blocked(1, 0).expect("waiting");
        assert_eq!(again.film.to_film().pixels, pixels, "the same sums");
        assert!(st.take_blocked(1, 0).is_none(), "taken once");
        assert!(st.frame_blocked(again, "still full".into(), 5));
        assert_eq!(st.jobs[&1].frames[0].blocked.as_ref().unwrap().attempts, 2);
        let last = st.take_blocked(1, 0).unwrap();
        drop(last);
        st.frame_written(1, 0, 9);
        assert_eq!(st.frames_blocked(), 0);
        assert_eq!(
            st.jobs[&1].state,
            JobState::Running,
            "frame 2 is not written"
        );
    }

    #[test]
    fn units_merged_since_the_last_committed_checkpoint_are_counted() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 8, 16, 0);
        let units = a.sent();
        for &u in &units[..3] {
            report(&mut st, a.id, u, 1).unwrap();
        }
        assert_eq!(st.units_not_checkpointed(), 3);
        let snap = crate::checkpoint::take(&mut st, 10);
        assert_eq!(snap.frames.len(), 1);
        // Merged between the copy and its commit: still counted after it.
        report(&mut st, a.id, units[3], 2).unwrap();
        crate::checkpoint::committed(&mut st, &snap, 3);
        assert_eq!(st.units_not_checkpointed(), 1);
        assert!(crate::checkpoint::take(&mut st, 10).frames.len() == 1);
    }

    /// `accept`'s decision, fact by fact: what each standing of a unit makes of a result.
    #[test]
    fn a_results_verdict_follows_from_its_units_standing() {
        let (d, other) = ([1u8; 16], [2u8; 16]);
        let fresh = Standing {
            terminal: false,
            merged: false,
            checking: false,
            sealed: false,
            check_it: false,
            done: None,
            merged_by: None,
        };
        let merged = |by: Option<u64>| Standing {
            merged: true,
            done: Some(d),
            merged_by: by,
            ..fresh
        };
        let cases = [
            ("a fresh unit merges", fresh, d, true, Verdict::Merge),
            (
                "one picked for a check is voted on",
                Standing {
                    check_it: true,
                    ..fresh
                },
                d,
                true,
                Verdict::Vote(None),
            ),
            (
                "a late result of an ended job is dropped, whatever else",
                Standing {
                    terminal: true,
                    checking: true,
                    ..merged(None)
                },
                other,
                true,
                Verdict::Drop,
            ),
            (
                "an open check counts it, with the merged result",
                Standing {
                    checking: true,
                    ..merged(Some(4))
                },
                other,
                true,
                Verdict::Vote(Some((d, Some(4)))),
            ),
            (
                "the same bits again are compared (a duplicate)",
                merged(Some(4)),
                d,
                true,
                Verdict::Compare(d),
            ),
            (
                "other bits than an unchecked merge open a tie-break",
                merged(Some(4)),
                other,
                true,
                Verdict::TieBreak((d, Some(4))),
            ),
            (
                "other bits than two sessions agreed on are outvoted",
                merged(None),
                other,
                true,
                Verdict::Outvoted(d),
            ),
            (
                "without checks other bits are only compared",
                merged(None),
                other,
                false,
                Verdict::Compare(d),
            ),
            (
                "once the frame is sealed other bits are only compared",
                Standing {
                    sealed: true,
                    checking: true,
                    ..merged(None)
                },
                other,
                true,
                Verdict::Compare(d),
            ),
            (
                "a merged unit whose digest is released is dropped",
                Standing {
                    done: None,
                    ..merged(None)
                },
                other,
                true,
                Verdict::Drop,
            ),
        ];
        for (what, standing, digest, checks, want) in cases {
            assert_eq!(standing.verdict(digest, checks), want, "{what}");
        }
    }

    #[test]
    fn names_with_control_characters_or_too_long_are_refused() {
        assert!(check_name("--name", "render-07").is_ok());
        let long = "x".repeat(MAX_NAME_BYTES + 1);
        assert!(check_name("--name", &long).unwrap_err().contains("at most"));
        let e = check_name("--name", "a\u{1b}[31m").unwrap_err();
        assert!(e.contains("U+001B at byte 1"), "{e}");
    }
}
