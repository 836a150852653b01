//! The spectral mode: light carried at sampled wavelengths instead of as RGB.
//!
//! A spectral path carries its radiance at three wavelengths at once, in the three lanes
//! the RGB path uses for red, green and blue, so every BSDF, Fresnel term and light works
//! on them unchanged: what differs is what goes in and what comes out.
//!
//! - **Wavelengths** (hero-wavelength sampling, Wilkie et al. 2014, as pbrt-v4 does): one
//!   number `u` places the first; the others are `u + 1/3` and `u + 2/3` (wrapped), each
//!   through pbrt-v4's importance density of the visible range,
//!   `p(lambda) = 0.0039398042 / cosh^2(0.0072 (lambda - 538))` on [360, 830] nm, which
//!   follows the observer's sensitivity. pbrt-v4 carries four; three keep the RGB path's
//!   lanes and code, and change the noise of colour, not its mean.
//! - **In**: an RGB reflectance becomes the smooth spectrum of the fitted table
//!   ([`fit`], Jakob and Hanika 2019, at pbrt-v4's resolution of 64) of the colour clamped to [0, 1] (pbrt-v4's
//!   `RGBAlbedoSpectrum`); an unbounded value (a metal's eta and k, a tint) is twice its
//!   largest component times the table's spectrum of the colour divided by that
//!   (`RGBUnboundedSpectrum`); an RGB light is that times D65, normalised to luminance 1 as
//!   pbrt-v4 normalises its lights (`RGBIlluminantSpectrum` and `SpectrumToPhotometric`).
//!   Indices given as spectra ([`IndexSpectra`]) are read at the wavelengths instead; a
//!   glass's at the hero wavelength alone, which the path then carries alone
//!   ([`Wavelengths::terminate_secondary`]): dispersion.
//! - **Out**: the film's CIE 1931 sensor (pbrt-v4's `PixelSensor` for `cie1931`): XYZ is
//!   the average over the wavelengths of the observer's functions times the radiance over
//!   the wavelength's density. The film sums XYZ (never negative, where a sample's sRGB can
//!   be) and its means are converted to linear sRGB when read (`Aovs::xyz`).
//!
//! Each step is plain f32 arithmetic and `libm`, so a spectral sample has the same bits on
//! every machine, as an RGB one does.

pub mod cie;
pub mod fit;

use glam::Vec3A;
use std::sync::{LazyLock, OnceLock};

/// The fitted table's resolution, pbrt-v4's.
const RES: usize = 64;

/// The table's `z` grid, as the fit uses it and as the lookup does.
static GRID: LazyLock<Vec<f64>> = LazyLock::new(|| fit::z_grid(RES));
static Z: LazyLock<Vec<f32>> = LazyLock::new(|| GRID.iter().map(|&v| v as f32).collect());

/// The table's chains (see [`fit`]), each fitted when first read.
static CHAINS: LazyLock<Vec<OnceLock<Vec<[f32; 3]>>>> =
    LazyLock::new(|| (0..3 * RES * RES).map(|_| OnceLock::new()).collect());

/// The fitted coefficients of chain `(l, x i, y j)`, by `z` index.
#[inline]
fn chain(l: usize, j: usize, i: usize) -> &'static [[f32; 3]] {
    CHAINS[(l * RES + j) * RES + i].get_or_init(|| fit::fit_chain(&GRID, l, i, j))
}

/// Per nm from 360 to 830: the observer's x, y, z and D65 over D65's luminance sum.
static OBSERVER: LazyLock<Vec<[f32; 4]>> = LazyLock::new(|| {
    let d65: Vec<f64> = (0..cie::CMF_1931.len())
        .map(|i| d65_nm(cie::CMF_FIRST + i as u32))
        .collect();
    let y: f64 = cie::CMF_1931.iter().zip(&d65).map(|(c, d)| c[1] * d).sum();
    cie::CMF_1931
        .iter()
        .zip(&d65)
        .map(|(c, d)| [c[0] as f32, c[1] as f32, c[2] as f32, (d / y) as f32])
        .collect()
});

