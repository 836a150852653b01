//! The crash-anywhere model: a farm played on the state, the checkpoints and the store
//! alone (no gRPC; time is a number the model moves), with a crash possible after any
//! event. A crash drops the state, the frames being written and every session; the store
//! is closed, opened again as a new run and the jobs restored, as `Farm::open` does.
//!
//! The actors: honest workers, which answer each unit with its one true result, and a
//! liar, which answers some units with other sums (the same wrong sums each time, or,
//! in some runs, new wrong bits each time). Events, drawn from a seeded generator:
//! results delivered in any order (late, twice, after the lease lapsed), failures,
//! heartbeats, silences past the lease timeout, closed streams, new sessions,
//! checkpoints (some failing), frame writes that succeed or fail and are tried again,
//! cancels, new jobs, and crashes. A third of the jobs sample adaptively: their stage
//! boundaries are taken as decisions and given back as events of their own, so a crash
//! or a checkpoint can fall between (the honest sums have no variance: every pixel stops
//! after the first stage, and the units of later stages are counted untraced).
//!
//! What is checked, every run:
//! - every frame, when it is sealed to be written and whenever the store gives it back
//!   after a crash, holds exactly the samples of the units its bitset names; its sums
//!   are the honest ones, except for lies of a session that no committed quarantine (nor,
//!   when sealed, a quarantine in this run) had caught: lies are told by a mark in the
//!   sums, one bit per sample range, so which units lied is read off the frame itself;
//! - with every unit checked and lies never told twice alike, no lie reaches any frame;
//! - a crash loses no more merged units than `units_not_checkpointed` said just before;
//! - every job ends (no stall), and a finished frame is never traced again.
//!
//! `cargo test -p rackfocus-coordinator model` runs a few thousand seeds; the `model`
//! bench runs as many as asked.

use crate::checkpoint;
use crate::job::{Bits, Job, JobSpec, JobState, Layout};
use crate::state::{Decision, FrameReady, Rules, State, UnitSender};
use crate::store::{restore_job, Store};
use rackfocus_core::film::{Aovs, Film};
use rackfocus_proto::v1;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;
use tokio::sync::mpsc;

/// The build id the model's store is written with.
const BUILD: &str = "model";
/// Events before the model stops crashing and lying and lets every job finish.
const STORMY_EVENTS: u64 = 1500;
/// Events after which a run that has not finished counts as stalled.
const MAX_EVENTS: u64 = 20_000;
const LEASE_TIMEOUT_MS: u64 = 1000;

/// What one run did, summed over runs by the test and the bench.
#[derive(Clone, Copy, Debug, Default)]
pub struct Tally {
    pub events: u64,
    pub crashes: u64,
    pub checkpoints: u64,
    pub failed_checkpoints: u64,
    pub failed_writes: u64,
    pub frames_written: u64,
    pub quarantines: u64,
    pub lies: u64,
    /// Lies found in frames where they were allowed (the liar was not caught in time).
    pub lies_kept: u64,
    pub units_lost: u64,
    /// Merged units a restore found in question (a quarantine's check was open) and
    /// checked again.
    pub restored_in_question: u64,
    pub jobs_done: u64,
    pub jobs_cancelled: u64,
    pub jobs_failed: u64,
    /// Adaptive stage decisions given back to the state (applied, or void by then).
    pub decisions: u64,
}

impl std::ops::AddAssign for Tally {
    fn add_assign(&mut self, o: Tally) {
        self.events += o.events;
        self.crashes += o.crashes;
        self.checkpoints += o.checkpoints;
        self.failed_checkpoints += o.failed_checkpoints;
        self.failed_writes += o.failed_writes;
        self.frames_written += o.frames_written;
        self.quarantines += o.quarantines;
        self.lies += o.lies;
        self.lies_kept += o.lies_kept;
        self.units_lost += o.units_lost;
        self.decisions += o.decisions;
        self.restored_in_question += o.restored_in_question;
        self.jobs_done += o.jobs_done;
        self.jobs_cancelled += o.jobs_cancelled;
        self.jobs_failed += o.jobs_failed;
    }
}

/// A small seeded generator (xorshift64*): the model's every choice comes from it.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
    fn chance(&mut self, percent: u64) -> bool {
        self.below(100) < percent
    }
}

