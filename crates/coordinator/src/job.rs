//! A job: its frames, how they split into units (tile x sample range x frame), and what has
//! been merged.
//!
//! Units are never listed up front. A unit's id is its place in the job's order (frames in
//! order; within a frame, sample ranges outermost so the frame fills in progressively, then
//! tiles row by row), and [`Layout::unit`] turns an id back into its region by arithmetic.
//! The job keeps a cursor (the next id never given out), a queue of ids to give out again,
//! and a record only for units that were given out and are not settled. So a job's memory
//! is O(frames + units in flight), however many samples it asks for; only the frames being
//! merged hold a film and a bitset of their merged units.

use crate::sums::Sums;
use rackfocus_core::film::{Aovs, PixelSums};
use rackfocus_core::output::Metadata;
use rackfocus_core::scene::Tonemap;
use rackfocus_core::{Region, Scene};
use rackfocus_proto::v1;
use rackfocus_scene::Overrides;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, VecDeque};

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
    /// The state's name in lower case, as the live view shows it.
    pub fn name(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Done => "done",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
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

/// How a frame's preview is made.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct Preview {
    pub exposure: f32,
    pub tonemap: Tonemap,
}

/// What a submit asks for, checked.
#[derive(Clone, Debug)]
pub struct Plan {
    pub frames: Vec<u32>,
    pub tile: u32,
    pub samples_per_unit: u32,
    pub preview: Option<Preview>,
    pub compression: rackfocus_core::output::ExrCompression,
}

/// How a frame splits into units: pure arithmetic, no list.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Layout {
    /// The film rectangle (the crop window, or the whole frame): x0, y0, width, height.
    pub rect: (u32, u32, u32, u32),
    pub tile: u32,
    pub spp: u64,
    pub samples_per_unit: u64,
    /// Adaptive sampling's first stage (0: every pixel takes `spp`): the sample ranges are
    /// cut at each doubling from it, where pixels may stop (`rackfocus_core::adaptive`).
    #[serde(default)]
    pub min_spp: u64,
}

impl Layout {
    /// The sample counts where stages end, after 0 (`[spp]` without adaptive sampling):
    /// core's schedule, the one `render` follows.
    fn bounds(&self) -> impl Iterator<Item = u64> {
        rackfocus_core::adaptive::stage_ends(self.min_spp, self.spp)
    }
    /// Stages of a frame (1 without adaptive sampling).
    pub fn stages(&self) -> u32 {
        self.bounds().count() as u32
    }
    /// The sample ranges of each stage, cut into `samples_per_unit`.
    fn stage_ranges(&self) -> impl Iterator<Item = (u64, u64, u64)> + '_ {
        let mut lo = 0;
        self.bounds().map(move |b| {
            let n = (b - lo).div_ceil(self.samples_per_unit);
            let s = (lo, b, n);
            lo = b;
            s
        })
    }
    /// Unit indices of stage `k` within a frame.
    pub fn stage_units(&self, k: u32) -> std::ops::Range<u64> {
        let mut first = 0;
        for (i, (_, _, n)) in self.stage_ranges().enumerate() {
            if i as u32 == k {
                return first * self.tiles()..(first + n) * self.tiles();
            }
            first += n;
        }
        let end = first * self.tiles();
        end..end
    }
    /// The stage of the unit at `index` within its frame.
    pub fn stage_of(&self, index: u64) -> u32 {
        let mut range = index / self.tiles();
        for (i, (_, _, n)) in self.stage_ranges().enumerate() {
            if range < n {
                return i as u32;
            }
            range -= n;
        }
        self.stages()
    }
    /// Samples `s0..s1` of the `range`-th sample range of a frame.
    fn range(&self, mut range: u64) -> (u64, u64) {
        for (lo, hi, n) in self.stage_ranges() {
            if range < n {
                let s0 = lo + range * self.samples_per_unit;
                return (s0, (s0 + self.samples_per_unit).min(hi));
            }
            range -= n;
        }
        (self.spp, self.spp)
    }
    pub fn tiles_x(&self) -> u64 {
        (self.rect.2 as u64).div_ceil(self.tile as u64)
    }
    pub fn tiles(&self) -> u64 {
        self.tiles_x() * (self.rect.3 as u64).div_ceil(self.tile as u64)
    }
    pub fn ranges(&self) -> u64 {
        self.stage_ranges().map(|r| r.2).sum()
    }
    pub fn units_per_frame(&self) -> u64 {
        self.tiles() * self.ranges()
    }
    /// The region of the unit at `index` within its frame: sample ranges outermost, then
    /// tiles row by row (the order `render::tiles` lists them in).
    pub fn unit(&self, index: u64) -> Region {
        let tiles = self.tiles();
        let (range, t) = (index / tiles, index % tiles);
        let (ty, tx) = (t / self.tiles_x(), t % self.tiles_x());
        let (x, y) = (tx as u32 * self.tile, ty as u32 * self.tile);
        let (s0, s1) = self.range(range);
        Region {
            x0: self.rect.0 + x,
            y0: self.rect.1 + y,
            width: self.tile.min(self.rect.2 - x),
            height: self.tile.min(self.rect.3 - y),
            s0,
            s1,
        }
    }
    pub fn pixels(&self) -> u64 {
        self.rect.2 as u64 * self.rect.3 as u64
    }
}

