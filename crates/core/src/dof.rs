//! Depth-of-field arithmetic of the thin lens, with distances measured from the lens.
//!
//! For focal length `f`, f-number `N`, circle of confusion `c` and focus distance `s`:
//! the hyperfocal distance is `H = f^2 / (N c) + f`; the near limit of acceptable
//! sharpness `D_n = s (H - f) / (H + s - 2 f)`; the far limit `D_f = s (H - f) / (H - s)`
//! for `s < H`, else infinity. A point at distance `d` images as a blur circle of diameter
//! `b = f^2 |d - s| / (N d (s - f))` on the sensor.

/// Results in millimetres (distances from the lens).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DofLimits {
    pub hyperfocal: f64,
    pub near: f64,
    /// `f64::INFINITY` when focused at or beyond the hyperfocal distance.
    pub far: f64,
    /// Fraction of the depth of field in front of the focus distance (the "one third" rule
    /// says 1/3); `None` when the far limit is infinite.
    pub front_fraction: Option<f64>,
}

/// Thin-lens limits. All lengths in mm; `s > f` is required (checked by the caller).
pub fn limits(f: f64, n: f64, c: f64, s: f64) -> DofLimits {
    let h = f * f / (n * c) + f;
    let near = s * (h - f) / (h + s - 2.0 * f);
    let far = if s < h {
        s * (h - f) / (h - s)
    } else {
        f64::INFINITY
    };
    let front_fraction = far.is_finite().then(|| (s - near) / (far - near));
    DofLimits {
        hyperfocal: h,
        near,
        far,
        front_fraction,
    }
}

/// Blur-circle diameter (mm on the sensor) of a point at distance `d` with focus at `s`.
pub fn blur_diameter(f: f64, n: f64, s: f64, d: f64) -> f64 {
    if d.is_infinite() {
        return f * f / (n * (s - f));
    }
    f * f * (d - s).abs() / (n * d * (s - f))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn textbook_values() {
        // 50 mm f/8, c = 0.03 mm: H = 50^2/(8*0.03) + 50 = 10466.7 mm.
        let l = limits(50.0, 8.0, 0.03, 5000.0);
        assert!((l.hyperfocal - 10466.67).abs() < 0.1);
        // Near = 5000 * 10416.67 / (10466.67 + 5000 - 100) = 3389.3 mm.
        assert!((l.near - 3389.3).abs() < 0.5, "{}", l.near);
        assert!((l.far - 9527.4).abs() < 1.0, "{}", l.far);
        // Focused at H, the far limit is infinite and the near limit is about H/2.
        let l = limits(50.0, 8.0, 0.03, 10466.67);
        assert!(l.far.is_infinite());
        assert!((l.near - 10466.67 / 2.0).abs() < 30.0);
    }

    #[test]
    fn blur_is_zero_at_focus_and_equals_c_at_the_limits() {
        let (f, n, c, s) = (35.0, 2.0, 0.03, 3000.0);
        assert_eq!(blur_diameter(f, n, s, s), 0.0);
        let l = limits(f, n, c, s);
        assert!((blur_diameter(f, n, s, l.near) - c).abs() < 1e-9);
        assert!((blur_diameter(f, n, s, l.far) - c).abs() < 1e-9);
    }
}
