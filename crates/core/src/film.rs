//! Exact accumulation of pixel samples.
//!
//! Floating-point addition is not associative, so a film that adds a 7-sample partial sum at
//! once would differ in its last bits from one that added the samples one by one. Here every
//! radiance sample is rounded once to a fixed-point integer and all sums are integer sums:
//! any partition of a pixel's samples into ranges, merged in any order, on any number of
//! threads or machines, gives the same bits.
//!
//! # Range and precision
//!
//! A radiance channel value `v` becomes `q = round(v * 2^24)` ([`FIXED_ONE`]), so the
//! resolution is 2^-24 ~ 6.0e-8 (finer than an f32 ulp at 1.0). Values at or above
//! [`MAX_RADIANCE`] = 65536 are clamped to it, and the sample is counted in
//! [`PixelSums::saturated`]; negative values (which a correct integrator never makes) clamp to 0.
//! A NaN or infinite sample contributes zero radiance in all channels and is counted in
//! [`PixelSums::invalid`]; it still counts as a sample taken, so no pixel divides 0 by 0.
//! Sums of `q` are `u64`: 2^24 samples at the clamp value fit; beyond that the sum saturates
//! at `u64::MAX` (deterministically, and counted). Sums of `q^2` are exact `u128`.

use glam::Vec3A;

/// 1.0 in the fixed-point radiance representation.
pub const FIXED_ONE: f64 = (1u64 << 24) as f64;
/// Largest representable radiance channel value; larger samples are clamped.
pub const MAX_RADIANCE: f32 = 65536.0;
/// Fixed-point scale of the auxiliary outputs (depth, normal, albedo): 2^-32.
const AOV_ONE: f64 = 4294967296.0;
/// Auxiliary values are clamped to +-2^30 (about 1.07e9 scene units of depth).
const AOV_MAX: f64 = 1073741824.0;

/// The outputs besides radiance that a render may keep, and what its radiance sums are.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Aovs {
    pub depth: bool,
    pub normal: bool,
    pub albedo: bool,
    /// The radiance sums are CIE XYZ (the spectral mode), converted to linear sRGB when
    /// read: a spectral sample's sRGB can be negative, its XYZ never is, and the film's
    /// fixed-point sums hold no negatives. Not an output of its own.
    #[serde(default)]
    pub xyz: bool,
}

impl Aovs {
    /// A pixel's mean radiance in linear sRGB.
    #[inline]
    pub fn rgb(&self, p: &PixelSums) -> [f32; 3] {
        let m = p.mean();
        if self.xyz {
            crate::spectrum::srgb_from_xyz(m)
        } else {
            m
        }
    }

    pub fn any(&self) -> bool {
        self.depth || self.normal || self.albedo
    }
    /// Number of scalar channels kept per pixel.
    pub fn channels(&self) -> usize {
        self.depth as usize + 3 * self.normal as usize + 3 * self.albedo as usize
    }
}

/// What one camera sample produced.
#[derive(Clone, Copy, Debug, Default)]
pub struct SampleValue {
    pub radiance: Vec3A,
    /// Distance along the camera ray to the first hit, 0 on a miss.
    pub depth: f32,
    pub normal: Vec3A,
    pub albedo: Vec3A,
}

/// Exact sums of one pixel. The fields are the whole state adaptive sampling and merging
/// need; they are plain integers so they serialise without loss.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
pub struct PixelSums {
    /// Sum of the fixed-point radiance of each channel (saturating).
    pub sum: [u64; 3],
    /// Sum of the squared fixed-point radiance of each channel.
    pub sum_sq: [u128; 3],
    /// Samples taken, including invalid ones.
    pub count: u64,
    /// Samples that were NaN or infinite (counted as zero radiance).
    pub invalid: u64,
    /// Samples clamped at [`MAX_RADIANCE`], plus sums that saturated.
    pub saturated: u64,
}

