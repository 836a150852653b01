//! Rendering a frame, or any rectangle and sample range of it, on a rayon pool.
//!
//! A pixel's samples depend only on (seed, frame, pixel, sample index), and films merge by
//! integer addition, so the result does not depend on the thread count, the tile size or
//! the order in which tiles finish.

use crate::adaptive::Mask;
use crate::film::{Film, PixelSums};
use crate::integrator::{trace_media_samples_in, trace_pixel_sample_in, trace_pixel_samples_in};
use crate::sampling::PixelSampler;
use crate::scene::Scene;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;

/// A rectangle of the frame and a range of sample indices: the unit of work.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Region {
    pub x0: u32,
    pub y0: u32,
    pub width: u32,
    pub height: u32,
    /// Sample indices `s0..s1` of every pixel.
    pub s0: u64,
    pub s1: u64,
}

#[derive(Clone, Copy, Debug, Default)]
pub struct RenderStats {
    pub samples: u64,
    pub rays: u64,
}

impl RenderStats {
    fn add(&mut self, o: &RenderStats) {
        self.samples += o.samples;
        self.rays += o.rays;
    }
}

/// Traces a region on the calling thread.
pub fn render_region(
    scene: &Scene,
    frame: u32,
    r: &Region,
    progress: Option<&AtomicU64>,
) -> (Film, RenderStats) {
    render_region_masked(scene, frame, r, None, progress)
}

/// Samples of a pixel traced together, their paths' bounces taken in turn (see
/// `integrator::li_many`). Two gave spheres-dof 0.91x the CPU time of one, where
/// four and eight gave 0.92x and 0.93x; scenes whose bounces are long (a BVH, shadow rays)
/// gain little, as each bounce alone fills the processor's window.
const LANES: u64 = 2;

/// Traces the pixels of a region that `mask` (the region's size; `None`: all) selects; the
/// others keep zero samples.
pub fn render_region_masked(
    scene: &Scene,
    frame: u32,
    r: &Region,
    mask: Option<&Mask>,
    progress: Option<&AtomicU64>,
) -> (Film, RenderStats) {
    if scene.shutter.is_some() {
        return moving_region(scene, frame, r, mask, progress);
    }
    if !scene.media.is_empty() {
        return media_region(scene, frame, r, mask, progress);
    }
    if scene.has_layered() {
        return layered_region(scene, frame, r, mask, progress);
    }
    if scene.settings.spectral() {
        return spectral_region(scene, frame, r, mask, progress);
    }
    region_in::<false, false, false, false>(scene, frame, r, mask, progress)
}

/// `render_region_masked` in a still scene without media that has layered materials, out
/// of line, decided once a region: their next-event estimates trace the shadow ray before
/// the material's walks (the same values; by callgrind, 4.0% fewer instructions a sample on
/// coffee). The branch in the one loop every scene runs cost spheres-dof 13% (1735 against
/// 1534); decided here, it costs 0.8% (1547).
#[inline(never)]
fn layered_region(
    scene: &Scene,
    frame: u32,
    r: &Region,
    mask: Option<&Mask>,
    progress: Option<&AtomicU64>,
) -> (Film, RenderStats) {
    if scene.settings.spectral() {
        region_in::<true, false, false, true>(scene, frame, r, mask, progress)
    } else {
        region_in::<false, false, false, true>(scene, frame, r, mask, progress)
    }
}

/// `render_region_masked` in a scene where something moves (`Scene::shutter`), out of line,
/// decided once a region as media and the spectral mode are: decided at each sample, a
/// still scene's loop paid 33 instructions a sample on spheres-dof (1558 against 1525, by
/// callgrind).
#[inline(never)]
fn moving_region(
    scene: &Scene,
    frame: u32,
    r: &Region,
    mask: Option<&Mask>,
    progress: Option<&AtomicU64>,
) -> (Film, RenderStats) {
    match (scene.settings.spectral(), !scene.media.is_empty()) {
        (false, false) => region_in::<false, false, true, false>(scene, frame, r, mask, progress),
        (false, true) => region_in::<false, true, true, false>(scene, frame, r, mask, progress),
        (true, false) => region_in::<true, false, true, false>(scene, frame, r, mask, progress),
        (true, true) => region_in::<true, true, true, false>(scene, frame, r, mask, progress),
    }
}

