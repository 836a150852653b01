//! pbrt-v4's `DielectricBxDF`: a dielectric interface, smooth or Trowbridge-Reitz (GGX)
//! rough, as rough glass on its own (`rough_glass_eval`, `rough_glass_sample`) and as the
//! coat of the layered materials (`coated`, which walks between it and a base). Radiance or
//! importance transported, either lobe or both.

use crate::material::{fresnel_dielectric, ggx_d, ggx_lambda, reflect};
use crate::math::{self, safe_sqrt};
use glam::{Vec2, Vec3A};

/// Below this alpha an interface is a perfect mirror and refractor (pbrt-v4's
/// `EffectivelySmooth`).
pub(crate) const SMOOTH_ALPHA: f32 = 1e-3;

/// Whether light is carried from the lights (radiance) or from the camera (importance):
/// refraction scales radiance by 1/eta^2 and importance not.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Mode {
    Radiance,
    Importance,
}

/// Which lobes a sample may take.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Lobes {
    All,
    Reflection,
    Transmission,
}

impl Lobes {
    /// The probabilities of reflecting and of transmitting given Fresnel's `r`, for the
    /// lobes allowed.
    pub(crate) fn split(self, r: f32) -> (f32, f32) {
        match self {
            Lobes::All => (r, 1.0 - r),
            Lobes::Reflection => (r, 0.0),
            Lobes::Transmission => (0.0, 1.0 - r),
        }
    }
}

/// A sample of one interface.
pub(crate) struct Sample {
    pub(crate) f: Vec3A,
    pub(crate) wi: Vec3A,
    pub(crate) pdf: f32,
    pub(crate) specular: bool,
    pub(crate) transmission: bool,
}

// --- the Trowbridge-Reitz (GGX) distribution, isotropic (D and Lambda are the conductor's)

pub(crate) fn ggx_g(wo: Vec3A, wi: Vec3A, alpha: f32) -> f32 {
    1.0 / (1.0 + ggx_lambda(wo, alpha) + ggx_lambda(wi, alpha))
}

/// The density of visible normals seen from `w` (either side).
pub(crate) fn ggx_pdf(w: Vec3A, wm: Vec3A, alpha: f32) -> f32 {
    let g1 = 1.0 / (1.0 + ggx_lambda(w, alpha));
    g1 / w.z.abs() * ggx_d(wm, alpha) * w.dot(wm).abs()
}

/// Samples a visible normal seen from `w` (Heitz 2018); from below, as seen from `-w`, as
/// pbrt-v4 does. The normal is always in the upper hemisphere.
pub(crate) fn ggx_sample_wm(w: Vec3A, alpha: f32, u: Vec2) -> Vec3A {
    let mut wh = Vec3A::new(alpha * w.x, alpha * w.y, w.z).normalize();
    if wh.z < 0.0 {
        wh = -wh;
    }
    let t1 = if wh.z < 0.99999 {
        Vec3A::Z.cross(wh).normalize()
    } else {
        Vec3A::X
    };
    let t2 = wh.cross(t1);
    // A uniform disk point, warped towards the visible half.
    let r = u.x.sqrt();
    let (s, c) = math::sin_cos_turn(u.y);
    let (px, py) = (r * c, r * s);
    let h = safe_sqrt(1.0 - px * px);
    let py = (1.0 - (1.0 + wh.z) * 0.5) * h + (1.0 + wh.z) * 0.5 * py;
    let pz = safe_sqrt(1.0 - px * px - py * py);
    let nh = t1 * px + t2 * py + wh * pz;
    Vec3A::new(alpha * nh.x, alpha * nh.y, nh.z.max(1e-6)).normalize()
}

