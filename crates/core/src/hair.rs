//! pbrt-v4's `HairBxDF`: the scattering of a hair fiber (d'Eon et al. 2011, Chiang et al.
//! 2016, as pbrt-v3 and pbrt-v4 give it), for curves shaded as hair.
//!
//! The fiber is a rough dielectric cylinder of index `eta` whose inside absorbs
//! (`sigma_a`, per unit of the fiber's diameter). Light leaves it after `p` internal
//! paths: `R` (p = 0, reflected at the surface), `TT` (through), `TRT` (one inner
//! reflection), and the remaining orders together. Each term is a longitudinal lobe
//! `Mp` (a von Mises-Fisher-like distribution of the elevation, variance from `beta_m`,
//! shifted by the cuticle's scale tilt `alpha`), an attenuation `Ap` (Fresnel and the
//! absorption along the path through the fiber) and an azimuthal lobe `Np` (a trimmed
//! logistic about the direction the path leaves at, width from `beta_n`).
//!
//! Directions are in the curve's shading frame: x along the curve (dp/du), z the shading
//! normal, so `sin(theta) = w.x` and `phi = atan2(w.z, w.y)`. `h` in [-1, 1] is where
//! across the fiber's width the ray hit (pbrt-v4: `-1 + 2 v`). As in pbrt-v4, the value
//! `eval` returns is divided by `|cos theta_i|` against the shading normal, which the
//! integrator's cosine then cancels.

use crate::math::{self, safe_sqrt, PI};
use glam::{Vec2, Vec3A};

/// The internal paths traced apart; the higher orders are one more term.
const P_MAX: usize = 3;

/// A hair fiber as it scatters at one hit.
#[derive(Clone, Debug, PartialEq)]
pub struct Hair {
    /// Absorption per unit of the fiber's diameter, RGB (or at the spectral path's
    /// wavelengths), unbounded.
    pub sigma_a: Vec3A,
    /// pbrt-v4's `reflectance`, when `from_reflectance`: `sigma_a` is then the absorption
    /// that gives this colour after many scatterings (`sigma_a_from_reflectance`), at the
    /// wavelengths the path carries.
    pub reflectance: Vec3A,
    pub from_reflectance: bool,
    pub eta: f32,
    /// The longitudinal and azimuthal roughness, in [0.01, 1].
    pub beta_m: f32,
    pub beta_n: f32,
    /// Where across the fiber the ray hit, in [-1, 1] (set at each hit).
    pub h: f32,
    /// The longitudinal variance of the R lobe (from `beta_m`); TT's is a quarter of it,
    /// TRT's and the rest's four times.
    v0: f32,
    /// The logistic's scale (from `beta_n`).
    s: f32,
    /// sin and cos of 2^k alpha, k = 0, 1, 2: the lobes' tilts.
    sin2k: [f32; P_MAX],
    cos2k: [f32; P_MAX],
}

impl Hair {
    /// A fiber of absorption `sigma_a` (or the one giving `reflectance`), index `eta`,
    /// roughnesses `beta_m` and `beta_n` (clamped to [0.01, 1], as pbrt-v4 does) and scale
    /// tilt `alpha` in degrees.
    pub fn new(
        sigma_a: Vec3A,
        reflectance: Option<Vec3A>,
        eta: f32,
        (beta_m, beta_n): (f32, f32),
        alpha: f32,
    ) -> Hair {
        let beta_m = beta_m.clamp(1e-2, 1.0);
        let beta_n = beta_n.clamp(1e-2, 1.0);
        let v0 = {
            let a = 0.726 * beta_m + 0.812 * beta_m * beta_m + 3.7 * beta_m.powi(20);
            a * a
        };
        const SQRT_PI_OVER_8: f32 = 0.626_657_07;
        let s =
            SQRT_PI_OVER_8 * (0.265 * beta_n + 1.194 * beta_n * beta_n + 5.372 * beta_n.powi(22));
        let mut sin2k = [0.0; P_MAX];
        let mut cos2k = [0.0; P_MAX];
        sin2k[0] = math::sin(alpha.to_radians());
        cos2k[0] = safe_sqrt(1.0 - sin2k[0] * sin2k[0]);
        for i in 1..P_MAX {
            sin2k[i] = 2.0 * cos2k[i - 1] * sin2k[i - 1];
            cos2k[i] = cos2k[i - 1] * cos2k[i - 1] - sin2k[i - 1] * sin2k[i - 1];
        }
        let sigma_a = match reflectance {
            Some(c) => sigma_a_from_reflectance(c, beta_n),
            None => sigma_a.max(Vec3A::ZERO),
        };
        Hair {
            sigma_a,
            reflectance: reflectance.unwrap_or(Vec3A::ZERO),
            from_reflectance: reflectance.is_some(),
            eta,
            beta_m,
            beta_n,
            h: 0.0,
            v0,
            s,
            sin2k,
            cos2k,
        }
    }

