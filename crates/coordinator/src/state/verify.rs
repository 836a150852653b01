//! Results verified, not trusted. A worker with a valid token can still be wrong (bad RAM,
//! another CPU, a patched build, malice); because every unit's sums are deterministic,
//! any unit can be traced again and compared bit for bit.
//!
//! - Which units are checked: every result of a session until one of them has agreed
//!   with another worker's (probation; a lone worker, with no other to agree with, only its
//!   first [`PROBATION_UNITS`]), and a random fraction (`--verify-fraction`) of the rest,
//!   picked by a keyed hash of (job, unit) with a key drawn at start and never sent, so a
//!   worker cannot tell which of its first traces will be checked.
//! - A checked unit's result is *held*, not merged, and the unit is traced again by
//!   another worker. Two workers agreeing on a digest settle it: that result is merged.
//!   A disagreement is broken by a third worker (and so on, up to [`MAX_VOTES`]); every
//!   worker whose digest lost is quarantined. A farm of one live worker checks a unit by
//!   tracing it twice on that worker (which catches non-determinism, not malice), and
//!   such a result counts as unchecked.
//! - A backup's result that differs from an unchecked merged one opens a check the same
//!   way; a frame is not written while any of its units' checks is open.
//! - Quarantine: the worker gets no more units and its leases and votes are dropped. Every
//!   unit it answered for in a frame not yet written (merged unchecked, or agreed on with
//!   other sessions, which may be the same liar registered twice: `Frame::backed`) is
//!   checked again, as if its result had just come in: the other sessions that agreed keep
//!   their votes and other workers trace it. Agreeing with the merged digest leaves the
//!   frame as it is; outvoting it resets the frame, since a merged result cannot be
//!   subtracted (its sums are not kept: that would cost a frame's worth of memory per
//!   sample range). So a liar honest on the units it was checked on, caught on its first
//!   lie, costs a trace of those units, not of their frames. A complete frame whose file
//!   could not be written waits for the checks. Frames already written, or being written
//!   at that moment, are listed in its evidence as at risk. None of it takes effect before
//!   it is in the store, the units in question with their frames' rows: nothing is leased
//!   until then (see `State::quarantines_pending`), and a restore checks them again.

use super::{merge, seal_if_complete, unit_message, FrameReady, State, Worker};
use crate::job::{Job, JobState};
use rackfocus_core::film::Film;
use std::collections::{BTreeMap, BTreeSet};

/// Results of a new session that are always checked.
pub const PROBATION_UNITS: u64 = 2;
/// Results a check may gather without two agreeing before its job fails.
pub const MAX_VOTES: usize = 5;
/// Frames at risk listed in a quarantined worker's evidence.
const MAX_FRAMES_AT_RISK: usize = 1000;

/// A unit being checked: the results so far, and one held film per digest not merged.
#[derive(Clone, Debug, Default)]
pub struct Check {
    /// (worker, digest) of every result counted.
    pub votes: Vec<(u64, [u8; 16])>,
    pub held: Vec<([u8; 16], Film)>,
    /// The digest already merged into the frame, when a backup disagreed with it.
    pub merged: Option<[u8; 16]>,
}

/// Why a worker was quarantined.
#[derive(Clone, Debug)]
pub struct Evidence {
    pub job: u64,
    pub unit: u64,
    /// Its result's digest, and the one two other results agreed on (for a worker that
    /// disagreed with itself: its first result's).
    pub digest: [u8; 16],
    pub agreed: [u8; 16],
    /// Written frames (job, frame number) that hold unchecked units of it.
    pub frames_at_risk: Vec<(u64, u32)>,
    /// Units of unwritten frames it answered for, checked again (the units of frames a
    /// check then resets are counted in `Counters::units_retraced`).
    pub units_retraced: u64,
}

/// A quarantine decided and not yet in the store. Nothing is leased while one is pending;
/// the log line `worker quarantined` is written once it is committed.
#[derive(Clone, Debug)]
pub struct Quarantined {
    pub worker: u64,
    pub name: String,
    pub evidence: Evidence,
}

