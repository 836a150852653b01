//! Deterministic adaptive sampling: pixels stop taking samples once their estimated error
//! is below a threshold, and the set of samples each pixel gets is the same however the
//! frame is split into threads, tiles, workers, sample ranges or merge orders.
//!
//! # The schedule
//!
//! Every pixel takes samples `0..min_spp`. Decisions are taken only at the stage
//! boundaries `min_spp, 2 min_spp, 4 min_spp, ...` (the last one clamped to `spp`, the
//! maximum), and only once every pixel of the frame has its samples up to that boundary.
//! So a decision reads sums of fixed sample sets: the exact integer sums of the film.
//!
//! # The estimator
//!
//! For a pixel with `n` samples, per channel `c`, the variance of its mean is estimated from
//! the exact sums as `(Q/n - (S/n)^2) / (n - 1)` (in f64: conversions, `+ - * /` only,
//! which IEEE 754 rounds the same on every machine). The pixel's error is
//!
//! ```text
//! e^2 = (var_r / (m_r^2 + F^2) + var_g / (m_g^2 + F^2) + var_b / (m_b^2 + F^2)) / 3
//! ```
//!
//! with `m_c` the channel's mean and `F` the [`DARK_FLOOR`]: the root-mean-square standard
//! error of the channel means relative to the channels themselves, `e = 0.01` being about
//! 1% noise. It is the estimate of the pixel's share of the relative MSE that `bench error`
//! reports (each channel's squared error over `reference^2 + 0.01`), so the threshold
//! targets the error it is judged by. A channel darker than the floor is measured against
//! the floor more than its own brightness, so a nearly black channel does not chase a
//! relative error it cannot see; a dark channel of a bright pixel (the blue of a red wall)
//! is still measured on its own, as the relative MSE measures it.
//!
//! A pixel keeps sampling after a stage when its own error or that of any of its 8
//! neighbours (inside the film) is at or above the threshold, so an isolated pixel whose
//! first samples happened to agree does not stop early. A pixel that stopped never
//! resumes. Every comparison is of `e^2` with `T^2`: no square root decides anything.

use crate::film::{Film, PixelSums, FIXED_ONE};

/// Samples every pixel takes before the first decision, unless the scene or the command
/// line says otherwise.
pub const DEFAULT_MIN_SPP: u32 = 32;
/// Linear radiance below which a channel's error is measured mostly against this value
/// instead of its own brightness: `F` in `m^2 + F^2`, the square root of the relative
/// MSE's 0.01 (0.1 is about 0.35 in sRGB).
pub const DARK_FLOOR: f64 = 0.1;
/// The `epsilon` of the relative MSE adaptive sampling targets (and `bench error` and the
/// `allocation_bound` example report): a channel's squared error over
/// `reference^2 + epsilon`; [`DARK_FLOOR`] is its square root.
pub const RELATIVE_MSE_EPSILON: f64 = 0.01;

/// Adaptive sampling of a render: `threshold` is the relative standard error at which a
/// pixel stops, `min_spp` the samples every pixel takes first.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Adaptive {
    pub threshold: f64,
    pub min_spp: u32,
}

/// The sample counts at which decisions are taken, from 0 to `spp`: `0, m, 2m, 4m, ...,
/// spp`. With `min_spp >= spp` there is one stage, `0..spp`; `min_spp = 0` means adaptive
/// sampling is off, one stage too.
pub fn stages(min_spp: u64, spp: u64) -> Vec<u64> {
    std::iter::once(0).chain(stage_ends(min_spp, spp)).collect()
}

/// The stages' ends (`stages` after its 0), without a list: the coordinator cuts its
/// units at them, so a frame's stages are the same on a farm as in `render`.
pub fn stage_ends(min_spp: u64, spp: u64) -> impl Iterator<Item = u64> {
    let first = if min_spp == 0 { spp } else { min_spp.min(spp) };
    std::iter::successors(Some(first), move |&b| {
        (b < spp).then(|| b.saturating_mul(2).min(spp))
    })
}

/// The pixel's squared relative error (see the module documentation); 0 with fewer than
/// two samples, or none that were finite.
pub fn error2(p: &PixelSums) -> f64 {
    if p.count < 2 {
        return 0.0;
    }
    let n = p.count as f64;
    let floor2 = DARK_FLOOR * DARK_FLOOR;
    let mut e2 = 0.0;
    for c in 0..3 {
        let m = p.sum[c] as f64 / FIXED_ONE / n;
        let m2 = p.sum_sq[c] as f64 / (FIXED_ONE * FIXED_ONE) / n;
        let v = (m2 - m * m) / (n - 1.0);
        if v > 0.0 {
            e2 += v / (m * m + floor2);
        }
    }
    e2 / 3.0
}

