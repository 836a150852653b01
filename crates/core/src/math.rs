//! Portable maths: transcendental functions from the pure-Rust `libm` crate, never from
//! the platform's C library, so the same build gives the same bits on any x86-64 machine.
//! Basic arithmetic and `sqrt` are IEEE-754 exact everywhere, and Rust never fuses a
//! multiply and an add unless asked (`mul_add`), which this crate never does in the sample
//! path.

use glam::Vec3A;

pub const PI: f32 = std::f32::consts::PI;
pub const INV_PI: f32 = std::f32::consts::FRAC_1_PI;

#[inline]
pub fn sin(x: f32) -> f32 {
    libm::sinf(x)
}
#[inline]
pub fn cos(x: f32) -> f32 {
    libm::cosf(x)
}
#[inline]
pub fn sin_cos(x: f32) -> (f32, f32) {
    libm::sincosf(x)
}
#[inline]
pub fn tan(x: f32) -> f32 {
    libm::tanf(x)
}
#[inline]
pub fn atan2(y: f32, x: f32) -> f32 {
    libm::atan2f(y, x)
}
#[inline]
pub fn acos(x: f32) -> f32 {
    libm::acosf(x.clamp(-1.0, 1.0))
}
#[inline]
pub fn exp(x: f32) -> f32 {
    libm::expf(x)
}
#[inline]
pub fn asin(x: f32) -> f32 {
    libm::asinf(x.clamp(-1.0, 1.0))
}
/// The natural logarithm.
#[inline]
pub fn ln(x: f32) -> f32 {
    libm::logf(x)
}
/// `ln(1 + x)`, exact near `x = 0`.
#[inline]
pub fn ln_1p(x: f32) -> f32 {
    libm::log1pf(x)
}
#[inline]
pub fn powf(x: f32, y: f32) -> f32 {
    libm::powf(x, y)
}

/// Double-precision forms for scene loading (a camera's field of view, a spot light's
/// cone, a disk's outline, a black body's spectrum), which decides sample values as much as
/// the sample path does: a worker rebuilds the scene it traces.
pub mod f64 {
    #[inline]
    pub fn sin(x: f64) -> f64 {
        libm::sin(x)
    }
    #[inline]
    pub fn cos(x: f64) -> f64 {
        libm::cos(x)
    }
    #[inline]
    pub fn tan(x: f64) -> f64 {
        libm::tan(x)
    }
    #[inline]
    pub fn atan(x: f64) -> f64 {
        libm::atan(x)
    }
    #[inline]
    pub fn exp(x: f64) -> f64 {
        libm::exp(x)
    }
    #[inline]
    pub fn cbrt(x: f64) -> f64 {
        libm::cbrt(x)
    }
}

/// Sine and cosine of an angle in [-pi/4, pi/4] by minimax polynomials (the cephes
/// kernels, |error| < 1e-7): plain multiplies and adds, so the bits are the same on every
/// machine, and several times faster than a general `sincosf`. The warps that need trig
/// (concentric disc, cosine hemisphere) reduce their angles to this range themselves.
// The coefficients are cephes' published single-precision kernels, digit for digit.
#[allow(clippy::excessive_precision)]
#[inline]
pub fn sin_cos_quarter(x: f32) -> (f32, f32) {
    let z = x * x;
    let s = ((-1.951_529_6e-4 * z + 8.332_160_9e-3) * z - 1.666_665_5e-1) * z * x + x;
    let c = ((2.443_315_7e-5 * z - 1.388_731_6e-3) * z + 4.166_664_6e-2) * z * z - 0.5 * z + 1.0;
    (s, c)
}

