//! A job: its frames, its units (tile x sample range x frame) and what has been merged.
//!
//! Everything here is plain data that serialises (the films are exact integers), so a
//! coordinator's state can be saved and restored without losing a unit.

use rackfocus_core::film::{Aovs, Film};
use rackfocus_core::output::Metadata;
use rackfocus_core::render::tiles;
use rackfocus_core::scene::format::Tonemap;
use rackfocus_core::{Region, Scene};
use rackfocus_proto::v1;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Command-line values that replace the scene file's (the wire's `Overrides`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JobOverrides {
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub spp: Option<u32>,
    pub seed: Option<u64>,
    pub frames: Option<u32>,
    pub focus_pull: Option<(f64, f64, rackfocus_core::animation::Interp)>,
}

impl JobOverrides {
    pub fn from_wire(o: Option<&v1::Overrides>) -> Self {
        o.map(|o| JobOverrides {
            width: o.width,
            height: o.height,
            spp: o.spp,
            seed: o.seed,
            frames: o.frames,
            focus_pull: rackfocus_proto::focus_pull(o),
        })
        .unwrap_or_default()
    }
    pub fn to_wire(self) -> v1::Overrides {
        v1::Overrides {
            width: self.width,
            height: self.height,
            spp: self.spp,
            seed: self.seed,
            frames: self.frames,
            focus_from: self.focus_pull.map(|p| p.0),
            focus_to: self.focus_pull.map(|p| p.1),
            ease: self
                .focus_pull
                .map(|p| ease_name(p.2).to_string())
                .unwrap_or_default(),
        }
    }
    pub fn to_core(self) -> rackfocus_core::Overrides {
        rackfocus_core::Overrides {
            width: self.width,
            height: self.height,
            spp: self.spp,
            seed: self.seed,
            frames: self.frames,
            focus_pull: self.focus_pull,
        }
    }
}

