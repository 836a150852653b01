//! Worker sessions: registration and tokens, heartbeats, streams, lapses, the leases a
//! session holds, and the backups of leases past their deadline.

use super::{
    settle, unit_message, ReportError, State, UnitSender, LAPSED_SESSION_LEASES, MAX_BACKUPS,
};
use crate::job::JobState;
use rackfocus_proto::v1;
use std::collections::{BTreeMap, BTreeSet};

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
    /// The last results this session delivered, as ((job, unit), attempt, digest): a report
    /// sent again because its answer was lost is a duplicate, not a result without a lease.
    pub answered: std::collections::VecDeque<((u64, u64), u32, [u8; 16])>,
    /// Results delivered by this session (its first ones are always checked).
    pub delivered: u64,
    /// Frames (job, frame index) holding results of this session merged unchecked, or
    /// agreed on with another session (which may be the same liar registered twice):
    /// where to look for the units it answered for if it is quarantined.
    pub contributed: BTreeSet<(u64, usize)>,
    /// Set when it disagreed with two others: it gets no more units.
    pub quarantined: Option<super::Evidence>,
    /// One of its results agreed with another worker's: its probation is over.
    pub cross_checked: bool,
}

impl Worker {
    /// Whether it may be given units: live, streaming, not quarantined.
    pub fn eligible(&self) -> bool {
        self.stream.is_some() && self.lapsed_ms.is_none() && self.quarantined.is_none()
    }
}

/// Quarantined sessions kept (with their evidence, for `status`) when sessions are short.
const QUARANTINED_KEPT: usize = 256;

/// Results remembered per session for recognising a retried report.
const ANSWERED_KEPT: usize = 64;

use rackfocus_proto::access::same_secret;
use rackfocus_proto::hex;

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

impl State {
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
                answered: Default::default(),
                delivered: 0,
                contributed: BTreeSet::new(),
                quarantined: None,
                cross_checked: false,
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

    /// Forgets one session to let a new one in at [`MAX_SESSIONS`]: the one lapsed longest
    /// (not quarantined: its evidence stays for `status`), else the oldest that never
    /// opened a work stream and holds nothing (a registration flood's). False when there
    /// is none: every session is working, or quarantined.
    pub fn make_room(&mut self) -> bool {
        let lapsed = self
            .workers
            .iter()
            .filter(|(_, w)| w.quarantined.is_none())
            .filter_map(|(&id, w)| w.lapsed_ms.map(|t| (t, id)))
            .min()
            .map(|(_, id)| id);
        let idle = || {
            self.workers
                .iter()
                .find(|(_, w)| {
                    w.quarantined.is_none()
                        && w.stream.is_none()
                        && w.leases.is_empty()
                        && w.delivered == 0
                })
                .map(|(&id, _)| id)
        };
        // Quarantined sessions past the ones kept for `status`: the oldest.
        let old_quarantined = || {
            let q: Vec<u64> = self
                .workers
                .iter()
                .filter(|(_, w)| w.quarantined.is_some())
                .map(|(&id, _)| id)
                .collect();
            (q.len() > QUARANTINED_KEPT).then(|| q[0])
        };
        let Some(id) = lapsed.or_else(idle).or_else(old_quarantined) else {
            return false;
        };
        if let Some(w) = self.workers.remove(&id) {
            self.forget_leases(w.leases.keys());
        }
        true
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
    pub(super) fn forget_leases<'a>(&mut self, leases: impl Iterator<Item = &'a (u64, u64)>) {
        for (job_id, unit) in leases {
            if let Some(job) = self.jobs.get_mut(job_id) {
                settle(job, *unit);
            }
        }
    }