/// Bytes a frame being merged takes: its film and its bitset of merged units.
pub fn frame_bytes(layout: &Layout, aovs: Aovs) -> u64 {
    let per_pixel = std::mem::size_of::<PixelSums>() as u64 + 16 * aovs.channels() as u64;
    layout.pixels() * per_pixel + layout.units_per_frame().div_ceil(8)
}

/// What a job is, fixed at submit: everything needed to rebuild it after a restart.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JobSpec {
    pub id: u64,
    pub scene_hash: String,
    pub scene_name: String,
    pub overrides: Overrides,
    pub layout: Layout,
    pub aovs: Aovs,
    /// Animation frame numbers (from 1), in the order they are traced.
    pub frames: Vec<u32>,
    pub metas: Vec<Metadata>,
    pub preview: Option<Preview>,
    /// Adaptive sampling's threshold (0: off); the stages are in `layout`.
    #[serde(default)]
    pub noise_threshold: f64,
    /// The frames' EXR compression by its OpenEXR name ("": the default, zip).
    #[serde(default)]
    pub exr_compression: String,
}

impl JobSpec {
    pub fn new(
        id: u64,
        scene_hash: String,
        scene_name: String,
        overrides: Overrides,
        scene: &Scene,
        plan: &Plan,
    ) -> Self {
        let set = &scene.settings;
        let layout = Layout {
            rect: set.crop.unwrap_or((0, 0, set.width, set.height)),
            tile: plan.tile.max(1),
            spp: set.spp as u64,
            samples_per_unit: plan.samples_per_unit.max(1) as u64,
            min_spp: set.adaptive.map_or(0, |a| a.min_spp as u64),
        };
        let metas = plan
            .frames
            .iter()
            .map(|&n| rackfocus_core::output::render_metadata(&scene_name, scene, n))
            .collect();
        JobSpec {
            id,
            scene_hash,
            scene_name,
            overrides,
            layout,
            aovs: set.aovs,
            frames: plan.frames.clone(),
            metas,
            preview: plan.preview,
            noise_threshold: set.adaptive.map_or(0.0, |a| a.threshold),
            exr_compression: plan.compression.name().to_string(),
        }
    }

    /// The frames' EXR compression (an unknown name from a newer build's state: the default).
    pub fn compression(&self) -> rackfocus_core::output::ExrCompression {
        rackfocus_core::output::ExrCompression::from_name(&self.exr_compression).unwrap_or_default()
    }
    pub fn units_total(&self) -> u64 {
        self.layout.units_per_frame() * self.frames.len() as u64
    }
    pub fn samples_total(&self) -> u64 {
        self.layout.pixels() * self.layout.spp * self.frames.len() as u64
    }
}

/// A set of unit indices within a frame, one bit each.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Bits(pub Vec<u64>);

