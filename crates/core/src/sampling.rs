//! Deterministic sample values and the warps that turn them into directions and points.
//!
//! Every value is a pure function of `(seed, frame, pixel, sample index, dimension)`:
//! nothing comes from entropy, time or the thread that happens to run the pixel, so any
//! partition of a frame into tiles and sample ranges reproduces the same bits.

use crate::math::{self, Basis, PI};
use glam::{Vec2, Vec3A};

/// Which low-discrepancy or random sequence feeds the sample dimensions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SamplerKind {
    /// Owen-scrambled Sobol (Burley 2020), each pixel and each 2D dimension pair with its
    /// own scramble, as pbrt-v4's padded Sobol sampler does.
    #[default]
    Sobol,
    /// Independent uniform values from a counter-based hash.
    Independent,
}

impl SamplerKind {
    pub fn name(self) -> &'static str {
        match self {
            SamplerKind::Sobol => "sobol",
            SamplerKind::Independent => "independent",
        }
    }
}

/// A 64-bit finaliser (splitmix64): a bijective avalanche mix.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
    z ^ (z >> 31)
}

/// Hashes a tuple of words into one; used to derive per-pixel and per-dimension seeds.
#[inline]
pub fn hash_words(words: &[u64]) -> u64 {
    let mut h = 0x9e3779b97f4a7c15u64;
    for &w in words {
        h = mix64(h ^ w.wrapping_add(0x9e3779b97f4a7c15).wrapping_add(h << 6));
    }
    h
}

/// Maps 32 random bits to a float in [0, 1) (24 bits of mantissa, never 1.0).
#[inline]
fn u32_to_unit(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / (1u32 << 24) as f32)
}

/// The sample stream of one pixel sample. Dimensions are consumed in a fixed order by the
/// camera and the integrator; `dim` is the next logical dimension.
#[derive(Clone, Debug)]
pub struct PixelSampler {
    kind: SamplerKind,
    pixel_seed: u64,
    index: u64,
    /// Low 32 bits of `index`, bit-reversed once here rather than at every draw.
    index_rev: u32,
    /// Seed offset of the 2^32-sample block `index` falls in (0 for the first block).
    block: u64,
    dim: u32,
}

impl PixelSampler {
    /// `seed` is the user's seed, `frame` the animation frame (1-based in the CLI; any
    /// value here), `(x, y)` the pixel in full-frame raster coordinates.
    #[inline]
    pub fn new(kind: SamplerKind, seed: u64, frame: u32, x: u32, y: u32, index: u64) -> Self {
        Self::with_pixel_seed(kind, Self::pixel_seed(seed, frame, x, y), index)
    }

    /// The per-pixel part of the address, hashed once per pixel rather than per sample.
    #[inline]
    pub fn pixel_seed(seed: u64, frame: u32, x: u32, y: u32) -> u64 {
        hash_words(&[seed, frame as u64, ((y as u64) << 32) | x as u64])
    }

    /// Same as `new` with `pixel_seed` precomputed.
    #[inline]
    pub fn with_pixel_seed(kind: SamplerKind, pixel_seed: u64, index: u64) -> Self {
        PixelSampler {
            kind,
            pixel_seed,
            index,
            index_rev: (index as u32).reverse_bits(),
            block: if index >> 32 != 0 {
                mix64(index >> 32)
            } else {
                0
            },
            dim: 0,
        }
    }

    /// Jumps to a fixed logical dimension (the integrator gives each bounce its own range so
    /// that an early termination in one path never shifts the values of another).
    #[inline]
    pub fn set_dimension(&mut self, dim: u32) {
        self.dim = dim;
    }

    #[inline]
    fn dim_seed(&self, dim: u32) -> u64 {
        mix64(self.pixel_seed ^ (dim as u64).wrapping_mul(0xd1b54a32d192ed03))
    }

    #[inline]
    pub fn get_1d(&mut self) -> f32 {
        let d = self.dim;
        self.dim += 1;
        let seed = self.dim_seed(d);
        match self.kind {
            SamplerKind::Sobol => {
                let (i_rev, s) = shuffled_index_rev(self.index_rev, self.block, seed);
                u32_to_unit(
                    owen_scramble_rev(
                        i_rev.reverse_bits(),
                        s.wrapping_mul(0x9e37_79b9) ^ 0x68bc_21eb,
                    )
                    .reverse_bits(),
                )
            }
            SamplerKind::Independent => u32_to_unit((mix64(seed ^ mix64(self.index)) >> 32) as u32),
        }
    }