    /// The fiber at the spectral path's wavelengths: `sigma_a` lifted as an unbounded
    /// value, or derived from the lifted reflectance.
    pub fn at_wavelengths(&mut self, w: &crate::spectrum::Wavelengths) {
        self.sigma_a = if self.from_reflectance {
            sigma_a_from_reflectance(w.albedo(self.reflectance), self.beta_n)
        } else {
            w.unbounded(self.sigma_a)
        };
    }

    /// The longitudinal variance of lobe `p`.
    #[inline]
    fn v(&self, p: usize) -> f32 {
        match p {
            0 => self.v0,
            1 => 0.25 * self.v0,
            _ => 4.0 * self.v0,
        }
    }

    /// sin and |cos| of the elevation of `wo` tilted for lobe `p`.
    #[inline]
    fn tilted(&self, p: usize, sin_o: f32, cos_o: f32) -> (f32, f32) {
        let (s, c) = match p {
            0 => (
                sin_o * self.cos2k[1] - cos_o * self.sin2k[1],
                cos_o * self.cos2k[1] + sin_o * self.sin2k[1],
            ),
            1 => (
                sin_o * self.cos2k[0] + cos_o * self.sin2k[0],
                cos_o * self.cos2k[0] - sin_o * self.sin2k[0],
            ),
            2 => (
                sin_o * self.cos2k[2] + cos_o * self.sin2k[2],
                cos_o * self.cos2k[2] - sin_o * self.sin2k[2],
            ),
            _ => (sin_o, cos_o),
        };
        (s, c.abs())
    }

    /// gamma_t (the refracted ray's offset angle) and the transmittance of one pass through
    /// the fiber, for `wo`'s elevation.
    fn inside(&self, sin_o: f32, cos_o: f32) -> (f32, Vec3A) {
        let sin_t = sin_o / self.eta;
        let cos_t = safe_sqrt(1.0 - sin_t * sin_t);
        let etap = safe_sqrt(self.eta * self.eta - sin_o * sin_o) / cos_o;
        let sin_gamma_t = self.h / etap;
        let cos_gamma_t = safe_sqrt(1.0 - sin_gamma_t * sin_gamma_t);
        let gamma_t = asin_safe(sin_gamma_t);
        let tr = -self.sigma_a * (2.0 * cos_gamma_t / cos_t);
        let tr = Vec3A::new(math::exp(tr.x), math::exp(tr.y), math::exp(tr.z));
        (gamma_t, tr)
    }

    /// What depends on `wo` alone: its elevation and azimuth, the offset angles outside and
    /// inside the fiber, the lobes' attenuations and their sampling probabilities.
    fn seen(&self, wo: Vec3A) -> Seen {
        let (sin_o, cos_o) = (wo.x, safe_sqrt(1.0 - wo.x * wo.x));
        let (gamma_t, tr) = self.inside(sin_o, cos_o);
        let ap = attenuation(cos_o, self.eta, self.h, tr);
        Seen {
            sin_o,
            cos_o,
            phi_o: math::atan2(wo.z, wo.y),
            gamma_o: asin_safe(self.h),
            gamma_t,
            weights: lobe_pdfs(&ap),
            ap,
        }
    }

    /// The value (divided by `|cos theta_i|`) and the sampling density for `wo`, `wi`.
    pub fn eval(&self, wo: Vec3A, wi: Vec3A) -> (Vec3A, f32) {
        self.eval_seen(&self.seen(wo), wi)
    }