impl Bits {
    pub fn new(n: u64) -> Bits {
        Bits(vec![0; n.div_ceil(64) as usize])
    }
    /// Every one of `n` units set.
    pub fn full(n: u64) -> Bits {
        let mut b = Bits(vec![u64::MAX; n.div_ceil(64) as usize]);
        if let Some(last) = b.0.last_mut().filter(|_| !n.is_multiple_of(64)) {
            *last = (1 << (n % 64)) - 1;
        }
        b
    }
    pub fn get(&self, i: u64) -> bool {
        self.0[(i / 64) as usize] >> (i % 64) & 1 == 1
    }
    pub fn set(&mut self, i: u64) {
        self.0[(i / 64) as usize] |= 1 << (i % 64);
    }
    pub fn count(&self) -> u64 {
        self.0.iter().map(|w| w.count_ones() as u64).sum()
    }
    pub fn to_bytes(&self) -> Vec<u8> {
        self.0.iter().flat_map(|w| w.to_le_bytes()).collect()
    }
    pub fn from_bytes(b: &[u8], n: u64) -> Option<Bits> {
        let words = n.div_ceil(64) as usize;
        if b.len() != words * 8 {
            return None;
        }
        let bits = Bits(
            b.chunks_exact(8)
                .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect(),
        );
        // No bit past the last unit.
        let tail = n % 64;
        if tail != 0 && bits.0.last().is_some_and(|w| w >> tail != 0) {
            return None;
        }
        Some(bits)
    }
}

/// A frame's merge progress.
#[derive(Clone, Debug, Default)]
pub struct Frame {
    /// The merged sums and which units they hold: allocated when the frame's first unit
    /// is given out, released once the frame is written. Memory follows the frames in
    /// flight, not the sample count.
    pub merge: Option<(Sums, Bits)>,
    /// Units merged (the bits set).
    pub merged: u64,
    /// Units its row in the store holds, as of the last committed checkpoint (0: no row).
    /// A crash now traces the others again.
    pub stored: u64,
    /// Every unit is merged and the film went to be written: nothing more is merged.
    pub sealed: bool,
    pub written: bool,
    /// Changed since the last checkpoint.
    pub dirty: bool,
    /// Units of this frame whose check is not settled: the frame is not written while
    /// any is.
    pub checks: u32,
    /// Adaptive sampling: the stage whose units are given out (earlier ones are merged),
    /// and the pixels of the frame's rectangle that take it (`None` at stage 0: all).
    pub stage: u32,
    pub active: Option<rackfocus_core::adaptive::Mask>,
    /// Every unit of `stage` is merged and which pixels take the next is being decided,
    /// off the lock (`state::stages`).
    pub deciding: bool,
    /// Times the frame was reset: a decision taken before the last reset is void.
    pub resets: u32,
    /// For the live view: the session whose result was merged last into each tile (0:
    /// none yet), while the film is open. Not checkpointed.
    pub painters: Vec<u64>,
    /// The frame is complete but its file could not be written: why, since when, and how
    /// often it was tried. Its film stays (in `merge`, or with the writer while a retry
    /// runs) until the file is on disk.
    pub blocked: Option<Blocked>,
    /// While the frame is open: each merged unit's digest and the sessions that answer for
    /// it (one for an unchecked result, the agreeing ones for a checked one), so that a
    /// quarantine checks again only the units its session answered for. Not checkpointed:
    /// sessions end with the run (units restored from the store are answered for by none).
    pub backed: BTreeMap<u64, Backing>,
}

/// A merged unit's digest and the sessions whose results it is.
#[derive(Clone, Debug)]
pub struct Backing {
    pub digest: [u8; 16],
    pub by: Vec<u64>,
}

/// A complete frame whose file could not be written yet (a full or read-only output
/// folder, no descriptors left): it waits and is tried again, it never fails its job.
#[derive(Clone, Debug)]
pub struct Blocked {
    pub error: String,
    pub since_ms: u64,
    pub attempts: u32,
}

/// A unit that was given out and is not settled: how often, to whom it went wrong.
#[derive(Clone, Debug, Default)]
pub struct Open {
    /// The last attempt number given out in this coordinator run; the next one is
    /// `attempts + 1`, or more after a frame reset (see `Job::attempt_floor`).
    pub attempts: u32,
    /// Sessions holding a live lease on it now (more than one after a backup). Guards the
    /// return to the queue: a unit is queued again only when nobody is tracing it.
    pub holders: u32,
    /// Leases not yet answered, lapsed ones included (their results still count). Guards
    /// `done`: the digest is kept while a second result may still come.
    pub outstanding: u32,
    pub failures: u32,
    pub losses: u32,
    /// Backup leases given because every holder passed its deadline.
    pub backups: u32,
    /// In the retry queue.
    pub queued: bool,
    pub last_error: Option<String>,
    /// The digest of the merged result, once merged, while another lease is outstanding:
    /// a second result is compared with it (duplicate or determinism violation).
    pub done: Option<[u8; 16]>,
    /// The worker whose unchecked result was merged (`None` when two results agreed).
    pub merged_by: Option<u64>,
    /// The unit is being checked: the results so far, held until two agree.
    pub check: Option<Box<crate::state::Check>>,
}