/// One bit per pixel of a rectangle, row by row.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    bits: Vec<u64>,
}

impl Mask {
    pub fn full(width: u32, height: u32) -> Mask {
        let n = width as usize * height as usize;
        let mut bits = vec![u64::MAX; n.div_ceil(64)];
        if !n.is_multiple_of(64) {
            if let Some(last) = bits.last_mut() {
                *last = (1u64 << (n % 64)) - 1;
            }
        }
        Mask {
            width,
            height,
            bits,
        }
    }

    pub fn get(&self, x: u32, y: u32) -> bool {
        let i = y as usize * self.width as usize + x as usize;
        self.bits[i / 64] >> (i % 64) & 1 == 1
    }

    fn clear(&mut self, x: u32, y: u32) {
        let i = y as usize * self.width as usize + x as usize;
        self.bits[i / 64] &= !(1u64 << (i % 64));
    }

    pub fn count(&self) -> u64 {
        self.bits.iter().map(|w| w.count_ones() as u64).sum()
    }

    /// Whether any pixel of the sub-rectangle (in this mask's coordinates) is set.
    pub fn any_in(&self, x0: u32, y0: u32, w: u32, h: u32) -> bool {
        (y0..y0 + h).any(|y| (x0..x0 + w).any(|x| self.get(x, y)))
    }

    /// The sub-rectangle's bits as bytes, row by row, least significant bit first: the wire
    /// form of a unit's pixels.
    pub fn to_tile_bytes(&self, x0: u32, y0: u32, w: u32, h: u32) -> Vec<u8> {
        let mut out = vec![0u8; (w as usize * h as usize).div_ceil(8)];
        for y in 0..h {
            for x in 0..w {
                if self.get(x0 + x, y0 + y) {
                    let i = (y * w + x) as usize;
                    out[i / 8] |= 1 << (i % 8);
                }
            }
        }
        out
    }

    /// The bytes of a `w` by `h` tile (see [`Mask::to_tile_bytes`]); `None` when the length
    /// is wrong or a bit past the last pixel is set.
    pub fn from_tile_bytes(bytes: &[u8], w: u32, h: u32) -> Option<Mask> {
        let n = w as usize * h as usize;
        if bytes.len() != n.div_ceil(8) {
            return None;
        }
        if !n.is_multiple_of(8) && bytes.last().is_some_and(|b| b >> (n % 8) != 0) {
            return None;
        }
        let mut bits = vec![0u64; n.div_ceil(64)];
        for (i, b) in bytes.iter().enumerate() {
            bits[i / 8] |= (*b as u64) << (8 * (i % 8));
        }
        Some(Mask {
            width: w,
            height: h,
            bits,
        })
    }

    /// The sub-rectangle as a mask of its own.
    pub fn sub(&self, x0: u32, y0: u32, w: u32, h: u32) -> Mask {
        let mut m = Mask::full(w, h);
        for y in 0..h {
            for x in 0..w {
                if !self.get(x0 + x, y0 + y) {
                    m.clear(x, y);
                }
            }
        }
        m
    }
}

/// Takes the decision at a stage boundary: `active` holds the pixels of `film` (same
/// rectangle) that took the stage just finished; afterwards, those that take the next.
/// Returns the pixels still active.
pub fn decide(film: &Film, active: &mut Mask, threshold: f64) -> u64 {
    let w = film.width;
    decide_by(
        (w, film.height),
        |x, y| &film.pixels[(y * w + x) as usize],
        active,
        threshold,
    )
}