impl PixelSums {
    #[inline]
    pub fn add_sample(&mut self, v: Vec3A) {
        self.count += 1;
        if !v.is_finite() {
            self.invalid += 1;
            return;
        }
        // Clamped to [0, MAX_RADIANCE] on all three lanes at once (v is finite, so maxps
        // and minps give f32::max's and f32::min's values; a -0 becomes 0 either way).
        let top = Vec3A::splat(MAX_RADIANCE);
        let mut sat = v.cmpge(top).any();
        let clamped = v.max(Vec3A::ZERO).min(top);
        for (c, &x) in [clamped.x, clamped.y, clamped.z].iter().enumerate() {
            // x * 2^24 is exact in f64 and so is adding 0.5 (at most 41 significant bits):
            // truncation then rounds half up, with no call into a rounding function.
            // In [0, 2^40]: the signed conversion is one instruction and gives the same value.
            let q = (x as f64 * FIXED_ONE + 0.5) as i64 as u64;
            let (s, o) = self.sum[c].overflowing_add(q);
            self.sum[c] = if o {
                sat = true;
                u64::MAX
            } else {
                s
            };
            self.sum_sq[c] = self.sum_sq[c].saturating_add(q as u128 * q as u128);
        }
        if sat {
            self.saturated += 1;
        }
    }

    /// Adds another partial sum of the same pixel. Commutative and associative.
    #[inline]
    pub fn merge(&mut self, o: &PixelSums) {
        for c in 0..3 {
            let (s, ov) = self.sum[c].overflowing_add(o.sum[c]);
            if ov {
                self.saturated += 1;
                self.sum[c] = u64::MAX;
            } else {
                self.sum[c] = s;
            }
            self.sum_sq[c] = self.sum_sq[c].saturating_add(o.sum_sq[c]);
        }
        self.count += o.count;
        self.invalid += o.invalid;
        self.saturated += o.saturated;
    }

    /// The pixel's mean radiance. The divisor is the number of samples taken.
    pub fn mean(&self) -> [f32; 3] {
        if self.count == 0 {
            return [0.0; 3];
        }
        let n = self.count as f64;
        self.sum.map(|s| (s as f64 / FIXED_ONE / n) as f32)
    }

    /// Unbiased sample variance of each channel's radiance.
    pub fn variance(&self) -> [f64; 3] {
        if self.count < 2 {
            return [0.0; 3];
        }
        let n = self.count as f64;
        let mut out = [0.0; 3];
        for (c, o) in out.iter_mut().enumerate() {
            let m = self.sum[c] as f64 / FIXED_ONE / n;
            let m2 = self.sum_sq[c] as f64 / (FIXED_ONE * FIXED_ONE) / n;
            *o = ((m2 - m * m) * n / (n - 1.0)).max(0.0);
        }
        out
    }
}

#[inline]
fn aov_fixed(x: f32) -> i64 {
    let x = if x.is_finite() { x as f64 } else { 0.0 };
    (x.clamp(-AOV_MAX, AOV_MAX) * AOV_ONE).round() as i64
}

/// Sums of a rectangle of pixels, `x0..x0+width` by `y0..y0+height` of the frame.
/// Serialisable without loss (all integers), so partial results can travel and a
/// coordinator's state can be saved.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Film {
    pub x0: u32,
    pub y0: u32,
    pub width: u32,
    pub height: u32,
    pub aovs: Aovs,
    pub pixels: Vec<PixelSums>,
    /// Per-pixel sums of the auxiliary channels, `aovs.channels()` per pixel, in the order
    /// depth, normal xyz, albedo rgb (those kept). Exact i128 sums of 2^-32 fixed point.
    pub aov_sums: Vec<i128>,
}

impl Film {
    pub fn new(x0: u32, y0: u32, width: u32, height: u32, aovs: Aovs) -> Self {
        let n = width as usize * height as usize;
        Film {
            x0,
            y0,
            width,
            height,
            aovs,
            pixels: vec![PixelSums::default(); n],
            aov_sums: vec![0; n * aovs.channels()],
        }
    }

