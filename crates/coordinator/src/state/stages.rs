//! Adaptive sampling's stage boundaries, decided off the lock.
//!
//! Once every unit of a frame's stage is merged, which pixels take the next stage is
//! decided from the frame's exact sums, as `render` decides it (`adaptive::decide`). That is
//! O(pixels): for a 4096x2048 frame, far too long to hold the state's lock while every RPC
//! waits. So a boundary is three steps:
//!
//! 1. [`advance`] (under the lock, at the merge that completes the stage) marks the frame
//!    `deciding` and lists it as due. Nothing more of it is given out: the next stage's
//!    units are ahead of the frame's stage, and the stage's own are all merged.
//! 2. [`State::take_decisions`] (under the lock) hands out a [`Decision`] per frame due:
//!    the frame's sums shared tile by tile, not copied ([`crate::sums`]), and its mask.
//!    [`Decision::run`] decides, off the lock.
//! 3. [`State::decided`] (under the lock) applies the pixels decided if the frame is still
//!    where the decision found it (the same stage, not reset since, the job not ended):
//!    the tiles with no pixel left have their units of the new stage counted as merged
//!    untraced, and the cursor goes back to the stage's first unit.
//!
//! Nothing merges into a frame while it is deciding, so the decision sees the sums the
//! boundary had; a decision that comes back too late changes nothing. A checkpoint taken
//! meanwhile stores the undecided stage with its sums, and a restore decides it again, to
//! the same pixels.

use super::{seal_if_complete, FrameReady, State};
use crate::job::Job;
use crate::sums::Sums;
use rackfocus_core::adaptive::Mask;

/// A stage boundary to decide, with what deciding needs (shared, not copied).
#[derive(Debug)]
pub struct Decision {
    job: u64,
    frame: usize,
    stage: u32,
    resets: u32,
    sums: Sums,
    active: Mask,
    threshold: f64,
}

/// A decision taken: the pixels that take the next stage.
#[derive(Debug)]
pub struct Decided {
    job: u64,
    frame: usize,
    stage: u32,
    resets: u32,
    active: Mask,
}

impl Decision {
    /// Decides which pixels take the next stage (the slow part, run off the lock).
    pub fn run(mut self) -> Decided {
        let (w, h) = (self.sums.width(), self.sums.height());
        let sums = &self.sums;
        rackfocus_core::adaptive::decide_by(
            (w, h),
            |x, y| sums.pixel(x, y),
            &mut self.active,
            self.threshold,
        );
        Decided {
            job: self.job,
            frame: self.frame,
            stage: self.stage,
            resets: self.resets,
            active: self.active,
        }
    }
}

/// Marks frame `fi` due for a decision if every unit of its stage is merged and a later
/// stage exists (a no-op without adaptive sampling, or while it is deciding already).
pub(super) fn advance(job: &mut Job, fi: usize) {
    let l = job.spec.layout;
    if l.min_spp == 0 || job.spec.noise_threshold <= 0.0 {
        return;
    }
    let f = &mut job.frames[fi];
    if f.deciding || f.sealed || f.written || f.merge.is_none() {
        return;
    }
    // Units of later stages are never merged before their stage is decided, so the stage
    // is complete when the merged count reaches its last unit.
    if f.stage + 1 >= l.stages() || f.merged < l.stage_units(f.stage).end {
        return;
    }
    f.deciding = true;
    job.due.push(fi);
}

/// Applies the pixels decided for frame `fi`'s next stage: counts the units of tiles with
/// none left as merged without tracing them, sends the cursor back to the new stage's first
/// unit (it skipped the frame while the stage was undecided), and marks the frame due again
/// if that completed the new stage too.
fn apply(job: &mut Job, fi: usize, active: Mask) {
    let l = job.spec.layout;
    let (x, y, _, _) = l.rect;
    let base = fi as u64 * l.units_per_frame();
    let f = &mut job.frames[fi];
    let Some((_, bits)) = f.merge.as_mut() else {
        return;
    };
    f.deciding = false;
    f.stage += 1;
    let next = l.stage_units(f.stage);
    for i in next.clone() {
        let r = l.unit(i);
        if !active.any_in(r.x0 - x, r.y0 - y, r.width, r.height) && !bits.get(i) {
            bits.set(i);
            f.merged += 1;
            job.units_done += 1;
        }
    }
    f.active = Some(active);
    f.dirty = true;
    job.cursor = job.cursor.min(base + next.start);
    // The cursor skips units with a record: those left from before a frame reset
    // (answered, dropped, nobody holding them) are queued instead.
    let abs = base + next.start..base + next.end;
    for (&u, o) in job.open.iter_mut() {
        if abs.contains(&u) && o.holders == 0 && !o.queued && !bits.get(u - base) {
            o.queued = true;
            job.retry.push_back(u);
        }
    }
    advance(job, fi);
}

