//! The table that lifts an RGB colour to a smooth spectrum (Jakob and Hanika 2019, "A
//! Low-Dimensional Function Space for Efficient Spectral Upsampling"), fitted here.
//!
//! A reflectance spectrum is the sigmoid of a quadratic in the wavelength,
//!
//! ```text
//! s(lambda) = S(c0 lambda^2 + c1 lambda + c2),    S(x) = 1/2 + x / (2 sqrt(1 + x^2))
//! ```
//!
//! which is smooth, lies in (0, 1) and has three parameters, as a colour does. For each
//! colour of a grid, Gauss-Newton finds the `c` whose spectrum, lit by D65 and seen by the
//! CIE 1931 observer, has the colour's XYZ; the residual is measured in CIELAB, where equal
//! distances look alike. The grid is pbrt-v4's: the largest component `l` of the colour
//! (three tables), its value `z` on a scale denser near 0 and 1 (a smoothstep of a
//! smoothstep), and the other two divided by it, `x` and `y`, uniform in [0, 1]. Each
//! `(l, x, y)` is a chain in `z` solved from a fifth of the way up, each step starting from
//! its neighbour's solution, so a solution follows its colour continuously.
//!
//! Nothing here draws on a platform library: the sums are plain f64 arithmetic in a fixed
//! order and CIELAB's cube root is `libm`'s, so every machine fits the same table. A chain
//! is fitted the first time a colour needs it (about a millisecond; the whole table of
//! 12,288 chains takes 11 CPU-seconds, which a scene of a few colours never pays): fitted
//! in any order, on any thread, it has the same bits.

// The fit is matrix and vector arithmetic: indices read as the formulas do.
#![allow(clippy::needless_range_loop)]

use super::cie;

/// Wavelengths the fit integrates over: every 5 nm from 360 to 830 (the CIE tables' own
/// steps), by Simpson's rule.
const FIT_SAMPLES: usize = 95;
const FIT_STEP: f64 = 5.0;
/// The spectra's wavelength range, nm.
pub const LAMBDA_MIN: f64 = 360.0;
pub const LAMBDA_MAX: f64 = 830.0;

/// Linear sRGB (Rec. 709, D65) to XYZ.
pub const XYZ_FROM_SRGB: [[f64; 3]; 3] = [
    [0.412_456_4, 0.357_576_1, 0.180_437_5],
    [0.212_672_9, 0.715_152_2, 0.072_175],
    [0.019_333_9, 0.119_192, 0.950_304_1],
];

/// XYZ of a linear sRGB colour.
fn xyz_of(rgb: [f64; 3]) -> [f64; 3] {
    XYZ_FROM_SRGB.map(|r| r[0] * rgb[0] + r[1] * rgb[1] + r[2] * rgb[2])
}

/// What every residual needs: the integration weights of D65 times each observer
/// function, normalised so D65 has Y = 1, at each fitting wavelength, and D65's XYZ.
struct Integrand {
    x: [f64; FIT_SAMPLES],
    w: [[f64; 3]; FIT_SAMPLES],
    white: [f64; 3],
}

impl Integrand {
    fn new() -> Integrand {
        let mut x = [0.0; FIT_SAMPLES];
        let mut w = [[0.0; 3]; FIT_SAMPLES];
        let mut white = [0.0; 3];
        for i in 0..FIT_SAMPLES {
            let lambda = LAMBDA_MIN + FIT_STEP * i as f64;
            x[i] = (lambda - LAMBDA_MIN) / (LAMBDA_MAX - LAMBDA_MIN);
            let simpson = match i {
                0 => 1.0,
                _ if i == FIT_SAMPLES - 1 => 1.0,
                _ if i % 2 == 1 => 4.0,
                _ => 2.0,
            } * FIT_STEP
                / 3.0;
            let cmf = cie::CMF_1931[(lambda as u32 - cie::CMF_FIRST) as usize];
            let d65 = super::d65_5nm(lambda as u32);
            for k in 0..3 {
                w[i][k] = simpson * d65 * cmf[k];
                white[k] += w[i][k];
            }
        }
        let y = white[1];
        for row in &mut w {
            for v in row.iter_mut() {
                *v /= y;
            }
        }
        Integrand {
            x,
            w,
            white: white.map(|v| v / y),
        }
    }