#[derive(Clone, Debug)]
pub struct Job {
    pub spec: JobSpec,
    pub state: JobState,
    pub error: Option<String>,
    pub frames: Vec<Frame>,
    /// The next unit never given out; every unit below it was given out (or merged before
    /// a restart).
    pub cursor: u64,
    /// Units to give out again: lost by their worker, failed, or overdue (a backup).
    pub retry: VecDeque<u64>,
    pub open: HashMap<u64, Open>,
    pub units_done: u64,
    pub samples_done: u64,
    /// Milliseconds on the coordinator's clock when the first unit was given out.
    pub started_ms: Option<u64>,
    pub finished_ms: Option<u64>,
    /// Wall-clock seconds since the epoch when the job ended (for `--keep-finished`).
    pub finished_unix: Option<u64>,
    /// Frames written, in the order they completed.
    pub completed_frames: Vec<u32>,
    /// False once a worker of another build has worked on it.
    pub reproducible: bool,
    /// Recent lease-to-result times in ms, for the backup deadline.
    pub latencies: VecDeque<u64>,
    /// Changed since the last checkpoint (state, error, reproducibility).
    pub dirty: bool,
    /// The highest attempt number given out in this run, and the one every unit's attempts
    /// continue from after a frame was reset: a unit merged (its record forgotten) and then
    /// given out again must not reuse an attempt number its earlier worker already
    /// answered, or that worker's new result would pass for a resent old one.
    pub max_attempt: u32,
    pub attempt_floor: u32,
    /// Frames whose adaptive stage is complete and waits to be decided (`state::stages`).
    pub due: Vec<usize>,
}

/// How many lease-to-result times the backup deadline's median is taken over.
const LATENCY_WINDOW: usize = 64;

impl Job {
    pub fn new(spec: JobSpec) -> Job {
        let frames = vec![Frame::default(); spec.frames.len()];
        Job {
            spec,
            state: JobState::Queued,
            error: None,
            frames,
            cursor: 0,
            retry: VecDeque::new(),
            open: HashMap::new(),
            units_done: 0,
            samples_done: 0,
            started_ms: None,
            finished_ms: None,
            finished_unix: None,
            completed_frames: Vec::new(),
            reproducible: true,
            latencies: VecDeque::new(),
            dirty: true,
            max_attempt: 0,
            attempt_floor: 0,
            due: Vec::new(),
        }
    }

    pub fn id(&self) -> u64 {
        self.spec.id
    }

    /// The frame index and region of a unit id, if it is one of this job's.
    pub fn locate(&self, unit: u64) -> Option<(usize, Region)> {
        let upf = self.spec.layout.units_per_frame();
        let fi = usize::try_from(unit / upf).ok()?;
        (fi < self.frames.len()).then(|| (fi, self.spec.layout.unit(unit % upf)))
    }

    /// Whether the unit belongs to an adaptive stage of its frame not decided yet (it is
    /// given out only once the stage before it is merged and its pixels are chosen).
    pub fn stage_ahead(&self, unit: u64) -> bool {
        let l = &self.spec.layout;
        if l.min_spp == 0 {
            return false;
        }
        let upf = l.units_per_frame();
        let f = &self.frames[(unit / upf) as usize];
        l.stage_of(unit % upf) > f.stage
    }

    /// Whether the unit's sums are already in its frame (or the frame is written).
    pub fn is_merged(&self, unit: u64) -> bool {
        let upf = self.spec.layout.units_per_frame();
        let f = &self.frames[(unit / upf) as usize];
        f.written || f.sealed || f.merge.as_ref().is_some_and(|(_, b)| b.get(unit % upf))
    }