impl State {
    /// The stage boundaries due, each to be decided off the lock ([`Decision::run`]) and
    /// given back to [`State::decided`].
    pub fn take_decisions(&mut self) -> Vec<Decision> {
        let mut out = Vec::new();
        for job in self.jobs.values_mut() {
            let threshold = job.spec.noise_threshold;
            let (_, _, w, h) = job.spec.layout.rect;
            for fi in std::mem::take(&mut job.due) {
                let f = &job.frames[fi];
                let Some((sums, _)) = f.merge.as_ref().filter(|_| f.deciding) else {
                    continue;
                };
                out.push(Decision {
                    job: job.id(),
                    frame: fi,
                    stage: f.stage,
                    resets: f.resets,
                    sums: sums.clone(),
                    active: f.active.clone().unwrap_or_else(|| Mask::full(w, h)),
                    threshold,
                });
            }
        }
        out
    }

    /// Whether a decision of job `job` is due (the service then takes them): asked after
    /// each report, of the report's job only, so no report walks the jobs.
    pub fn decision_due(&self, job: u64) -> bool {
        self.jobs.get(&job).is_some_and(|j| !j.due.is_empty())
    }

    /// A decision taken off the lock: applied if its frame is still where the decision
    /// found it, then the units of the new stage are given out. The frame, if that left
    /// nothing to trace.
    pub fn decided(&mut self, d: Decided, now: u64) -> Option<FrameReady> {
        let job = self.jobs.get_mut(&d.job)?;
        let f = job.frames.get(d.frame)?;
        if job.state.is_terminal() || !f.deciding || f.stage != d.stage || f.resets != d.resets {
            return None;
        }
        apply(job, d.frame, d.active);
        let ready = seal_if_complete(job, d.frame);
        if ready.is_some() {
            let bytes = crate::job::frame_bytes(&job.spec.layout, job.spec.aovs);
            self.open_bytes = self.open_bytes.saturating_sub(bytes);
        }
        self.dispatch(now);
        ready
    }