/// `render_region_masked` in a scene with participating media, out of line, decided once a
/// region as the spectral mode is.
#[inline(never)]
fn media_region(
    scene: &Scene,
    frame: u32,
    r: &Region,
    mask: Option<&Mask>,
    progress: Option<&AtomicU64>,
) -> (Film, RenderStats) {
    if scene.settings.spectral() {
        region_in::<true, true, false, false>(scene, frame, r, mask, progress)
    } else {
        region_in::<false, true, false, false>(scene, frame, r, mask, progress)
    }
}

/// `render_region_masked` in the spectral mode, out of line, the mode decided once a
/// region: deciding it at each sample cost the RGB loop 17 instructions a sample on
/// spheres-dof (1545 against 1528, by callgrind; 1527 before there was a spectral mode).
#[inline(never)]
fn spectral_region(
    scene: &Scene,
    frame: u32,
    r: &Region,
    mask: Option<&Mask>,
    progress: Option<&AtomicU64>,
) -> (Film, RenderStats) {
    region_in::<true, false, false, false>(scene, frame, r, mask, progress)
}

/// `render_region_masked` with the scene's mode (`SPECTRAL`), whether it has media (`MEDIA`),
/// whether anything in it moves (`MOVING`) and whether layered materials trace their
/// shadow rays first (`LAYERED`, as in `integrator::trace_pixel_samples_in`) chosen when
/// compiled.
#[inline(always)]
fn region_in<const SPECTRAL: bool, const MEDIA: bool, const MOVING: bool, const LAYERED: bool>(
    scene: &Scene,
    frame: u32,
    r: &Region,
    mask: Option<&Mask>,
    progress: Option<&AtomicU64>,
) -> (Film, RenderStats) {
    let mut film = Film::new(r.x0, r.y0, r.width, r.height, scene.settings.aovs);
    let mut stats = RenderStats::default();
    let camera = scene.camera_for(frame);
    let aovs = scene.settings.aovs.any();
    let mut pixels = 0;
    for y in r.y0..r.y0 + r.height {
        let row = pixels;
        for x in r.x0..r.x0 + r.width {
            if mask.is_some_and(|m| !m.get(x - r.x0, y - r.y0)) {
                continue;
            }
            pixels += 1;
            let ps = PixelSampler::pixel_seed(
                scene.settings.seed,
                scene.settings.sample_frame(frame),
                x,
                y,
            );
            // LANES samples at a time, then the rest one by one; each is added in sample
            // order, as when they were traced one by one. The pixel's radiance is summed
            // here and added to the film once: the same integers as adding each sample to
            // it (the film's pixel is untouched until then), without a film access each.
            let mut sums = PixelSums::default();
            let mut s = r.s0;
            while s + LANES <= r.s1 {
                // Called by name in each branch: through one variable the two would be a
                // function pointer, and the call would not be inlined.
                let batch = if MEDIA {
                    trace_media_samples_in::<SPECTRAL, { LANES as usize }, MOVING>(
                        scene,
                        camera,
                        ps,
                        (x, y),
                        s,
                    )
                } else {
                    trace_pixel_samples_in::<SPECTRAL, { LANES as usize }, MOVING, LAYERED>(
                        scene,
                        camera,
                        ps,
                        (x, y),
                        s,
                    )
                };
                for (v, st) in batch {
                    sums.add_sample(v.radiance);
                    if aovs {
                        film.add_aovs(x, y, &v);
                    }
                    stats.rays += st.rays;
                }
                s += LANES;
            }
            while s < r.s1 {
                let (v, st) = if MEDIA {
                    let [one] =
                        trace_media_samples_in::<SPECTRAL, 1, MOVING>(scene, camera, ps, (x, y), s);
                    one
                } else {
                    trace_pixel_sample_in::<SPECTRAL, MOVING, LAYERED>(scene, camera, ps, (x, y), s)
                };
                sums.add_sample(v.radiance);
                if aovs {
                    film.add_aovs(x, y, &v);
                }
                stats.rays += st.rays;
                s += 1;
            }
            film.add_pixel(x, y, &sums);
        }
        if let Some(p) = progress {
            p.fetch_add((pixels - row) * (r.s1 - r.s0), Ordering::Relaxed);
        }
    }
    stats.samples = pixels * (r.s1 - r.s0);
    (film, stats)
}