    #[inline]
    fn local_index(&self, x: u32, y: u32) -> usize {
        (y - self.y0) as usize * self.width as usize + (x - self.x0) as usize
    }

    /// Adds one sample to frame pixel `(x, y)`, which must lie inside this film.
    #[inline]
    pub fn add(&mut self, x: u32, y: u32, s: &SampleValue) {
        let i = self.local_index(x, y);
        self.pixels[i].add_sample(s.radiance);
        self.add_aovs(x, y, s);
    }

    /// Adds pixel `(x, y)`'s sums of samples taken elsewhere (as [`PixelSums::merge`]).
    /// A pixel's samples summed on their own and then added here give the same sums as
    /// [`Film::add`] of each: the sums are integers.
    #[inline]
    pub fn add_pixel(&mut self, x: u32, y: u32, sums: &PixelSums) {
        let i = self.local_index(x, y);
        self.pixels[i].merge(sums);
    }

    /// The auxiliary-output part of [`Film::add`]: adds the sample's kept channels to
    /// pixel `(x, y)`, and nothing when none is kept.
    #[inline]
    pub fn add_aovs(&mut self, x: u32, y: u32, s: &SampleValue) {
        if self.aovs.any() {
            let nc = self.aovs.channels();
            let base = self.local_index(x, y) * nc;
            let mut k = base;
            let mut push = |v: f32, k: &mut usize| {
                self.aov_sums[*k] += aov_fixed(v) as i128;
                *k += 1;
            };
            if self.aovs.depth {
                push(s.depth, &mut k);
            }
            if self.aovs.normal {
                for v in [s.normal.x, s.normal.y, s.normal.z] {
                    push(v, &mut k);
                }
            }
            if self.aovs.albedo {
                for v in [s.albedo.x, s.albedo.y, s.albedo.z] {
                    push(v, &mut k);
                }
            }
        }
    }

    /// Merges a film covering a sub-rectangle (or the same rectangle) into this one.
    /// Exact: the result does not depend on the order of merges.
    pub fn merge(&mut self, other: &Film) {
        assert!(
            other.x0 >= self.x0
                && other.y0 >= self.y0
                && other.x0 + other.width <= self.x0 + self.width
                && other.y0 + other.height <= self.y0 + self.height
                && other.aovs == self.aovs,
            "merged film must lie inside the target"
        );
        let nc = self.aovs.channels();
        for y in 0..other.height {
            for x in 0..other.width {
                let src = (y * other.width + x) as usize;
                let dst = self.local_index(other.x0 + x, other.y0 + y);
                let p = other.pixels[src];
                self.pixels[dst].merge(&p);
                for c in 0..nc {
                    self.aov_sums[dst * nc + c] += other.aov_sums[src * nc + c];
                }
            }
        }
    }

    /// Mean radiance as interleaved RGB.
    pub fn rgb(&self) -> Vec<f32> {
        self.pixels.iter().flat_map(|p| self.aovs.rgb(p)).collect()
    }

    /// Mean of auxiliary channel `c` (index into the kept channels) of every pixel.
    pub fn aov_channel(&self, c: usize) -> Vec<f32> {
        let nc = self.aovs.channels();
        self.pixels
            .iter()
            .enumerate()
            .map(|(i, p)| {
                if p.count == 0 {
                    0.0
                } else {
                    (self.aov_sums[i * nc + c] as f64 / AOV_ONE / p.count as f64) as f32
                }
            })
            .collect()
    }

    pub fn total_samples(&self) -> u64 {
        self.pixels.iter().map(|p| p.count).sum()
    }
    pub fn invalid_samples(&self) -> u64 {
        self.pixels.iter().map(|p| p.invalid).sum()
    }
    pub fn saturated_samples(&self) -> u64 {
        self.pixels.iter().map(|p| p.saturated).sum()
    }

    /// A stable digest of every sum: equal digests mean bit-identical films.
    pub fn digest(&self) -> [u8; 32] {
        use sha2::Digest;
        let mut h = digest_header(self.x0, self.y0, self.width, self.height);
        hash_pixels(&mut h, &self.pixels);
        for s in &self.aov_sums {
            h.update(s.to_le_bytes());
        }
        h.finalize().into()
    }
}

