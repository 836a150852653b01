//! Checkpoints: what changed in the state since the last one is copied out under the lock
//! (the films of frames being merged, bitsets, job rows, quarantines decided) and written
//! to the store in one transaction off the async threads; [`committed`] then lets the
//! state act on what is now durable. Old finished jobs are forgotten here too.
//!
//! Checkpoints must reach the store in the order they were taken (a later one may hold a
//! frame reset that an earlier one predates), so the service runs one at a time, from
//! [`take`] to [`committed`] or [`unwrite`].

use crate::state::State;
use crate::store::{FrameRow, JobRow, QuarantineRow, Snapshot};

/// Copies out every dirty job and frame and clears their dirty marks; forgets terminal
/// jobs beyond the `keep` most recent.
pub fn take(state: &mut State, keep: usize) -> Snapshot {
    let mut snap = Snapshot::default();
    let finished: Vec<u64> = state
        .jobs
        .values()
        .filter(|j| j.state.is_terminal())
        .map(|j| j.id())
        .collect();
    if finished.len() > keep {
        for id in &finished[..finished.len() - keep] {
            state.jobs.remove(id);
            snap.evicted.push(*id);
        }
    }
    snap.quarantines = state
        .quarantines_pending
        .iter()
        .map(|q| QuarantineRow::new(state.run_id, q))
        .collect();
    for job in state.jobs.values_mut() {
        if job.dirty {
            snap.jobs.push(JobRow {
                id: job.id(),
                state: job.state,
                error: job.error.clone(),
                reproducible: job.reproducible,
                completed: job.completed_frames.clone(),
                finished_unix: job.finished_unix,
            });
            job.dirty = false;
        }
        let terminal = job.state.is_terminal();
        for i in 0..job.frames.len() {
            // Units in question, written beside the film that holds them.
            let suspects = if terminal || !job.frames[i].dirty {
                Vec::new()
            } else {
                job.suspects(i)
            };
            let f = &mut job.frames[i];
            // A sealed frame whose film is with the writer: its row changes once the file is
            // on disk or the film comes back (until then the last checkpoint's row stands,
            // should the write never happen).
            let writing = f.sealed && !f.written && f.merge.is_none();
            if !f.dirty || (writing && !terminal) {
                continue;
            }
            f.dirty = false;
            snap.frames.push(FrameRow {
                job: job.spec.id,
                idx: i as u32,
                written: f.written,
                // A terminal job keeps no partial sums, and a frame with none merged (reset,
                // or just opened) needs no row.
                merge: if terminal || f.merged == 0 {
                    None
                } else {
                    f.merge.clone()
                },
                stage: f.stage,
                active: f.active.clone(),
                suspects,
            });
        }
    }
    snap
}

/// The snapshot is in the store: the quarantines it holds take effect (their log line, and
/// leasing resumes once none is pending).
pub fn committed(state: &mut State, snap: &Snapshot, now: u64) {
    for row in &snap.frames {
        if let Some(f) = state
            .jobs
            .get_mut(&row.job)
            .and_then(|j| j.frames.get_mut(row.idx as usize))
        {
            f.stored = row.merge.as_ref().map_or(0, |(_, bits)| bits.count());
        }
    }
    let n = snap.quarantines.len().min(state.quarantines_pending.len());
    for q in state.quarantines_pending.drain(..n) {
        let ev = &q.evidence;
        tracing::error!(
            worker = q.worker,
            name = %q.name,
            job = ev.job,
            unit = ev.unit,
            units_retraced = ev.units_retraced,
            frames_at_risk = ev.frames_at_risk.len(),
            "worker quarantined: its result disagrees with the one two others agree on"
        );
    }
    if n > 0 {
        state.dispatch(now);
    }
}

/// Marks everything dirty again after a failed write, so the next checkpoint retries it
/// (quarantines stay pending: nothing is leased until one is committed).
pub fn unwrite(state: &mut State, snap: &Snapshot) {
    for j in &snap.jobs {
        if let Some(job) = state.jobs.get_mut(&j.id) {
            job.dirty = true;
        }
    }
    for f in &snap.frames {
        if let Some(job) = state.jobs.get_mut(&f.job) {
            job.frames[f.idx as usize].dirty = true;
        }
    }
}

/// A job row as it is now (for the state changes written at once: cancel).
pub fn job_row(state: &State, id: u64) -> Option<JobRow> {
    state.jobs.get(&id).map(|j| JobRow {
        id,
        state: j.state,
        error: j.error.clone(),
        reproducible: j.reproducible,
        completed: j.completed_frames.clone(),
        finished_unix: j.finished_unix,
    })
}