enum Verdict {
    /// Two results agree on `digest`; the workers of the other results were wrong.
    Agreed {
        digest: [u8; 16],
        wrong: Vec<(u64, [u8; 16])>,
        /// The workers whose results agreed (one, for a lone worker's check of itself).
        backers: BTreeSet<u64>,
    },
    /// The only worker that traced the unit gave two different results.
    SelfInconsistent {
        worker: u64,
        first: [u8; 16],
        then: [u8; 16],
    },
    Open,
}

fn verdict(c: &Check) -> Verdict {
    let one_worker = c.votes.iter().all(|v| v.0 == c.votes[0].0);
    for &(_, d) in &c.votes {
        let backers: BTreeSet<u64> = c.votes.iter().filter(|v| v.1 == d).map(|v| v.0).collect();
        let twice = c.votes.iter().filter(|v| v.1 == d).count() >= 2;
        if backers.len() >= 2 || (one_worker && twice) {
            let mut wrong: Vec<(u64, [u8; 16])> = Vec::new();
            for &(w, x) in &c.votes {
                if x != d && !wrong.iter().any(|v| v.0 == w) {
                    wrong.push((w, x));
                }
            }
            return Verdict::Agreed {
                digest: d,
                wrong,
                backers,
            };
        }
    }
    if one_worker && c.votes.len() >= 2 {
        return Verdict::SelfInconsistent {
            worker: c.votes[0].0,
            first: c.votes[0].1,
            then: c.votes[c.votes.len() - 1].1,
        };
    }
    Verdict::Open
}

/// Whether `unit` of `job` is among the randomly checked ones.
pub fn selected(key: u64, job: u64, unit: u64, fraction: f64) -> bool {
    if fraction >= 1.0 {
        return true;
    }
    if fraction <= 0.0 {
        return false;
    }
    let mut b = [0u8; 24];
    b[..8].copy_from_slice(&key.to_le_bytes());
    b[8..16].copy_from_slice(&job.to_le_bytes());
    b[16..].copy_from_slice(&unit.to_le_bytes());
    let h = xxhash_rust::xxh3::xxh3_64(&b);
    (h >> 11) as f64 / (1u64 << 53) as f64 > 1.0 - fraction
}

fn film_bytes(f: &Film) -> u64 {
    (std::mem::size_of_val(f.pixels.as_slice()) + std::mem::size_of_val(f.aov_sums.as_slice()))
        as u64
        + 64
}

impl State {
    /// Whether a result of `worker` for this unit is held for a check. A session is on
    /// probation until one of its results agreed with another worker's: every result is
    /// checked meanwhile, except that a lone worker (no other to check it) is checked
    /// against itself for its first [`PROBATION_UNITS`] only.
    pub(super) fn wants_check(&self, worker: u64, job: u64, unit: u64) -> bool {
        let f = self.rules.verify_fraction;
        if f <= 0.0 {
            return false;
        }
        let Some(w) = self.workers.get(&worker) else {
            return false;
        };
        if !w.cross_checked {
            let others = self
                .workers
                .iter()
                .any(|(&id, o)| id != worker && o.eligible());
            // `delivered` already counts this result.
            if others || w.delivered <= PROBATION_UNITS {
                return true;
            }
        }
        // Past the held films' budget, random picks are merged unchecked until checks
        // settle (probation results are always held; see `checks_full`).
        if self.checks_full() {
            return false;
        }
        selected(self.check_key, job, unit, f)
    }

    /// Held films fill their budget, a quarter of the frame budget: sessions on probation
    /// (every result of theirs is held) get only units to check until checks settle, so
    /// what is held stays bounded however long a tie waits.
    pub(super) fn checks_full(&self) -> bool {
        self.held_bytes > self.rules.frame_budget / 4
    }