/// A session of an actor: its id in its run, the units sent to it and not yet answered.
struct Session {
    run: u64,
    id: u64,
    rx: mpsc::Receiver<Result<v1::WorkUnit, tonic::Status>>,
    stream: u64,
    backlog: Vec<v1::WorkUnit>,
    /// Stops sending heartbeats (a hung worker) until it registers again.
    silent: bool,
}

struct Actor {
    honest: bool,
    session: Option<Session>,
    /// Sessions that lapsed or were replaced, whose units may still be answered late.
    old: Vec<Session>,
}

/// One run of the model.
struct Model<'a> {
    dir: &'a Path,
    rng: Rng,
    rules: Rules,
    store: Option<Store>,
    st: State,
    actors: Vec<Actor>,
    /// The liar tells new wrong bits each time (so it never agrees, even with itself).
    random_lies: bool,
    truthful: u64,
    told: u64,
    /// Frames on "disk", by (job, frame number): written once, never again.
    disk: BTreeMap<(u64, u32), Film>,
    writing: Vec<FrameReady>,
    blocked: Vec<(u64, u32)>,
    /// Adaptive stage decisions taken out of the state, not given back yet (off the lock,
    /// in the service); a crash loses them.
    deciding: Vec<Decision>,
    /// Liar sessions, by (run, session), that lied on each (job, unit).
    lies: HashMap<(u64, u64), BTreeSet<(u64, u64)>>,
    /// Sessions whose quarantine reached the store, with the frames (job, number) their
    /// evidence lists as at risk (written, or being written, when they were caught).
    committed: BTreeMap<(u64, u64), BTreeSet<(u64, u32)>>,
    jobs_made: u64,
    /// The coordinator's clock, in ms: each event takes 10, a silence a lease timeout.
    clock: u64,
    /// Print each event (`RACKFOCUS_MODEL_TRACE=1`), to read a failing seed.
    trace: bool,
    tally: Tally,
}

/// Runs one seeded sequence in `dir` (an empty folder for the store). `Err` says what
/// broke, with the seed's events so far.
pub fn run(dir: &Path, seed: u64) -> Result<Tally, String> {
    let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let verify_fraction = [0.0, 0.3, 1.0][rng.below(3) as usize];
    let random_lies = rng.chance(50);
    let rules = Rules {
        max_lease_losses: 10,
        lease_timeout_ms: LEASE_TIMEOUT_MS,
        backup_factor: 4.0,
        frame_budget: 1 << 30,
        verify_fraction,
    };
    let (store, run) = Store::open(dir, BUILD).map_err(|e| e.to_string())?;
    let honest = 2 + rng.below(2) as usize;
    let mut actors: Vec<Actor> = (0..honest)
        .map(|_| Actor {
            honest: true,
            session: None,
            old: Vec::new(),
        })
        .collect();
    actors.push(Actor {
        honest: false,
        session: None,
        old: Vec::new(),
    });
    let truthful = rng.below(8);
    let mut m = Model {
        dir,
        rng,
        rules,
        store: Some(store),
        st: State::new(rules, run),
        actors,
        random_lies,
        truthful,
        told: 0,
        disk: BTreeMap::new(),
        writing: Vec::new(),
        blocked: Vec::new(),
        deciding: Vec::new(),
        lies: HashMap::new(),
        committed: BTreeMap::new(),
        jobs_made: 0,
        clock: 0,
        trace: std::env::var_os("RACKFOCUS_MODEL_TRACE").is_some(),
        tally: Tally::default(),
    };
    m.st.check_key = seed;
    let first_jobs = 1 + m.rng.below(2);
    for _ in 0..first_jobs {
        m.submit()?;
    }
    for a in 0..m.actors.len() {
        m.register(a);
    }
    let r = m.play();
    if let Some(s) = m.store.take() {
        s.close();
    }
    r.map_err(|e| {
        format!(
            "seed {seed} (fraction {verify_fraction}, random lies {random_lies}), event {}: {e}",
            m.tally.events
        )
    })?;
    Ok(m.tally)
}

