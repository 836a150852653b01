//! What the live view shows, read from the state under its lock and shaped here: the farm
//! as JSON, a frame's merged sums so far as an 8-bit image, and who traced each tile.

use crate::job::Job;
use crate::state::State;
use rackfocus_core::scene::Tonemap;
use serde_json::{json, Value};

/// Jobs the view lists: the most recent.
const JOBS_SHOWN: usize = 20;

/// The frame of a job the view shows: the first one being merged, else the last written.
pub fn current_frame(job: &Job) -> Option<u32> {
    let merging = job
        .frames
        .iter()
        .position(|f| f.merge.is_some() && !f.sealed)
        .map(|fi| job.spec.frames[fi]);
    merging.or_else(|| job.completed_frames.last().copied())
}

fn job_json(st: &State, job: &Job, now: u64) -> Value {
    let p = job.progress(now, st.workers_on(job.id()));
    let (x, y, w, h) = job.spec.layout.rect;
    json!({
        "id": job.id(),
        "scene": job.spec.scene_name,
        "state": job.state.name(),
        "units_done": p.units_done,
        "units_total": p.units_total,
        "samples_done": p.samples_done,
        "samples_total": p.samples_total,
        "samples_per_second": p.samples_per_second,
        "eta_seconds": p.eta_seconds,
        "frames_done": p.frames_done,
        "frames_total": p.frames_total,
        "workers": p.workers,
        "frame": current_frame(job),
        "rect": [x, y, w, h],
        "tile": job.spec.layout.tile,
        "error": p.error,
    })
}

/// The farm as the view's JSON: `version` changes whenever a result is merged or a job
/// or worker comes or goes, so a client can tell when to fetch pictures again.
pub fn farm_json(st: &State, now: u64, build_id: &str) -> Value {
    let jobs: Vec<Value> = st
        .jobs
        .values()
        .rev()
        .take(JOBS_SHOWN)
        .map(|j| job_json(st, j, now))
        .collect();
    let workers: Vec<Value> = st
        .workers
        .iter()
        .filter(|(_, w)| w.lapsed_ms.is_none() || w.quarantined.is_some())
        .map(|(&id, w)| {
            json!({
                "id": id,
                "name": w.name,
                "threads": w.threads,
                "units_in_flight": w.leases.values().filter(|l| l.live).count(),
                "samples": w.stats.samples,
                "units_done": w.stats.units_done,
                "quarantined": w.quarantined.is_some(),
                "live": w.lapsed_ms.is_none(),
            })
        })
        .collect();
    let c = st.counters;
    json!({
        "build_id": build_id,
        "run_id": st.run_id,
        "version": [c.accepted, st.jobs.len(), st.workers.len(), c.leases_expired],
        "units_merged": c.accepted,
        "units_in_flight": st.units_in_flight(),
        "determinism_violations": c.violations,
        "jobs": jobs,
        "workers": workers,
    })
}

/// A frame being merged: its rectangle's size, the mean of the samples so far per pixel
/// (0 where none yet), and how to turn it into a picture.
pub struct Partial {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<f32>,
    pub exposure: f32,
    pub tonemap: Tonemap,
}

/// Pixels whose means are read under one holding of the state's lock: a 4K frame is read
/// in a few hundred short holdings, never one long one, so merges and `Status` go on.
pub const BAND_PIXELS: usize = 1 << 15;

/// The frame's film, if it is being merged.
fn film_of(st: &State, job: u64, frame: u32) -> Option<(&crate::sums::Sums, &crate::job::Job)> {
    let job = st.jobs.get(&job)?;
    let fi = job.spec.frames.iter().position(|&n| n == frame)?;
    job.frames[fi].merge.as_ref().map(|(f, _)| (f, job))
}