/// How to split and run a render.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Worker threads; 0 means one per core.
    pub threads: usize,
    /// Tile edge in pixels.
    pub tile: u32,
    pub frame: u32,
    /// Sample indices to take per pixel.
    pub s0: u64,
    pub s1: u64,
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RenderError {
    #[error("cannot start {threads} render threads: {message}")]
    Threads { threads: usize, message: String },
    #[error("render cancelled")]
    Cancelled,
}

/// Splits the frame into tiles.
pub fn tiles(width: u32, height: u32, tile: u32, s0: u64, s1: u64) -> Vec<Region> {
    let tile = tile.max(1);
    let mut out = Vec::new();
    for y0 in (0..height).step_by(tile as usize) {
        for x0 in (0..width).step_by(tile as usize) {
            out.push(Region {
                x0,
                y0,
                width: tile.min(width - x0),
                height: tile.min(height - y0),
                s0,
                s1,
            });
        }
    }
    out
}

fn pool(threads: usize) -> Result<rayon::ThreadPool, RenderError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("rackfocus-render-{i}"))
        .build()
        .map_err(|e| RenderError::Threads {
            threads,
            message: e.to_string(),
        })
}

/// Renders the whole frame. `progress` counts samples done; `cancel` stops early.
pub fn render(
    scene: &Scene,
    opts: &RenderOptions,
    progress: Option<&AtomicU64>,
    cancel: Option<&AtomicBool>,
) -> Result<(Film, RenderStats), RenderError> {
    let set = &scene.settings;
    let pool = pool(opts.threads)?;
    // A crop window renders its pixels with their full-frame addresses, so they are the
    // same bits as in a full render.
    let (cx, cy, cw, ch) = set.crop.unwrap_or((0, 0, set.width, set.height));
    let frame = Mutex::new(Film::new(cx, cy, cw, ch, set.aovs));
    let stats = Mutex::new(RenderStats::default());
    let pass = |s0: u64, s1: u64, active: Option<&Mask>| {
        let mut regions = tiles(cw, ch, opts.tile, s0, s1);
        // Tiles with no pixel left to sample cost nothing.
        regions.retain(|r| active.is_none_or(|m| m.any_in(r.x0, r.y0, r.width, r.height)));
        pool.install(|| {
            regions.par_iter().for_each(|r| {
                if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                    return;
                }
                let sub = active.map(|m| m.sub(r.x0, r.y0, r.width, r.height));
                let r = Region {
                    x0: r.x0 + cx,
                    y0: r.y0 + cy,
                    ..*r
                };
                let (tile, st) =
                    render_region_masked(scene, opts.frame, &r, sub.as_ref(), progress);
                // Integer merge: the order tiles arrive in does not matter.
                frame.lock().unwrap_or_else(|e| e.into_inner()).merge(&tile);
                stats.lock().unwrap_or_else(|e| e.into_inner()).add(&st);
            })
        });
    };
    match set.adaptive {
        Some(a) if opts.s0 == 0 && opts.s1 == set.spp as u64 => {
            let mut active = Mask::full(cw, ch);
            let st = crate::adaptive::stages(a.min_spp as u64, opts.s1);
            for (k, s) in st.windows(2).enumerate() {
                pass(s[0], s[1], Some(&active));
                if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) || k + 2 == st.len() {
                    break;
                }
                // Decided on the frame's sums in place (a copy would double a large frame).
                let film = frame.lock().unwrap_or_else(|e| e.into_inner());
                if crate::adaptive::decide(&film, &mut active, a.threshold) == 0 {
                    break;
                }
            }
        }
        _ => pass(opts.s0, opts.s1, None),
    }
    if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
        return Err(RenderError::Cancelled);
    }
    Ok((
        frame.into_inner().unwrap_or_else(|e| e.into_inner()),
        stats.into_inner().unwrap_or_else(|e| e.into_inner()),
    ))
}