/// D65 at a multiple of 5 nm in [300, 830]: the CIE's table to 780 nm, the D series'
/// formula for 6504 K beyond (the table the CIE gives to 830 nm is that formula).
pub(crate) fn d65_5nm(lambda: u32) -> f64 {
    let i = ((lambda - 300) / 5) as usize;
    match cie::D65_5NM.get(i) {
        Some(&v) => v,
        None => d_series(6504.0, i),
    }
}

/// D65 at a whole nm in [360, 830], linear between the 5 nm values.
pub fn d65_nm(lambda: u32) -> f64 {
    between_5nm(&d65_5nm, lambda)
}

/// A spectrum given at multiples of 5 nm (`at`), at the whole nm `lambda`: linear between.
fn between_5nm(at: &dyn Fn(u32) -> f64, lambda: u32) -> f64 {
    let lo = lambda - lambda % 5;
    if lo == lambda {
        return at(lo);
    }
    let t = (lambda - lo) as f64 / 5.0;
    (1.0 - t) * at(lo) + t * at(lo + 5)
}

/// The CIE daylight spectrum of correlated colour temperature `t` kelvin (4000-25000) at
/// the `i`-th 5 nm step from 300 nm: S0 + M1 S1 + M2 S2, its chromaticity from the CIE's
/// formula (CIE 015:2018, 4.1.2).
pub fn d_series(t: f64, i: usize) -> f64 {
    let (t2, t3) = (t * t, t * t * t);
    let x = if t <= 7000.0 {
        -4.6070e9 / t3 + 2.9678e6 / t2 + 0.09911e3 / t + 0.244063
    } else {
        -2.0064e9 / t3 + 1.9018e6 / t2 + 0.24748e3 / t + 0.237040
    };
    let y = -3.0 * x * x + 2.87 * x - 0.275;
    let m = 0.0241 + 0.2562 * x - 0.7341 * y;
    let m1 = (-1.3515 - 1.7703 * x + 5.9114 * y) / m;
    let m2 = (0.0300 - 31.4424 * x + 30.0717 * y) / m;
    cie::S0_5NM[i] + m1 * cie::S1_5NM[i] + m2 * cie::S2_5NM[i]
}

/// The daylight (or, below 4000 K, black-body) spectrum pbrt-v4 white-balances from,
/// `Spectra::D(T)`, at each whole nm from 360 to 830: the temperature corrected for the
/// revised second radiation constant (x 1.4388 / 1.4380), the 5 nm values joined linearly.
fn illuminant_of(kelvin: f64) -> Vec<f64> {
    let cct = kelvin * 1.4388 / 1.4380;
    (360..=830u32)
        .map(|l| {
            if cct < 4000.0 {
                return planck(l as f64, cct);
            }
            between_5nm(&|l| d_series(cct, ((l - 300) / 5) as usize), l)
        })
        .collect()
}

/// Planck's law at `lambda` nm and `t` kelvin (W sr^-1 m^-3).
pub fn planck(lambda: f64, t: f64) -> f64 {
    const C: f64 = 299_792_458.0;
    const H: f64 = 6.626_070_15e-34;
    const KB: f64 = 1.380_649e-23;
    let l = lambda * 1e-9;
    (2.0 * H * C * C) / (l.powi(5) * (crate::math::f64::exp(H * C / (l * KB * t)) - 1.0))
}

/// The chromaticity (x, y) of a spectrum given at each nm from 360 to 830.
fn chromaticity(s: &[f64]) -> [f64; 2] {
    let mut xyz = [0.0; 3];
    for (c, v) in cie::CMF_1931.iter().zip(s) {
        for k in 0..3 {
            xyz[k] += c[k] * v;
        }
    }
    let sum = xyz[0] + xyz[1] + xyz[2];
    [xyz[0] / sum, xyz[1] / sum]
}

/// The colour temperatures `white_balance` takes, kelvin.
pub const WHITE_BALANCE_KELVIN: std::ops::RangeInclusive<f64> = 1000.0..=40_000.0;

