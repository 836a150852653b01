//! Keyframed values for focus pulls: a track is a list of keys at normalised times in
//! [0, 1] and an interpolation mode.
//!
//! Every mode passes through the keys exactly, and between two keys it stays between their
//! values (so a monotone run of keys gives a monotone curve): a focus never swings past a key
//! or below zero.
//! - `step`: the earlier key's value until the next key.
//! - `linear`: straight segments.
//! - `smooth`: ease in and out on every segment (smoothstep, zero slope at each key).
//! - `monotone`: a cubic Hermite spline with Fritsch–Carlson slopes. Unlike Catmull–Rom it
//!   never overshoots: slopes are limited so that each segment stays monotone.

use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Interp {
    Step,
    Linear,
    #[default]
    Smooth,
    Monotone,
}

impl Interp {
    /// Every interpolation, in the order the docs list them.
    pub const ALL: [Interp; 4] = [
        Interp::Step,
        Interp::Linear,
        Interp::Smooth,
        Interp::Monotone,
    ];

    /// The interpolation `name` names.
    pub fn parse(s: &str) -> Option<Interp> {
        Interp::ALL.into_iter().find(|i| i.name() == s)
    }

    /// Its name in files and flags (`parse` reads it back).
    pub fn name(self) -> &'static str {
        match self {
            Interp::Step => "step",
            Interp::Linear => "linear",
            Interp::Smooth => "smooth",
            Interp::Monotone => "monotone",
        }
    }
}

/// A scalar track: keys `(t, value)` with strictly increasing `t`.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    pub keys: Vec<(f64, f64)>,
    pub interp: Interp,
    /// Fritsch–Carlson slopes, one per key (monotone mode only).
    slopes: Vec<f64>,
}

impl Track {
    /// `keys` must be non-empty with strictly increasing times (the scene loader checks).
    pub fn new(keys: Vec<(f64, f64)>, interp: Interp) -> Track {
        let slopes = if interp == Interp::Monotone {
            fritsch_carlson(&keys)
        } else {
            Vec::new()
        };
        Track {
            keys,
            interp,
            slopes,
        }
    }

    /// The value at normalised time `t`; constant before the first key and after the last.
    pub fn eval(&self, t: f64) -> f64 {
        let k = &self.keys;
        if t <= k[0].0 {
            return k[0].1;
        }
        let last = k.len() - 1;
        if t >= k[last].0 {
            return k[last].1;
        }
        // The segment [i, i + 1] holding t.
        let i = k.partition_point(|&(kt, _)| kt <= t) - 1;
        let ((t0, v0), (t1, v1)) = (k[i], k[i + 1]);
        let h = t1 - t0;
        let s = (t - t0) / h;
        if t == t0 {
            return v0;
        }
        match self.interp {
            Interp::Step => v0,
            Interp::Linear => v0 + (v1 - v0) * s,
            Interp::Smooth => v0 + (v1 - v0) * (s * s * (3.0 - 2.0 * s)),
            Interp::Monotone => {
                let (m0, m1) = (self.slopes[i], self.slopes[i + 1]);
                let s2 = s * s;
                let s3 = s2 * s;
                let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
                let h10 = s3 - 2.0 * s2 + s;
                let h01 = -2.0 * s3 + 3.0 * s2;
                let h11 = s3 - s2;
                let v = h00 * v0 + h10 * h * m0 + h01 * v1 + h11 * h * m1;
                // Rounding must not step outside the segment's range either.
                v.clamp(v0.min(v1), v0.max(v1))
            }
        }
    }
}

/// Slopes at the keys for a monotone cubic Hermite spline (Fritsch & Carlson 1980).
fn fritsch_carlson(k: &[(f64, f64)]) -> Vec<f64> {
    let n = k.len();
    if n < 2 {
        return vec![0.0; n];
    }
    let d: Vec<f64> = k
        .windows(2)
        .map(|w| (w[1].1 - w[0].1) / (w[1].0 - w[0].0))
        .collect();
    let mut m = vec![0.0; n];
    m[0] = d[0];
    m[n - 1] = d[n - 2];
    for i in 1..n - 1 {
        m[i] = if d[i - 1] * d[i] <= 0.0 {
            0.0
        } else {
            (d[i - 1] + d[i]) * 0.5
        };
    }
    for i in 0..n - 1 {
        if d[i] == 0.0 {
            m[i] = 0.0;
            m[i + 1] = 0.0;
            continue;
        }
        let a = m[i] / d[i];
        let b = m[i + 1] / d[i];
        // Keep (a, b) inside the circle of radius 3: sufficient for monotonicity.
        let r = a * a + b * b;
        if r > 9.0 {
            let tau = 3.0 / r.sqrt();
            m[i] = tau * a * d[i];
            m[i + 1] = tau * b * d[i];
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    const MODES: [Interp; 4] = [
        Interp::Step,
        Interp::Linear,
        Interp::Smooth,
        Interp::Monotone,
    ];

    fn keys() -> Vec<(f64, f64)> {
        // Monotone increasing, with a flat stretch and a steep jump (where Catmull-Rom
        // overshoots).
        vec![(0.0, 1.0), (0.2, 1.5), (0.4, 1.5), (0.5, 8.0), (1.0, 9.0)]
    }

    #[test]
    fn every_mode_hits_the_keys_exactly() {
        for m in MODES {
            let t = Track::new(keys(), m);
            for &(kt, kv) in &keys() {
                assert_eq!(t.eval(kt), kv, "{m:?} at {kt}");
            }
            assert_eq!(t.eval(-1.0), 1.0);
            assert_eq!(t.eval(2.0), 9.0);
        }
    }

    #[test]
    fn every_mode_is_monotone_between_monotone_keys() {
        for m in MODES {
            let t = Track::new(keys(), m);
            let mut prev = f64::NEG_INFINITY;
            for i in 0..=10_000 {
                let v = t.eval(i as f64 / 10_000.0);
                assert!(v >= prev, "{m:?} decreases at {}", i as f64 / 10_000.0);
                assert!((1.0..=9.0).contains(&v));
                prev = v;
            }
            // The flat stretch stays flat: no swing past the key.
            for i in 0..=100 {
                let v = t.eval(0.2 + 0.2 * i as f64 / 100.0);
                assert_eq!(v, 1.5, "{m:?} leaves the flat stretch");
            }
        }
    }

    #[test]
    fn decreasing_keys_and_a_single_key() {
        let t = Track::new(vec![(0.0, 10.0), (0.3, 4.0), (1.0, 0.5)], Interp::Monotone);
        let mut prev = f64::INFINITY;
        for i in 0..=1000 {
            let v = t.eval(i as f64 / 1000.0);
            assert!(v <= prev && v >= 0.5);
            prev = v;
        }
        let one = Track::new(vec![(0.5, 3.0)], Interp::Smooth);
        assert_eq!(one.eval(0.0), 3.0);
        assert_eq!(one.eval(1.0), 3.0);
    }

    #[test]
    fn smooth_eases_in_and_out_and_linear_does_not() {
        let s = Track::new(vec![(0.0, 0.0), (1.0, 1.0)], Interp::Smooth);
        let l = Track::new(vec![(0.0, 0.0), (1.0, 1.0)], Interp::Linear);
        assert!(s.eval(0.1) < l.eval(0.1) && s.eval(0.9) > l.eval(0.9));
        assert_eq!(s.eval(0.5), 0.5);
        let st = Track::new(vec![(0.0, 2.0), (0.5, 5.0)], Interp::Step);
        assert_eq!(st.eval(0.49), 2.0);
        assert_eq!(st.eval(0.5), 5.0);
    }
}