    /// Counts a result in its unit's check (opening one); acts on the verdict.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn vote(
        &mut self,
        worker: u64,
        job_id: u64,
        unit: u64,
        film: &Film,
        digest: [u8; 16],
        merged: Option<([u8; 16], Option<u64>)>,
        now: u64,
    ) -> Option<FrameReady> {
        let job = self.jobs.get_mut(&job_id)?;
        let (fi, _) = job.locate(unit)?;
        // A record forgotten once the unit was merged comes back with the run's highest
        // attempt, so no later lease reuses a number a session already answered.
        let floor = job.max_attempt;
        let o = job.open.entry(unit).or_insert_with(|| crate::job::Open {
            attempts: floor,
            ..Default::default()
        });
        if o.check.is_none() {
            job.frames[fi].checks += 1;
            let mut c = Box::<Check>::default();
            // The merged result counts as its worker's vote.
            if let Some((m, Some(by))) = merged {
                c.votes.push((by, m));
                c.merged = Some(m);
            }
            o.check = Some(c);
        }
        let c = o.check.as_mut().expect("opened above");
        c.votes.push((worker, digest));
        if c.merged != Some(digest) && !c.held.iter().any(|h| h.0 == digest) {
            self.held_bytes += film_bytes(film);
            c.held.push((digest, film.clone()));
        }
        self.settle_check(job_id, unit, now)
    }

    /// Acts on a check's verdict: quarantine who was wrong and merge what was agreed, or
    /// ask for another trace.
    fn settle_check(&mut self, job_id: u64, unit: u64, now: u64) -> Option<FrameReady> {
        let job = self.jobs.get_mut(&job_id)?;
        let c = job.open.get(&unit)?.check.as_ref()?;
        match verdict(c) {
            Verdict::Open if c.votes.len() >= MAX_VOTES => {
                let msg = unit_message(
                    job,
                    unit,
                    &format!(
                        "was traced {} times and no two results agree",
                        c.votes.len()
                    ),
                );
                self.finish_job(job_id, JobState::Failed, Some(msg), now);
                None
            }
            Verdict::Open => {
                if c.votes.len() >= 2 {
                    tracing::warn!(
                        job = job_id,
                        unit,
                        "results disagree: the unit is traced again to break the tie"
                    );
                }
                self.want_trace(job_id, unit);
                None
            }
            Verdict::SelfInconsistent {
                worker,
                first,
                then,
            } => {
                self.counters.checks_failed += 1;
                self.quarantine(worker, evidence(job_id, unit, then, first), now);
                self.want_trace(job_id, unit);
                None
            }
            Verdict::Agreed {
                digest,
                wrong,
                backers,
            } => {
                if wrong.is_empty() {
                    self.counters.checks_passed += 1;
                }
                for (w, d) in wrong {
                    self.counters.checks_failed += 1;
                    self.quarantine(w, evidence(job_id, unit, d, digest), now);
                }
                // Agreeing with another worker ends a session's probation; agreeing with
                // itself proves only that it is deterministic, so such a result is merged
                // as an unchecked one (its frame starts again if the worker is caught).
                let alone = (backers.len() == 1).then(|| *backers.first().expect("one"));
                if alone.is_none() {
                    for b in &backers {
                        if let Some(w) = self.workers.get_mut(b) {
                            w.cross_checked = true;
                        }
                    }
                }
                self.conclude(job_id, unit, digest, &backers)
            }
        }
    }

    /// Closes a settled check: merges the agreed result unless the frame holds the unit
    /// already. Without the agreed film (it was merged into a frame since started again),
    /// the unit is traced once more to get it.
    fn conclude(
        &mut self,
        job_id: u64,
        unit: u64,
        digest: [u8; 16],
        backers: &BTreeSet<u64>,
    ) -> Option<FrameReady> {
        let alone = (backers.len() == 1).then(|| *backers.first().expect("one"));
        let painter = backers.first().copied().unwrap_or(0);
        let job = self.jobs.get_mut(&job_id)?;
        let (fi, _) = job.locate(unit)?;
        let mut merged = job.is_merged(unit);
        let merged_digest = job.open.get(&unit)?.check.as_ref()?.merged;
        if merged && merged_digest.is_some_and(|m| m != digest) {
            // The frame holds a result the check outvoted: it starts again, and the agreed
            // result is merged into it below.
            let n = job.reset_frame(fi);
            self.counters.units_retraced += n;
            merged = job.is_merged(unit);
            tracing::warn!(
                job = job_id,
                unit,
                frame = job.spec.frames[fi],
                units_retraced = n,
                "a merged result was outvoted: its frame starts again"
            );
        }
        // A check of an adaptive stage its frame went back before (a reset): nothing merges.
        let ahead = job.stage_ahead(unit);
        let o = job.open.get_mut(&unit)?;
        let c = o.check.as_mut()?;
        let film = c.held.iter().position(|h| h.0 == digest);
        if !merged && !ahead && film.is_none() {
            self.want_trace(job_id, unit);
            return None;
        }
        let c = o.check.take().expect("present");
        let film = film.map(|i| c.held[i].1.clone());
        for (_, f) in &c.held {
            self.held_bytes = self.held_bytes.saturating_sub(film_bytes(f));
        }
        o.merged_by = alone;
        let f = &mut job.frames[fi];
        f.checks = f.checks.saturating_sub(1);
        // Its row in the store no longer lists the unit as in question.
        f.dirty = true;
        match film {
            Some(film) if !merged && !ahead => {
                // Every backer answers for the result: sessions that agree may be one liar
                // registered twice, so the unit is checked again if any of them is caught.
                Self::answer_for(&mut self.workers, job, unit, digest, backers);
                merge(job, unit, &film, digest, painter, &mut self.open_bytes)
            }
            _ => {
                if o.outstanding == 0 {
                    job.open.remove(&unit);
                }
                // The merged result, confirmed: whoever agreed with it answers for it too.
                if merged {
                    Self::answer_for(&mut self.workers, job, unit, digest, backers);
                }
                seal_if_complete(job, fi)
            }
        }
    }

    /// Queues the unit for one more trace unless someone is tracing it or it is queued.
    fn want_trace(&mut self, job_id: u64, unit: u64) {
        let Some(job) = self.jobs.get_mut(&job_id) else {
            return;
        };
        if job.state.is_terminal() {
            return;
        }
        if let Some(o) = job.open.get_mut(&unit) {
            if o.holders == 0 && !o.queued {
                o.queued = true;
                job.retry.push_front(unit);
            }
        }
    }

    /// A worker that traced this unit before may not check it, unless it is the only
    /// worker there is and the check has only its one result.
    pub(super) fn voted(job: &Job, unit: u64, worker: u64, solo: bool) -> bool {
        job.open
            .get(&unit)
            .and_then(|o| o.check.as_ref())
            .is_some_and(|c| c.votes.iter().any(|v| v.0 == worker) && !(solo && c.votes.len() == 1))
    }

    /// The worker gets no more units; its leases and votes are dropped, and the units it
    /// answered for in unwritten frames are checked again (`recheck`).
    pub(super) fn quarantine(&mut self, worker: u64, mut ev: Evidence, now: u64) {
        let Some(w) = self.workers.get_mut(&worker) else {
            return;
        };
        if w.quarantined.is_some() {
            return;
        }
        let name = w.name.clone();
        let leases = std::mem::take(&mut w.leases);
        let contributed = std::mem::take(&mut w.contributed);
        w.quarantined = Some(ev.clone());
        for (&(j, u), l) in &leases {
            if l.live {
                self.release(j, u, now);
            }
        }
        self.forget_leases(leases.keys());
        self.drop_votes(worker);
        for (j, fi) in contributed {
            let Some(job) = self.jobs.get_mut(&j) else {
                continue;
            };
            let f = &mut job.frames[fi];
            // Its file is on disk, or its film is with the writer now: too late to take
            // its results out.
            let too_late = f.written || (f.sealed && f.merge.is_none());
            if too_late || job.state == JobState::Done {
                if ev.frames_at_risk.len() < MAX_FRAMES_AT_RISK {
                    ev.frames_at_risk.push((j, job.spec.frames[fi]));
                }
            } else if !job.state.is_terminal() {
                let n = self.recheck(j, fi, worker);
                ev.units_retraced += n;
                self.counters.units_retraced += n;
            }
        }
        if let Some(w) = self.workers.get_mut(&worker) {
            w.quarantined = Some(ev.clone());
        }
        self.quarantines_pending.push(Quarantined {
            worker,
            name,
            evidence: ev,
        });
    }

    /// Records that the sessions `by` answer for the result `digest` of `unit` in its
    /// frame (`Frame::backed`, joining those already there for that digest), and that they
    /// hold results in the frame: a quarantine of any of them checks the unit again.
    pub(super) fn answer_for(
        workers: &mut BTreeMap<u64, Worker>,
        job: &mut Job,
        unit: u64,
        digest: [u8; 16],
        by: &BTreeSet<u64>,
    ) {
        let Some((fi, _)) = job.locate(unit) else {
            return;
        };
        let job_id = job.id();
        let f = &mut job.frames[fi];
        if f.written || by.is_empty() {
            return;
        }
        // A unit restored from the store has no entry yet; one merged anew has none since
        // its frame was reset.
        let b = f.backed.entry(unit).or_insert(crate::job::Backing {
            digest,
            by: Vec::new(),
        });
        if b.digest != digest {
            return;
        }
        for w in by {
            if !b.by.contains(w) {
                b.by.push(*w);
            }
            if let Some(s) = workers.get_mut(w) {
                s.contributed.insert((job_id, fi));
            }
        }
    }

    /// Opens a check on every unit of frame `fi` the caught `worker` answered for, as if
    /// its result had just come in: the other sessions that agreed with it keep their
    /// votes, and the unit is traced again by others. A check that agrees with the merged
    /// digest leaves the frame as it is; one that does not resets the frame (`conclude`).
    /// A complete frame waiting for its file (the output is blocked) waits for the checks.
    /// Returns the units to trace again.
    fn recheck(&mut self, job_id: u64, fi: usize, worker: u64) -> u64 {
        let Some(job) = self.jobs.get(&job_id) else {
            return 0;
        };
        let units: Vec<(u64, crate::job::Backing)> = job.frames[fi]
            .backed
            .iter()
            .filter(|(_, b)| b.by.contains(&worker))
            .map(|(&u, b)| (u, b.clone()))
            .collect();
        if units.is_empty() {
            return 0;
        }
        // Sessions whose vote still counts: not caught (this one or before), not forgotten.
        let trusted: BTreeSet<u64> = units
            .iter()
            .flat_map(|(_, b)| b.by.iter().copied())
            .filter(|w| self.workers.get(w).is_some_and(|s| s.quarantined.is_none()))
            .collect();
        let job = self.jobs.get_mut(&job_id).expect("looked up above");
        let floor = job.max_attempt;
        let f = &mut job.frames[fi];
        if f.sealed {
            f.sealed = false;
            f.blocked = None;
        }
        f.dirty = true;
        for (u, b) in &units {
            let o = job.open.entry(*u).or_insert_with(|| crate::job::Open {
                attempts: floor,
                ..Default::default()
            });
            if o.check.is_none() {
                let votes =
                    b.by.iter()
                        .filter(|&&w| w != worker && trusted.contains(&w));
                o.check = Some(Box::new(Check {
                    votes: votes.map(|&w| (w, b.digest)).collect(),
                    held: Vec::new(),
                    merged: Some(b.digest),
                }));
                o.done = Some(b.digest);
                job.frames[fi].checks += 1;
            }
        }
        for (u, _) in &units {
            self.want_trace(job_id, *u);
        }
        units.len() as u64
    }

    /// Takes a quarantined worker's results out of every open check.
    fn drop_votes(&mut self, worker: u64) {
        let mut retrace = Vec::new();
        for (&j, job) in self.jobs.iter_mut() {
            for (&u, o) in job.open.iter_mut() {
                let Some(c) = o.check.as_mut() else {
                    continue;
                };
                let before = c.votes.len();
                c.votes.retain(|v| v.0 != worker);
                if c.votes.len() == before {
                    continue;
                }
                let votes = &c.votes;
                c.held.retain(|h| {
                    let keep = votes.iter().any(|v| v.1 == h.0);
                    if !keep {
                        self.held_bytes = self.held_bytes.saturating_sub(film_bytes(&h.1));
                    }
                    keep
                });
                retrace.push((j, u));
            }
        }
        for (j, u) in retrace {
            self.want_trace(j, u);
        }
    }

    /// Held films of a job that ends go back to the budget.
    pub(super) fn release_checks(&mut self, job_id: u64) {
        if let Some(job) = self.jobs.get(&job_id) {
            let held: u64 = job
                .open
                .values()
                .filter_map(|o| o.check.as_ref())
                .flat_map(|c| c.held.iter())
                .map(|h| film_bytes(&h.1))
                .sum();
            self.held_bytes = self.held_bytes.saturating_sub(held);
        }
    }

    /// Checks not settled, over every job.
    pub fn checks_pending(&self) -> u64 {
        self.jobs
            .values()
            .map(|j| j.frames.iter().map(|f| f.checks as u64).sum::<u64>())
            .sum()
    }
}