/// pbrt-v4's white balance (`WhiteBalance`, a von Kries adaptation in Bradford's cone
/// space) from the white of an illuminant of `kelvin` to sRGB's D65, as a matrix on XYZ.
pub fn white_balance(kelvin: f64) -> [[f32; 3]; 3] {
    const LMS_FROM_XYZ: [[f64; 3]; 3] = [
        [0.8951, 0.2664, -0.1614],
        [-0.7502, 1.7135, 0.0367],
        [0.0389, -0.0685, 1.0296],
    ];
    let xyz_from_lms = inverse3(LMS_FROM_XYZ);
    let d65: Vec<f64> = (360..=830).map(d65_nm).collect();
    let lms = |xy: [f64; 2]| {
        let xyz = [xy[0] / xy[1], 1.0, (1.0 - xy[0] - xy[1]) / xy[1]];
        LMS_FROM_XYZ.map(|r| r[0] * xyz[0] + r[1] * xyz[1] + r[2] * xyz[2])
    };
    let (src, dst) = (
        lms(chromaticity(&illuminant_of(kelvin))),
        lms(chromaticity(&d65)),
    );
    let mut m = [[0.0f32; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            let s: f64 = (0..3)
                .map(|k| xyz_from_lms[i][k] * (dst[k] / src[k]) * LMS_FROM_XYZ[k][j])
                .sum();
            *v = s as f32;
        }
    }
    m
}

/// The inverse of `m` (by its adjugate; `m` is well conditioned).
fn inverse3(m: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let c = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = c(j, i) / det;
        }
    }
    out
}

/// A spectrum given at each nm from 360 to 830 (pbrt-v4's `DenselySampledSpectrum`), read
/// at a wavelength's nearest nm.
#[derive(Clone, Debug, PartialEq)]
pub struct Dense(Box<[f32]>);

impl Dense {
    /// Linear between (wavelength nm, value) `pairs` (wavelengths increasing), as pbrt-v4's
    /// `PiecewiseLinearSpectrum`, and the end values beyond them, where pbrt-v4 gives 0: for
    /// an index of refraction 0 is no material at all (its Fresnel term divides by zero).
    /// [`each_nm`] as f32.
    pub fn from_pairs(pairs: &[(f64, f64)]) -> Dense {
        Dense::from_pairs_beyond(pairs, Beyond::Ends)
    }

    /// As [`Dense::from_pairs`], with `beyond` saying what lies outside the pairs.
    pub fn from_pairs_beyond(pairs: &[(f64, f64)], beyond: Beyond) -> Dense {
        Dense(
            each_nm(pairs, beyond)
                .into_iter()
                .map(|v| v as f32)
                .collect(),
        )
    }

    /// `f` at each nm from 360 to 830.
    pub fn from_fn(f: impl Fn(f64) -> f64) -> Dense {
        Dense((360..=830).map(|l| f(l as f64) as f32).collect())
    }

    /// Its luminance as the film's CIE 1931 sensor sees it: the sum over each nm of the
    /// observer's y times the value (an RGB light lifted by `Wavelengths::illuminant`
    /// has the luminance of its RGB).
    pub fn luminance(&self) -> f64 {
        cie::CMF_1931
            .iter()
            .zip(self.0.iter())
            .map(|(c, &v)| c[1] * v as f64)
            .sum()
    }

    /// Each value times `k`.
    pub fn scaled(&self, k: f64) -> Dense {
        Dense(self.0.iter().map(|&v| (v as f64 * k) as f32).collect())
    }

    /// The spectrum at the wavelengths.
    #[inline]
    pub fn at(&self, w: &Wavelengths) -> Vec3A {
        Vec3A::from_array(w.lambda.to_array().map(|l| self.0[nm_index(l)]))
    }
}

/// What a sampled spectrum is beyond its first and last wavelengths.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Beyond {
    /// The end values: for an index of refraction, where 0 would be no material.
    Ends,
    /// 0, as pbrt-v4's `PiecewiseLinearSpectrum`: for light and reflectance spectra.
    Zero,
}