    /// `eval` with what `wo` gives already worked out.
    fn eval_seen(&self, o: &Seen, wi: Vec3A) -> (Vec3A, f32) {
        let (sin_i, cos_i) = (wi.x, safe_sqrt(1.0 - wi.x * wi.x));
        let phi = math::atan2(wi.z, wi.y) - o.phi_o;
        let (mut f, mut pdf) = (Vec3A::ZERO, 0.0);
        for (p, (a, w)) in o.ap.iter().zip(o.weights).enumerate() {
            let (m, n) = if p < P_MAX {
                let (sp, cp) = self.tilted(p, o.sin_o, o.cos_o);
                let m = mp(cos_i, cp, sin_i, sp, self.v(p));
                (m, np(phi, p, self.s, o.gamma_o, o.gamma_t))
            } else {
                let m = mp(cos_i, o.cos_o, sin_i, o.sin_o, self.v(P_MAX));
                (m, 1.0 / (2.0 * PI))
            };
            f += *a * (m * n);
            pdf += w * m * n;
        }
        if wi.z.abs() > 0.0 {
            f /= wi.z.abs();
        }
        (f, pdf)
    }

    /// Samples `wi` for `wo`: `u_lobe` chooses the lobe (and is used again, rescaled, for
    /// the azimuth, as pbrt-v4 does), `u` the elevation and its spread about the lobe.
    pub fn sample(&self, wo: Vec3A, u_lobe: f32, u: Vec2) -> Option<crate::material::BsdfSample> {
        let o = self.seen(wo);
        // The lobe, and `u_lobe` remapped to [0, 1) within it.
        let (mut p, mut lo) = (P_MAX, 0.0);
        for (k, w) in o.weights.iter().enumerate() {
            if u_lobe < lo + w || k == P_MAX {
                p = k;
                break;
            }
            lo += w;
        }
        let uc = ((u_lobe - lo) / o.weights[p]).clamp(0.0, 1.0 - f32::EPSILON / 2.0);
        let (sp, cp) = self.tilted(p, o.sin_o, o.cos_o);
        let v = self.v(p);
        let cos_theta = 1.0 + v * ln(u.x.max(1e-5) + (1.0 - u.x) * math::exp(-2.0 / v));
        let sin_theta = safe_sqrt(1.0 - cos_theta * cos_theta);
        let cos_phi = math::cos(2.0 * PI * u.y);
        let sin_i = (-cos_theta * sp + sin_theta * cos_phi * cp).clamp(-1.0, 1.0);
        let cos_i = safe_sqrt(1.0 - sin_i * sin_i);
        let dphi = if p < P_MAX {
            phi_of(p, o.gamma_o, o.gamma_t) + sample_trimmed_logistic(uc, self.s)
        } else {
            2.0 * PI * uc
        };
        let (s, c) = math::sin_cos(o.phi_o + dphi);
        let wi = Vec3A::new(sin_i, cos_i * c, cos_i * s);
        let (f, pdf) = self.eval_seen(&o, wi);
        (pdf > 0.0 && pdf.is_finite()).then_some(crate::material::BsdfSample {
            f,
            wi,
            pdf,
            specular: false,
            pdf_mis: pdf,
        })
    }
}

/// What a fiber's scattering depends on of the outgoing direction alone (`Hair::seen`).
struct Seen {
    sin_o: f32,
    cos_o: f32,
    phi_o: f32,
    gamma_o: f32,
    gamma_t: f32,
    ap: [Vec3A; P_MAX + 1],
    weights: [f32; P_MAX + 1],
}

/// The absorption that gives reflectance `c` after many scatterings (pbrt-v4's fit).
pub fn sigma_a_from_reflectance(c: Vec3A, beta_n: f32) -> Vec3A {
    let b = beta_n;
    let d = 5.969 - 0.215 * b + 2.532 * b * b - 10.73 * b.powi(3)
        + 5.574 * b.powi(4)
        + 0.245 * b.powi(5);
    let one = |c: f32| {
        let l = ln(c.clamp(0.0, 1.0)) / d;
        l * l
    };
    Vec3A::new(one(c.x), one(c.y), one(c.z))
}

/// The absorption of melanin concentrations (pbrt-v4's `SigmaAFromConcentration`).
pub fn sigma_a_from_concentration(eumelanin: f32, pheomelanin: f32) -> Vec3A {
    Vec3A::new(0.419, 0.697, 1.37) * eumelanin.max(0.0)
        + Vec3A::new(0.187, 0.4, 1.05) * pheomelanin.max(0.0)
}