    #[inline]
    pub fn get_2d(&mut self) -> Vec2 {
        let d = self.dim;
        self.dim += 2;
        let seed = self.dim_seed(d);
        match self.kind {
            SamplerKind::Sobol => sobol_2d(self.index_rev, self.block, seed),
            SamplerKind::Independent => {
                let h = mix64(seed ^ mix64(self.index));
                Vec2::new(u32_to_unit((h >> 32) as u32), u32_to_unit(h as u32))
            }
        }
    }
}

// Owen-scrambled Sobol, after Burley, "Practical Hash-based Owen Scrambling" (JCGT 2020).
// Every 2D pair of dimensions uses the first two Sobol dimensions (a (0,2)-sequence) with
// its own nested-uniform index shuffle and its own Owen scrambles, as pbrt-v4's padded
// Sobol sampler does. Written here rather than calling `sobol_burley::sample` per
// dimension: that recomputes the index shuffle and a 16-step matrix product for every
// value and was 37% of the render time; this needs one shuffle and four table lookups per
// pair. Indices are 32-bit; beyond 2^32 samples a pixel moves to a freshly seeded sequence.

/// Laine–Karras style hash that acts as a nested uniform (Owen) scramble on bit-reversed
/// input (Burley 2020, improved constants).
#[inline]
fn owen_scramble_rev(mut x: u32, seed: u32) -> u32 {
    x ^= x.wrapping_mul(0x3d20_adea);
    x = x.wrapping_add(seed);
    x = x.wrapping_mul((seed >> 16) | 1);
    x ^= x.wrapping_mul(0x0552_6c56);
    x ^= x.wrapping_mul(0x53a2_2864);
    x
}

/// The shuffled sample index, bit-reversed, and a seed for the value scrambles.
/// `index_rev` is the bit-reversed low word of the index; `block` the seed offset of its
/// 2^32-sample block (0 for the first).
#[inline]
fn shuffled_index_rev(index_rev: u32, block: u64, seed: u64) -> (u32, u32) {
    let seed = if block != 0 {
        mix64(seed ^ block)
    } else {
        seed
    };
    let s_index = (seed >> 32) as u32;
    (owen_scramble_rev(index_rev, s_index), seed as u32)
}

/// Column `k` of the generator matrix of Sobol dimension 1: the direction number that bit
/// `k` of the index (counted from the least significant) contributes to the value.
const fn sobol1_column(k: usize) -> u32 {
    let mut v = 1u32 << 31;
    let mut j = 0;
    while j < k {
        v ^= v >> 1;
        j += 1;
    }
    v
}

/// Both values of the (0,2)-sequence's pair, bit-reversed, read straight off the
/// bit-reversed index a byte at a time: entry `[byte][b]` is what bits `b` of byte `byte`
/// of the reversed index contribute. The high word is dimension 0's reversed value (the
/// index in natural order: those bits moved back into place); the low word is dimension
/// 1's (its matrix applied to those bits, then reversed). One pass over four bytes does
/// what a bit reversal of the index and then a lookup of dimension 1 did.
const SOBOL_PAIR_TABLE: [[u64; 256]; 4] = {
    let mut t = [[0u64; 256]; 4];
    let mut byte = 0;
    while byte < 4 {
        let mut b = 0;
        while b < 256 {
            let mut x_rev = 0u32;
            let mut y = 0u32;
            let mut bit = 0;
            while bit < 8 {
                if b & (1 << bit) != 0 {
                    // Bit `r` of the reversed index is bit `31 - r` of the index.
                    let k = 31 - (byte * 8 + bit);
                    x_rev |= 1 << k;
                    y ^= sobol1_column(k);
                }
                bit += 1;
            }
            // Stored bit-reversed: the scramble works on reversed values.
            t[byte][b] = ((x_rev as u64) << 32) | y.reverse_bits() as u64;
            b += 1;
        }
        byte += 1;
    }
    t
};