    /// Takes every merged unit out of a frame not yet sealed (a worker it held units of
    /// turned out wrong): the sums start again from zero and the cursor goes back to the
    /// frame's first unit, so each unit is traced again. Returns the units taken out.
    pub fn reset_frame(&mut self, fi: usize) -> u64 {
        let upf = self.spec.layout.units_per_frame();
        let f = &mut self.frames[fi];
        if f.sealed || f.written {
            return 0;
        }
        let Some((film, bits)) = f.merge.as_mut() else {
            return 0;
        };
        let mut samples = 0;
        for i in (0..upf).filter(|&i| bits.get(i)) {
            let r = self.spec.layout.unit(i);
            samples += r.width as u64 * r.height as u64 * (r.s1 - r.s0);
        }
        film.clear();
        *bits = Bits::new(upf);
        f.painters.iter_mut().for_each(|p| *p = 0);
        f.backed.clear();
        f.stage = 0;
        f.active = None;
        f.deciding = false;
        f.resets = f.resets.wrapping_add(1);
        let undone = std::mem::take(&mut f.merged);
        f.dirty = true;
        self.units_done = self.units_done.saturating_sub(undone);
        self.samples_done = self.samples_done.saturating_sub(samples);
        self.attempt_floor = self.max_attempt;
        let lo = fi as u64 * upf;
        self.cursor = self.cursor.min(lo);
        let frame = lo..lo + upf;
        // The cursor skips units with a record: those nobody is tracing now (answered and
        // kept for a late result, or waiting in a check) are queued instead.
        let mut queue = Vec::new();
        for (&u, o) in self.open.iter_mut().filter(|(u, _)| frame.contains(u)) {
            o.done = None;
            o.merged_by = None;
            if let Some(c) = o.check.as_mut() {
                c.merged = None;
            }
            if o.holders == 0 && !o.queued {
                o.queued = true;
                queue.push(u);
            }
        }
        queue.sort_unstable();
        self.retry.extend(queue);
        undone
    }

    /// Merged units of frame `fi` whose result is in question (a check open on them, with
    /// the digest merged): the store keeps them with the frame's row, so a restore checks
    /// them again rather than trusting them.
    pub fn suspects(&self, fi: usize) -> Vec<(u64, [u8; 16])> {
        let upf = self.spec.layout.units_per_frame();
        let f = &self.frames[fi];
        let Some((_, bits)) = f.merge.as_ref() else {
            return Vec::new();
        };
        if f.checks == 0 {
            return Vec::new();
        }
        let lo = fi as u64 * upf;
        let mut out: Vec<(u64, [u8; 16])> = self
            .open
            .iter()
            .filter(|(&u, _)| u >= lo && u < lo + upf && bits.get(u - lo))
            .filter_map(|(&u, o)| Some((u, o.check.as_ref()?.merged?)))
            .collect();
        out.sort_unstable();
        out
    }

    /// After a restore: the stored suspects of frame `fi` that its restored bitset holds
    /// are checked again, as if their sessions had just been caught.
    pub fn reopen_suspects(&mut self, fi: usize, suspects: &[(u64, [u8; 16])]) {
        let upf = self.spec.layout.units_per_frame();
        let lo = fi as u64 * upf;
        for &(u, d) in suspects {
            if u < lo || u >= lo + upf || self.open.contains_key(&u) {
                continue;
            }
            let f = &mut self.frames[fi];
            if !f.merge.as_ref().is_some_and(|(_, b)| b.get(u - lo)) {
                continue;
            }
            f.checks += 1;
            self.open.insert(
                u,
                Open {
                    queued: true,
                    done: Some(d),
                    check: Some(Box::new(crate::state::Check {
                        merged: Some(d),
                        ..Default::default()
                    })),
                    ..Default::default()
                },
            );
            self.retry.push_back(u);
        }
    }

    /// Allocates a frame's film and bitset if it has none; returns the bytes allocated.
    pub fn open_frame(&mut self, fi: usize) -> u64 {
        let f = &mut self.frames[fi];
        if f.merge.is_some() || f.written || f.sealed {
            return 0;
        }
        f.merge = Some((
            Sums::new(&self.spec.layout, self.spec.aovs),
            Bits::new(self.spec.layout.units_per_frame()),
        ));
        frame_bytes(&self.spec.layout, self.spec.aovs)
    }

    /// Ends the job; queued units are forgotten and the films released. Returns the bytes
    /// released.
    pub fn finish(&mut self, state: JobState, error: Option<String>, now_ms: u64) -> u64 {
        if self.state.is_terminal() {
            return 0;
        }
        self.state = state;
        self.error = error;
        self.retry.clear();
        self.open.clear();
        self.due.clear();
        self.latencies.clear();
        self.finished_ms = Some(now_ms);
        self.finished_unix = Some(unix_now());
        self.dirty = true;
        let mut freed = 0;
        for f in &mut self.frames {
            f.painters = Vec::new();
            f.blocked = None;
            f.backed.clear();
            if f.merge.take().is_some() {
                freed += frame_bytes(&self.spec.layout, self.spec.aovs);
            }
            f.dirty = true;
        }
        freed
    }

