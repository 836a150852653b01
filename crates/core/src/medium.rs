//! Participating media, as pbrt-v4's `homogeneous` medium defines them: absorption
//! `sigma_a`, scattering `sigma_s` (both per unit distance, the scene's `scale` applied),
//! emission `le` and a Henyey-Greenstein phase function of asymmetry `g`.
//!
//! Shapes bound media: each primitive may carry a medium interface (the medium on the side
//! its geometric normal points away from, `inside`, and on the side it points to,
//! `outside`). A ray that leaves a surface enters the medium on the side it leaves towards;
//! a primitive without an interface leaves the ray in the medium it was in.
//!
//! Distances are sampled by one-sample MIS over the three channels (each lane of RGB or
//! of the spectral mode's wavelengths): a channel is chosen in proportion to the path's
//! throughput in it, a distance drawn from its exponential, and the weights divide by the
//! mixture's density. For a grey medium that is pbrt-v4's delta tracking exactly (its
//! majorant is `sigma_t`, so every collision is real); for a coloured one it has the same
//! expectation, where pbrt-v4 samples by the first wavelength and corrects the rest with
//! its rescaled path probabilities. Choosing by throughput keeps the channels' weights
//! from drifting apart over many collisions: chosen uniformly, each collision may triple a
//! channel's weight, and a dense channel's estimate becomes heavy-tailed (the coloured
//! furnace in `tests/media.rs`, albedo 1 with `sigma_s` 0.5, 2, 4, fails its tolerance in
//! the third channel with a uniform choice). Absorption is carried as a weight (the collision
//! scatters with weight `sigma_s / sigma_t`) where pbrt-v4 ends the path with probability
//! `sigma_a / sigma_t`: the same expectation, and Russian roulette ends paths that carry
//! little.

use crate::math::{self, Basis};
use glam::{Vec2, Vec3A};

/// No medium: vacuum (a ray's medium, or one side of an interface).
pub const NO_MEDIUM: u32 = 0xFFFF;

/// The most media a scene may define (indices below `NO_MEDIUM`).
pub const MAX_MEDIA: usize = NO_MEDIUM as usize;

/// A primitive that is no boundary between media: a ray leaving it stays in its medium.
pub const NO_TRANSITION: u32 = u32::MAX;

/// The medium interface of a primitive with `inside` and `outside` (each a medium index or
/// `NO_MEDIUM`): `NO_TRANSITION` when they are the same, as pbrt-v4 treats such a surface.
#[inline]
pub fn interface(inside: u32, outside: u32) -> u32 {
    debug_assert!(inside <= NO_MEDIUM && outside <= NO_MEDIUM);
    if inside == outside {
        NO_TRANSITION
    } else {
        (inside << 16) | outside
    }
}

/// The medium a ray leaving a surface of interface `iface` in direction `d` is in, given
/// the surface's geometric normal `ng` and the medium the ray was in before.
#[inline]
pub fn entered(iface: u32, ng: Vec3A, d: Vec3A, current: u32) -> u32 {
    if iface == NO_TRANSITION {
        current
    } else if d.dot(ng) > 0.0 {
        iface & 0xFFFF
    } else {
        iface >> 16
    }
}

/// A homogeneous medium.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Medium {
    pub sigma_a: Vec3A,
    pub sigma_s: Vec3A,
    /// Emitted radiance per unit absorption (pbrt-v4's `Le`, scaled).
    pub le: Vec3A,
    /// Henyey-Greenstein asymmetry, in (-1, 1).
    pub g: f32,
}

/// What a ray's travel through a medium found (see [`Medium::sample`]).
#[derive(Clone, Copy, Debug)]
pub enum Travel {
    /// A collision at distance `t`: the path scatters there with throughput times
    /// `scatter`, and gathers `emit` times its throughput (before `scatter`) of the medium's
    /// own light.
    Collision { t: f32, scatter: Vec3A, emit: Vec3A },
    /// The ray got through to `t_max`: its throughput times `weight`.
    Through { weight: Vec3A },
}

impl Medium {
    #[inline]
    pub fn sigma_t(&self) -> Vec3A {
        self.sigma_a + self.sigma_s
    }

    /// Transmittance over distance `d` (which may be infinite): 1 where a channel's
    /// extinction is 0.
    #[inline]
    pub fn transmittance(&self, d: f32) -> Vec3A {
        transmittance(self.sigma_t(), d)
    }