/// Bit-reversed values of Sobol dimensions 0 and 1 (high and low word) at the index
/// whose bit reversal is `i_rev`.
#[inline]
fn sobol_pair_rev(i_rev: u32) -> u64 {
    let t = &SOBOL_PAIR_TABLE;
    t[0][(i_rev & 0xff) as usize]
        ^ t[1][((i_rev >> 8) & 0xff) as usize]
        ^ t[2][((i_rev >> 16) & 0xff) as usize]
        ^ t[3][(i_rev >> 24) as usize]
}

#[inline]
fn sobol_2d(index_rev: u32, block: u64, seed: u64) -> Vec2 {
    let (i_rev, s) = shuffled_index_rev(index_rev, block, seed);
    // Dimension 0 is the van der Corput sequence, the bit-reversed index: its value,
    // bit-reversed, is the (shuffled) index in natural bit order.
    let pair = sobol_pair_rev(i_rev);
    let (x_rev, y_rev) = ((pair >> 32) as u32, pair as u32);
    let s1 = s.wrapping_mul(0x9e37_79b9) ^ 0x68bc_21eb;
    let s2 = s.wrapping_mul(0x85eb_ca6b) ^ 0x02e5_be93;
    // x86-64 has no bit-reverse instruction; reversing both words in one u64 costs little
    // more than reversing one (reverse(a << 32 | b) = reverse(b) << 32 | reverse(a)).
    let both = (((owen_scramble_rev(x_rev, s1) as u64) << 32)
        | owen_scramble_rev(y_rev, s2) as u64)
        .reverse_bits();
    Vec2::new(u32_to_unit(both as u32), u32_to_unit((both >> 32) as u32))
}

/// Shirley–Chiu concentric mapping of the unit square onto the unit disc: uniform in area
/// and continuous, so stratification survives the warp.
#[inline]
pub fn concentric_disk(u: Vec2) -> Vec2 {
    let o = u * 2.0 - Vec2::ONE;
    if o.x == 0.0 && o.y == 0.0 {
        return Vec2::ZERO;
    }
    // |x| > |y|: theta = pi/4 (y/x). Else theta = pi/2 - pi/4 (x/y), so cos(theta) =
    // sin(a) and sin(theta) = cos(a). The octant is picked by selects, not a branch: it is
    // a coin toss for the predictor.
    let wide = o.x.abs() > o.y.abs();
    let (num, den) = if wide { (o.y, o.x) } else { (o.x, o.y) };
    let (s, c) = math::sin_cos_quarter((PI / 4.0) * (num / den));
    let (a, b) = if wide { (c, s) } else { (s, c) };
    Vec2::new(a, b) * den
}

/// The derivation's literal lens sample: a radius uniform in [0, 1] and a uniform angle.
/// The density is 1/(2 pi r): samples crowd the centre of the lens.
#[inline]
pub fn uniform_radius_disk(u: Vec2) -> Vec2 {
    let (s, c) = math::sin_cos(2.0 * PI * u.y);
    Vec2::new(c, s) * u.x
}

/// Uniform point in a regular polygon with `n` blades inscribed in the unit circle, the
/// first vertex at angle `rotation` (radians). Each of the `n` triangles fan-out from the
/// centre has the same area, so picking one with `u.x` and warping inside it is uniform.
#[inline]
pub fn polygon_disk(u: Vec2, n: u32, rotation: f32) -> Vec2 {
    let nf = n as f32;
    let scaled = u.x * nf;
    let i = (scaled as u32).min(n - 1);
    let ux = (scaled - i as f32).clamp(0.0, 1.0);
    let a0 = rotation + 2.0 * PI * i as f32 / nf;
    let a1 = rotation + 2.0 * PI * (i + 1) as f32 / nf;
    let (s0, c0) = math::sin_cos(a0);
    let (s1, c1) = math::sin_cos(a1);
    // Uniform point in the triangle (0, v0, v1).
    let su = ux.sqrt();
    let b0 = su * (1.0 - u.y);
    let b1 = su * u.y;
    Vec2::new(c0 * b0 + c1 * b1, s0 * b0 + s1 * b1)
}