/// [`decide`] for sums kept other than as one film (the coordinator keeps a frame's
/// tile by tile): `pixel(x, y)` are the sums of pixel `(x, y)` of a `size` rectangle.
pub fn decide_by<'a>(
    size: (u32, u32),
    pixel: impl Fn(u32, u32) -> &'a PixelSums,
    active: &mut Mask,
    threshold: f64,
) -> u64 {
    let (w, h) = size;
    debug_assert_eq!((active.width, active.height), (w, h));
    let t2 = threshold * threshold;
    // Pixels whose own error is still too large (only active ones can be).
    let mut noisy = Mask::full(w, h);
    for y in 0..h {
        for x in 0..w {
            if !active.get(x, y) || error2(pixel(x, y)) < t2 {
                noisy.clear(x, y);
            }
        }
    }
    for y in 0..h {
        for x in 0..w {
            if !active.get(x, y) {
                continue;
            }
            let (xa, xb) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let (ya, yb) = (y.saturating_sub(1), (y + 1).min(h - 1));
            if !noisy.any_in(xa, ya, xb - xa + 1, yb - ya + 1) {
                active.clear(x, y);
            }
        }
    }
    active.count()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3A;

    #[test]
    fn stages_double_from_the_minimum_and_end_at_the_maximum() {
        assert_eq!(stages(16, 256), vec![0, 16, 32, 64, 128, 256]);
        assert_eq!(stages(16, 100), vec![0, 16, 32, 64, 100]);
        assert_eq!(stages(16, 16), vec![0, 16]);
        assert_eq!(stages(64, 16), vec![0, 16]);
        assert_eq!(stages(0, 4), vec![0, 4], "0 is off");
        assert_eq!(stages(1, 5), vec![0, 1, 2, 4, 5]);
        assert_eq!(stages(3, 0), vec![0, 0]);
    }

    #[test]
    fn the_error_is_the_relative_standard_error_of_the_mean() {
        // Alternating 0.5 and 1.5: mean 1, sample variance n/(n-1) * 0.25.
        let mut p = PixelSums::default();
        for i in 0..100 {
            let v = if i % 2 == 0 { 0.5 } else { 1.5 };
            p.add_sample(Vec3A::splat(v));
        }
        // m2 - m^2 = 0.25 exactly here; over n - 1 = 99, over 1^2 + F^2.
        let want = 0.25 / 99.0 / (1.0 + DARK_FLOOR * DARK_FLOOR);
        assert!((error2(&p) - want).abs() < 1e-12, "{}", error2(&p));
        let mut flat = PixelSums::default();
        for _ in 0..64 {
            flat.add_sample(Vec3A::splat(0.6667));
        }
        assert_eq!(error2(&flat), 0.0, "a constant pixel has no error");
        // A dark pixel is measured against the floor.
        let mut dark = PixelSums::default();
        for i in 0..100 {
            dark.add_sample(Vec3A::splat(if i % 2 == 0 { 0.0 } else { 0.002 }));
        }
        let e = error2(&dark).sqrt();
        // 0.002 is not exact in 2^-24 steps: agreement to 1e-4 relative.
        let want = 0.001 / 99f64.sqrt() / (1e-6 + DARK_FLOOR * DARK_FLOOR).sqrt();
        assert!((e - want).abs() < 2e-7, "{e}");
        // Each channel against its own brightness: a bright red pixel whose dark blue is
        // noisy is as noisy as that blue, not as its mean brightness.
        let mut red = PixelSums::default();
        for i in 0..100 {
            let b = if i % 2 == 0 { 0.05 } else { 0.15 };
            red.add_sample(Vec3A::new(4.0, 0.1, b));
        }
        let e2 = error2(&red);
        let blue = 0.0025 / 99.0 / (0.01 + DARK_FLOOR * DARK_FLOOR) / 3.0;
        assert!((e2 - blue).abs() < 1e-5 * blue, "{e2} against {blue}");
    }

    #[test]
    fn masks_round_trip_through_tile_bytes() {
        let mut m = Mask::full(5, 3);
        m.clear(1, 1);
        m.clear(4, 2);
        let b = m.to_tile_bytes(0, 0, 5, 3);
        assert_eq!(Mask::from_tile_bytes(&b, 5, 3), Some(m.clone()));
        assert_eq!(Mask::from_tile_bytes(&b[..1], 5, 3), None);
        let mut stray = b.clone();
        stray[1] |= 0x80;
        assert_eq!(Mask::from_tile_bytes(&stray, 5, 3), None);
        // A whole mask as the checkpoint stores it.
        let whole = m.to_tile_bytes(0, 0, 5, 3);
        assert_eq!(Mask::from_tile_bytes(&whole, 5, 3), Some(m));
        assert_eq!(Mask::full(8, 8).count(), 64);
    }

    #[test]
    fn a_noisy_pixel_keeps_its_neighbours_sampling() {
        let mut film = Film::new(0, 0, 5, 5, Default::default());
        for (i, p) in film.pixels.iter_mut().enumerate() {
            for s in 0..16 {
                let v = if i == 12 && s % 2 == 0 { 0.0 } else { 1.0 };
                p.add_sample(Vec3A::splat(v));
            }
        }
        let mut active = Mask::full(5, 5);
        assert_eq!(
            decide(&film, &mut active, 0.01),
            9,
            "the centre and its 8 neighbours"
        );
        assert!(active.get(1, 1) && active.get(3, 3) && !active.get(0, 0));
        // Stopped pixels stay stopped even when a neighbour turns noisy later.
        let mut film2 = film.clone();
        for p in film2.pixels.iter_mut() {
            p.add_sample(Vec3A::splat(40.0));
        }
        assert!(decide(&film2, &mut active, 0.01) <= 9);
        assert!(!active.get(0, 0));
    }
}
