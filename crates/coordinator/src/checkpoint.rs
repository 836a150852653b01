//! Checkpoints: what changed in the state since the last one is copied out under the lock
//! (the films of frames being merged, bitsets, job rows) and written to the store in one
//! transaction off the async threads. Old finished jobs are forgotten here too.

use crate::state::State;
use crate::store::{FrameRow, JobRow, Snapshot};

/// Copies out every dirty job and frame and clears their dirty marks; forgets terminal
/// jobs beyond the `keep` most recent.
pub fn take(state: &mut State, keep: usize) -> Snapshot {
    let mut snap = Snapshot::default();
    state.merged_in_checkpoint += std::mem::take(&mut state.merged_since_checkpoint);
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
        for (i, f) in job.frames.iter_mut().enumerate() {
            // A sealed frame is being written: its row changes once it is (until then the
            // last checkpoint's partial sums stand, should the write never happen).
            if !f.dirty || (f.sealed && !f.written && !terminal) {
                continue;
            }
            f.dirty = false;
            snap.frames.push(FrameRow {
                job: job.spec.id,
                idx: i as u32,
                written: f.written,
                // A terminal job keeps no partial sums.
                merge: if terminal { None } else { f.merge.clone() },
                stage: f.stage,
                active: f.active.clone(),
            });
        }
    }
    snap
}

/// Marks everything dirty again after a failed write, so the next checkpoint retries it.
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