fn ease_name(i: rackfocus_core::animation::Interp) -> &'static str {
    use rackfocus_core::animation::Interp;
    match i {
        Interp::Step => "step",
        Interp::Linear => "linear",
        Interp::Smooth => "smooth",
        Interp::Monotone => "monotone",
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum JobState {
    Queued,
    Running,
    Done,
    Failed,
    Cancelled,
}

impl JobState {
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            JobState::Done | JobState::Failed | JobState::Cancelled
        )
    }
    pub fn to_wire(self) -> v1::JobState {
        match self {
            JobState::Queued => v1::JobState::Queued,
            JobState::Running => v1::JobState::Running,
            JobState::Done => v1::JobState::Done,
            JobState::Failed => v1::JobState::Failed,
            JobState::Cancelled => v1::JobState::Cancelled,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum UnitState {
    /// In the job's queue (or about to be put back in it).
    Pending,
    /// Given to at least one worker (`Unit::holders`) and not yet done.
    Leased,
    /// Merged. The digest of the accepted sums tells a faithful duplicate from a
    /// determinism violation.
    Done { digest: [u8; 16] },
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Unit {
    /// Index into `Job::frames`.
    pub frame: u32,
    pub region: Region,
    pub state: UnitState,
    /// Attempts given out so far; the next one is `attempts + 1`.
    pub attempts: u32,
    /// Workers holding a lease on it now. Guards the return to `Pending`: a unit goes back
    /// to the queue only when nobody is still tracing it.
    pub holders: u32,
    /// Failures reported by workers, and leases lost to dead workers.
    pub failures: u32,
    pub losses: u32,
    pub last_error: Option<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Frame {
    /// The animation frame number (from 1).
    pub number: u32,
    /// The merged sums, allocated when the first result arrives and released once the frame
    /// is written: memory follows the frames in flight, not the sample count.
    pub film: Option<Film>,
    /// Units not yet merged.
    pub remaining: u32,
    pub written: bool,
    pub meta: Metadata,
}

/// How a frame's preview is made.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct Preview {
    pub exposure: f32,
    pub tonemap: Tonemap,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Job {
    pub id: u64,
    pub scene_hash: String,
    pub scene_name: String,
    pub overrides: JobOverrides,
    /// The film rectangle (the crop window, or the whole frame).
    pub rect: (u32, u32, u32, u32),
    pub aovs: Aovs,
    pub frames: Vec<Frame>,
    pub units: Vec<Unit>,
    /// Unit indices waiting for a worker. Units lost by a worker go to the front. Entries
    /// of units no longer `Pending` are skipped when popped.
    pub queue: VecDeque<u32>,
    pub state: JobState,
    pub error: Option<String>,
    pub units_done: u64,
    pub samples_done: u64,
    pub samples_total: u64,
    /// Milliseconds on the coordinator's clock when the first unit was given out.
    pub started_ms: Option<u64>,
    pub finished_ms: Option<u64>,
    /// Frames written, in the order they completed.
    pub completed_frames: Vec<u32>,
    /// False once a worker of another build has worked on it.
    pub reproducible: bool,
    pub preview: Option<Preview>,
}

/// What a submit asks for, checked.
#[derive(Clone, Debug)]
pub struct Plan {
    pub frames: Vec<u32>,
    pub tile: u32,
    pub samples_per_unit: u32,
    pub preview: Option<Preview>,
}

impl Job {
    /// Splits the frames into units: sample ranges outermost within a frame, so the
    /// frame fills in progressively, and frames in order, so they complete one by one.
    pub fn plan(
        id: u64,
        scene_hash: String,
        scene_name: String,
        overrides: JobOverrides,
        scene: &Scene,
        plan: &Plan,
    ) -> Job {
        let set = &scene.settings;
        let rect = set.crop.unwrap_or((0, 0, set.width, set.height));
        let spp = set.spp as u64;
        let spu = plan.samples_per_unit.max(1) as u64;
        let mut units = Vec::new();
        let mut frames = Vec::new();
        for (fi, &number) in plan.frames.iter().enumerate() {
            let before = units.len();
            let mut s0 = 0;
            while s0 < spp {
                let s1 = (s0 + spu).min(spp);
                for mut r in tiles(rect.2, rect.3, plan.tile, s0, s1) {
                    r.x0 += rect.0;
                    r.y0 += rect.1;
                    units.push(Unit {
                        frame: fi as u32,
                        region: r,
                        state: UnitState::Pending,
                        attempts: 0,
                        holders: 0,
                        failures: 0,
                        losses: 0,
                        last_error: None,
                    });
                }
                s0 = s1;
            }
            frames.push(Frame {
                number,
                film: None,
                remaining: (units.len() - before) as u32,
                written: false,
                meta: rackfocus_core::output::render_metadata(&scene_name, scene, number),
            });
        }
        let samples_total = rect.2 as u64 * rect.3 as u64 * spp * plan.frames.len() as u64;
        Job {
            id,
            scene_hash,
            scene_name,
            overrides,
            rect,
            aovs: set.aovs,
            queue: (0..units.len() as u32).collect(),
            frames,
            units,
            state: JobState::Queued,
            error: None,
            units_done: 0,
            samples_done: 0,
            samples_total,
            started_ms: None,
            finished_ms: None,
            completed_frames: Vec::new(),
            reproducible: true,
            preview: plan.preview,
        }
    }

    /// Ends the job; queued units are forgotten and the films released.
    pub fn finish(&mut self, state: JobState, error: Option<String>, now_ms: u64) {
        if self.state.is_terminal() {
            return;
        }
        self.state = state;
        self.error = error;
        self.queue.clear();
        self.finished_ms = Some(now_ms);
        for f in &mut self.frames {
            f.film = None;
        }
    }

    pub fn progress(&self, now_ms: u64, workers: u32) -> v1::JobProgress {
        let end = self.finished_ms.unwrap_or(now_ms);
        let secs = self
            .started_ms
            .map(|s| end.saturating_sub(s) as f64 / 1000.0)
            .unwrap_or(0.0);
        let rate = if secs > 0.0 {
            self.samples_done as f64 / secs
        } else {
            0.0
        };
        let eta = if rate > 0.0 && !self.state.is_terminal() {
            (self.samples_total - self.samples_done) as f64 / rate
        } else {
            0.0
        };
        v1::JobProgress {
            job_id: self.id,
            state: self.state.to_wire() as i32,
            units_done: self.units_done,
            units_total: self.units.len() as u64,
            samples_done: self.samples_done,
            samples_total: self.samples_total,
            samples_per_second: rate,
            eta_seconds: eta,
            workers,
            frames_done: self.completed_frames.len() as u32,
            frames_total: self.frames.len() as u32,
            completed_frames: self.completed_frames.clone(),
            error: self.error.clone().unwrap_or_default(),
            reproducible: self.reproducible,
        }
    }

    /// A unit as the wire describes it.
    pub fn work_unit(&self, index: u32) -> v1::WorkUnit {
        let u = &self.units[index as usize];
        let r = u.region;
        v1::WorkUnit {
            job_id: self.id,
            unit_id: index as u64,
            attempt: u.attempts,
            frame: self.frames[u.frame as usize].number,
            tile: Some(v1::Rect {
                x0: r.x0,
                y0: r.y0,
                width: r.width,
                height: r.height,
            }),
            s0: r.s0,
            s1: r.s1,
            scene_hash: self.scene_hash.clone(),
            overrides: Some(self.overrides.to_wire()),
        }
    }
}