fn digest_header(x0: u32, y0: u32, width: u32, height: u32) -> sha2::Sha256 {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    for v in [x0, y0, width, height] {
        h.update(v.to_le_bytes());
    }
    h
}

fn hash_pixels(h: &mut sha2::Sha256, pixels: &[PixelSums]) {
    use sha2::Digest;
    // A pixel's bytes, little-endian, in the order of its fields, gathered a few pixels at
    // a time and handed to the hasher at once: the same bytes as an update per field,
    // without the hasher's bookkeeping for each.
    const PIXEL: usize = 3 * 8 + 3 * 16 + 3 * 8;
    let mut buf = [0u8; PIXEL * 32];
    for chunk in pixels.chunks(32) {
        let mut at = 0;
        for p in chunk {
            let mut put = |b: &[u8]| {
                buf[at..at + b.len()].copy_from_slice(b);
                at += b.len();
            };
            p.sum.iter().for_each(|s| put(&s.to_le_bytes()));
            p.sum_sq.iter().for_each(|s| put(&s.to_le_bytes()));
            [p.count, p.invalid, p.saturated]
                .iter()
                .for_each(|s| put(&s.to_le_bytes()));
        }
        h.update(&buf[..at]);
    }
}

/// A frame put together from bands of whole rows, top to bottom, that keeps only what its
/// image needs: each pixel's mean radiance and sample count, 16 bytes where the sums take
/// 96. Its digest is the [`Film::digest`] of the frame the bands make up, so a frame
/// rendered band by band is checked as one rendered whole (radiance only: the auxiliary
/// sums are hashed after every pixel, so a frame with them is kept whole).
#[derive(Clone, Debug)]
pub struct FrameMeans {
    pub x0: u32,
    pub y0: u32,
    pub width: u32,
    pub height: u32,
    /// Mean radiance per channel, one plane each, row by row.
    pub rgb: [Vec<f32>; 3],
    /// Samples each pixel took.
    pub spp: Vec<f32>,
    rows: u32,
    invalid: u64,
    saturated: u64,
    /// `None` for a frame made without its digest ([`FrameMeans::without_digest`]).
    hasher: Option<sha2::Sha256>,
}

impl FrameMeans {
    pub fn new(x0: u32, y0: u32, width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        let plane = || Vec::with_capacity(n);
        FrameMeans {
            x0,
            y0,
            width,
            height,
            rgb: [plane(), plane(), plane()],
            spp: plane(),
            rows: 0,
            invalid: 0,
            saturated: 0,
            hasher: Some(digest_header(x0, y0, width, height)),
        }
    }

    /// As [`FrameMeans::new`], for a frame whose digest will not be asked for: the bands'
    /// sums are not hashed (a few milliseconds a megapixel).
    pub fn without_digest(x0: u32, y0: u32, width: u32, height: u32) -> Self {
        FrameMeans {
            hasher: None,
            ..FrameMeans::new(x0, y0, width, height)
        }
    }

    /// Appends the next band: whole rows, right below the last, without auxiliary outputs.
    pub fn add_band(&mut self, band: &Film) {
        assert!(
            band.x0 == self.x0
                && band.width == self.width
                && band.y0 == self.y0 + self.rows
                && self.rows + band.height <= self.height
                && !band.aovs.any(),
            "a band must be the next whole rows of the frame, without auxiliary outputs"
        );
        if let Some(h) = &mut self.hasher {
            hash_pixels(h, &band.pixels);
        }
        for p in &band.pixels {
            let m = band.aovs.rgb(p);
            for (plane, v) in self.rgb.iter_mut().zip(m) {
                plane.push(v);
            }
            self.spp.push(p.count as f32);
            self.invalid += p.invalid;
            self.saturated += p.saturated;
        }
        self.rows += band.height;
    }