/// A sampled spectrum's value at `l` nm: linear between its (wavelength, value) `pairs`
/// (the first pair at or beyond `l` and the one before), the end values beyond them; 0
/// for no pairs. The importer's RGB of a spectrum and the spectral mode's read it alike.
pub fn sampled(pairs: &[(f64, f64)], l: f64) -> f64 {
    sampled_beyond(pairs, l, Beyond::Ends)
}

/// As [`sampled`], with `beyond` saying what lies outside the pairs.
pub fn sampled_beyond(pairs: &[(f64, f64)], l: f64, beyond: Beyond) -> f64 {
    let (Some(first), Some(last)) = (pairs.first(), pairs.last()) else {
        return 0.0;
    };
    if beyond == Beyond::Zero && !(first.0..=last.0).contains(&l) {
        return 0.0;
    }
    if l <= first.0 {
        return first.1;
    }
    for w in pairs.windows(2) {
        if l <= w[1].0 {
            let t = (l - w[0].0) / (w[1].0 - w[0].0).max(1e-12);
            return w[0].1 + t * (w[1].1 - w[0].1);
        }
    }
    last.1
}

/// [`sampled_beyond`] at each whole nm from 360 to 830 (entry `k` is `360 + k` nm), the
/// same values in one pass over the pairs (wavelengths increasing, which the scene builder
/// checks): a spectrum file may hold 100,000 of them.
pub fn each_nm(pairs: &[(f64, f64)], beyond: Beyond) -> Vec<f64> {
    let (Some(&(lo, _)), Some(&(hi, _))) = (pairs.first(), pairs.last()) else {
        return vec![0.0; 471];
    };
    let mut i = 0; // the first pair at or beyond the wavelength
    let mut at = |l: f64| {
        if beyond == Beyond::Zero && !(lo..=hi).contains(&l) {
            return 0.0;
        }
        while i < pairs.len() && pairs[i].0 < l {
            i += 1;
        }
        match pairs.get(i) {
            _ if i == 0 => pairs[0].1,
            None => pairs[pairs.len() - 1].1,
            Some(&(l1, v1)) => {
                let (l0, v0) = pairs[i - 1];
                let t = (l - l0) / (l1 - l0).max(1e-12);
                v0 + t * (v1 - v0)
            }
        }
    };
    (360..=830).map(|l| at(f64::from(l))).collect()
}

/// A complex index of refraction as spectra (a conductor's eta and k).
#[derive(Clone, Debug, PartialEq)]
pub struct IndexSpectra {
    pub eta: Dense,
    pub k: Dense,
}

/// The index of wavelength `l`'s nearest nm in tables from 360 to 830 nm.
#[inline]
fn nm_index(l: f32) -> usize {
    ((l + 0.5).floor() as i64 - cie::CMF_FIRST as i64).clamp(0, 470) as usize
}

/// Three wavelengths a path carries (nm) and their densities.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wavelengths {
    pub lambda: Vec3A,
    pub pdf: Vec3A,
}

impl Wavelengths {
    /// The hero wavelength from `u` in [0, 1) and its two companions, a third apart in
    /// the visible density's measure.
    #[inline]
    pub fn sample(u: f32) -> Wavelengths {
        let wrap = |v: f32| if v >= 1.0 { v - 1.0 } else { v };
        let us = [u, wrap(u + 1.0 / 3.0), wrap(u + 2.0 / 3.0)];
        let drawn = us.map(sample_visible);
        Wavelengths {
            lambda: Vec3A::from_array(drawn.map(|d| d.0)),
            pdf: Vec3A::from_array(drawn.map(|d| d.1)),
        }
    }