/// The attenuations of the lobes: Fresnel at the first hit, then a pass through and a
/// reflection inside for each order, the orders from `P_MAX` on summed.
fn attenuation(cos_o: f32, eta: f32, h: f32, tr: Vec3A) -> [Vec3A; P_MAX + 1] {
    let cos_gamma_o = safe_sqrt(1.0 - h * h);
    let f = crate::material::fresnel_dielectric(cos_o * cos_gamma_o, eta);
    let mut ap = [Vec3A::ZERO; P_MAX + 1];
    ap[0] = Vec3A::splat(f);
    ap[1] = tr * ((1.0 - f) * (1.0 - f));
    for p in 2..P_MAX {
        ap[p] = ap[p - 1] * tr * f;
    }
    let rest = Vec3A::ONE - tr * f;
    if rest.cmpne(Vec3A::ZERO).all() {
        ap[P_MAX] = ap[P_MAX - 1] * tr * f / rest;
    }
    ap
}

/// The lobes' sampling probabilities: their attenuations' means, normalised.
fn lobe_pdfs(ap: &[Vec3A; P_MAX + 1]) -> [f32; P_MAX + 1] {
    let means = ap.map(|a| (a.x + a.y + a.z) / 3.0);
    let sum: f32 = means.iter().sum();
    if sum > 0.0 {
        means.map(|m| m / sum)
    } else {
        [0.0, 0.0, 0.0, 1.0]
    }
}

/// The longitudinal lobe for elevations (`cos_i`, `sin_i`) and the tilted (`cos_o`,
/// `sin_o`), of variance `v`; in log space for small variances, as pbrt-v4.
fn mp(cos_i: f32, cos_o: f32, sin_i: f32, sin_o: f32, v: f32) -> f32 {
    let a = cos_i * cos_o / v;
    let b = sin_i * sin_o / v;
    if v <= 0.1 {
        math::exp(log_i0(a) - b - 1.0 / v + std::f32::consts::LN_2 + ln(1.0 / (2.0 * v)))
    } else {
        let sinh = 0.5 * (math::exp(1.0 / v) - math::exp(-1.0 / v));
        math::exp(-b) * i0(a) / (sinh * 2.0 * v)
    }
}

/// The azimuth a path of order `p` leaves at.
#[inline]
fn phi_of(p: usize, gamma_o: f32, gamma_t: f32) -> f32 {
    2.0 * p as f32 * gamma_t - 2.0 * gamma_o + p as f32 * PI
}

/// The azimuthal lobe of order `p` at azimuth difference `phi`.
fn np(phi: f32, p: usize, s: f32, gamma_o: f32, gamma_t: f32) -> f32 {
    let mut d = phi - phi_of(p, gamma_o, gamma_t);
    while d > PI {
        d -= 2.0 * PI;
    }
    while d < -PI {
        d += 2.0 * PI;
    }
    logistic(d, s) / (logistic_cdf(PI, s) - logistic_cdf(-PI, s))
}

fn logistic(x: f32, s: f32) -> f32 {
    let e = math::exp(-x.abs() / s);
    e / (s * (1.0 + e) * (1.0 + e))
}

fn logistic_cdf(x: f32, s: f32) -> f32 {
    1.0 / (1.0 + math::exp(-x / s))
}

/// A sample of the logistic of scale `s` trimmed to [-pi, pi].
fn sample_trimmed_logistic(u: f32, s: f32) -> f32 {
    let (a, b) = (logistic_cdf(-PI, s), logistic_cdf(PI, s));
    let u = a + (b - a) * u;
    (-s * ln(1.0 / u - 1.0)).clamp(-PI, PI)
}

/// The modified Bessel function of the first kind, order 0 (its series to 10 terms).
fn i0(x: f32) -> f32 {
    let (mut val, mut x2i, mut ifact, mut i4) = (0.0f32, 1.0f32, 1.0f32, 1.0f32);
    for i in 0..10 {
        if i > 1 {
            ifact *= i as f32;
        }
        val += x2i / (i4 * ifact * ifact);
        x2i *= x * x;
        i4 *= 4.0;
    }
    val
}

fn log_i0(x: f32) -> f32 {
    if x > 12.0 {
        x + 0.5 * (-ln(2.0 * PI) + ln(1.0 / x) + 1.0 / (8.0 * x))
    } else {
        ln(i0(x))
    }
}