/// Sine and cosine of a full turn's fraction `u` in [0, 1] (the angle 2 pi u), by the
/// quarter kernels: `u` less its nearest quarter turn is exact (the two are within a factor
/// of two, or the quarter is 0), and the quadrant swaps and negates the kernel's pair. The
/// same bits on every machine, like the kernels, in about two thirds of `sincosf`'s
/// instructions (callgrind, coffee: about 36 a call against 54).
#[inline]
pub fn sin_cos_turn(u: f32) -> (f32, f32) {
    debug_assert!((0.0..=1.0).contains(&u), "{u}");
    let k = (u * 4.0 + 0.5) as u32;
    let (s, c) = sin_cos_quarter((u - k as f32 * 0.25) * (2.0 * PI));
    match k & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// `sqrt` of a value clamped at zero: rounding can push `1 - x*x` slightly negative.
#[inline]
pub fn safe_sqrt(x: f32) -> f32 {
    x.max(0.0).sqrt()
}

/// pbrt-v4's `gamma(n)`: a conservative bound on the relative error of `n` floating-point
/// operations, used for the intersection error bounds that place spawned rays.
#[inline]
pub fn gamma(n: i32) -> f32 {
    let e = f32::EPSILON * 0.5;
    (n as f32 * e) / (1.0 - n as f32 * e)
}

#[inline]
pub fn next_float_up(v: f32) -> f32 {
    if v.is_infinite() && v > 0.0 {
        return v;
    }
    let v = if v == -0.0 { 0.0 } else { v };
    let bits = v.to_bits();
    let bits = if v >= 0.0 { bits + 1 } else { bits - 1 };
    f32::from_bits(bits)
}

#[inline]
pub fn next_float_down(v: f32) -> f32 {
    if v.is_infinite() && v < 0.0 {
        return v;
    }
    let v = if v == 0.0 { -0.0 } else { v };
    let bits = v.to_bits();
    let bits = if v > 0.0 { bits - 1 } else { bits + 1 };
    f32::from_bits(bits)
}

/// Moves a ray origin off the surface it leaves by the surface's own floating-point error
/// bound (pbrt-v4's `OffsetRayOrigin`), so self-intersection is avoided at every scene
/// scale without a hand-tuned epsilon.
#[inline]
pub fn offset_ray_origin(p: Vec3A, p_error: Vec3A, n: Vec3A, w: Vec3A) -> Vec3A {
    let d = n.abs().dot(p_error);
    let mut offset = n * d;
    if w.dot(n) < 0.0 {
        offset = -offset;
    }
    nudge_away(p + offset, offset)
}

/// The square roots of four lanes, each as `f32::sqrt` gives it (SSE's `sqrtps` on x86-64,
/// part of its baseline: no run-time dispatch).
#[inline(always)]
pub fn sqrt4(v: glam::Vec4) -> glam::Vec4 {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: SSE is part of baseline x86-64, which every build targets.
        #[allow(unused_unsafe)]
        let r = unsafe { std::arch::x86_64::_mm_sqrt_ps(v.into()) };
        r.into()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        glam::Vec4::from_array(v.to_array().map(f32::sqrt))
    }
}

/// Each component of `po` moved one float up where `off` is positive and one down where
/// it is negative (`next_float_up` / `next_float_down`), with no branch on the signs,
/// which follow the surface's normal and are no better than a coin toss to predict.
#[cfg(target_arch = "x86_64")]
#[inline]
fn nudge_away(po: Vec3A, off: Vec3A) -> Vec3A {
    // SAFETY: SSE2 is part of baseline x86-64, which every build targets (no run-time
    // dispatch: the instructions are fixed at compile time).
    unsafe { nudge_away_sse2(po, off) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "sse2")]