    /// CIELAB of `xyz` against D65.
    fn lab(&self, xyz: [f64; 3]) -> [f64; 3] {
        let f = |t: f64| {
            const D: f64 = 6.0 / 29.0;
            if t > D * D * D {
                crate::math::f64::cbrt(t)
            } else {
                t / (3.0 * D * D) + 4.0 / 29.0
            }
        };
        let [fx, fy, fz] = [0, 1, 2].map(|k| f(xyz[k] / self.white[k]));
        [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
    }

    /// The fitted spectrum's CIELAB minus the target's.
    fn residual(&self, c: [f64; 3], target: [f64; 3]) -> [f64; 3] {
        let mut xyz = [0.0; 3];
        for i in 0..FIT_SAMPLES {
            let s = sigmoid((c[0] * self.x[i] + c[1]) * self.x[i] + c[2]);
            for k in 0..3 {
                xyz[k] += self.w[i][k] * s;
            }
        }
        let lab = self.lab(xyz);
        [0, 1, 2].map(|k| lab[k] - target[k])
    }

    /// Gauss-Newton from `c` towards the colour `rgb` (linear sRGB): at most 15 steps, the
    /// Jacobian by central differences.
    fn solve(&self, rgb: [f64; 3], mut c: [f64; 3]) -> [f64; 3] {
        let target = self.lab(xyz_of(rgb));
        for _ in 0..15 {
            let r = self.residual(c, target);
            if r.iter().map(|v| v * v).sum::<f64>() < 1e-12 {
                break;
            }
            let mut jac = [[0.0; 3]; 3];
            const EPS: f64 = 1e-5;
            for k in 0..3 {
                let (mut lo, mut hi) = (c, c);
                lo[k] -= EPS;
                hi[k] += EPS;
                let (a, b) = (self.residual(lo, target), self.residual(hi, target));
                for row in 0..3 {
                    jac[row][k] = (b[row] - a[row]) / (2.0 * EPS);
                }
            }
            let Some(step) = solve3(jac, r) else {
                break;
            };
            for k in 0..3 {
                c[k] -= step[k];
            }
            // Keep the quadratic from running off where the colour is out of reach.
            let m = c[0].max(c[1]).max(c[2]);
            if m > 200.0 {
                c = c.map(|v| v * 200.0 / m);
            }
        }
        c
    }
}

/// The CIELAB distance (against D65) between two linear sRGB colours: what the fit makes
/// small.
#[cfg(test)]
pub fn delta_e(a: [f64; 3], b: [f64; 3]) -> f64 {
    let integrand = Integrand::new();
    let lab = |rgb: [f64; 3]| integrand.lab(xyz_of(rgb));
    let (p, q) = (lab(a), lab(b));
    (0..3)
        .map(|k| (p[k] - q[k]) * (p[k] - q[k]))
        .sum::<f64>()
        .sqrt()
}

/// The sigmoid S(x) = 1/2 + x / (2 sqrt(1 + x^2)), 0 and 1 at the infinities.
pub fn sigmoid(x: f64) -> f64 {
    if x.is_infinite() {
        return if x > 0.0 { 1.0 } else { 0.0 };
    }
    0.5 + x / (2.0 * (1.0 + x * x).sqrt())
}

/// `a x = b` by Gaussian elimination with partial pivoting; `None` when singular.
fn solve3(mut a: [[f64; 3]; 3], mut b: [f64; 3]) -> Option<[f64; 3]> {
    for col in 0..3 {
        let p = (col..3)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap_or(col);
        if a[p][col].abs() < 1e-15 {
            return None;
        }
        a.swap(col, p);
        b.swap(col, p);
        for row in col + 1..3 {
            let f = a[row][col] / a[col][col];
            for k in col..3 {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 3];
    for row in (0..3).rev() {
        let s: f64 = (row + 1..3).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// The `z` grid: a smoothstep of a smoothstep of `k / (res - 1)`.
pub fn z_grid(res: usize) -> Vec<f64> {
    let smooth = |x: f64| x * x * (3.0 - 2.0 * x);
    (0..res)
        .map(|k| smooth(smooth(k as f64 / (res - 1) as f64)))
        .collect()
}

/// Fits one chain: largest component `l`, grid column `(i, j)`, every `z`. Returns the
/// coefficients of the quadratic in nm, by `z` index.
pub fn fit_chain(z: &[f64], l: usize, i: usize, j: usize) -> Vec<[f32; 3]> {
    static INTEGRAND: std::sync::LazyLock<Integrand> = std::sync::LazyLock::new(Integrand::new);
    let integ = &*INTEGRAND;
    let res = z.len();
    let (x, y) = (i as f64 / (res - 1) as f64, j as f64 / (res - 1) as f64);
    let mut out = vec![[0.0f32; 3]; res];
    let start = res / 5;
    let mut run = |ks: &mut dyn Iterator<Item = usize>| {
        let mut c = [0.0; 3];
        for k in ks {
            let b = z[k];
            let mut rgb = [0.0; 3];
            rgb[l] = b;
            rgb[(l + 1) % 3] = x * b;
            rgb[(l + 2) % 3] = y * b;
            c = integ.solve(rgb, c);
            out[k] = to_nm(c);
        }
    };
    run(&mut (start..res));
    run(&mut (0..start).rev());
    out
}

/// The quadratic in x = (lambda - 360) / 470 as one in lambda itself.
fn to_nm(c: [f64; 3]) -> [f32; 3] {
    let (c0, c1) = (LAMBDA_MIN, 1.0 / (LAMBDA_MAX - LAMBDA_MIN));
    let [a, b, cc] = c;
    [
        (a * c1 * c1) as f32,
        (b * c1 - 2.0 * a * c0 * c1 * c1) as f32,
        (cc - b * c0 * c1 + a * (c0 * c1) * (c0 * c1)) as f32,
    ]
}