/// Cosine-weighted hemisphere direction around +z (Malley's method).
#[inline]
pub fn cosine_hemisphere(u: Vec2) -> Vec3A {
    let d = concentric_disk(u);
    let z = math::safe_sqrt(1.0 - d.x * d.x - d.y * d.y);
    Vec3A::new(d.x, d.y, z)
}

#[inline]
pub fn uniform_sphere(u: Vec2) -> Vec3A {
    let z = 1.0 - 2.0 * u.x;
    let r = math::safe_sqrt(1.0 - z * z);
    let (s, c) = math::sin_cos(2.0 * PI * u.y);
    Vec3A::new(r * c, r * s, z)
}

/// Uniform direction inside the cone around `axis` with `cos_max` as cosine of its half-angle.
#[inline]
pub fn uniform_cone(u: Vec2, cos_max: f32, axis: Vec3A) -> Vec3A {
    let cos_t = 1.0 - u.x * (1.0 - cos_max);
    let sin_t = math::safe_sqrt(1.0 - cos_t * cos_t);
    let (s, c) = math::sin_cos(2.0 * PI * u.y);
    Basis::from_normal(axis).to_world(Vec3A::new(c * sin_t, s * sin_t, cos_t))
}

/// Barycentrics of a uniform point on a triangle (the square-root parameterisation).
#[inline]
pub fn uniform_triangle(u: Vec2) -> (f32, f32, f32) {
    let su = u.x.sqrt();
    let b0 = 1.0 - su;
    let b1 = u.y * su;
    (b0, b1, 1.0 - b0 - b1)
}

#[inline]
pub fn power_heuristic(f_pdf: f32, g_pdf: f32) -> f32 {
    let f = f_pdf * f_pdf;
    let g = g_pdf * g_pdf;
    if f.is_infinite() {
        return 1.0;
    }
    if f + g == 0.0 {
        0.0
    } else {
        f / (f + g)
    }
}

/// A piecewise-constant 1D distribution with an inverse-CDF sampler.
#[derive(Clone, Debug)]
pub struct Distribution1D {
    pub func: Vec<f32>,
    pub cdf: Vec<f32>,
    pub integral: f32,
}

impl Distribution1D {
    pub fn new(func: &[f32]) -> Self {
        let n = func.len().max(1);
        let func: Vec<f32> = if func.is_empty() {
            vec![1.0]
        } else {
            func.iter().map(|v| v.max(0.0)).collect()
        };
        let mut cdf = vec![0.0f32; n + 1];
        // Accumulate in f64 so large tables keep their shape.
        let mut acc = 0.0f64;
        for i in 0..n {
            acc += func[i] as f64 / n as f64;
            cdf[i + 1] = acc as f32;
        }
        let integral = acc as f32;
        if integral <= 0.0 {
            for (i, c) in cdf.iter_mut().enumerate() {
                *c = i as f32 / n as f32;
            }
        } else {
            for c in cdf.iter_mut() {
                *c /= integral;
            }
        }
        cdf[n] = 1.0;
        Distribution1D {
            func,
            cdf,
            integral,
        }
    }

    pub fn len(&self) -> usize {
        self.func.len()
    }

    pub fn is_empty(&self) -> bool {
        self.func.is_empty()
    }

    /// Returns (continuous value in [0,1), pdf, bucket index).
    #[inline]
    pub fn sample_continuous(&self, u: f32) -> (f32, f32, usize) {
        let i = self.find(u);
        let c0 = self.cdf[i];
        let c1 = self.cdf[i + 1];
        let du = if c1 > c0 { (u - c0) / (c1 - c0) } else { 0.0 };
        let pdf = if self.integral > 0.0 {
            self.func[i] / self.integral
        } else {
            1.0
        };
        (
            ((i as f32 + du) / self.len() as f32).min(1.0 - f32::EPSILON),
            pdf,
            i,
        )
    }

    /// Returns (bucket index, probability of that bucket).
    #[inline]
    pub fn sample_discrete(&self, u: f32) -> (usize, f32) {
        let i = self.find(u);
        (i, self.discrete_pdf(i))
    }

    #[inline]
    pub fn discrete_pdf(&self, i: usize) -> f32 {
        self.cdf[i + 1] - self.cdf[i]
    }