impl Model<'_> {
    fn store(&self) -> &Store {
        self.store.as_ref().expect("open between crashes")
    }

    fn play(&mut self) -> Result<(), String> {
        loop {
            self.tally.events += 1;
            self.clock += 10;
            let stormy = self.tally.events < STORMY_EVENTS;
            if self.tally.events > MAX_EVENTS {
                return Err(format!("stalled: {}", self.summary()));
            }
            self.receive();
            self.event(stormy)?;
            if self.st.jobs.values().all(|j| j.state.is_terminal())
                && self.writing.is_empty()
                && self.blocked.is_empty()
                && self.deciding.is_empty()
                && (!stormy || self.jobs_made >= 4)
            {
                break;
            }
        }
        self.checkpoint(false)?;
        for j in self.st.jobs.values() {
            match j.state {
                JobState::Done => self.tally.jobs_done += 1,
                JobState::Cancelled => self.tally.jobs_cancelled += 1,
                _ => self.tally.jobs_failed += 1,
            }
            if j.state == JobState::Done {
                for &n in &j.spec.frames {
                    if !self.disk.contains_key(&(j.id(), n)) {
                        return Err(format!("job {} is done without frame {n}", j.id()));
                    }
                }
            }
        }
        Ok(())
    }

    /// One event, drawn by weight; storms (crashes, cancels, failed writes) only early.
    fn event(&mut self, stormy: bool) -> Result<(), String> {
        let now = self.now();
        let pending = !self.st.quarantines_pending.is_empty();
        let w = |calm: u64, storm: u64| if stormy { storm } else { calm };
        let weights = [
            40,                           // 0 deliver
            w(0, 1),                      // 1 fail a unit
            10,                           // 2 heartbeats
            w(1, 3),                      // 3 a silence past the lease timeout
            w(2, 2),                      // 4 a new session
            w(0, 2),                      // 5 a closed stream
            if pending { 40 } else { 6 }, // 6 checkpoint
            10,                           // 7 a write succeeds
            w(0, 3),                      // 8 a write fails
            5,                            // 9 a blocked write is tried again
            w(0, 2),                      // 10 crash
            w(0, 1),                      // 11 cancel
            w(0, 2),                      // 12 a new job
            10,                           // 13 a stage decision taken or given back
        ];
        let total: u64 = weights.iter().sum();
        let mut pick = self.rng.below(total);
        let mut kind = 0;
        for (i, &wt) in weights.iter().enumerate() {
            if pick < wt {
                kind = i;
                break;
            }
            pick -= wt;
        }
        if self.trace {
            eprintln!("event {} kind {kind} at {now} ms", self.tally.events);
        }
        match kind {
            0 => self.deliver(stormy)?,
            1 => self.fail_one(now),
            2 => self.heartbeats(false),
            3 => self.heartbeats(true),
            4 => {
                let a = self.rng.below(self.actors.len() as u64) as usize;
                self.register(a);
            }
            5 => self.close_stream(now),
            6 => self.checkpoint(stormy)?,
            7 => self.write(true)?,
            8 => self.write(false)?,
            9 => self.retry_blocked(),
            10 => self.crash()?,
            11 if self.rng.chance(25) => self.cancel()?,
            11 => {}
            13 => self.decide()?,
            _ => {
                if self.jobs_made < 4 {
                    self.submit()?;
                }
            }
        }
        if !stormy {
            self.calm();
        }
        Ok(())
    }

    /// After the storm: every actor live and heartbeating, so that every job can end.
    fn calm(&mut self) {
        for a in 0..self.actors.len() {
            let lapsed = match &self.actors[a].session {
                Some(s) => {
                    s.silent
                        || self.st.workers.get(&s.id).is_none_or(|w| {
                            w.lapsed_ms.is_some() || (w.quarantined.is_none() && w.stream.is_none())
                        })
                }
                None => true,
            };
            let quarantined = self.actors[a]
                .session
                .as_ref()
                .and_then(|s| self.st.workers.get(&s.id))
                .is_some_and(|w| w.quarantined.is_some());
            if lapsed && !quarantined {
                self.register(a);
            }
        }
    }

    fn now(&self) -> u64 {
        self.clock
    }

    fn summary(&self) -> String {
        let jobs: Vec<String> = self
            .st
            .jobs
            .values()
            .map(|j| {
                format!(
                    "job {} {:?} {}/{} units, open {:?}, retry {:?}",
                    j.id(),
                    j.state,
                    j.units_done,
                    j.spec.units_total(),
                    j.open
                        .iter()
                        .map(|(u, o)| (*u, o.holders, o.queued, o.check.is_some()))
                        .collect::<Vec<_>>(),
                    j.retry
                )
            })
            .collect();
        let workers: Vec<String> = self
            .st
            .workers
            .iter()
            .map(|(id, w)| {
                format!(
                    "{id}: leases {}, lapsed {}, stream {}, quarantined {}",
                    w.leases.len(),
                    w.lapsed_ms.is_some(),
                    w.stream.is_some(),
                    w.quarantined.is_some()
                )
            })
            .collect();
        format!(
            "{}; workers {}; pending quarantines {}; writing {}, blocked {}",
            jobs.join("; "),
            workers.join("; "),
            self.st.quarantines_pending.len(),
            self.writing.len(),
            self.blocked.len()
        )
    }
}