#[inline]
fn ln(x: f32) -> f32 {
    math::ln(x)
}

#[inline]
fn asin_safe(x: f32) -> f32 {
    math::asin(x.clamp(-1.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::PixelSampler;

    fn fiber(sigma_a: f32, beta: f32, h: f32) -> Hair {
        let mut f = Hair::new(Vec3A::splat(sigma_a), None, 1.55, (beta, beta), 2.0);
        f.h = h;
        f
    }

    fn dir(u: Vec2) -> Vec3A {
        let z = 1.0 - 2.0 * u.x;
        let r = safe_sqrt(1.0 - z * z);
        let (s, c) = math::sin_cos(2.0 * PI * u.y);
        Vec3A::new(r * c, r * s, z)
    }

    fn sampler(seed: u64) -> impl FnMut() -> Vec2 {
        let mut k = 0u64;
        move || {
            let mut s = PixelSampler::with_pixel_seed(Default::default(), seed, k);
            k += 1;
            s.set_dimension(0);
            s.get_2d()
        }
    }

    /// pbrt-v4's white furnace: a fiber that absorbs nothing scatters all the light it gets,
    /// whatever the roughness, offset and direction (the integral over the sphere of
    /// f |cos theta_i| is 1).
    #[test]
    fn a_white_fiber_keeps_the_energy() {
        let mut next = sampler(11);
        for beta in [0.2, 0.5, 0.9] {
            for h in [-0.8, 0.0, 0.5] {
                let wo = dir(next());
                let f = fiber(0.0, beta, h);
                let n = 100_000;
                let mut sum = 0.0f64;
                for _ in 0..n {
                    let wi = dir(next());
                    let (v, _) = f.eval(wo, wi);
                    sum += (v.y * wi.z.abs()) as f64 * 4.0 * PI as f64;
                }
                let e = sum / n as f64;
                assert!((e - 1.0).abs() < 0.05, "beta {beta}, h {h}: {e}");
            }
        }
    }

    /// Sampled by its own density: f |cos| / pdf averages to the furnace's 1, and the
    /// density integrates to 1 over the sphere.
    #[test]
    fn sampling_matches_the_density_and_the_value() {
        let mut next = sampler(5);
        for beta in [0.3, 0.7] {
            let f = fiber(0.0, beta, 0.3);
            let wo = dir(next());
            let n = 50_000;
            let (mut weight, mut density) = (0.0f64, 0.0f64);
            for _ in 0..n {
                let u = next();
                let ul = next().x;
                if let Some(bs) = f.sample(wo, ul, u) {
                    weight += (bs.f.y * bs.wi.z.abs() / bs.pdf) as f64;
                }
                let wi = dir(next());
                density += f.eval(wo, wi).1 as f64 * 4.0 * PI as f64;
            }
            let (w, d) = (weight / n as f64, density / n as f64);
            assert!((w - 1.0).abs() < 0.05, "beta {beta}: weight {w}");
            assert!((d - 1.0).abs() < 0.05, "beta {beta}: density {d}");
        }
    }

    #[test]
    fn absorption_darkens_and_reflectance_gives_its_colour_order() {
        let mut next = sampler(3);
        let wo = dir(next());
        let albedo = |f: &Hair, next: &mut dyn FnMut() -> Vec2| {
            let mut sum = Vec3A::ZERO;
            for _ in 0..20_000 {
                let wi = dir(next());
                sum += f.eval(wo, wi).0 * wi.z.abs();
            }
            sum * (4.0 * PI / 20_000.0)
        };
        let dark = albedo(&fiber(2.0, 0.3, 0.1), &mut next);
        assert!(dark.y < 0.5, "{dark}");
        let mut red = Hair::new(
            Vec3A::ZERO,
            Some(Vec3A::new(0.8, 0.3, 0.1)),
            1.55,
            (0.3, 0.3),
            2.0,
        );
        red.h = 0.1;
        let a = albedo(&red, &mut next);
        assert!(a.x > a.y && a.y > a.z, "{a}");
        assert_eq!(
            sigma_a_from_concentration(1.3, 0.0),
            Vec3A::new(0.419, 0.697, 1.37) * 1.3
        );
    }
}