/// The frame's picture settings and size, with no pixel read yet.
pub fn partial_shape(st: &State, job: u64, frame: u32) -> Option<Partial> {
    let (film, job) = film_of(st, job, frame)?;
    let preview = job.spec.preview.unwrap_or(crate::job::Preview {
        exposure: 0.0,
        tonemap: Tonemap::Clamp,
    });
    Some(Partial {
        width: film.width(),
        height: film.height(),
        rgb: Vec::with_capacity(film.width() as usize * film.height() as usize * 3),
        exposure: preview.exposure,
        tonemap: preview.tonemap,
    })
}

/// Appends the means of pixels `start..start + BAND_PIXELS` to `p`; false once the frame
/// is no longer being merged (or changed size).
pub fn partial_band(st: &State, job: u64, frame: u32, start: usize, p: &mut Partial) -> bool {
    let Some((film, _)) = film_of(st, job, frame) else {
        return false;
    };
    let (w, h) = (film.width(), film.height());
    if (w, h) != (p.width, p.height) {
        return false;
    }
    let end = (start + BAND_PIXELS).min(w as usize * h as usize);
    let aovs = film.aovs();
    p.rgb.extend((start.min(end)..end).flat_map(|i| {
        let (x, y) = ((i % w as usize) as u32, (i / w as usize) as u32);
        aovs.rgb(film.pixel(x, y))
    }));
    true
}

/// Who traced each tile of a frame being merged (session ids, 0: nobody yet), with the
/// grid: `None` when the frame is not being merged.
pub fn tiles_json(st: &State, job: u64, frame: u32) -> Option<Value> {
    let job = st.jobs.get(&job)?;
    let fi = job.spec.frames.iter().position(|&n| n == frame)?;
    let f = &job.frames[fi];
    f.merge.as_ref()?;
    let l = job.spec.layout;
    let tiles = l.tiles() as usize;
    let painters: Vec<u64> = if f.painters.len() == tiles {
        f.painters.clone()
    } else {
        vec![0; tiles]
    };
    Some(json!({
        "frame": frame,
        "rect": [l.rect.0, l.rect.1, l.rect.2, l.rect.3],
        "tile": l.tile,
        "tiles_x": l.tiles_x(),
        "tiles_y": l.tiles() / l.tiles_x().max(1),
        "painters": painters,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::job::{Job, JobSpec, Layout};
    use rackfocus_core::film::Aovs;

    /// A picture read band by band is the whole film's, pixel for pixel.
    #[test]
    fn a_picture_read_in_bands_is_the_films() {
        let layout = Layout {
            rect: (3, 2, 301, 227),
            tile: 64,
            spp: 4,
            samples_per_unit: 4,
            min_spp: 0,
        };
        let spec = JobSpec {
            id: 1,
            scene_hash: "0".repeat(64),
            scene_name: "s".into(),
            overrides: Default::default(),
            layout,
            aovs: Aovs::default(),
            frames: vec![1],
            metas: vec![Vec::new()],
            preview: None,
            noise_threshold: 0.0,
            exr_compression: String::new(),
        };
        let mut job = Job::new(spec);
        job.open_frame(0);
        let (sums, _) = job.frames[0].merge.as_mut().unwrap();
        let mut film = sums.to_film();
        for (i, p) in film.pixels.iter_mut().enumerate() {
            p.count = 1 + i as u64 % 5;
            p.sum = [i as u64 * 977, i as u64 * 13, 7];
        }
        let want = film.rgb();
        *sums = crate::sums::Sums::from_film(&film, layout.tile);
        let mut st = State::default();
        st.add_job(job);
        let mut p = partial_shape(&st, 1, 1).unwrap();
        assert!(p.rgb.is_empty());
        let n = 301 * 227;
        assert!(n > 2 * BAND_PIXELS, "the test spans several bands");
        for start in (0..n).step_by(BAND_PIXELS) {
            assert!(partial_band(&st, 1, 1, start, &mut p));
        }
        assert_eq!(p.rgb, want);
        assert!(partial_shape(&st, 1, 2).is_none() && partial_shape(&st, 2, 1).is_none());
    }
}