/// The honest result of a unit: a pure function of (job, unit) and its region, with one
/// mark bit free per sample range for lies (`sum[2]` counts 4 a sample).
fn honest_film(job: u64, unit: u64, u: &v1::WorkUnit) -> Film {
    let t = u.tile.unwrap_or_default();
    let mut f = Film::new(t.x0, t.y0, t.width, t.height, Aovs::default());
    let n = u.s1 - u.s0;
    for (i, p) in f.pixels.iter_mut().enumerate() {
        p.count = n;
        p.sum = [
            (job * 1_000_003 + unit * 7919 + i as u64 * 31) % 65_521 + 1,
            7 * n,
            (4 * n) << 8,
        ];
    }
    f
}

fn digest(parts: &[u64]) -> [u8; 16] {
    let b: Vec<u8> = parts.iter().flat_map(|p| p.to_le_bytes()).collect();
    xxhash_rust::xxh3::xxh3_128(&b).to_le_bytes()
}

/// The sample range a unit covers within its frame, as the lie's mark bit.
fn range_of(layout: &Layout, unit: u64) -> u64 {
    (unit % layout.units_per_frame()) / layout.tiles()
}

impl Model<'_> {
    fn submit(&mut self) -> Result<(), String> {
        let r = &mut self.rng;
        let w = 2 + r.below(7) as u32;
        let h = 2 + r.below(7) as u32;
        let spp = 1 + r.below(6);
        let adaptive = spp > 1 && r.chance(33);
        let layout = Layout {
            rect: (r.below(3) as u32, r.below(3) as u32, w, h),
            tile: 1 + r.below(4) as u32,
            spp,
            samples_per_unit: 1 + r.below(3),
            min_spp: if adaptive { 1 + r.below(spp - 1) } else { 0 },
        };
        let frames: Vec<u32> = (1..=1 + r.below(3) as u32).collect();
        let id = self.store().next_job_id(1).map_err(|e| e.to_string())?;
        let spec = JobSpec {
            id,
            scene_hash: "0".repeat(64),
            scene_name: format!("model {id}"),
            overrides: Default::default(),
            layout,
            aovs: Aovs::default(),
            metas: vec![Vec::new(); frames.len()],
            frames,
            preview: None,
            noise_threshold: if adaptive { 0.05 } else { 0.0 },
            exr_compression: String::new(),
        };
        self.store().insert_job(&spec).map_err(|e| e.to_string())?;
        self.jobs_made += 1;
        let now = self.now();
        self.st.add_job(Job::new(spec));
        self.st.dispatch(now);
        Ok(())
    }

    fn register(&mut self, a: usize) {
        let now = self.now();
        let req = v1::RegisterRequest {
            threads: 1,
            capacity: 1 + self.rng.below(3) as u32,
            ..Default::default()
        };
        let secret = [self.rng.next() as u8; 32];
        let (id, _, cap) = self.st.register(&req, true, secret, now);
        let (tx, rx): (UnitSender, _) = mpsc::channel(cap as usize);
        let stream = self.st.attach(id, tx, now).expect("just registered");
        let s = Session {
            run: self.st.run_id,
            id,
            rx,
            stream,
            backlog: Vec::new(),
            silent: false,
        };
        let actor = &mut self.actors[a];
        if let Some(old) = actor.session.replace(s) {
            actor.old.push(old);
        }
    }

    /// Moves what each session was sent into its backlog.
    fn receive(&mut self) {
        for a in &mut self.actors {
            for s in a.session.iter_mut().chain(a.old.iter_mut()) {
                while let Ok(Ok(u)) = s.rx.try_recv() {
                    s.backlog.push(u);
                }
            }
        }
    }

    fn heartbeats(&mut self, silence: bool) {
        let quiet = silence.then(|| self.rng.below(self.actors.len() as u64) as usize);
        if let Some(a) = quiet {
            if let Some(s) = &mut self.actors[a].session {
                s.silent = true;
            }
        }
        // A silence moves time past the lease timeout.
        if silence {
            self.clock += LEASE_TIMEOUT_MS + 20;
        }
        let now = self.now();
        for a in &self.actors {
            if let Some(s) = a.session.as_ref().filter(|s| !s.silent) {
                self.st.heartbeat(s.id, None, now);
            }
        }
        self.st.expire(now);
    }

    fn close_stream(&mut self, now: u64) {
        let a = self.rng.below(self.actors.len() as u64) as usize;
        if let Some(s) = &self.actors[a].session {
            self.st.detach(s.id, s.stream, now);
        }
    }

    /// A unit from some session's backlog, in any order: (actor, which session, index).
    fn pick_unit(&mut self) -> Option<(usize, Option<usize>, usize)> {
        let mut all = Vec::new();
        for (a, actor) in self.actors.iter().enumerate() {
            if let Some(s) = &actor.session {
                all.extend((0..s.backlog.len()).map(|i| (a, None, i)));
            }
            for (k, s) in actor.old.iter().enumerate() {
                all.extend((0..s.backlog.len()).map(|i| (a, Some(k), i)));
            }
        }
        (!all.is_empty()).then(|| all[self.rng.below(all.len() as u64) as usize])
    }

    fn session_mut(&mut self, a: usize, k: Option<usize>) -> &mut Session {
        let actor = &mut self.actors[a];
        match k {
            None => actor.session.as_mut().expect("picked"),
            Some(k) => &mut actor.old[k],
        }
    }

    /// A result delivered: honest, or (the liar, past its truthful start) a lie; now and
    /// then kept to be delivered again. Old runs' units are dropped, as the service
    /// refuses them.
    fn deliver(&mut self, stormy: bool) -> Result<(), String> {
        let Some((a, k, i)) = self.pick_unit() else {
            return Ok(());
        };
        let run = self.st.run_id;
        let again = self.rng.chance(5);
        let honest = self.actors[a].honest;
        let s = self.session_mut(a, k);
        let (sid, srun) = (s.id, s.run);
        let u = if again {
            s.backlog[i].clone()
        } else {
            s.backlog.swap_remove(i)
        };
        if srun != run {
            return Ok(());
        }
        let Some(job) = self.st.jobs.get(&u.job_id) else {
            return Ok(());
        };
        let layout = job.spec.layout;
        let mut film = honest_film(u.job_id, u.unit_id, &u);
        let mut d = digest(&[u.job_id, u.unit_id]);
        let lie = !honest && stormy && self.told >= self.truthful && self.rng.chance(40);
        if !honest {
            self.told += 1;
        }
        if lie {
            let bit = 1u64 << range_of(&layout, u.unit_id);
            for p in &mut film.pixels {
                p.sum[2] += bit;
            }
            d = if self.random_lies {
                digest(&[u.job_id, u.unit_id, 0xbad, self.rng.next()])
            } else {
                digest(&[u.job_id, u.unit_id, 0xbad])
            };
            self.tally.lies += 1;
            self.lies
                .entry((u.job_id, u.unit_id))
                .or_default()
                .insert((run, sid));
        }
        let now = self.now();
        let r = self
            .st
            .accept(sid, u.job_id, u.unit_id, u.attempt, &film, d, now);
        if self.trace {
            eprintln!(
                "  session {sid} job {} unit {} attempt {} lie {lie}: {:?}",
                u.job_id,
                u.unit_id,
                u.attempt,
                r.as_ref().map(|(o, f)| (*o, f.is_some()))
            );
        }
        if let Ok((_, Some(ready))) = r {
            self.sealed(ready, false)?;
        }
        Ok(())
    }

    fn fail_one(&mut self, now: u64) {
        let Some((a, k, i)) = self.pick_unit() else {
            return;
        };
        let s = self.session_mut(a, k);
        let (sid, srun) = (s.id, s.run);
        let u = s.backlog.swap_remove(i);
        if srun == self.st.run_id {
            let _ = self.st.fail_unit(
                sid,
                u.job_id,
                u.unit_id,
                u.attempt,
                "a failure the model made",
                3,
                now,
            );
        }
    }
}

