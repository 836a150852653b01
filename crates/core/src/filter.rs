//! Reconstruction filters, applied by importance sampling (as in pbrt-v4): each camera
//! sample's film offset is drawn from the filter's distribution and the sample carries
//! weight 1 to its own pixel. The sums stay exact per pixel and a pixel's value never
//! depends on its neighbours' sample counts.

use crate::sampling::Distribution1D;
use glam::Vec2;

#[derive(Clone, Debug)]
pub enum Filter {
    /// Uniform over a square of half-width `radius` (0.5: exactly one pixel).
    Box { radius: f32 },
    /// A separable triangle (tent) of half-width `radius`.
    Tent { radius: f32 },
    /// A separable Gaussian of standard deviation `sigma`, truncated at `radius` and shifted
    /// to reach zero there (pbrt-v4's definition), sampled from a tabulated inverse CDF.
    Gaussian {
        radius: f32,
        sigma: f32,
        table: Distribution1D,
    },
}

const GAUSS_TABLE: usize = 512;

impl Filter {
    pub fn gaussian(radius: f32, sigma: f32) -> Filter {
        let g = |x: f32| {
            let e = |v: f32| crate::math::exp(-v * v / (2.0 * sigma * sigma));
            (e(x) - e(radius)).max(0.0)
        };
        let vals: Vec<f32> = (0..GAUSS_TABLE)
            .map(|i| g(-radius + 2.0 * radius * (i as f32 + 0.5) / GAUSS_TABLE as f32))
            .collect();
        Filter::Gaussian {
            radius,
            sigma,
            table: Distribution1D::new(&vals),
        }
    }

    pub fn radius(&self) -> f32 {
        match self {
            Filter::Box { radius } | Filter::Tent { radius } | Filter::Gaussian { radius, .. } => {
                *radius
            }
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Filter::Box { .. } => "box",
            Filter::Tent { .. } => "tent",
            Filter::Gaussian { .. } => "gaussian",
        }
    }

    /// Film offset from the pixel centre for a 2D sample.
    #[inline]
    pub fn sample(&self, u: Vec2) -> Vec2 {
        match self {
            Filter::Box { radius } => (u * 2.0 - Vec2::ONE) * *radius,
            Filter::Tent { radius } => Vec2::new(sample_tent(u.x), sample_tent(u.y)) * *radius,
            Filter::Gaussian { radius, table, .. } => {
                let x = table.sample_continuous(u.x).0;
                let y = table.sample_continuous(u.y).0;
                (Vec2::new(x, y) * 2.0 - Vec2::ONE) * *radius
            }
        }
    }
}

/// Inverse CDF of the unit tent on [-1, 1].
#[inline]
fn sample_tent(u: f32) -> f32 {
    if u < 0.5 {
        (2.0 * u).sqrt() - 1.0
    } else {
        1.0 - (2.0 - 2.0 * u).max(0.0).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_stay_within_the_radius() {
        for f in [
            Filter::Box { radius: 0.5 },
            Filter::Tent { radius: 1.0 },
            Filter::gaussian(1.5, 0.5),
        ] {
            let r = f.radius();
            for i in 0..1000 {
                let u = Vec2::new((i as f32 + 0.5) / 1000.0, ((i * 7) % 1000) as f32 / 1000.0);
                let o = f.sample(u);
                assert!(
                    o.x.abs() <= r + 1e-5 && o.y.abs() <= r + 1e-5,
                    "{} {o}",
                    f.name()
                );
            }
        }
    }

    #[test]
    fn tent_is_centre_weighted() {
        let inner = (0..10000)
            .filter(|&i| sample_tent((i as f32 + 0.5) / 10000.0).abs() < 0.5)
            .count();
        // P(|x| < 0.5) = 0.75 for the unit tent.
        assert!((inner as f32 / 10000.0 - 0.75).abs() < 0.01);
    }
}