    /// Carries the hero wavelength alone from here on, as pbrt-v4's `TerminateSecondary`
    /// does where a dispersive surface sends each wavelength its own way: the companions'
    /// densities become 0 (what they gathered, before and after, is dropped by `to_xyz`)
    /// and the hero's is divided by three, so its radiance counts for all three lanes.
    /// Unbiased, since each lane alone is a sample of the visible density. Once only.
    #[inline]
    pub fn terminate_secondary(&mut self) {
        if self.pdf.y == 0.0 {
            return;
        }
        self.pdf = Vec3A::new(self.pdf.x / 3.0, 0.0, 0.0);
    }

    /// The observer's x, y, z and the normalised D65 at each wavelength (nearest nm).
    #[inline]
    fn observer(&self) -> [[f32; 4]; 3] {
        let table = &*OBSERVER;
        self.lambda.to_array().map(|l| table[nm_index(l)])
    }

    /// Radiance at these wavelengths as the CIE 1931 sensor sees it: XYZ.
    #[inline]
    pub fn to_xyz(&self, l: Vec3A) -> Vec3A {
        let obs = self.observer();
        let v = (l / self.pdf).to_array();
        let mut xyz = [0.0f32; 3];
        for (o, v) in obs.iter().zip(v) {
            // A zero density (never drawn) or an infinite value would poison the sum.
            let v = if v.is_finite() { v } else { 0.0 };
            for k in 0..3 {
                xyz[k] += o[k] * v;
            }
        }
        Vec3A::from_array(xyz) / 3.0
    }

    /// A reflectance (clamped to [0, 1]) at these wavelengths.
    #[inline]
    pub fn albedo(&self, rgb: Vec3A) -> Vec3A {
        let c = coefficients(rgb.clamp(Vec3A::ZERO, Vec3A::ONE).to_array());
        self.sigmoid(c)
    }

    /// An unbounded non-negative value (an index, a tint) at these wavelengths.
    #[inline]
    pub fn unbounded(&self, rgb: Vec3A) -> Vec3A {
        let rgb = rgb.max(Vec3A::ZERO);
        let m = rgb.max_element();
        if m == 0.0 || !m.is_finite() {
            return Vec3A::splat(if m.is_finite() { 0.0 } else { m });
        }
        let scale = 2.0 * m;
        self.sigmoid(coefficients((rgb / scale).to_array())) * scale
    }

    /// An RGB light's radiance at these wavelengths.
    #[inline]
    pub fn illuminant(&self, rgb: Vec3A) -> Vec3A {
        if rgb == Vec3A::ZERO {
            return Vec3A::ZERO;
        }
        let obs = self.observer();
        self.unbounded(rgb) * Vec3A::new(obs[0][3], obs[1][3], obs[2][3])
    }

    #[inline]
    fn sigmoid(&self, c: [f32; 3]) -> Vec3A {
        let l = self.lambda;
        let x = (Vec3A::splat(c[0]) * l + Vec3A::splat(c[1])) * l + Vec3A::splat(c[2]);
        let q = Vec3A::ONE + x * x;
        let root = Vec3A::new(q.x.sqrt(), q.y.sqrt(), q.z.sqrt());
        let s = Vec3A::splat(0.5) + x / (2.0 * root);
        // x infinite (a colour of 0 or 1 in every channel) makes s NaN: its limit is 0 or 1.
        Vec3A::select(
            x.cmpeq(Vec3A::INFINITY),
            Vec3A::ONE,
            Vec3A::select(x.cmpeq(Vec3A::NEG_INFINITY), Vec3A::ZERO, s),
        )
    }
}

/// Linear sRGB to XYZ in f32: [`fit::XYZ_FROM_SRGB`] rounded (each element the f32 its
/// decimal gives).
pub const XYZ_FROM_SRGB: [[f32; 3]; 3] = {
    let m = fit::XYZ_FROM_SRGB;
    let mut out = [[0.0f32; 3]; 3];
    let mut i = 0;
    while i < 9 {
        out[i / 3][i % 3] = m[i / 3][i % 3] as f32;
        i += 1;
    }
    out
};

/// Linear sRGB of `xyz`: each a fixed sum of products, left to right.
#[inline]
pub fn srgb_from_xyz(xyz: [f32; 3]) -> [f32; 3] {
    SRGB_FROM_XYZ.map(|r| r[0] * xyz[0] + r[1] * xyz[1] + r[2] * xyz[2])
}