    /// Takes and applies every decision due, on this thread, until none is (for the tests
    /// and the model, which play the state alone). The frames that left nothing to trace.
    pub fn decide_all(&mut self, now: u64) -> Vec<FrameReady> {
        let mut out = Vec::new();
        loop {
            let due = self.take_decisions();
            if due.is_empty() {
                return out;
            }
            for d in due {
                out.extend(self.decided(d.run(), now));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::fixture::{self, session};
    use super::*;
    use crate::job::Layout;
    use rackfocus_core::film::{Aovs, Film};

    /// Nine 2x2 tiles; 4 samples a pixel in two stages of two (1 sample a unit): 18 units
    /// a stage.
    const ADAPTIVE: Layout = Layout {
        rect: (0, 0, 6, 6),
        tile: 2,
        spp: 4,
        samples_per_unit: 1,
        min_spp: 2,
    };
    const TILES: u64 = 9;
    const STAGE: u64 = 18;

    fn job() -> Job {
        let mut j = fixture::job(1, 1);
        j.spec.layout = ADAPTIVE;
        j.spec.noise_threshold = 0.05;
        j
    }

    /// A unit's result: every sample 1 in each channel, except in tile 0, whose samples are
    /// 1 and 3 by turns (a relative error far above the threshold).
    fn result(unit: u64) -> Film {
        let r = ADAPTIVE.unit(unit);
        let mut f = Film::new(r.x0, r.y0, r.width, r.height, Aovs::default());
        let one = rackfocus_core::film::FIXED_ONE as u64;
        for p in &mut f.pixels {
            let v = if unit.is_multiple_of(TILES) {
                1 + 2 * (unit / TILES % 2)
            } else {
                1
            };
            p.count = 1;
            p.sum = [v * one; 3];
            p.sum_sq = [(v * one) as u128 * (v * one) as u128; 3];
        }
        f
    }

    /// Reports every unit the session is sent until none comes; the frame, if it sealed.
    fn trace_all(st: &mut State, s: &mut fixture::Session) -> (Vec<u64>, Option<FrameReady>) {
        let (mut traced, mut ready) = (Vec::new(), None);
        loop {
            let sent = s.sent();
            if sent.is_empty() {
                return (traced, ready);
            }
            for (u, attempt) in sent {
                let r = st.accept(s.id, 1, u, attempt, &result(u), [u as u8 + 1; 16], 5);
                ready = ready.or(r.expect("accepted").1);
                traced.push(u);
            }
        }
    }

    /// A stage boundary: nothing of the next stage is given out until the decision comes
    /// back; then the tiles far from the noisy one are counted untraced, the others are
    /// traced, and the frame seals with each pixel's own sample count.
    #[test]
    fn a_stage_is_decided_off_the_lock_and_then_given_out() {
        let mut st = fixture::state();
        st.add_job(job());
        let mut a = session(&mut st, 64, 64, 0);
        let (traced, ready) = trace_all(&mut st, &mut a);
        assert_eq!(traced.len() as u64, STAGE, "stage 0 only");
        assert!(ready.is_none() && st.decision_due(1));
        assert!(st.jobs[&1].frames[0].deciding);
        let due = st.take_decisions();
        assert_eq!(due.len(), 1);
        assert!(st.take_decisions().is_empty(), "handed out once");
        assert!(a.sent().is_empty(), "nothing given out while deciding");
        assert!(st
            .decided(due.into_iter().next().unwrap().run(), 6)
            .is_none());
        let f = &st.jobs[&1].frames[0];
        assert_eq!((f.stage, f.deciding), (1, false));
        // Tiles 0, 1, 3 and 4 touch the noisy tile's pixels; the other five stop.
        assert_eq!(f.merged, STAGE + 5 * 2);
        let (traced, ready) = trace_all(&mut st, &mut a);
        let mut tiles: Vec<u64> = traced.iter().map(|u| u % TILES).collect();
        tiles.sort_unstable();
        assert_eq!(tiles, [0, 0, 1, 1, 3, 3, 4, 4]);
        assert!(traced.iter().all(|&u| u >= STAGE));
        let film = ready.expect("the frame seals").film.to_film();
        assert_eq!(film.pixels[0].count, 4, "a noisy pixel takes every sample");
        assert_eq!(
            film.pixels[35].count, 2,
            "a quiet one stops after the first stage"
        );
        assert!(!st.decision_due(1));
    }

    /// A decision that comes back after its frame was reset, or after its job ended,
    /// changes nothing; the reset frame's stage is decided again once it is merged again.
    #[test]
    fn a_decision_that_comes_back_too_late_changes_nothing() {
        let mut st = fixture::state();
        st.add_job(job());
        let mut a = session(&mut st, 64, 64, 0);
        trace_all(&mut st, &mut a);
        let d = st.take_decisions().pop().unwrap();
        st.jobs.get_mut(&1).unwrap().reset_frame(0);
        assert!(st.decided(d.run(), 6).is_none());
        let f = &st.jobs[&1].frames[0];
        assert_eq!((f.stage, f.deciding, f.merged), (0, false, 0));
        st.dispatch(6);
        let (traced, _) = trace_all(&mut st, &mut a);
        assert_eq!(traced.len() as u64, STAGE, "stage 0 traced again");
        let d = st.take_decisions().pop().expect("due again");
        st.finish_job(1, crate::job::JobState::Cancelled, None, 7);
        assert!(st.decided(d.run(), 8).is_none());
        assert!(st.decide_all(9).is_empty());
    }

    /// A frame restored with its stage complete and undecided (a checkpoint taken while it
    /// was deciding) is decided again, to the same pixels.
    #[test]
    fn a_restored_undecided_stage_is_decided_again() {
        let mut st = fixture::state();
        st.add_job(job());
        let mut a = session(&mut st, 64, 64, 0);
        trace_all(&mut st, &mut a);
        let first = st.take_decisions().pop().unwrap().run();
        let mut restored = st.jobs[&1].clone();
        restored.due.clear();
        restored.frames[0].deciding = false;
        let mut again = fixture::state();
        again.add_job(restored);
        assert!(again.decision_due(1));
        let second = again.take_decisions().pop().unwrap().run();
        assert_eq!(first.active, second.active);
    }
}