#[inline]
fn nudge_away_sse2(po: Vec3A, off: Vec3A) -> Vec3A {
    use std::arch::x86_64::*;
    let (v, o): (__m128, __m128) = (po.into(), off.into());
    let zero = _mm_setzero_ps();
    let sign = _mm_set1_ps(-0.0);
    let one = _mm_set1_epi32(1);
    let zero_sign = _mm_and_ps(_mm_cmpeq_ps(v, zero), sign);
    // Up: a zero of either sign is +0, then one step away from zero if the value is not
    // negative (a NaN is not), else one towards it; +inf stays.
    let v_up = _mm_andnot_ps(zero_sign, v);
    let ge = _mm_castps_si128(_mm_cmpge_ps(v_up, zero));
    let step_up = _mm_or_si128(
        _mm_and_si128(ge, one),
        _mm_andnot_si128(ge, _mm_set1_epi32(-1)),
    );
    let up = _mm_add_epi32(_mm_castps_si128(v_up), step_up);
    let up_lanes = _mm_andnot_ps(
        _mm_cmpeq_ps(v, _mm_set1_ps(f32::INFINITY)),
        _mm_cmpgt_ps(o, zero),
    );
    // Down: a zero is -0, then one step towards zero if the value is positive, else one
    // away from it (a NaN too); -inf stays.
    let v_down = _mm_or_ps(v, zero_sign);
    let gt = _mm_castps_si128(_mm_cmpgt_ps(v_down, zero));
    let step_down = _mm_or_si128(
        _mm_and_si128(gt, _mm_set1_epi32(-1)),
        _mm_andnot_si128(gt, one),
    );
    let down = _mm_add_epi32(_mm_castps_si128(v_down), step_down);
    let down_lanes = _mm_andnot_ps(
        _mm_cmpeq_ps(v, _mm_set1_ps(f32::NEG_INFINITY)),
        _mm_cmplt_ps(o, zero),
    );
    let select =
        |mask: __m128, a: __m128, b: __m128| _mm_or_ps(_mm_and_ps(mask, a), _mm_andnot_ps(mask, b));
    let r = select(
        up_lanes,
        _mm_castsi128_ps(up),
        select(down_lanes, _mm_castsi128_ps(down), v),
    );
    Vec3A::from(r)
}

/// `nudge_away` one component at a time, where SSE2 is not the baseline.
#[cfg(not(target_arch = "x86_64"))]
#[inline]
fn nudge_away(po: Vec3A, off: Vec3A) -> Vec3A {
    nudge_away_scalar(po, off)
}

#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
fn nudge_away_scalar(po: Vec3A, off: Vec3A) -> Vec3A {
    let round = |po: f32, off: f32| {
        if off > 0.0 {
            next_float_up(po)
        } else if off < 0.0 {
            next_float_down(po)
        } else {
            po
        }
    };
    Vec3A::new(round(po.x, off.x), round(po.y, off.y), round(po.z, off.z))
}

/// An orthonormal basis around a unit normal (Duff et al. 2017, branchless).
#[derive(Clone, Copy, Debug)]
pub struct Basis {
    pub s: Vec3A,
    pub t: Vec3A,
    pub n: Vec3A,
}

impl Basis {
    #[inline]
    pub fn from_normal(n: Vec3A) -> Self {
        let sign = 1.0f32.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        let s = Vec3A::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x);
        let t = Vec3A::new(b, sign + n.y * n.y * a, -n.y);
        Basis { s, t, n }
    }
    #[inline]
    pub fn to_local(&self, v: Vec3A) -> Vec3A {
        Vec3A::new(v.dot(self.s), v.dot(self.t), v.dot(self.n))
    }
    #[inline]
    pub fn to_world(&self, v: Vec3A) -> Vec3A {
        self.s * v.x + self.t * v.y + self.n * v.z
    }
}