    pub fn record_latency(&mut self, ms: u64) {
        if self.latencies.len() == LATENCY_WINDOW {
            self.latencies.pop_front();
        }
        self.latencies.push_back(ms);
    }

    /// The median lease-to-result time, once a few results are in.
    pub fn median_latency(&self) -> Option<u64> {
        if self.latencies.len() < 5 {
            return None;
        }
        let mut v: Vec<u64> = self.latencies.iter().copied().collect();
        v.sort_unstable();
        Some(v[v.len() / 2])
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
        let total = self.spec.samples_total();
        let eta = if rate > 0.0 && !self.state.is_terminal() {
            total.saturating_sub(self.samples_done) as f64 / rate
        } else {
            0.0
        };
        v1::JobProgress {
            job_id: self.id(),
            state: self.state.to_wire() as i32,
            units_done: self.units_done,
            units_total: self.spec.units_total(),
            samples_done: self.samples_done,
            samples_total: total,
            samples_per_second: rate,
            eta_seconds: eta,
            workers,
            frames_done: self.completed_frames.len() as u32,
            frames_total: self.frames.len() as u32,
            completed_frames: self.completed_frames.clone(),
            error: self.error.clone().unwrap_or_default(),
            reproducible: self.reproducible,
            output_blocked: self.blocked().is_some(),
            output_error: self
                .blocked()
                .map(|(n, b)| format!("frame {n}: {}", b.error))
                .unwrap_or_default(),
        }
    }

    /// The first frame waiting for its file to be written, by number, and why.
    pub fn blocked(&self) -> Option<(u32, &Blocked)> {
        self.frames
            .iter()
            .zip(&self.spec.frames)
            .find_map(|(f, &n)| f.blocked.as_ref().map(|b| (n, b)))
    }

    /// The pixels a unit traces, as the wire carries them: `None` for all of them.
    pub fn unit_mask(&self, fi: usize, r: &Region) -> Option<Vec<u8>> {
        let m = self.frames[fi].active.as_ref()?;
        if r.s0 < self.spec.layout.min_spp {
            return None;
        }
        let (x, y, _, _) = self.spec.layout.rect;
        Some(m.to_tile_bytes(r.x0 - x, r.y0 - y, r.width, r.height))
    }

    /// A unit as the wire describes it.
    pub fn work_unit(&self, unit: u64, attempt: u32, run_id: u64) -> v1::WorkUnit {
        let (fi, r) = self.locate(unit).expect("a unit of this job");
        v1::WorkUnit {
            job_id: self.id(),
            unit_id: unit,
            attempt,
            frame: self.spec.frames[fi],
            tile: Some(v1::Rect {
                x0: r.x0,
                y0: r.y0,
                width: r.width,
                height: r.height,
            }),
            s0: r.s0,
            s1: r.s1,
            scene_hash: self.spec.scene_hash.clone(),
            overrides: Some(rackfocus_bundle::overrides_to_wire(&self.spec.overrides)),
            run_id,
            pixel_mask: self.unit_mask(fi, &r).unwrap_or_default(),
        }
    }
}