impl Model<'_> {
    /// A checkpoint as the service takes one; in storms, one in ten fails to write.
    fn checkpoint(&mut self, stormy: bool) -> Result<(), String> {
        let now = self.now();
        let snap = checkpoint::take(&mut self.st, 100);
        if snap.is_empty() {
            return Ok(());
        }
        if stormy && self.rng.chance(10) {
            self.tally.failed_checkpoints += 1;
            checkpoint::unwrite(&mut self.st, &snap);
            return Ok(());
        }
        self.store().write(&snap).map_err(|e| e.to_string())?;
        if self.trace {
            for f in &snap.frames {
                eprintln!(
                    "  stored frame {} of job {}: {:?} units, in question {:?}",
                    f.idx,
                    f.job,
                    f.merge.as_ref().map(|m| m.1.count()),
                    f.suspects
                );
            }
            for q in &snap.quarantines {
                eprintln!("  stored quarantine of session {}", q.worker);
            }
        }
        self.tally.checkpoints += 1;
        let run = self.st.run_id;
        for q in &snap.quarantines {
            let at_risk = q.evidence.frames_at_risk.iter().copied().collect();
            self.committed.insert((run, q.worker), at_risk);
            self.tally.quarantines += 1;
        }
        checkpoint::committed(&mut self.st, &snap, now);
        Ok(())
    }

    /// A frame sealed to be written (or restored complete): checked, then queued.
    fn sealed(&mut self, ready: FrameReady, restored: bool) -> Result<(), String> {
        let job = &self.st.jobs[&ready.job];
        let upf = job.spec.layout.units_per_frame();
        let what = format!("frame {} of job {}", ready.number, ready.job);
        let kept = self
            .check_frame(
                job,
                ready.frame_index as usize,
                &ready.film.to_film(),
                &Bits::full(upf),
                restored,
            )
            .map_err(|e| format!("{what}, sealed: {e}"))?;
        self.tally.lies_kept += kept;
        self.writing.push(ready);
        Ok(())
    }

    /// The writer: a frame's file is on disk (then the state hears of it), or the write
    /// failed and the frame waits.
    fn write(&mut self, ok: bool) -> Result<(), String> {
        if self.writing.is_empty() {
            return Ok(());
        }
        let i = self.rng.below(self.writing.len() as u64) as usize;
        let ready = self.writing.swap_remove(i);
        let now = self.now();
        if !ok {
            self.tally.failed_writes += 1;
            let key = (ready.job, ready.frame_index);
            if self
                .st
                .frame_blocked(ready, "no space left on the model's disk".into(), now)
            {
                self.blocked.push(key);
            }
            return Ok(());
        }
        let key = (ready.job, ready.number);
        if self.disk.contains_key(&key) {
            return Err(format!(
                "frame {} of job {} is written a second time",
                ready.number, ready.job
            ));
        }
        self.disk.insert(key, ready.film.to_film());
        self.tally.frames_written += 1;
        self.st.frame_written(ready.job, ready.frame_index, now);
        Ok(())
    }

    /// Takes the stage decisions due out of the state, or gives one taken earlier back
    /// (as the service's decider does, off the lock).
    fn decide(&mut self) -> Result<(), String> {
        if self.deciding.is_empty() || self.rng.chance(30) {
            self.deciding.extend(self.st.take_decisions());
            return Ok(());
        }
        let i = self.rng.below(self.deciding.len() as u64) as usize;
        let d = self.deciding.swap_remove(i).run();
        self.tally.decisions += 1;
        let now = self.now();
        if let Some(ready) = self.st.decided(d, now) {
            self.sealed(ready, false)?;
        }
        Ok(())
    }

    fn retry_blocked(&mut self) {
        if self.blocked.is_empty() {
            return;
        }
        let i = self.rng.below(self.blocked.len() as u64) as usize;
        let (job, fi) = self.blocked.swap_remove(i);
        if let Some(r) = self.st.take_blocked(job, fi) {
            self.writing.push(r);
        }
    }

    /// A cancel is written at once, as the service does.
    fn cancel(&mut self) -> Result<(), String> {
        let open: Vec<u64> = self
            .st
            .jobs
            .values()
            .filter(|j| !j.state.is_terminal())
            .map(|j| j.id())
            .collect();
        if open.is_empty() {
            return Ok(());
        }
        let id = open[self.rng.below(open.len() as u64) as usize];
        let now = self.now();
        self.st.cancel(id, now);
        let row = checkpoint::job_row(&self.st, id).expect("kept");
        let snap = crate::store::Snapshot {
            jobs: vec![row],
            ..Default::default()
        };
        self.store().write(&snap).map_err(|e| e.to_string())
    }

    /// Merged units of each frame of unfinished jobs (a sealed or written frame: all).
    fn merged_units(st: &State) -> BTreeMap<(u64, usize), u64> {
        let mut out = BTreeMap::new();
        for j in st.jobs.values().filter(|j| !j.state.is_terminal()) {
            let upf = j.spec.layout.units_per_frame();
            for (fi, f) in j.frames.iter().enumerate() {
                let n = if f.written || f.sealed { upf } else { f.merged };
                out.insert((j.id(), fi), n);
            }
        }
        out
    }

    /// kill -9: the state, the writer's frames and every session are gone; the store is
    /// opened again and the jobs restored, as `Farm::open` and `serve` do.
    fn crash(&mut self) -> Result<(), String> {
        self.tally.crashes += 1;
        let before = Model::merged_units(&self.st);
        let bound = self.st.units_not_checkpointed();
        if let Some(s) = self.store.take() {
            s.close();
        }
        let (store, run) = Store::open(self.dir, BUILD).map_err(|e| e.to_string())?;
        let mut st = State::new(self.rules, run);
        st.check_key = self.rng.next();
        let disk = &self.disk;
        for stored in store.load().map_err(|e| e.to_string())? {
            let id = stored.spec.id;
            st.add_job(restore_job(stored, |n| disk.contains_key(&(id, n))));
        }
        self.store = Some(store);
        self.st = st;
        self.writing.clear();
        self.blocked.clear();
        self.deciding.clear();
        for a in &mut self.actors {
            a.session = None;
            a.old.clear();
        }
        let after = Model::merged_units(&self.st);
        let mut lost = 0;
        for (id, n) in &before {
            lost += n.saturating_sub(after.get(id).copied().unwrap_or(0));
        }
        if lost > bound {
            return Err(format!(
                "the crash lost {lost} merged units; units_not_checkpointed said {bound}"
            ));
        }
        self.tally.units_lost += lost;
        for j in self.st.jobs.values() {
            let open = j.open.values().filter_map(|o| o.check.as_ref());
            self.tally.restored_in_question += open.filter(|c| c.merged.is_some()).count() as u64;
        }
        self.check_restored()?;
        for ready in self.st.complete_restored() {
            self.sealed(ready, true)?;
        }
        for a in 0..self.actors.len() {
            self.register(a);
        }
        Ok(())
    }

    fn check_restored(&mut self) -> Result<(), String> {
        for job in self.st.jobs.values() {
            for (fi, f) in job.frames.iter().enumerate() {
                if let Some((film, bits)) = &f.merge {
                    self.check_frame(job, fi, &film.to_film(), bits, true)
                        .map_err(|e| {
                            format!(
                                "frame {} of job {}, restored: {e}",
                                job.spec.frames[fi],
                                job.id()
                            )
                        })?;
                }
            }
        }
        Ok(())
    }

    /// The frame holds exactly the samples of `bits`, with honest sums but for lies that
    /// were allowed to stay: of sessions no committed quarantine caught (`restored`), or
    /// also none caught in this run (`!restored`, a frame sealed now).
    fn check_frame(
        &self,
        job: &Job,
        fi: usize,
        film: &Film,
        bits: &Bits,
        restored: bool,
    ) -> Result<u64, String> {
        let l = job.spec.layout;
        let upf = l.units_per_frame();
        let mut kept = 0;
        let (x, y, w, h) = l.rect;
        let mut honest = Film::new(x, y, w, h, Aovs::default());
        // Adaptive: every pixel stops after the first stage (see the module doc), so the
        // units of later stages are merged untraced.
        let traced = |i: u64| l.min_spp == 0 || l.stage_of(i) == 0;
        for i in (0..upf).filter(|&i| bits.get(i) && traced(i)) {
            let unit = fi as u64 * upf + i;
            honest.merge(&honest_film(job.id(), unit, &job.work_unit(unit, 1, 0)));
        }
        let run = self.st.run_id;
        let frame = (job.id(), job.spec.frames[fi]);
        // Whether the session was caught with this frame not listed at risk (a frame
        // listed at risk was written or being written when it was caught).
        let caught = |s: &(u64, u64)| {
            if let Some(at_risk) = self.committed.get(s) {
                return !at_risk.contains(&frame);
            }
            let now = (!restored && s.0 == run)
                .then(|| self.st.workers.get(&s.1))
                .flatten()
                .and_then(|w| w.quarantined.as_ref());
            now.is_some_and(|ev| !ev.frames_at_risk.contains(&frame))
        };
        for t in 0..l.tiles() {
            let r = l.unit(t);
            let mut mark = None;
            for py in r.y0..r.y0 + r.height {
                for px in r.x0..r.x0 + r.width {
                    let k = ((py - y) * w + (px - x)) as usize;
                    let (a, b) = (&film.pixels[k], &honest.pixels[k]);
                    if a.count != b.count || a.sum[0] != b.sum[0] || a.sum[1] != b.sum[1] {
                        return Err(format!(
                            "pixel ({px}, {py}) holds {} samples and sums {:?}; its units give {} and {:?}",
                            a.count, a.sum, b.count, b.sum
                        ));
                    }
                    let m = a.sum[2].wrapping_sub(b.sum[2]);
                    if *mark.get_or_insert(m) != m {
                        return Err(format!("tile {t}: lies differ across its pixels"));
                    }
                }
            }
            let mark = mark.unwrap_or(0);
            for range in 0..64 {
                if mark >> range & 1 == 0 {
                    continue;
                }
                let unit = fi as u64 * upf + range * l.tiles() + t;
                let by = self.lies.get(&(job.id(), unit));
                // A restored frame may still hold a caught lie the restore checks again.
                let in_question = restored
                    && job
                        .open
                        .get(&unit)
                        .and_then(|o| o.check.as_ref())
                        .is_some_and(|c| c.merged.is_some());
                let allowed = in_question || by.is_some_and(|s| s.iter().any(|s| !caught(s)));
                if !allowed || (self.random_lies && self.rules.verify_fraction >= 1.0) {
                    return Err(format!(
                        "unit {unit} holds a lie of {by:?}, caught: {:?}",
                        by.map(|s| s.iter().map(caught).collect::<Vec<_>>())
                    ));
                }
                kept += 1;
            }
        }
        Ok(kept)
    }
}