/// Linear-RGB luminance (Rec. 709 primaries).
#[inline]
pub fn luminance(c: Vec3A) -> f32 {
    0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_lane_square_roots_are_each_lanes_f32_sqrt() {
        let mut lanes = vec![0.0, -0.0, 1.0, 2.0, f32::MIN_POSITIVE, 1e-45, f32::MAX];
        lanes.extend([f32::INFINITY, -1.0, f32::NAN, 0.5]);
        let mut x = 5u64;
        for _ in 0..4000 {
            x = crate::sampling::mix64(x);
            lanes.push(f32::from_bits(x as u32 & 0x7fff_ffff));
        }
        for c in lanes.chunks(4).filter(|c| c.len() == 4) {
            let got = sqrt4(glam::Vec4::from_slice(c)).to_array();
            for (g, v) in got.iter().zip(c) {
                let want = v.sqrt();
                assert!(
                    g.to_bits() == want.to_bits() || (g.is_nan() && want.is_nan()),
                    "{v}"
                );
            }
        }
    }

    #[test]
    fn the_branchless_nudge_moves_as_next_float_up_and_down_do() {
        let specials = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            1e-45,
            -1e-45,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
        ];
        let offs = [1.0, -1.0, 0.0, -0.0, 1e-30, -1e-30];
        let mut values: Vec<f32> = specials.to_vec();
        let mut h = 1u64;
        for _ in 0..3000 {
            h = crate::sampling::mix64(h);
            values.push(f32::from_bits(h as u32));
        }
        for (i, &v) in values.iter().enumerate() {
            for (j, &o) in offs.iter().enumerate() {
                let po = Vec3A::new(v, values[(i + 1) % values.len()], -v);
                let off = Vec3A::new(o, offs[(j + 1) % offs.len()], offs[(j + 2) % offs.len()]);
                let (a, b) = (nudge_away(po, off), nudge_away_scalar(po, off));
                let bits = |x: Vec3A| x.to_array().map(f32::to_bits);
                assert_eq!(bits(a), bits(b), "{po:?} nudged by the signs of {off:?}");
            }
        }
    }

    #[test]
    fn next_float_moves_one_ulp() {
        assert!(next_float_up(1.0) > 1.0);
        assert!(next_float_down(1.0) < 1.0);
        assert!(next_float_up(0.0) > 0.0);
        assert!(next_float_down(0.0) < 0.0);
        assert_eq!(next_float_up(-1.0), -0.99999994);
    }

    // The platform's sin and cos as the reference: they judge the kernels, decide nothing.
    #[allow(clippy::disallowed_methods)]
    #[test]
    fn quarter_sin_cos_is_accurate() {
        for i in 0..=1000 {
            let x = -PI / 4.0 + PI / 2.0 * i as f32 / 1000.0;
            let (s, c) = sin_cos_quarter(x);
            assert!((s as f64 - (x as f64).sin()).abs() < 2e-7, "sin {x}");
            assert!((c as f64 - (x as f64).cos()).abs() < 2e-7, "cos {x}");
        }
    }

    #[allow(clippy::disallowed_methods)]
    #[test]
    fn turn_sin_cos_is_accurate_over_the_whole_turn() {
        // Every quadrant, its edges and the ends of the turn.
        let n = 100_000;
        for i in (0..=n).chain([1, n - 1]) {
            let u = i as f32 / n as f32;
            let (s, c) = sin_cos_turn(u);
            let a = 2.0 * std::f64::consts::PI * u as f64;
            assert!((s as f64 - a.sin()).abs() < 4e-7, "sin at {u}: {s}");
            assert!((c as f64 - a.cos()).abs() < 4e-7, "cos at {u}: {c}");
        }
        for u in [
            0.125,
            0.375,
            0.625,
            0.875,
            f32::EPSILON,
            1.0 - f32::EPSILON / 2.0,
        ] {
            let (s, c) = sin_cos_turn(u);
            assert!((s * s + c * c - 1.0).abs() < 1e-6, "{u}");
        }
    }

    #[test]
    fn frame_is_orthonormal() {
        for n in [
            Vec3A::Z,
            -Vec3A::Z,
            Vec3A::X,
            Vec3A::new(0.3, -0.5, 0.8).normalize(),
        ] {
            let f = Basis::from_normal(n);
            assert!((f.s.length() - 1.0).abs() < 1e-5);
            assert!(f.s.dot(f.t).abs() < 1e-5 && f.s.dot(n).abs() < 1e-5);
            let v = Vec3A::new(0.1, 0.2, 0.9);
            assert!((f.to_world(f.to_local(v)) - v).length() < 1e-5);
        }
    }
}
