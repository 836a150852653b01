//! Reconstruction filters, applied by importance sampling (as in pbrt-v4): each camera
//! sample's film offset is drawn from the filter's distribution and the sample carries
//! weight 1 to its own pixel. The sums stay exact per pixel and a pixel's value never
//! depends on its neighbours' sample counts.

use crate::sampling::Distribution1D;
use glam::{Vec2, Vec4};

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
            Filter::Tent { radius } => sample_tent(u) * *radius,
            Filter::Gaussian { radius, table, .. } => {
                let x = table.sample_continuous(u.x).0;
                let y = table.sample_continuous(u.y).0;
                (Vec2::new(x, y) * 2.0 - Vec2::ONE) * *radius
            }
        }
    }
}

/// Inverse CDF of the unit tent on [-1, 1], for both coordinates: sqrt(2u) - 1 below one
/// half, 1 - sqrt(2 - 2u) above. Written without a branch on which half `u` falls in (a
/// coin toss for the predictor): each lane takes the square root of its half's argument
/// and keeps its half's difference (both are formed: -(s - 1) would be -0.0 where 1 - s
/// is +0.0).
#[inline]
fn sample_tent(u: Vec2) -> Vec2 {
    // Four lanes (two used): their selects are SSE masks, where two f32 selects were
    // compiled back into branches.
    let u = Vec4::new(u.x, u.y, 0.0, 0.0);
    let low = u.cmplt(Vec4::splat(0.5));
    let arg = Vec4::select(low, 2.0 * u, (2.0 - 2.0 * u).max(Vec4::ZERO));
    let s = Vec4::new(arg.x.sqrt(), arg.y.sqrt(), 0.0, 0.0);
    let t = Vec4::select(low, s - Vec4::ONE, Vec4::ONE - s);
    Vec2::new(t.x, t.y)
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

    /// Every value the sampler gives (k / 2^24) maps as the two-branch form maps it, bit
    /// for bit, in both coordinates.
    #[test]
    fn the_tent_without_a_branch_is_the_tent_with_one() {
        let branchy = |u: f32| {
            if u < 0.5 {
                (2.0 * u).sqrt() - 1.0
            } else {
                1.0 - (2.0 - 2.0 * u).max(0.0).sqrt()
            }
        };
        let n = 1u32 << 24;
        for k in (0..n)
            .step_by(5)
            .chain([1, n / 2 - 1, n / 2, n / 2 + 1, n - 1])
        {
            let (a, b) = (k as f32 / n as f32, (n - 1 - k) as f32 / n as f32);
            let got = sample_tent(Vec2::new(a, b));
            assert_eq!(got.x.to_bits(), branchy(a).to_bits(), "u = {a}");
            assert_eq!(got.y.to_bits(), branchy(b).to_bits(), "u = {b}");
        }
    }

    #[test]
    fn tent_is_centre_weighted() {
        let inner = (0..10000)
            .filter(|&i| sample_tent(Vec2::splat((i as f32 + 0.5) / 10000.0)).x.abs() < 0.5)
            .count();
        // P(|x| < 0.5) = 0.75 for the unit tent.
        assert!((inner as f32 / 10000.0 - 0.75).abs() < 0.01);
    }
}