/// Linear sRGB from XYZ (the inverse of [`fit::XYZ_FROM_SRGB`]).
const SRGB_FROM_XYZ: [[f32; 3]; 3] = [
    [3.240_454_2, -1.537_138_5, -0.498_531_4],
    [-0.969_266, 1.876_010_8, 0.041_556],
    [0.055_643_4, -0.204_025_9, 1.057_225_2],
];

/// pbrt-v4's importance sampling of the visible range, the inverse of the density's CDF,
/// `lambda = 538 - 138.888889 atanh(t)` with `t = 0.85691062 - 1.82750197 u`, and the
/// density there. As 0.0072 x 138.888889 = 1, `cosh^2(0.0072 (lambda - 538))` is
/// `cosh^2(atanh t) = 1 / (1 - t^2)`: the density is `0.0039398042 (1 - t^2)`, with no
/// second transcendental function.
#[inline]
fn sample_visible(u: f32) -> (f32, f32) {
    let t = 0.856_910_6 - 1.827_502 * u;
    (
        538.0 - 138.888_89 * libm::atanhf(t),
        0.003_939_804 * (1.0 - t * t),
    )
}

#[cfg(test)]
fn visible_pdf(lambda: f32) -> f32 {
    if !(360.0..=830.0).contains(&lambda) {
        return 0.0;
    }
    let c = libm::coshf(0.0072 * (lambda - 538.0));
    0.003_939_804 / (c * c)
}