pub(super) fn evidence(job: u64, unit: u64, digest: [u8; 16], agreed: [u8; 16]) -> Evidence {
    Evidence {
        job,
        unit,
        digest,
        agreed,
        frames_at_risk: Vec::new(),
        units_retraced: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::super::Rules;
    use super::*;
    use crate::job::{JobSpec, Layout};
    use rackfocus_core::film::Aovs;
    use rackfocus_proto::v1;
    use tokio::sync::mpsc;

    const LAYOUT: Layout = Layout {
        rect: (0, 0, 4, 4),
        tile: 2,
        spp: 3,
        samples_per_unit: 1,
        min_spp: 0,
    };

    /// The sums an honest worker returns for a unit (the same bits every time).
    fn honest(unit: u64) -> ([u8; 16], Film) {
        let r = LAYOUT.unit(unit % LAYOUT.units_per_frame());
        let mut f = Film::new(r.x0, r.y0, r.width, r.height, Aovs::default());
        for (i, p) in f.pixels.iter_mut().enumerate() {
            p.count = r.s1 - r.s0;
            p.sum = [1000 * (unit + 1) + i as u64, 7, 3];
        }
        ([unit as u8 + 1; 16], f)
    }

    /// A farm played on the state alone: workers 1 to 3 answer the units sent to them in an
    /// order drawn from `seed`; worker 1 returns zero sums after its first `truthful`
    /// results. Returns the written frame's film, whether the liar lied and whether it was
    /// caught, and the units traced again on its account; or why the farm stalled.
    fn play(seed: u64, truthful: u64, fraction: f64) -> Result<(Film, bool, bool, u64), String> {
        let rules = Rules {
            verify_fraction: fraction,
            ..Rules::default()
        };
        let mut st = State::new(rules, 1);
        st.check_key = seed;
        let mut rx = Vec::new();
        for _ in 0..3 {
            let req = v1::RegisterRequest {
                threads: 1,
                capacity: 2,
                ..Default::default()
            };
            let (id, _, _) = st.register(&req, true, [0; 32], 0);
            let (tx, r) = mpsc::channel(64);
            st.attach(id, tx, 0);
            rx.push((id, r));
        }
        let spec = JobSpec {
            id: 1,
            scene_hash: "h".into(),
            scene_name: "s".into(),
            overrides: Default::default(),
            layout: LAYOUT,
            aovs: Aovs::default(),
            frames: vec![1],
            metas: vec![Vec::new()],
            preview: None,
            noise_threshold: 0.0,
            exr_compression: String::new(),
        };
        st.add_job(Job::new(spec));
        st.dispatch(0);
        let mut x = seed | 1;
        let mut told = 0;
        for _ in 0..10_000 {
            let ready: Vec<usize> = (0..rx.len()).filter(|&i| !rx[i].1.is_empty()).collect();
            if ready.is_empty() {
                let open: Vec<_> = st.jobs[&1]
                    .open
                    .iter()
                    .map(|(u, o)| (*u, o.holders))
                    .collect();
                return Err(format!(
                    "stalled: nothing sent, (unit, holders) open {open:?}"
                ));
            }
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let (wid, r) = &mut rx[ready[(x % ready.len() as u64) as usize]];
            let u = r.try_recv().expect("not empty").expect("a unit");
            let (mut digest, mut film) = honest(u.unit_id);
            if *wid == 1 {
                if told >= truthful {
                    digest = [0xee; 16];
                    film.pixels.iter_mut().for_each(|p| p.sum = [0; 3]);
                }
                told += 1;
            }
            let Ok((_, ready)) = st.accept(*wid, 1, u.unit_id, u.attempt, &film, digest, 0) else {
                continue;
            };
            // What the service does when a quarantine waits: a checkpoint commits it.
            if !st.quarantines_pending.is_empty() {
                let snap = crate::checkpoint::take(&mut st, 100);
                crate::checkpoint::committed(&mut st, &snap, 0);
            }
            if let Some(f) = ready {
                let caught = st.workers[&1].quarantined.is_some();
                let retraced = st.counters.units_retraced;
                return Ok((f.film.to_film(), told > truthful, caught, retraced));
            }
        }
        Err("no frame after 10,000 results".into())
    }

    /// Orders of results that real workers only sometimes produce, played exhaustively
    /// enough to find the one that once stalled a farm: a frame reset after a quarantine
    /// gave a unit out again with an attempt number its first worker had already answered,
    /// and that worker's new result was taken for a resent old one, its lease kept forever.
    #[test]
    fn a_farm_with_a_liar_writes_the_honest_frame_in_any_order() {
        let mut want = Film::new(0, 0, 4, 4, Aovs::default());
        for u in 0..LAYOUT.units_per_frame() {
            want.merge(&honest(u).1);
        }
        let mut missed = 0;
        for seed in 1..300 {
            for truthful in [0, 2, 5] {
                for fraction in [0.3, 1.0] {
                    let case = format!("seed {seed}, liar truthful for {truthful}, {fraction}");
                    let (got, lied, caught, retraced) =
                        play(seed, truthful, fraction).unwrap_or_else(|e| panic!("{case}: {e}"));
                    // Every result checked: no lie was merged, so the quarantine traces
                    // again only the honest units the liar answered for, and resets nothing.
                    if fraction == 1.0 {
                        assert!(
                            retraced <= truthful,
                            "{case}: {retraced} units traced again"
                        );
                    }
                    // Every result is checked at 1, and all of a session's until it agreed
                    // with another; a random fraction may miss a later lie. A liar caught
                    // before the frame is written leaves no trace in it.
                    if lied && (fraction == 1.0 || truthful == 0) {
                        assert!(caught, "{case}: the liar is caught");
                    }
                    if caught || !lied {
                        assert!(got.pixels == want.pixels, "{case}: the frame differs");
                    }
                    missed += usize::from(lied && !caught);
                }
            }
        }
        // At 0.3 some late lies go unseen, most do not.
        assert!(missed > 0 && missed < 299, "{missed} lies missed");
    }

    #[test]
    fn the_selection_takes_about_the_fraction_asked() {
        for f in [0.01, 0.1, 0.5] {
            let n = (0..100_000).filter(|&u| selected(7, 1, u, f)).count() as f64;
            assert!((n / 100_000.0 - f).abs() < 0.01, "{f}: {n}");
        }
        assert!((0..1000).all(|u| selected(7, 1, u, 1.0)));
        assert!(!(0..1000).any(|u| selected(7, 1, u, 0.0)));
        // Another key picks other units.
        let a: Vec<u64> = (0..1000).filter(|&u| selected(1, 1, u, 0.1)).collect();
        let b: Vec<u64> = (0..1000).filter(|&u| selected(2, 1, u, 0.1)).collect();
        assert_ne!(a, b);
    }

    #[test]
    fn verdicts() {
        let d = |x: u8| [x; 16];
        let check = |votes: &[(u64, u8)]| Check {
            votes: votes.iter().map(|&(w, x)| (w, d(x))).collect(),
            ..Default::default()
        };
        assert!(matches!(verdict(&check(&[(1, 1)])), Verdict::Open));
        assert!(matches!(verdict(&check(&[(1, 1), (2, 2)])), Verdict::Open));
        match verdict(&check(&[(1, 1), (2, 2), (3, 1)])) {
            Verdict::Agreed { digest, wrong, .. } => {
                assert_eq!(digest, d(1));
                assert_eq!(wrong, vec![(2, d(2))]);
            }
            _ => panic!("two agree"),
        }
        assert!(matches!(
            verdict(&check(&[(1, 1), (1, 1)])),
            Verdict::Agreed { .. }
        ));
        assert!(matches!(
            verdict(&check(&[(1, 1), (1, 2)])),
            Verdict::SelfInconsistent { worker: 1, .. }
        ));
    }
}