/// Refracts `wi` through a surface of normal `n` and relative index `eta` (pbrt-v4's
/// `Refract`): the refracted direction and the relative index along it.
pub(crate) fn refract(wi: Vec3A, n: Vec3A, eta: f32) -> Option<(Vec3A, f32)> {
    let mut cos_i = n.dot(wi);
    let (mut eta, mut n) = (eta, n);
    if cos_i < 0.0 {
        eta = 1.0 / eta;
        cos_i = -cos_i;
        n = -n;
    }
    let sin2_i = (1.0 - cos_i * cos_i).max(0.0);
    let sin2_t = sin2_i / (eta * eta);
    if sin2_t >= 1.0 {
        return None;
    }
    let cos_t = safe_sqrt(1.0 - sin2_t);
    Some((-wi / eta + n * (cos_i / eta - cos_t), eta))
}

/// The coat: pbrt-v4's `DielectricBxDF`.
pub(crate) struct Coat {
    pub(crate) eta: f32,
    pub(crate) alpha: f32,
}

impl Coat {
    pub(crate) fn smooth(&self) -> bool {
        self.eta == 1.0 || self.alpha < SMOOTH_ALPHA
    }

    pub(crate) fn sample(
        &self,
        wo: Vec3A,
        uc: f32,
        u: Vec2,
        mode: Mode,
        lobes: Lobes,
    ) -> Option<Sample> {
        if self.smooth() {
            return self.sample_smooth(wo, uc, mode, lobes);
        }
        let wm = ggx_sample_wm(wo, self.alpha, u);
        let r = fresnel_dielectric(wo.dot(wm), self.eta);
        let (pr, pt) = lobes.split(r);
        if pr == 0.0 && pt == 0.0 {
            return None;
        }
        if uc < pr / (pr + pt) {
            let wi = reflect(wo, wm);
            if wo.z * wi.z <= 0.0 {
                return None;
            }
            let pdf = ggx_pdf(wo, wm, self.alpha) / (4.0 * wo.dot(wm).abs()) * pr / (pr + pt);
            let f =
                ggx_d(wm, self.alpha) * ggx_g(wo, wi, self.alpha) * r / (4.0 * wi.z * wo.z).abs();
            return Some(Sample {
                f: Vec3A::splat(f),
                wi,
                pdf,
                specular: false,
                transmission: false,
            });
        }
        let (wi, etap) = refract(wo, wm, self.eta)?;
        let wi = wi.normalize();
        if wo.z * wi.z >= 0.0 || wi.z == 0.0 {
            return None;
        }
        let denom = (wi.dot(wm) + wo.dot(wm) / etap).powi(2);
        let dwm_dwi = wi.dot(wm).abs() / denom;
        let pdf = ggx_pdf(wo, wm, self.alpha) * dwm_dwi * pt / (pr + pt);
        let mut ft = (1.0 - r)
            * ggx_d(wm, self.alpha)
            * ggx_g(wo, wi, self.alpha)
            * (wi.dot(wm) * wo.dot(wm) / (wi.z * wo.z * denom)).abs();
        if mode == Mode::Radiance {
            ft /= etap * etap;
        }
        Some(Sample {
            f: Vec3A::splat(ft),
            wi,
            pdf,
            specular: false,
            transmission: true,
        })
    }

    pub(crate) fn sample_smooth(
        &self,
        wo: Vec3A,
        uc: f32,
        mode: Mode,
        lobes: Lobes,
    ) -> Option<Sample> {
        let r = fresnel_dielectric(wo.z, self.eta);
        let (pr, pt) = lobes.split(r);
        if pr == 0.0 && pt == 0.0 {
            return None;
        }
        if uc < pr / (pr + pt) {
            let wi = Vec3A::new(-wo.x, -wo.y, wo.z);
            return Some(Sample {
                f: Vec3A::splat(r / wi.z.abs()),
                wi,
                pdf: pr / (pr + pt),
                specular: true,
                transmission: false,
            });
        }
        let (wi, etap) = refract(wo, Vec3A::Z, self.eta)?;
        let wi = wi.normalize();
        if wi.z == 0.0 {
            return None;
        }
        let mut ft = (1.0 - r) / wi.z.abs();
        if mode == Mode::Radiance {
            ft /= etap * etap;
        }
        Some(Sample {
            f: Vec3A::splat(ft),
            wi,
            pdf: pt / (pr + pt),
            specular: true,
            transmission: true,
        })
    }