/// Bands finished out of order, waiting for the ones above them. Every band spans the
/// frame's columns `x0..x0 + width` and is made of `tiles` tiles.
struct Bands<'a> {
    x0: u32,
    width: u32,
    tiles: usize,
    aovs: crate::film::Aovs,
    pending: BTreeMap<usize, (Film, usize)>,
    next: usize,
    sink: &'a mut (dyn FnMut(Film) + Send),
    stats: RenderStats,
}

impl Bands<'_> {
    /// Adds `tile` to band `b`; hands on every band that is then complete with all those
    /// above it.
    fn add(&mut self, b: usize, tile: &Film) {
        let (x0, width, aovs, tiles) = (self.x0, self.width, self.aovs, self.tiles);
        let (band, left) = self
            .pending
            .entry(b)
            .or_insert_with(|| (Film::new(x0, tile.y0, width, tile.height, aovs), tiles));
        band.merge(tile);
        *left -= 1;
        while self
            .pending
            .get(&self.next)
            .is_some_and(|(_, left)| *left == 0)
        {
            let (band, _) = self.pending.remove(&self.next).expect("checked above");
            (self.sink)(band);
            self.next += 1;
        }
    }
}

/// Renders the whole frame as [`render`] does, but hands it to `sink` in bands of whole
/// rows (one tile high), top to bottom, as each is finished: the frame's sums (96 bytes a
/// pixel) are never all held at once. The bands are the rows of the film [`render`] would
/// return, bit for bit. Tiles are taken in row order by every thread, so only the bands
/// being rendered are held. With adaptive sampling, which decides on the whole frame's
/// sums, the frame is rendered by [`render`] and handed on as one band.
pub fn render_bands(
    scene: &Scene,
    opts: &RenderOptions,
    progress: Option<&AtomicU64>,
    cancel: Option<&AtomicBool>,
    sink: &mut (dyn FnMut(Film) + Send),
) -> Result<RenderStats, RenderError> {
    let set = &scene.settings;
    if set.adaptive.is_some() {
        let (film, stats) = render(scene, opts, progress, cancel)?;
        sink(film);
        return Ok(stats);
    }
    let pool = pool(opts.threads)?;
    let (cx, cy, cw, ch) = set.crop.unwrap_or((0, 0, set.width, set.height));
    let regions = tiles(cw, ch, opts.tile, opts.s0, opts.s1);
    let per_band = cw.div_ceil(opts.tile.max(1)) as usize;
    let next = AtomicUsize::new(0);
    let bands = Mutex::new(Bands {
        x0: cx,
        width: cw,
        tiles: per_band,
        aovs: set.aovs,
        pending: BTreeMap::new(),
        next: 0,
        sink,
        stats: RenderStats::default(),
    });
    pool.broadcast(|_| loop {
        let i = next.fetch_add(1, Ordering::Relaxed);
        if i >= regions.len() || cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return;
        }
        let r = Region {
            x0: regions[i].x0 + cx,
            y0: regions[i].y0 + cy,
            ..regions[i]
        };
        let (tile, st) = render_region_masked(scene, opts.frame, &r, None, progress);
        let mut b = bands.lock().unwrap_or_else(|e| e.into_inner());
        b.stats.add(&st);
        b.add(i / per_band, &tile);
    });
    if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
        return Err(RenderError::Cancelled);
    }
    let b = bands.into_inner().unwrap_or_else(|e| e.into_inner());
    debug_assert!(b.pending.is_empty());
    Ok(b.stats)
}