#[cfg(test)]
mod tests {
    /// Seeds the test runs unless `RACKFOCUS_MODEL_SEEDS` says otherwise.
    const SEEDS: u64 = 2000;

    #[test]
    fn a_crash_anywhere_leaves_every_frame_honest() {
        let var = |k: &str| std::env::var(k).ok().and_then(|s| s.parse::<u64>().ok());
        // One seed alone (with RACKFOCUS_MODEL_TRACE=1 to read it), or the first N.
        let seeds = match var("RACKFOCUS_MODEL_SEED") {
            Some(s) => s..s + 1,
            None => 0..var("RACKFOCUS_MODEL_SEEDS").unwrap_or(SEEDS),
        };
        let one = seeds.end - seeds.start == 1;
        let base = if std::path::Path::new("/dev/shm").is_dir() {
            tempfile::tempdir_in("/dev/shm").unwrap()
        } else {
            tempfile::tempdir().unwrap()
        };
        let mut total = super::Tally::default();
        for seed in seeds.clone() {
            let dir = base.path().join(seed.to_string());
            total += super::run(&dir, seed).unwrap_or_else(|e| panic!("{e}"));
            std::fs::remove_dir_all(&dir).unwrap();
        }
        let n = seeds.end - seeds.start;
        eprintln!("{n} seeds: {total:?}");
        if !one {
            // The model exercised what it is for.
            assert!(total.crashes > n && total.quarantines > 0 && total.failed_writes > 0);
            assert!(total.restored_in_question > 0, "{total:?}");
            assert!(total.jobs_done > n, "{total:?}");
        }
    }

    /// Seeds beyond the first 2,000 that once found a fault, run every time.
    #[test]
    fn the_seeds_that_found_faults_pass() {
        // 49382: a tie-break trace of a merged unit whose worker reported a failure was
        // never queued again (`fail_unit` requeued unmerged units only), and its job waited.
        // 10604: a check opened again on a quarantine counted the votes of sessions caught
        // before (they had answered for the unit too): two caught liars outvoted an honest
        // result, and the lie stayed in a restored frame.
        const FOUND: &[u64] = &[49382, 10604];
        for &seed in FOUND {
            let dir = tempfile::tempdir().unwrap();
            super::run(dir.path(), seed).unwrap_or_else(|e| panic!("{e}"));
        }
    }
}
