//! The film's sensor: what a sample's radiance becomes before it reaches the film.
//!
//! pbrt-v4 (`PixelSensor`, `RGBFilm::AddSample`) turns a sample's radiance into sensor
//! values, scaled by the *imaging ratio*
//!
//! ```text
//! k = exposure time * ISO / 100        (exposure time = shutter close - shutter open)
//! ```
//!
//! then scales the whole sample down if its largest sensor component exceeds
//! `maxcomponentvalue`: `v <- v * m / max(v)`. With the default CIE 1931 sensor the sensor
//! values are XYZ, so the clamp compares the largest of X, Y and Z (not of R, G, B); that
//! keeps a sample's chromaticity and bounds its luminance, which is what a firefly clamp
//! should do. Both steps are per sample and before the film, as in pbrt-v4: the clamp is
//! not linear, so it cannot be applied to a pixel's mean.
//!
//! Defaults (ISO 100, an exposure of 1, no clamp) leave every sample's bits as traced:
//! [`Sensor::is_identity`] skips the step altogether.

use glam::Vec3A;

use crate::spectrum::XYZ_FROM_SRGB as XYZ_FROM_RGB;

/// What the film's sensor does to each sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sensor {
    /// The imaging ratio: exposure time x ISO / 100. 1 leaves radiance as traced.
    pub scale: f32,
    /// The largest XYZ component a sample may have after `scale`; a brighter sample is
    /// scaled down to it. Infinite: no clamp.
    pub max_component: f32,
    /// pbrt-v4's `whitebalance`: a matrix on XYZ after the clamp (`spectrum::white_balance`).
    pub white_balance: Option<[[f32; 3]; 3]>,
}

impl Default for Sensor {
    fn default() -> Self {
        Sensor {
            scale: 1.0,
            max_component: f32::INFINITY,
            white_balance: None,
        }
    }
}

impl Sensor {
    /// True when the sensor changes nothing (the default).
    #[inline]
    pub fn is_identity(&self) -> bool {
        self.scale == 1.0 && self.max_component == f32::INFINITY && self.white_balance.is_none()
    }

    /// The sample `rgb` (linear sRGB radiance) as the film receives it.
    #[inline]
    pub fn expose(&self, rgb: Vec3A) -> Vec3A {
        let v = rgb * self.scale;
        if self.max_component == f32::INFINITY && self.white_balance.is_none() {
            return v;
        }
        let v = v * self.clamp(mul(XYZ_FROM_RGB, v));
        match &self.white_balance {
            None => v,
            Some(w) => {
                let xyz = mul(*w, mul(XYZ_FROM_RGB, v));
                Vec3A::from_array(crate::spectrum::srgb_from_xyz(xyz.to_array()))
            }
        }
    }

    /// The sample `xyz` (CIE XYZ, the spectral mode's) as the film receives it.
    #[inline]
    pub fn expose_xyz(&self, xyz: Vec3A) -> Vec3A {
        let v = xyz * self.scale;
        let v = v * self.clamp(v);
        match &self.white_balance {
            None => v,
            Some(w) => mul(*w, v),
        }
    }

    /// What the clamp scales a sample of XYZ `xyz` by: `max / m` when its largest
    /// component `m` is above `max`, else 1. `m > max` is false for NaN: an invalid sample
    /// reaches the film as it is and is counted there.
    #[inline]
    fn clamp(&self, xyz: Vec3A) -> f32 {
        let m = xyz.max_element();
        if m > self.max_component {
            self.max_component / m
        } else {
            1.0
        }
    }
}

/// `m v`, each row a fixed sum of products, left to right.
#[inline]
fn mul(m: [[f32; 3]; 3], v: Vec3A) -> Vec3A {
    let row = |r: [f32; 3]| r[0] * v.x + r[1] * v.y + r[2] * v.z;
    Vec3A::from_array(m.map(row))
}

/// The largest of X, Y and Z of linear sRGB `v`; each a fixed sum of products, left to
/// right, so every machine computes the same bits.
#[cfg(test)]
fn largest_xyz(v: Vec3A) -> f32 {
    mul(XYZ_FROM_RGB, v).max_element()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_sensor_changes_nothing() {
        let s = Sensor::default();
        assert!(s.is_identity());
        for v in [
            Vec3A::new(0.1, 2.0, 3e4),
            Vec3A::ZERO,
            Vec3A::splat(f32::NAN),
        ] {
            let e = s.expose(v);
            assert_eq!(
                e.to_array().map(f32::to_bits),
                v.to_array().map(f32::to_bits)
            );
        }
    }

    #[test]
    fn the_imaging_ratio_scales_and_the_clamp_bounds_the_largest_xyz_component() {
        let s = Sensor {
            scale: 1.5,
            ..Sensor::default()
        };
        assert_eq!(
            s.expose(Vec3A::new(1.0, 2.0, 4.0)),
            Vec3A::new(1.5, 3.0, 6.0)
        );
        let s = Sensor {
            max_component: 2.0,
            ..Sensor::default()
        };
        // White: X, Y and Z of (10, 10, 10) are 9.505, 10.0 and 10.89; Z is the largest.
        let e = s.expose(Vec3A::splat(10.0));
        assert!((largest_xyz(e) - 2.0).abs() < 1e-6, "{e}");
        assert!((e.x - e.z).abs() < 1e-6, "the clamp keeps the colour: {e}");
        // A dim sample is left alone; a saturated red one is bounded by its X.
        let dim = Vec3A::new(0.5, 0.2, 0.1);
        assert_eq!(s.expose(dim), dim);
        let red = s.expose(Vec3A::new(100.0, 0.0, 0.0));
        assert!((red.x * 0.412_456_4 - 2.0).abs() < 1e-5, "{red}");
        assert!(s.expose(Vec3A::splat(f32::NAN)).is_nan());
    }
}