pub fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_lists_units_in_the_order_render_tiles_does() {
        let l = Layout {
            rect: (3, 2, 70, 45),
            tile: 32,
            spp: 10,
            samples_per_unit: 4,
            min_spp: 0,
        };
        let mut want = Vec::new();
        for s0 in [0u64, 4, 8] {
            for mut r in rackfocus_core::render::tiles(70, 45, 32, s0, (s0 + 4).min(10)) {
                r.x0 += 3;
                r.y0 += 2;
                want.push(r);
            }
        }
        let got: Vec<Region> = (0..l.units_per_frame()).map(|i| l.unit(i)).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn adaptive_layouts_cut_ranges_at_each_stage() {
        let l = Layout {
            rect: (0, 0, 40, 20),
            tile: 16,
            spp: 100,
            samples_per_unit: 7,
            min_spp: 16,
        };
        // Stages 0..16, 16..32, 32..64, 64..100: ranges of at most 7 inside each.
        assert_eq!(l.stages(), 4);
        let want: Vec<(u64, u64)> = [(0, 16), (16, 32), (32, 64), (64, 100)]
            .iter()
            .flat_map(|&(a, b)| (a..b).step_by(7).map(move |s| (s, (s + 7).min(b))))
            .collect();
        assert_eq!(l.ranges(), want.len() as u64);
        let tiles = l.tiles();
        for (k, &(s0, s1)) in want.iter().enumerate() {
            for t in 0..tiles {
                let i = k as u64 * tiles + t;
                let r = l.unit(i);
                assert_eq!((r.s0, r.s1), (s0, s1), "unit {i}");
                let st = l.stage_of(i);
                assert!(l.stage_units(st).contains(&i));
            }
        }
        assert_eq!(l.stage_units(0), 0..3 * tiles);
        assert_eq!(l.stage_units(3).end, l.units_per_frame());
        let uniform = Layout { min_spp: 0, ..l };
        assert_eq!((uniform.stages(), uniform.ranges()), (1, 15));
    }

    /// Jobs stored by earlier builds keep their overrides: the record JobOverrides wrote
    /// (before adaptive sampling and the spectral mode had fields) reads as the same
    /// values, and every field survives the wire both ways.
    #[test]
    fn stored_and_wire_overrides_read_back_the_same() {
        use rackfocus_core::track::Interp;
        let old = r#"{"width":64,"height":null,"spp":4,"seed":9,"frames":null,"focus_pull":[1.5,6.0,"monotone"]}"#;
        let o: Overrides = serde_json::from_str(old).unwrap();
        let want = Overrides {
            width: Some(64),
            spp: Some(4),
            seed: Some(9),
            focus_pull: Some((1.5, 6.0, Interp::Monotone)),
            ..Overrides::default()
        };
        assert_eq!(o, want);
        let full = Overrides {
            height: Some(7),
            frames: Some(3),
            noise_threshold: Some(0.02),
            min_spp: Some(8),
            spectral: Some(true),
            ..want
        };
        let text = serde_json::to_string(&full).unwrap();
        assert_eq!(serde_json::from_str::<Overrides>(&text).unwrap(), full);
        for ov in [Overrides::default(), want, full] {
            let wire = rackfocus_bundle::overrides_to_wire(&ov);
            assert_eq!(rackfocus_bundle::overrides_from_wire(&wire), ov);
        }
    }

    /// A farm's stages are `render`'s: the units of each stage cover exactly the samples
    /// between two of core's decision points, for every minimum including 0 (off).
    #[test]
    fn a_layouts_stages_are_cores_schedule() {
        for spp in 1..=70 {
            for min_spp in 0..=80 {
                let l = Layout {
                    rect: (0, 0, 3, 2),
                    tile: 2,
                    spp,
                    samples_per_unit: 3,
                    min_spp,
                };
                let core = rackfocus_core::adaptive::stages(min_spp, spp);
                assert_eq!(l.stages() as usize, core.len() - 1, "{min_spp}, {spp}");
                for k in 0..l.stages() {
                    let units = l.stage_units(k);
                    let lo = units.clone().map(|u| l.unit(u).s0).min().unwrap();
                    let hi = units.map(|u| l.unit(u).s1).max().unwrap();
                    let want = (core[k as usize], core[k as usize + 1]);
                    assert_eq!((lo, hi), want, "stage {k} of {min_spp}, {spp}");
                }
            }
        }
    }

    #[test]
    fn bits_round_trip_and_reject_stray_bits() {
        let mut b = Bits::new(70);
        b.set(0);
        b.set(69);
        assert_eq!(b.count(), 2);
        let bytes = b.to_bytes();
        assert_eq!(Bits::from_bytes(&bytes, 70), Some(b));
        let mut bad = bytes.clone();
        bad[15] |= 0x80;
        assert_eq!(Bits::from_bytes(&bad, 70), None);
        assert_eq!(Bits::from_bytes(&bytes[..8], 70), None);
        for n in [1, 63, 64, 65, 128, 130] {
            let full = Bits::full(n);
            assert_eq!(full.count(), n, "{n}");
            assert!((0..n).all(|i| full.get(i)), "{n}");
            assert_eq!(Bits::from_bytes(&full.to_bytes(), n), Some(full), "{n}");
        }
    }
}