    #[inline]
    fn find(&self, u: f32) -> usize {
        // Largest i with cdf[i] <= u, clamped to a valid bucket.
        let i = self.cdf.partition_point(|&c| c <= u);
        i.saturating_sub(1).min(self.len() - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_address_same_values() {
        for kind in [SamplerKind::Sobol, SamplerKind::Independent] {
            let mut a = PixelSampler::new(kind, 7, 1, 10, 20, 33);
            let mut b = PixelSampler::new(kind, 7, 1, 10, 20, 33);
            for _ in 0..50 {
                assert_eq!(a.get_2d(), b.get_2d());
                assert_eq!(a.get_1d().to_bits(), b.get_1d().to_bits());
            }
        }
    }

    #[test]
    fn values_depend_on_every_coordinate() {
        let base = PixelSampler::new(SamplerKind::Sobol, 7, 1, 10, 20, 33).get_2d();
        for s in [
            PixelSampler::new(SamplerKind::Sobol, 8, 1, 10, 20, 33),
            PixelSampler::new(SamplerKind::Sobol, 7, 2, 10, 20, 33),
            PixelSampler::new(SamplerKind::Sobol, 7, 1, 11, 20, 33),
            PixelSampler::new(SamplerKind::Sobol, 7, 1, 10, 21, 33),
            PixelSampler::new(SamplerKind::Sobol, 7, 1, 10, 20, 34),
        ] {
            let mut s = s;
            assert_ne!(s.get_2d(), base);
        }
    }

    #[test]
    fn neighbouring_pixels_are_decorrelated() {
        // The first sample of adjacent pixels must not follow one sequence: their
        // correlation over many pixels is near zero.
        let n = 4096;
        let (mut sxy, mut sx, mut sy, mut sxx, mut syy) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
        for i in 0..n {
            let a = PixelSampler::new(SamplerKind::Sobol, 0, 1, i, 0, 0).get_1d() as f64;
            let b = PixelSampler::new(SamplerKind::Sobol, 0, 1, i + 1, 0, 0).get_1d() as f64;
            sxy += a * b;
            sx += a;
            sy += b;
            sxx += a * a;
            syy += b * b;
        }
        let nf = n as f64;
        let cov = sxy / nf - sx / nf * sy / nf;
        let corr = cov / ((sxx / nf - (sx / nf).powi(2)) * (syy / nf - (sy / nf).powi(2))).sqrt();
        // 5 sigma for independent values is 5/sqrt(n) = 0.078.
        assert!(corr.abs() < 0.078, "correlation {corr}");
    }

    #[test]
    fn the_pair_table_is_the_reversal_and_the_matrix_of_dimension_1() {
        // Dimension 1 bit by bit: the columns of the index's set bits, xored.
        let direct = |i: u32| -> (u32, u32) {
            let y = (0..32)
                .filter(|k| i >> k & 1 != 0)
                .fold(0u32, |acc, k| acc ^ sobol1_column(k));
            (i, y.reverse_bits())
        };
        let mut i = 0x9e37_79b9u32;
        for _ in 0..1000 {
            i = (mix64(i as u64) >> 32) as u32;
            let pair = sobol_pair_rev(i.reverse_bits());
            assert_eq!(
                ((pair >> 32) as u32, pair as u32),
                direct(i),
                "index {i:#x}"
            );
        }
        // Dimension 1's first values: 1/2, 3/4, 1/4 (index 1, 2, 3).
        let y = |i: u32| (sobol_pair_rev(i.reverse_bits()) as u32).reverse_bits();
        assert_eq!([y(1), y(2), y(3)], [1 << 31, 3 << 30, 1 << 30]);
    }

    #[test]
    fn sobol_is_stratified_within_a_pixel() {
        // 16 samples of a 2D pair land one in each cell of a 4x4 grid.
        let mut cells = [0u32; 16];
        for i in 0..16 {
            let u = PixelSampler::new(SamplerKind::Sobol, 3, 1, 5, 5, i).get_2d();
            cells[(u.x * 4.0) as usize + 4 * (u.y * 4.0) as usize] += 1;
        }
        assert!(cells.iter().all(|&c| c == 1), "{cells:?}");
    }

    #[test]
    fn sobol_prefixes_are_stratified_in_1d_and_2d() {
        for n in [4u64, 64, 256] {
            let side = (n as f64).sqrt() as usize;
            let mut cells = vec![0u32; n as usize];
            let mut bins = vec![0u32; n as usize];
            for i in 0..n {
                let mut s = PixelSampler::new(SamplerKind::Sobol, 11, 2, 7, 9, i);
                s.set_dimension(6);
                let u = s.get_2d();
                cells[(u.x * side as f32) as usize + side * (u.y * side as f32) as usize] += 1;
                s.set_dimension(20);
                bins[(s.get_1d() * n as f32) as usize] += 1;
            }
            if side * side == n as usize {
                assert!(cells.iter().all(|&c| c == 1), "2D, n = {n}");
            }
            assert!(bins.iter().all(|&c| c == 1), "1D, n = {n}");
        }
    }

    #[test]
    fn many_samples_do_not_repeat() {
        let a = PixelSampler::new(SamplerKind::Sobol, 0, 1, 0, 0, 5).get_2d();
        let b = PixelSampler::new(SamplerKind::Sobol, 0, 1, 0, 0, 5 + (1 << 32)).get_2d();
        assert_ne!(a, b);
    }

    /// Chi-square of n points over a polar grid of equal-area cells; returns the statistic.
    fn chi_square_disk(warp: impl Fn(Vec2) -> Vec2) -> f64 {
        let (rings, sectors) = (8usize, 8usize);
        let mut bins = vec![0u32; rings * sectors];
        let n = 64_000u64;
        for i in 0..n {
            let u = PixelSampler::new(SamplerKind::Independent, 1, 1, 0, 0, i).get_2d();
            let p = warp(u);
            let r2 = (p.x * p.x + p.y * p.y).min(0.999_999);
            let ring = (r2 * rings as f32) as usize; // equal area rings: r^2 uniform
            let a = (math::atan2(p.y, p.x) / (2.0 * PI) + 1.0).fract();
            let sector = ((a * sectors as f32) as usize).min(sectors - 1);
            bins[ring * sectors + sector] += 1;
        }
        let e = n as f64 / bins.len() as f64;
        bins.iter().map(|&o| (o as f64 - e).powi(2) / e).sum()
    }

    #[test]
    fn concentric_disk_is_uniform() {
        // 63 degrees of freedom: the 0.999 quantile is 103.4.
        let chi = chi_square_disk(concentric_disk);
        assert!(chi < 103.4, "chi-square {chi}");
    }

    #[test]
    fn uniform_radius_crowds_the_centre() {
        let chi = chi_square_disk(uniform_radius_disk);
        assert!(
            chi > 1000.0,
            "chi-square {chi}: uniform-radius should not look uniform"
        );
        // The inner ring (r < sqrt(1/8) = 0.354) holds 35% of samples instead of 12.5%.
        let n = 10_000;
        let inner = (0..n)
            .filter(|&i| {
                let u = PixelSampler::new(SamplerKind::Independent, 2, 1, 0, 0, i).get_2d();
                uniform_radius_disk(u).length() < 0.125f32.sqrt()
            })
            .count() as f64
            / n as f64;
        assert!((inner - 0.3536).abs() < 0.02, "inner fraction {inner}");
    }

    #[test]
    fn polygon_points_stay_inside() {
        for i in 0..2000 {
            let u = PixelSampler::new(SamplerKind::Independent, 3, 1, 0, 0, i).get_2d();
            let p = polygon_disk(u, 6, 0.3);
            // inside the inscribed hexagon: every edge's inward half plane
            for k in 0..6 {
                let a = 0.3 + 2.0 * PI * (k as f32 + 0.5) / 6.0;
                let apothem = math::cos(PI / 6.0);
                assert!(p.x * math::cos(a) + p.y * math::sin(a) <= apothem + 1e-5);
            }
        }
    }

    #[test]
    fn distribution_samples_buckets_by_weight() {
        let d = Distribution1D::new(&[1.0, 0.0, 3.0]);
        assert_eq!(d.sample_discrete(0.1).0, 0);
        assert_eq!(d.sample_discrete(0.3).0, 2);
        assert!((d.discrete_pdf(2) - 0.75).abs() < 1e-6);
        assert_eq!(d.discrete_pdf(1), 0.0);
    }
}