    /// Samples where a ray that travels `t_max` through the medium (infinite: nothing
    /// ends it) first collides, from `u` (channel, distance), choosing the channel in
    /// proportion to `beta` (the path's throughput; uniformly if it is 0).
    #[inline]
    pub fn sample(&self, t_max: f32, u: Vec2, beta: Vec3A) -> Travel {
        let sigma_t = self.sigma_t();
        let total = beta.element_sum();
        let w = if total > 0.0 && total.is_finite() {
            beta / total
        } else {
            Vec3A::splat(1.0 / 3.0)
        };
        let channel = if u.x < w.x {
            0
        } else if u.x < w.x + w.y || w.z == 0.0 {
            1
        } else {
            2
        };
        let s = sigma_t.to_array()[channel];
        if s > 0.0 {
            // -ln(1 - u) / s, with ln(1 - u) as ln_1p(-u): exact near u = 0.
            let t = -math::ln_1p(-u.y) / s;
            if t < t_max {
                let tr = transmittance(sigma_t, t);
                let pdf = (w * sigma_t * tr).element_sum();
                if !(pdf > 0.0 && pdf.is_finite()) {
                    return Travel::Through {
                        weight: Vec3A::ZERO,
                    };
                }
                return Travel::Collision {
                    t,
                    scatter: tr * self.sigma_s / pdf,
                    emit: tr * self.sigma_a * self.le / pdf,
                };
            }
        }
        let tr = transmittance(sigma_t, t_max);
        let p = (w * tr).element_sum();
        Travel::Through {
            weight: if p > 0.0 { tr / p } else { Vec3A::ZERO },
        }
    }
}

/// `exp(-sigma_t d)` per channel, 1 where `sigma_t` is 0 (also for infinite `d`).
#[inline]
pub fn transmittance(sigma_t: Vec3A, d: f32) -> Vec3A {
    let t = |s: f32| {
        if s == 0.0 {
            1.0
        } else {
            math::exp(-(s * d))
        }
    };
    Vec3A::new(t(sigma_t.x), t(sigma_t.y), t(sigma_t.z))
}

/// The Henyey-Greenstein phase function for directions `wo` (towards where the path came
/// from) and `wi` (where it goes), as pbrt-v4 writes it: `cos` is `dot(wo, wi)`, so a
/// positive `g` favours `wi` near `-wo`, scattering forwards.
#[inline]
pub fn henyey_greenstein(cos: f32, g: f32) -> f32 {
    let denom = 1.0 + g * g + 2.0 * g * cos;
    (1.0 - g * g) / (4.0 * math::PI * denom * math::safe_sqrt(denom))
}