    /// Whether every row has been added.
    pub fn is_complete(&self) -> bool {
        self.rows == self.height
    }

    /// The digest of the frame's sums, as [`Film::digest`] of the whole frame.
    pub fn digest(&self) -> [u8; 32] {
        use sha2::Digest;
        assert!(self.is_complete(), "digest of a frame with rows missing");
        let h = self.hasher.clone();
        h.expect("digest of a frame made without_digest")
            .finalize()
            .into()
    }

    /// Mean radiance as interleaved RGB, as [`Film::rgb`].
    pub fn rgb_interleaved(&self) -> Vec<f32> {
        let [r, g, b] = &self.rgb;
        r.iter()
            .zip(g)
            .zip(b)
            .flat_map(|((&r, &g), &b)| [r, g, b])
            .collect()
    }

    pub fn invalid_samples(&self) -> u64 {
        self.invalid
    }
    pub fn saturated_samples(&self) -> u64 {
        self.saturated
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_made_without_its_digest_has_the_same_means() {
        let mut band = Film::new(2, 1, 3, 2, Aovs::default());
        for (i, p) in band.pixels.iter_mut().enumerate() {
            p.add_sample(Vec3A::new(i as f32, 0.5, 2.0));
            p.add_sample(Vec3A::splat(i as f32 * 0.25));
        }
        let mut with = FrameMeans::new(2, 1, 3, 2);
        let mut without = FrameMeans::without_digest(2, 1, 3, 2);
        with.add_band(&band);
        without.add_band(&band);
        assert_eq!(with.rgb, without.rgb);
        assert_eq!(with.spp, without.spp);
        assert_eq!(with.digest(), band.digest());
    }

    #[test]
    fn nan_and_inf_count_as_zero_and_as_samples() {
        let mut p = PixelSums::default();
        p.add_sample(Vec3A::new(f32::NAN, 1.0, 1.0));
        p.add_sample(Vec3A::new(f32::INFINITY, 1.0, 1.0));
        p.add_sample(Vec3A::splat(1.0));
        assert_eq!(p.count, 3);
        assert_eq!(p.invalid, 2);
        assert_eq!(p.mean(), [1.0 / 3.0; 3]);
    }

    #[test]
    fn saturation_is_clamped_and_counted() {
        let mut p = PixelSums::default();
        p.add_sample(Vec3A::new(1e9, 0.5, 0.5));
        assert_eq!(p.saturated, 1);
        assert_eq!(p.mean()[0], MAX_RADIANCE);
        assert_eq!(p.mean()[1], 0.5);
    }

    /// Radiance values at and around the edges of the fixed-point range.
    fn edge_values() -> Vec<f32> {
        let mut v = vec![
            0.0,
            -0.0,
            f32::MIN_POSITIVE,
            1e-45,
            -1e-45,
            -1.0,
            0.5,
            1.0 / 3.0,
            1.0,
            MAX_RADIANCE,
            f32::from_bits(MAX_RADIANCE.to_bits() - 1),
            f32::from_bits(MAX_RADIANCE.to_bits() + 1),
            1e30,
            f32::MAX,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
        ];
        let mut x = 0x2545_f491u32;
        for _ in 0..200 {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            v.push(f32::from_bits(x));
        }
        v
    }

    #[test]
    fn the_clamp_is_the_scalar_clamp() {
        // The reference: each channel clamped and quantised on its own, as written out.
        let reference = |x: f32| -> (u64, bool) {
            let (x, sat) = if x >= MAX_RADIANCE {
                (MAX_RADIANCE, true)
            } else {
                (x.max(0.0), false)
            };
            ((x as f64 * FIXED_ONE + 0.5) as i64 as u64, sat)
        };
        let vals = edge_values();
        for (i, &a) in vals.iter().enumerate() {
            let v = Vec3A::new(
                a,
                vals[(i * 7 + 3) % vals.len()],
                vals[(i * 13 + 5) % vals.len()],
            );
            let mut p = PixelSums::default();
            p.add_sample(v);
            if !v.is_finite() {
                assert_eq!((p.invalid, p.sum, p.saturated), (1, [0; 3], 0), "{v}");
                continue;
            }
            let q = [v.x, v.y, v.z].map(reference);
            assert_eq!(p.sum, q.map(|(q, _)| q), "{v}");
            assert_eq!(p.sum_sq, q.map(|(q, _)| q as u128 * q as u128), "{v}");
            assert_eq!(p.saturated, q.iter().any(|&(_, s)| s) as u64, "{v}");
        }
    }

    #[test]
    fn a_pixel_summed_apart_then_added_is_each_sample_added() {
        let aovs = Aovs {
            depth: true,
            normal: true,
            albedo: true,
            ..Aovs::default()
        };
        let vals = edge_values();
        let sample = |i: usize| SampleValue {
            radiance: Vec3A::new(vals[i % vals.len()], vals[(i * 5 + 1) % vals.len()], 0.25),
            depth: vals[(i * 3 + 2) % vals.len()],
            normal: Vec3A::new(0.0, -1.0, vals[(i * 11) % vals.len()]),
            albedo: Vec3A::splat(0.5),
        };
        let (mut each, mut apart) = (Film::new(2, 3, 2, 1, aovs), Film::new(2, 3, 2, 1, aovs));
        for x in [2, 3] {
            let mut sums = PixelSums::default();
            for i in 0..3 * vals.len() {
                let s = sample(i + x as usize);
                each.add(x, 3, &s);
                sums.add_sample(s.radiance);
                apart.add_aovs(x, 3, &s);
            }
            apart.add_pixel(x, 3, &sums);
        }
        assert_eq!(each, apart);
        assert!(each.pixels.iter().all(|p| p.saturated > 0 && p.invalid > 0));
    }

    #[test]
    fn empty_pixel_is_black_not_nan() {
        assert_eq!(PixelSums::default().mean(), [0.0; 3]);
    }

    #[test]
    fn variance_matches_definition() {
        let mut p = PixelSums::default();
        for v in [1.0f32, 2.0, 3.0, 4.0] {
            p.add_sample(Vec3A::splat(v));
        }
        assert!((p.variance()[0] - 5.0 / 3.0).abs() < 1e-9);
    }

    #[test]
    fn film_round_trips_through_serde_without_loss() {
        let mut f = Film::new(
            3,
            4,
            2,
            2,
            Aovs {
                depth: true,
                normal: false,
                albedo: false,
                ..Aovs::default()
            },
        );
        f.add(
            3,
            4,
            &SampleValue {
                radiance: Vec3A::new(0.1, 70000.0, f32::NAN),
                depth: 2.5,
                ..Default::default()
            },
        );
        f.add(
            4,
            5,
            &SampleValue {
                radiance: Vec3A::splat(1.0 / 3.0),
                ..Default::default()
            },
        );
        let text = serde_json::to_string(&f).unwrap();
        let back: Film = serde_json::from_str(&text).unwrap();
        assert_eq!(back, f);
        assert_eq!(back.digest(), f.digest());
    }

    #[test]
    fn merge_is_order_independent() {
        // Samples split into uneven partial sums and merged in different orders.
        let samples: Vec<Vec3A> = (0..97)
            .map(|i| Vec3A::new(i as f32 * 0.137, 1.0 / (i as f32 + 0.3), (i % 7) as f32))
            .collect();
        let mut whole = PixelSums::default();
        for s in &samples {
            whole.add_sample(*s);
        }
        let mut parts = Vec::new();
        for chunk in samples.chunks(13) {
            let mut p = PixelSums::default();
            for s in chunk {
                p.add_sample(*s);
            }
            parts.push(p);
        }
        let mut fwd = PixelSums::default();
        for p in &parts {
            fwd.merge(p);
        }
        let mut rev = PixelSums::default();
        for p in parts.iter().rev() {
            rev.merge(p);
        }
        assert_eq!(whole, fwd);
        assert_eq!(whole, rev);
    }
}