    /// A live lease of the unit ended without a result.
    pub(super) fn release(&mut self, job_id: u64, unit: u64, now: u64) {
        let Some(job) = self.jobs.get_mut(&job_id) else {
            return;
        };
        let terminal = job.state.is_terminal();
        let merged = job.is_merged(unit);
        let Some(o) = job.open.get_mut(&unit) else {
            return;
        };
        o.holders = o.holders.saturating_sub(1);
        // A merged unit is traced again only for its open check (a backup disagreed with
        // the merged result and the one tracing the tie-break is gone).
        if o.holders > 0 || terminal || ((merged || o.done.is_some()) && o.check.is_none()) {
            return;
        }
        o.losses += 1;
        let losses = o.losses;
        if !o.queued {
            o.queued = true;
            job.retry.push_front(unit);
            self.counters.retried += 1;
        }
        if losses > self.rules.max_lease_losses {
            let msg = unit_message(job, unit, &format!("lost its worker {losses} times"));
            self.finish_job(job_id, JobState::Failed, Some(msg), now);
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
            // Quarantined sessions stay, with their evidence, for `status`.
            .filter(|(_, w)| {
                w.quarantined.is_none()
                    && w.lapsed_ms.is_some_and(|t| now.saturating_sub(t) > forget)
            })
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

    /// Queues a backup of a unit when one of its live leases passes its deadline (each
    /// lease asks once; a unit gets at most `MAX_BACKUPS`).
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

    /// The digest of this session's earlier delivery of the same lease, if it made one.
    pub(super) fn answered_before(
        &self,
        worker: u64,
        job_id: u64,
        unit: u64,
        attempt: u32,
    ) -> Option<[u8; 16]> {
        let w = self.workers.get(&worker)?;
        w.answered
            .iter()
            .find(|(k, a, _)| *k == (job_id, unit) && *a == attempt)
            .map(|(_, _, d)| *d)
    }

    /// Remembers a delivered result (a bounded window per session).
    pub(super) fn remember_answer(
        &mut self,
        worker: u64,
        job_id: u64,
        unit: u64,
        attempt: u32,
        digest: [u8; 16],
    ) {
        if let Some(w) = self.workers.get_mut(&worker) {
            if w.answered.len() == ANSWERED_KEPT {
                w.answered.pop_front();
            }
            w.answered.push_back(((job_id, unit), attempt, digest));
        }
    }

    /// Takes the session's lease that a result or failure answers.
    pub(super) fn take_lease(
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
}

#[cfg(test)]
mod tests {
    use super::super::fixture::*;
    use super::*;
    use tokio::sync::mpsc;
    use v1::report_response::Outcome;

    #[test]
    fn a_token_names_one_session_of_this_run() {
        let mut st = state();
        let a = session(&mut st, 1, 4, 0);
        let b = session(&mut st, 1, 4, 0);
        assert_eq!(st.session(&a.token, true), Ok(a.id));
        assert_eq!(st.session(&b.token, true), Ok(b.id));
        let refused = |t: &str| match st.session(t, false) {
            Err(ReportError::NoSession(m)) => m,
            other => panic!("{t}: {other:?}"),
        };
        assert!(refused("").contains("register first"));
        assert!(refused("7.1").contains("malformed"));
        let (run, rest) = a.token.split_once('.').unwrap();
        assert_eq!(run, "7");
        assert!(refused(&format!("8.{rest}")).contains("earlier coordinator run"));
        // b's secret under a's id, and a's token for a forgotten id.
        let b_secret = b.token.rsplit('.').next().unwrap();
        assert!(refused(&format!("7.{}.{b_secret}", a.id)).contains("unknown session"));
        let a_secret = a.token.rsplit('.').next().unwrap();
        assert!(refused(&format!("7.99.{a_secret}")).contains("unknown session"));
        assert!(refused(&format!("7.{}.{}", a.id, &a_secret[1..])).contains("malformed"));
    }

    #[test]
    fn registration_bounds_threads_and_capacity() {
        let mut st = state();
        let mut reg = |threads, capacity| {
            let req = v1::RegisterRequest {
                threads,
                capacity,
                ..Default::default()
            };
            let (id, _, cap) = st.register(&req, true, [1; 32], 0);
            (st.workers[&id].threads, cap)
        };
        assert_eq!(reg(0, 0), (1, 1));
        assert_eq!(reg(4, 100), (4, 8), "at most two units a thread");
        assert_eq!(reg(u32::MAX, u32::MAX), (1024, 2048));
    }

    #[test]
    fn a_silent_worker_lapses_its_units_go_elsewhere_and_its_late_result_counts() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 2, 16, 0);
        let units = a.sent();
        let mut b = session(&mut st, 2, 16, 0);
        assert_eq!(b.sent(), [(2, 1), (3, 1)]);
        // b heartbeats, a does not: past the timeout a lapses.
        st.heartbeat(b.id, None, TIMEOUT);
        st.expire(TIMEOUT);
        assert!(
            st.workers[&a.id].lapsed_ms.is_none(),
            "not past the timeout yet"
        );
        st.expire(TIMEOUT + 2);
        let w = &st.workers[&a.id];
        assert_eq!(w.lapsed_ms, Some(TIMEOUT + 2));
        assert!(w.leases.values().all(|l| !l.live) && w.stream.is_none());
        assert_eq!(st.counters.leases_expired, 2);
        assert!(matches!(
            st.session(&a.token, true),
            Err(ReportError::NoSession(_))
        ));
        assert_eq!(
            st.session(&a.token, false),
            Ok(a.id),
            "its results still count"
        );
        // Its units wait for b, which has room once it reports.
        report(&mut st, b.id, (2, 1), TIMEOUT + 3).unwrap();
        let again = b.sent();
        assert_eq!(again.len(), 1);
        let late = *units
            .iter()
            .find(|u| u.0 == again[0].0)
            .expect("one of a's");
        assert_eq!(again[0].1, 2, "the next attempt");
        // a's late result merges (the unit is still open); b's of the same bits is then
        // a duplicate.
        assert_eq!(
            report(&mut st, a.id, late, TIMEOUT + 4).unwrap().0,
            Outcome::Accepted
        );
        assert_eq!(
            report(&mut st, b.id, again[0], TIMEOUT + 5).unwrap().0,
            Outcome::Duplicate
        );
        assert_eq!(st.jobs[&1].frames[0].merged, 2);
    }

    #[test]
    fn a_lapsed_session_is_forgotten_after_its_grace() {
        let mut st = state();
        st.add_job(job(1, 1));
        let a = session(&mut st, 1, 4, 0);
        let b = session(&mut st, 1, 4, 0);
        st.detach(a.id, a.stream, 10);
        assert_eq!(st.workers[&a.id].lapsed_ms, Some(10));
        let grace = TIMEOUT * LAPSED_SESSION_LEASES;
        st.heartbeat(b.id, None, 10 + grace);
        st.expire(10 + grace);
        assert!(st.workers.contains_key(&a.id));
        st.expire(11 + grace);
        assert!(!st.workers.contains_key(&a.id));
        assert!(st.workers.contains_key(&b.id), "b heartbeats");
        assert!(matches!(
            st.session(&a.token, false),
            Err(ReportError::NoSession(_))
        ));
    }

    #[test]
    fn an_old_stream_closing_leaves_the_new_streams_leases_alone() {
        let mut st = state();
        st.add_job(job(1, 1));
        let a = session(&mut st, 2, 4, 0);
        let (tx, mut rx) = mpsc::channel(4);
        let newer = st.attach(a.id, tx, 1).unwrap();
        st.detach(a.id, a.stream, 2);
        let w = &st.workers[&a.id];
        assert!(w.lapsed_ms.is_none() && w.stream.is_some());
        assert_eq!(w.leases.values().filter(|l| l.live).count(), 2);
        st.detach(a.id, newer, 3);
        assert_eq!(st.workers[&a.id].lapsed_ms, Some(3));
        assert_eq!(
            st.jobs[&1].retry.len(),
            2,
            "both units wait for another worker"
        );
        assert!(
            rx.try_recv().is_err(),
            "the newer stream got nothing: a held both"
        );
    }

    #[test]
    fn an_overdue_lease_gets_one_backup_and_a_unit_at_most_two() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 1, 4, 0);
        let u = a.sent()[0];
        // The job's median lease-to-result time is 400 ms: the deadline is 1600 ms.
        for _ in 0..5 {
            st.jobs.get_mut(&1).unwrap().record_latency(400);
        }
        let mut b = session(&mut st, 1, 4, 0);
        let mut c = session(&mut st, 1, 4, 0);
        let (b0, c0) = (b.sent()[0], c.sent()[0]);
        let ids = [a.id, b.id, c.id];
        let beat = move |st: &mut State, now| {
            for id in ids {
                st.heartbeat(id, None, now);
            }
        };
        beat(&mut st, 1600);
        st.expire(1600);
        assert_eq!(st.counters.backups, 0, "not past the deadline");
        // Everyone's lease is past it; b and c report theirs and take the backups.
        beat(&mut st, 1601);
        st.expire(1601);
        assert_eq!(st.counters.backups, 3);
        report(&mut st, b.id, b0, 1602).unwrap();
        report(&mut st, c.id, c0, 1602).unwrap();
        let (b1, c1) = (b.sent(), c.sent());
        assert!(
            b1.contains(&(u.0, 2)) || c1.contains(&(u.0, 2)),
            "{b1:?} {c1:?}"
        );
        // Each lease asks once: nothing more however late it gets.
        beat(&mut st, 5000);
        st.expire(5000);
        let backups = st.jobs[&1].open[&u.0].backups;
        assert!((1..=MAX_BACKUPS).contains(&backups), "{backups}");
        // The first result merges; the backup's is a duplicate.
        assert_eq!(report(&mut st, a.id, u, 5001).unwrap().0, Outcome::Accepted);
        let holder = if b1.contains(&(u.0, 2)) { b.id } else { c.id };
        assert_eq!(
            report(&mut st, holder, (u.0, 2), 5002).unwrap().0,
            Outcome::Duplicate
        );
    }

    #[test]
    fn a_unit_that_loses_its_worker_too_often_fails_the_job() {
        let mut st = state();
        st.add_job(job(1, 1));
        for n in 0..=3 {
            let mut w = session(&mut st, 1, 4, n);
            assert_eq!(w.sent(), [(0, n as u32 + 1)], "loss {n}");
            st.detach(w.id, w.stream, n);
        }
        let j = &st.jobs[&1];
        assert_eq!(j.state, JobState::Failed);
        let msg = j.error.as_deref().unwrap();
        assert!(msg.contains("lost its worker 4 times"), "{msg}");
    }

    #[test]
    fn room_is_made_from_the_longest_lapsed_then_an_idle_session_never_a_working_one() {
        let mut st = state();
        st.add_job(job(1, 1));
        let busy = session(&mut st, 1, 4, 0);
        let req = v1::RegisterRequest::default();
        let (idle, _, _) = st.register(&req, true, [9; 32], 0);
        let early = session(&mut st, 1, 4, 0);
        let late = session(&mut st, 1, 4, 0);
        st.detach(late.id, late.stream, 5);
        st.detach(early.id, early.stream, 3);
        assert!(st.make_room());
        assert!(!st.workers.contains_key(&early.id), "lapsed longest");
        assert!(st.make_room());
        assert!(!st.workers.contains_key(&late.id));
        assert!(st.make_room());
        assert!(
            !st.workers.contains_key(&idle),
            "never streamed, holds nothing"
        );
        assert!(!st.make_room(), "the working session stays");
        assert!(st.workers.contains_key(&busy.id));
    }

    #[test]
    fn a_worker_that_leaves_gives_its_units_back_at_once() {
        let mut st = state();
        st.add_job(job(1, 1));
        let mut a = session(&mut st, 2, 4, 0);
        let units = a.sent();
        st.remove_worker(a.id, 1);
        assert!(!st.workers.contains_key(&a.id));
        assert_eq!(st.units_in_flight(), 0);
        let mut b = session(&mut st, 2, 4, 2);
        let mut got: Vec<u64> = b.sent().iter().map(|u| u.0).collect();
        got.sort();
        assert_eq!(got, units.iter().map(|u| u.0).collect::<Vec<_>>());
        assert!(matches!(
            report(&mut st, a.id, units[0], 3),
            Err(ReportError::NoSession(_))
        ));
    }
}