    /// The generalised half vector of a pair, facing up, with the relative index; `None`
    /// for a degenerate pair or a back-facing microfacet.
    pub(crate) fn half(&self, wo: Vec3A, wi: Vec3A) -> Option<(Vec3A, f32, bool)> {
        let (co, ci) = (wo.z, wi.z);
        let reflect = co * ci > 0.0;
        let etap = match (reflect, co > 0.0) {
            (true, _) => 1.0,
            (false, true) => self.eta,
            (false, false) => 1.0 / self.eta,
        };
        let wm = wi * etap + wo;
        if ci == 0.0 || co == 0.0 || wm.length_squared() == 0.0 {
            return None;
        }
        let wm = wm.normalize();
        let wm = if wm.z < 0.0 { -wm } else { wm };
        if wm.dot(wi) * ci < 0.0 || wm.dot(wo) * co < 0.0 {
            return None;
        }
        Some((wm, etap, reflect))
    }

    pub(crate) fn f(&self, wo: Vec3A, wi: Vec3A, mode: Mode) -> f32 {
        if self.smooth() {
            return 0.0;
        }
        let Some((wm, etap, reflect)) = self.half(wo, wi) else {
            return 0.0;
        };
        let fr = fresnel_dielectric(wo.dot(wm), self.eta);
        let dg = ggx_d(wm, self.alpha) * ggx_g(wo, wi, self.alpha);
        if reflect {
            return dg * fr / (4.0 * wi.z * wo.z).abs();
        }
        let denom = (wi.dot(wm) + wo.dot(wm) / etap).powi(2) * wi.z * wo.z;
        let mut ft = dg * (1.0 - fr) * (wi.dot(wm) * wo.dot(wm) / denom).abs();
        if mode == Mode::Radiance {
            ft /= etap * etap;
        }
        ft
    }

    pub(crate) fn pdf(&self, wo: Vec3A, wi: Vec3A, lobes: Lobes) -> f32 {
        if self.smooth() {
            return 0.0;
        }
        let Some((wm, etap, reflect)) = self.half(wo, wi) else {
            return 0.0;
        };
        let r = fresnel_dielectric(wo.dot(wm), self.eta);
        let (pr, pt) = lobes.split(r);
        if pr == 0.0 && pt == 0.0 {
            return 0.0;
        }
        if reflect {
            ggx_pdf(wo, wm, self.alpha) / (4.0 * wo.dot(wm).abs()) * pr / (pr + pt)
        } else {
            let denom = (wi.dot(wm) + wo.dot(wm) / etap).powi(2);
            let dwm_dwi = wi.dot(wm).abs() / denom;
            ggx_pdf(wo, wm, self.alpha) * dwm_dwi * pt / (pr + pt)
        }
    }
}

/// Rough glass on its own (pbrt-v4's `DielectricBxDF` with a Trowbridge-Reitz
/// distribution): its BSDF and sampling density, radiance transported.
pub fn rough_glass_eval(ior: f32, alpha: f32, wo: Vec3A, wi: Vec3A) -> (f32, f32) {
    let c = Coat { eta: ior, alpha };
    (c.f(wo, wi, Mode::Radiance), c.pdf(wo, wi, Lobes::All))
}

/// Samples rough glass: `uc` chooses reflection or refraction by Fresnel, `u` the normal.
/// Returns (f, wi, pdf, transmitted).
pub fn rough_glass_sample(
    ior: f32,
    alpha: f32,
    wo: Vec3A,
    uc: f32,
    u: Vec2,
) -> Option<(f32, Vec3A, f32, bool)> {
    let c = Coat { eta: ior, alpha };
    let s = c.sample(wo, uc, u, Mode::Radiance, Lobes::All)?;
    (s.pdf > 0.0 && s.f.x > 0.0).then_some((s.f.x, s.wi, s.pdf, s.transmission))
}