/// The sigmoid quadratic's coefficients (in nm) for a colour in [0, 1]^3: the fitted table
/// interpolated trilinearly, as pbrt-v4's `RGBToSpectrumTable` reads it.
pub fn coefficients(rgb: [f32; 3]) -> [f32; 3] {
    if rgb[0] == rgb[1] && rgb[1] == rgb[2] {
        let r = rgb[0];
        return [0.0, 0.0, (r - 0.5) / (r * (1.0 - r)).sqrt()];
    }
    let (res, znodes) = (RES, &*Z);
    let l = if rgb[0] > rgb[1] {
        if rgb[0] > rgb[2] {
            0
        } else {
            2
        }
    } else if rgb[1] > rgb[2] {
        1
    } else {
        2
    };
    let z = rgb[l];
    let scale = (res - 1) as f32 / z;
    let x = rgb[(l + 1) % 3] * scale;
    let y = rgb[(l + 2) % 3] * scale;
    let xi = (x as usize).min(res - 2);
    let yi = (y as usize).min(res - 2);
    // The last z node below z (the nodes increase from 0 to 1).
    let zi = znodes[..res - 1]
        .partition_point(|&n| n <= z)
        .saturating_sub(1);
    let (dx, dy) = (x - xi as f32, y - yi as f32);
    let dz = (z - znodes[zi]) / (znodes[zi + 1] - znodes[zi]);
    let [c00, c01, c10, c11] = [(yi, xi), (yi, xi + 1), (yi + 1, xi), (yi + 1, xi + 1)]
        .map(|(j, i)| &chain(l, j, i)[zi..zi + 2]);
    let lerp = |t: f32, a: [f32; 3], b: [f32; 3]| [0, 1, 2].map(|c| (1.0 - t) * a[c] + t * b[c]);
    let plane = |k: usize| lerp(dy, lerp(dx, c00[k], c01[k]), lerp(dx, c10[k], c11[k]));
    lerp(dz, plane(0), plane(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The linear sRGB colour of the table's spectrum for `rgb` under D65, integrated at
    /// every nm (in f64, apart from the lift itself).
    fn round_trip(rgb: [f32; 3]) -> [f64; 3] {
        let c = coefficients(rgb);
        let mut xyz = [0.0f64; 3];
        for (i, o) in OBSERVER.iter().enumerate() {
            let l = (cie::CMF_FIRST + i as u32) as f32;
            let w = Wavelengths {
                lambda: Vec3A::splat(l),
                pdf: Vec3A::ONE,
            };
            let s = w.sigmoid(c).x as f64;
            for k in 0..3 {
                xyz[k] += o[k] as f64 * o[3] as f64 * s;
            }
        }
        let m = SRGB_FROM_XYZ;
        [0, 1, 2].map(|r| (0..3).map(|k| m[r][k] as f64 * xyz[k]).sum())
    }

    #[test]
    fn a_colour_lifted_to_a_spectrum_comes_back_as_itself() {
        let mut worst = (0.0f64, [0.0f32; 3]);
        let steps = [0.0f32, 0.1, 0.25, 0.4, 0.5, 0.63, 0.8, 0.9, 0.97, 1.0];
        for r in steps {
            for g in steps {
                for b in steps {
                    let rgb = [r, g, b];
                    let back = round_trip(rgb);
                    let err = fit::delta_e(back, rgb.map(f64::from));
                    if err > worst.0 {
                        worst = (err, rgb);
                    }
                }
            }
        }
        // Within a just noticeable difference (a CIELAB distance of about 2.3); the worst
        // are the brightest near-whites (1.93 at (1, 1, 0.97)), where a sigmoid must stay
        // near 1 over most of the range and the fit bounds its coefficients, as pbrt-v4's
        // does. Saturated colours darker than 0.1 are left out: a sigmoid's band cannot
        // narrow and dim at once (the pure green 0.02 is 4.3 away).
        assert!(worst.0 < 2.0, "worst round trip {worst:?}");
    }

    #[test]
    fn white_balance_maps_the_illuminants_white_to_d65s_and_is_near_identity_at_6500_k() {
        // 6500 K (6504 K after the constant's revision) is D65 itself.
        let m = white_balance(6500.0);
        for (i, row) in m.iter().enumerate() {
            for (j, &v) in row.iter().enumerate() {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 2e-3, "[{i}][{j}] = {v}");
            }
        }
        // A 3000 K white comes out with D65's chromaticity.
        let warm = illuminant_of(3000.0);
        let mut xyz = [0.0f64; 3];
        for (c, v) in cie::CMF_1931.iter().zip(&warm) {
            for k in 0..3 {
                xyz[k] += c[k] * v;
            }
        }
        let m = white_balance(3000.0);
        let out: Vec<f64> = m
            .iter()
            .map(|r| (0..3).map(|k| r[k] as f64 * xyz[k]).sum())
            .collect();
        let sum: f64 = out.iter().sum();
        let d65: Vec<f64> = (360..=830).map(d65_nm).collect();
        let want = chromaticity(&d65);
        assert!((out[0] / sum - want[0]).abs() < 1e-4 && (out[1] / sum - want[1]).abs() < 1e-4);
    }

    #[test]
    fn the_f32_srgb_matrix_is_each_decimal_as_an_f32() {
        let want: [[f32; 3]; 3] = [
            [0.412_456_4, 0.357_576_1, 0.180_437_5],
            [0.212_672_9, 0.715_152_2, 0.072_175],
            [0.019_333_9, 0.119_192, 0.950_304_1],
        ];
        assert_eq!(
            XYZ_FROM_SRGB.map(|r| r.map(f32::to_bits)),
            want.map(|r| r.map(f32::to_bits))
        );
    }

    #[test]
    fn a_dense_spectrum_is_the_sampled_one_at_every_nm() {
        let mut seed = 7u64;
        let mut next = || {
            seed = crate::sampling::mix64(seed.wrapping_add(1));
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for n in [0usize, 1, 2, 5, 40, 900] {
            let mut l = 300.0 + 100.0 * next();
            let pairs: Vec<(f64, f64)> = (0..n)
                .map(|_| {
                    l += 0.01 + 20.0 * next() * next();
                    (l, 3.0 * next())
                })
                .collect();
            for beyond in [Beyond::Ends, Beyond::Zero] {
                let d = Dense::from_pairs_beyond(&pairs, beyond);
                let exact = each_nm(&pairs, beyond);
                for (k, v) in d.0.iter().enumerate() {
                    let l = 360.0 + k as f64;
                    let want = sampled_beyond(&pairs, l, beyond);
                    assert_eq!(exact[k].to_bits(), want.to_bits(), "{n} pairs, {l} nm");
                    let want = want as f32;
                    assert_eq!(v.to_bits(), want.to_bits(), "{n} pairs, {l} nm, {beyond:?}");
                    let outside = pairs.first().is_none_or(|f| l < f.0)
                        || pairs.last().is_none_or(|f| l > f.0);
                    if beyond == Beyond::Zero && outside {
                        assert_eq!(*v, 0.0, "{n} pairs, {l} nm: 0 beyond them");
                    }
                }
            }
            assert_eq!(
                Dense::from_pairs(&pairs),
                Dense::from_pairs_beyond(&pairs, Beyond::Ends)
            );
        }
    }

    #[test]
    fn a_grey_is_the_same_at_every_wavelength() {
        for r in [0.0f32, 0.18, 0.5, 0.9, 1.0] {
            let w = Wavelengths::sample(0.37);
            assert_eq!(w.albedo(Vec3A::splat(r)), Vec3A::splat(r), "grey {r}");
        }
    }

    #[test]
    fn a_white_light_seen_at_sampled_wavelengths_is_white_on_average() {
        let n = 200_000;
        let mut sum = [0.0f64; 3];
        for k in 0..n {
            let w = Wavelengths::sample((k as f32 + 0.5) / n as f32);
            let rgb = srgb_from_xyz(w.to_xyz(w.illuminant(Vec3A::ONE)).to_array());
            for c in 0..3 {
                sum[c] += rgb[c] as f64;
            }
        }
        for (c, s) in sum.iter().enumerate() {
            let mean = s / n as f64;
            assert!((mean - 1.0).abs() < 2e-3, "channel {c}: {mean}");
        }
    }

    #[test]
    fn a_path_that_carries_its_hero_wavelength_alone_still_sees_white_as_white() {
        // Stratified in u, as above: the hero lane alone is a sample of the visible
        // density, and counts for all three lanes; what the others carry is dropped.
        let n = 200_000;
        let mut sum = [0.0f64; 3];
        for k in 0..n {
            let mut w = Wavelengths::sample((k as f32 + 0.5) / n as f32);
            let l = w.illuminant(Vec3A::ONE);
            let hero = w.to_xyz(l * Vec3A::X);
            w.terminate_secondary();
            let once = w;
            w.terminate_secondary();
            assert_eq!(w, once, "terminated twice");
            let xyz = w.to_xyz(l);
            assert!((xyz - 3.0 * hero).abs().max_element() <= 1e-6 * xyz.abs().max_element());
            let rgb = srgb_from_xyz(xyz.to_array());
            for c in 0..3 {
                sum[c] += rgb[c] as f64;
            }
        }
        for (c, s) in sum.iter().enumerate() {
            let mean = s / n as f64;
            assert!((mean - 1.0).abs() < 2e-3, "channel {c}: {mean}");
        }
    }

    #[test]
    fn the_visible_density_integrates_to_one_and_its_samples_follow_it() {
        let total: f64 = (0..47_000)
            .map(|k| visible_pdf(360.0 + (k as f32 + 0.5) * 0.01) as f64 * 0.01)
            .sum();
        assert!((total - 1.0).abs() < 1e-3, "{total}");
        for u in [0.0f32, 0.1, 0.25, 0.5, 0.77, 0.999_999] {
            let (l, pdf) = sample_visible(u);
            assert!((360.0..=830.0).contains(&l), "u {u}: {l} nm");
            // The density without a cosh is the density.
            let want = visible_pdf(l);
            assert!(
                (pdf / want - 1.0).abs() < 1e-4,
                "u {u}: {pdf} against {want}"
            );
        }
        assert!(sample_visible(0.2).0 < sample_visible(0.8).0);
    }
}