/// Samples the phase function about `wo` from `u`: the direction `wi` and its density
/// (the phase function's value: it is normalised, so the sample's weight is 1).
#[inline]
pub fn sample_henyey_greenstein(wo: Vec3A, g: f32, u: Vec2) -> (Vec3A, f32) {
    // The cosine with the forward direction -wo, by inverting the distribution's CDF.
    let mu = if g.abs() < 1e-3 {
        1.0 - 2.0 * u.x
    } else {
        let k = (1.0 - g * g) / (1.0 - g + 2.0 * g * u.x);
        ((1.0 + g * g - k * k) / (2.0 * g)).clamp(-1.0, 1.0)
    };
    let sin = math::safe_sqrt(1.0 - mu * mu);
    let (sp, cp) = math::sin_cos(2.0 * math::PI * u.y);
    let frame = Basis::from_normal(-wo);
    let wi = frame.to_world(Vec3A::new(sin * cp, sin * sp, mu));
    (wi, henyey_greenstein(-mu, g))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(k: &mut u64) -> f32 {
        *k = crate::sampling::mix64(*k);
        (*k >> 40) as f32 / (1u64 << 24) as f32
    }

    /// The phase function integrates to 1 over the sphere, and sampling it gives
    /// directions distributed as it says (the mean cosine with the forward direction is
    /// `g`, the distribution's defining moment).
    #[test]
    fn henyey_greenstein_is_normalised_and_sampled_as_it_says() {
        for g in [-0.7f32, -0.2, 0.0, 0.0005, 0.3, 0.9] {
            let n = 200_000;
            let mut k = 7u64;
            let (mut integral, mut mean_cos) = (0.0f64, 0.0f64);
            let wo = Vec3A::new(0.3, -0.5, 0.8).normalize();
            for _ in 0..n {
                let u = Vec2::new(unit(&mut k), unit(&mut k));
                let w = crate::sampling::uniform_sphere(u);
                integral += henyey_greenstein(wo.dot(w), g) as f64 * 4.0 * std::f64::consts::PI;
                let u = Vec2::new(unit(&mut k), unit(&mut k));
                let (wi, pdf) = sample_henyey_greenstein(wo, g, u);
                assert!((wi.length() - 1.0).abs() < 1e-4);
                let expect = henyey_greenstein(wo.dot(wi), g);
                assert!(
                    (pdf - expect).abs() <= 1e-3 * expect.max(1e-3),
                    "g {g}: {pdf} vs {expect}"
                );
                mean_cos += (-wo).dot(wi) as f64;
            }
            let (integral, mean_cos) = (integral / n as f64, mean_cos / n as f64);
            // Uniform sampling of a peaked lobe converges slowly: 3% at g = 0.9.
            let tol = if g.abs() > 0.8 { 0.03 } else { 0.01 };
            assert!((integral - 1.0).abs() < tol, "g {g}: integral {integral}");
            assert!(
                (mean_cos - g as f64).abs() < 0.005,
                "g {g}: mean cosine {mean_cos}"
            );
        }
    }

    /// Distance sampling is unbiased for the transmittance of a coloured medium: the mean
    /// weight of getting through is `exp(-sigma_t d)` per channel, and the collisions'
    /// scatter and emission weights sum to the single-scattering albedo's integral.
    #[test]
    fn distance_sampling_estimates_transmittance_per_channel() {
        let m = Medium {
            sigma_a: Vec3A::new(0.1, 0.5, 0.0),
            sigma_s: Vec3A::new(0.4, 0.0, 2.0),
            le: Vec3A::ONE,
            g: 0.0,
        };
        let d = 1.3;
        let n = 400_000;
        let (mut through, mut scatter, mut emit) = (Vec3A::ZERO, Vec3A::ZERO, Vec3A::ZERO);
        let mut k = 3u64;
        for _ in 0..n {
            let beta = if k.is_multiple_of(2) {
                Vec3A::ONE
            } else {
                Vec3A::new(0.2, 1.0, 3.0)
            };
            match m.sample(d, Vec2::new(unit(&mut k), unit(&mut k)), beta) {
                Travel::Through { weight } => through += weight,
                Travel::Collision {
                    t,
                    scatter: s,
                    emit: e,
                } => {
                    assert!(t >= 0.0 && t < d);
                    scatter += s;
                    emit += e;
                }
            }
        }
        let n = n as f32;
        let tr = m.transmittance(d);
        let st = m.sigma_t();
        // Integral over [0, d] of sigma exp(-sigma_t t): sigma / sigma_t (1 - T).
        let int = |sig: Vec3A| {
            Vec3A::from_array([0, 1, 2].map(|c| {
                if st[c] == 0.0 {
                    0.0
                } else {
                    sig[c] / st[c] * (1.0 - tr[c])
                }
            }))
        };
        for c in 0..3 {
            assert!((through[c] / n - tr[c]).abs() < 0.01, "through {c}");
            assert!(
                (scatter[c] / n - int(m.sigma_s)[c]).abs() < 0.01,
                "scatter {c}"
            );
            assert!((emit[c] / n - int(m.sigma_a)[c]).abs() < 0.01, "emit {c}");
        }
        // Nothing gets through an infinite distance where the extinction is not 0.
        assert_eq!(m.transmittance(f32::INFINITY), Vec3A::new(0.0, 0.0, 0.0));
        let clear = Medium {
            sigma_a: Vec3A::ZERO,
            sigma_s: Vec3A::new(0.0, 1.0, 0.0),
            ..m
        };
        assert_eq!(
            clear.transmittance(f32::INFINITY),
            Vec3A::new(1.0, 0.0, 1.0)
        );
    }

    #[test]
    fn interfaces_choose_the_side_the_ray_leaves_to() {
        let n = Vec3A::Z;
        let i = interface(2, NO_MEDIUM);
        assert_eq!(entered(i, n, Vec3A::Z, 7), NO_MEDIUM);
        assert_eq!(entered(i, n, -Vec3A::Z, 7), 2);
        assert_eq!(interface(3, 3), NO_TRANSITION);
        assert_eq!(entered(NO_TRANSITION, n, Vec3A::Z, 7), 7);
    }
}
