//! pbrt-v4's `coateddiffuse`: a dielectric coat (smooth or Trowbridge-Reitz rough) over a
//! Lambertian base, a slab of `thickness` between them, evaluated as pbrt-v4's
//! `LayeredBxDF<DielectricBxDF, DiffuseBxDF, twoSided = true>` does: a stochastic random
//! walk between the two interfaces (Guo et al. 2018, "Position-Free Monte Carlo Simulation
//! for Arbitrary Layered BSDFs"), with next-event estimation at each bounce.
//!
//! The walk's random numbers come from a generator seeded by the bits of its inputs (`wo`
//! and `wi` for `f` and a conductor base's `pdf`; the sample's own numbers for `sample`), as
//! pbrt-v4 seeds its RNG, so a value is a function of its arguments: the same on every
//! machine and at any farm layout. Over a diffuse base the density for MIS has no walk: it
//! is worked out from the smooth coat's refractions (`Coated::pdf`). `sample` returns
//! pbrt-v4's `pdfIsProportional` sample: its `f / pdf` is an unbiased weight, and the
//! density for multiple importance sampling is `pdf()`'s (`BsdfSample::pdf_mis`).

use crate::dielectric::{refract, Coat, Lobes, Mode, Sample};
use crate::material::{BsdfSample, Material};
use crate::math::{self, PI};
use crate::sampling::{mix64, power_heuristic};
use glam::{Vec2, Vec3A};

/// A coated material's parameters (pbrt-v4's names and defaults in brackets): its base is
/// Lambertian (`coateddiffuse`) or, with `metal`, a conductor (`coatedconductor`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Coated {
    /// A diffuse base's Lambertian reflectance (`reflectance`, 0.5).
    pub reflectance: Vec3A,
    /// When set, `reflectance` is read from `Scene::textures[texture]` at each hit.
    pub texture: Option<u32>,
    /// The coat's Trowbridge-Reitz alpha (`roughness` 0, remapped by `remaproughness`).
    pub alpha: f32,
    /// The coat's index of refraction (`eta`, 1.5).
    pub eta: f32,
    /// The slab's optical thickness (`thickness`, 0.01).
    pub thickness: f32,
    /// The longest walk (`maxdepth`, 10).
    pub max_depth: u32,
    /// Walks averaged per evaluation (`nsamples`, 1).
    pub samples: u32,
    /// A conductor base instead of the diffuse one.
    pub metal: Option<Metal>,
    /// How the walk weighs its two ways out of the slab.
    pub mis: LayeredMis,
}

/// The multiple-importance weight of `f`'s exit through a rough coat after a base bounce,
/// against the virtual light sampled from `wi` (see docs/accuracy/layered.md).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LayeredMis {
    /// The density the virtual light has of the exit direction, `PDF(wi, -w)`: the two
    /// weights of a path sum to one and `f` integrates to the albedo sampling finds.
    #[default]
    Balanced,
    /// pbrt-v4's `PDF(-w, wi)`, the density of the reverse sample: its images, with `f`
    /// up to a few per cent above the albedo at medium roughness.
    PbrtV4,
}

/// A conductor base: its complex index relative to the coat (pbrt-v4 divides the metal's
/// eta and k by the coat's), and its Trowbridge-Reitz alpha.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Metal {
    pub eta: Vec3A,
    pub k: Vec3A,
    pub alpha: f32,
}

/// The layer under the coat: a diffuse or conductor material, seen from inside the slab.
struct Base(Material);

impl Base {
    fn specular(&self) -> bool {
        self.0.is_specular()
    }

    fn sample(&self, wo: Vec3A, uc: f32, u: Vec2) -> Option<Sample> {
        self.0.sample(wo, uc, u).map(|s| Sample {
            f: s.f,
            wi: s.wi,
            pdf: s.pdf,
            specular: s.specular,
            transmission: false,
        })
    }

    fn eval(&self, wo: Vec3A, wi: Vec3A) -> (Vec3A, f32) {
        self.0.eval(wo, wi)
    }

    fn pdf(&self, wo: Vec3A, wi: Vec3A) -> f32 {
        self.0.eval(wo, wi).1
    }
}

/// A small PCG32 generator, seeded by hashing its inputs' bits.
struct Rng(u64);

impl Rng {
    fn new(a: u64, b: u64) -> Rng {
        Rng(mix64(a ^ mix64(b.wrapping_add(0x9e37_79b9_7f4a_7c15))))
    }

    fn uniform(&mut self) -> f32 {
        let old = self.0;
        self.0 = old
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        let xorshifted = (((old >> 18) ^ old) >> 27) as u32;
        let rot = (old >> 59) as u32;
        let x = xorshifted.rotate_right(rot);
        // 24 bits: exactly representable, below 1.
        (x >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    fn uniform_2d(&mut self) -> Vec2 {
        let x = self.uniform();
        Vec2::new(x, self.uniform())
    }
}

fn bits(v: Vec3A) -> u64 {
    let [x, y, z] = v.to_array().map(|c| c.to_bits() as u64);
    mix64(x ^ (y << 21) ^ (z << 42) ^ (z >> 22))
}

/// pbrt-v4's transmittance through the slab along `w`.
fn tr(dz: f32, w: Vec3A) -> f32 {
    if dz.abs() <= f32::MIN_POSITIVE {
        return 1.0;
    }
    math::exp(-(dz / w.z).abs())
}

impl Coated {
    fn coat(&self) -> Coat {
        Coat {
            eta: self.eta,
            alpha: self.alpha,
        }
    }

    fn base(&self) -> Base {
        match self.metal {
            None => Base(Material::Diffuse {
                albedo: self.reflectance,
            }),
            Some(m) => Base(Material::Conductor {
                albedo: Vec3A::ONE,
                eta_k: Some((m.eta, m.k)),
                alpha: m.alpha,
                spectra: crate::material::NO_SPECTRA,
            }),
        }
    }

    /// Whether every path through the material is a mirror's: both layers smooth.
    pub fn is_specular(&self) -> bool {
        self.coat().smooth() && self.base().specular()
    }

    /// The BSDF (an unbiased estimate), as pbrt-v4's `LayeredBxDF::f`, and an
    /// approximation of the density `sample` draws from, for MIS (`Coated::pdf`).
    pub fn eval(&self, wo: Vec3A, wi: Vec3A) -> (Vec3A, f32) {
        if wo.z * wi.z <= 0.0 {
            // The base transmits nothing: light leaves on the side it came from.
            return (Vec3A::ZERO, 0.0);
        }
        let (wo, wi) = if wo.z < 0.0 { (-wo, -wi) } else { (wo, wi) };
        (self.f(wo, wi), self.pdf(wo, wi))
    }

    /// The density `eval` gives for a pair `sample` returned: what its `pdf_mis` leaves to
    /// be worked out where a path needs it (few paths do: only those that meet a light
    /// next), the same bits as if it had been worked out then.
    pub fn pdf_mis(&self, wo: Vec3A, wi: Vec3A) -> f32 {
        let (wo, wi) = if wo.z < 0.0 { (-wo, -wi) } else { (wo, wi) };
        self.pdf(wo, wi)
    }

    /// `f` for both directions above the coat.
    fn f(&self, wo: Vec3A, wi: Vec3A) -> Vec3A {
        let coat = self.coat();
        let n = self.samples.max(1);
        let mut f = Vec3A::splat(n as f32 * coat.f(wo, wi, Mode::Radiance));
        let mut rng = Rng::new(bits(wo), bits(wi));
        let base = self.base();
        for _ in 0..n {
            f += self.walk(&coat, &base, wo, wi, &mut rng);
        }
        f / n as f32
    }

    /// One walk of `f`: in through the coat, bouncing between base and coat, with a
    /// virtual light through the coat towards `wi` at each base bounce.
    fn walk(&self, coat: &Coat, base: &Base, wo: Vec3A, wi: Vec3A, rng: &mut Rng) -> Vec3A {
        let mut f = Vec3A::ZERO;
        let (uc, u) = (rng.uniform(), rng.uniform_2d());
        let Some(wos) = coat.sample(wo, uc, u, Mode::Radiance, Lobes::Transmission) else {
            return f;
        };
        if wos.pdf == 0.0 || wos.wi.z == 0.0 || wos.f == Vec3A::ZERO {
            return f;
        }
        let (uc, u) = (rng.uniform(), rng.uniform_2d());
        let Some(wis) = coat.sample(wi, uc, u, Mode::Importance, Lobes::Transmission) else {
            return f;
        };
        if wis.pdf == 0.0 || wis.wi.z == 0.0 || wis.f == Vec3A::ZERO {
            return f;
        }
        let thick = self.thickness;
        // The virtual light's way out through the slab, the same at every base bounce.
        let tr_wi = tr(thick, wis.wi);
        let mut beta = wos.f * wos.wi.z.abs() / wos.pdf;
        let mut z = thick;
        let mut w = wos.wi;
        for depth in 0..self.max_depth {
            if depth > 3 && beta.max_element() < 0.25 {
                let q = (1.0 - beta.max_element()).max(0.0);
                if rng.uniform() < q {
                    break;
                }
                beta /= 1.0 - q;
            }
            z = if z == thick { 0.0 } else { thick };
            beta *= tr(thick, w);
            if z == thick {
                // At the coat from inside: reflect back down.
                let (uc, u) = (rng.uniform(), rng.uniform_2d());
                let Some(bs) = coat.sample(-w, uc, u, Mode::Radiance, Lobes::Reflection) else {
                    break;
                };
                if bs.pdf == 0.0 || bs.wi.z == 0.0 || bs.f == Vec3A::ZERO {
                    break;
                }
                beta *= bs.f * bs.wi.z.abs() / bs.pdf;
                w = bs.wi;
                continue;
            }
            // At the base: light through the coat towards wi, weighted against sampling.
            if !base.specular() {
                let (base_f, base_pdf) = base.eval(-w, -wis.wi);
                let wt = if coat.smooth() {
                    1.0
                } else {
                    power_heuristic(wis.pdf, base_pdf)
                };
                f += beta * base_f * wis.wi.z.abs() * (wt * tr_wi) * wis.f / wis.pdf;
            }
            let (uc, u) = (rng.uniform(), rng.uniform_2d());
            let Some(bs) = base.sample(-w, uc, u) else {
                break;
            };
            if bs.pdf == 0.0 || bs.wi.z == 0.0 || bs.f == Vec3A::ZERO {
                break;
            }
            beta *= bs.f * bs.wi.z.abs() / bs.pdf;
            w = bs.wi;
            if !coat.smooth() {
                // And the path out through the coat to wi, weighted against the light.
                let f_exit = coat.f(-w, wi, Mode::Radiance);
                if f_exit != 0.0 {
                    // The density the virtual light (sampled from wi) has of this direction,
                    // or pbrt-v4's density of the reverse sample (`LayeredMis`).
                    let light_pdf = match self.mis {
                        LayeredMis::Balanced => coat.pdf(wi, -w, Lobes::Transmission),
                        LayeredMis::PbrtV4 => coat.pdf(-w, wi, Lobes::Transmission),
                    };
                    let wt = if base.specular() {
                        1.0
                    } else {
                        power_heuristic(bs.pdf, light_pdf)
                    };
                    f += beta * (tr(thick, bs.wi) * f_exit * wt);
                }
            }
        }
        f
    }

    /// The density for multiple importance sampling, for both directions above the coat.
    ///
    /// Over a diffuse base: pbrt-v4's `LayeredBxDF::PDF` (the coat's reflection plus
    /// in-base-out, mixed with a uniform sphere) with its walk replaced by the smooth coat's
    /// refractions of `wo` and `wi`: exact for a smooth coat, an approximation for a rough
    /// one, as the walk's estimate is. The weights it gives a light sample and a BSDF sample
    /// of one pair still sum to one, as it is a function of the pair alone (one sharing
    /// `f`'s walk would not be unbiased: its error would correlate with `f`'s). It costs a
    /// lobe's evaluation where the walk cost a tenth of coffee's render (docs/perf).
    ///
    /// Over a conductor base, the walk (`walk_pdf`): the same proxy, the base's narrow lobe
    /// at the smooth refractions, is far narrower than what the rough coat makes of it, and
    /// left killeroo-coated-gold 0.4% darker at 1024 spp (a heavier tail, not a bias, by
    /// `light_and_bsdf_samples_weighed_by_the_mis_density_give_the_sampled_albedo`).
    fn pdf(&self, wo: Vec3A, wi: Vec3A) -> f32 {
        if self.metal.is_some() {
            return self.walk_pdf(wo, wi);
        }
        let coat = self.coat();
        let mut sum = coat.pdf(wo, wi, Lobes::Reflection);
        if let (Some((to, _)), Some((ti, _))) = (
            refract(wo, Vec3A::Z, self.eta),
            refract(wi, Vec3A::Z, self.eta),
        ) {
            // Inside the slab going down; the base sees them from below, going up.
            sum += self.base().pdf(-to.normalize(), -ti.normalize());
        }
        let uniform = 1.0 / (4.0 * PI);
        0.1 * uniform + 0.9 * sum
    }

    /// pbrt-v4's `LayeredBxDF::PDF` for both directions above the coat: the coat's
    /// reflection, plus an estimate of in-base-out by a short walk, mixed with a uniform
    /// sphere.
    fn walk_pdf(&self, wo: Vec3A, wi: Vec3A) -> f32 {
        let coat = self.coat();
        let n = self.samples.max(1);
        let mut rng = Rng::new(bits(wi), bits(wo));
        let base = self.base();
        let mut sum = n as f32 * coat.pdf(wo, wi, Lobes::Reflection);
        for _ in 0..n {
            let (uc, u) = (rng.uniform(), rng.uniform_2d());
            let wos = coat.sample(wo, uc, u, Mode::Radiance, Lobes::Transmission);
            let (uc, u) = (rng.uniform(), rng.uniform_2d());
            let wis = coat.sample(wi, uc, u, Mode::Importance, Lobes::Transmission);
            let (Some(wos), Some(wis)) = (wos, wis) else {
                continue;
            };
            if wos.pdf <= 0.0 || wis.pdf <= 0.0 || wos.f == Vec3A::ZERO || wis.f == Vec3A::ZERO {
                continue;
            }
            if coat.smooth() {
                sum += base.pdf(-wos.wi, -wis.wi);
                continue;
            }
            let (uc, u) = (rng.uniform(), rng.uniform_2d());
            let Some(rs) = base.sample(-wos.wi, uc, u) else {
                continue;
            };
            if rs.pdf <= 0.0 || rs.f == Vec3A::ZERO {
                continue;
            }
            if base.specular() {
                sum += coat.pdf(-rs.wi, wi, Lobes::All);
                continue;
            }
            let r_pdf = base.pdf(-wos.wi, -wis.wi);
            sum += power_heuristic(wis.pdf, r_pdf) * r_pdf;
            let t_pdf = coat.pdf(-rs.wi, wi, Lobes::All);
            sum += power_heuristic(rs.pdf, t_pdf) * t_pdf;
        }
        let uniform = 1.0 / (4.0 * PI);
        0.1 * uniform + 0.9 * (sum / n as f32)
    }

    /// pbrt-v4's `LayeredBxDF::Sample_f`: the coat's reflection, or a walk in and out.
    pub fn sample(&self, wo: Vec3A, uc: f32, u: Vec2) -> Option<BsdfSample> {
        let flip = wo.z < 0.0;
        let wo = if flip { -wo } else { wo };
        let coat = self.coat();
        let base = self.base();
        let bs = coat.sample(wo, uc, u, Mode::Radiance, Lobes::All)?;
        if bs.pdf == 0.0 || bs.wi.z == 0.0 || bs.f == Vec3A::ZERO {
            return None;
        }
        let out = |f: Vec3A, wi: Vec3A, pdf: f32, specular: bool| {
            // The density for MIS (`pdf_mis`) is left to the path to work out if it
            // meets a light.
            let pdf_mis = if specular { pdf } else { f32::NAN };
            let wi = if flip { -wi } else { wi };
            Some(BsdfSample {
                f,
                wi,
                pdf,
                specular,
                pdf_mis,
            })
        };
        if !bs.transmission {
            return out(bs.f, bs.wi, bs.pdf, bs.specular);
        }
        let mut w = bs.wi;
        let mut specular = bs.specular;
        let mut rng = Rng::new(
            bits(Vec3A::new(uc, u.x, u.y)),
            (uc.to_bits() as u64) << 32 | u.x.to_bits() as u64,
        );
        let mut f = bs.f * bs.wi.z.abs();
        let mut pdf = bs.pdf;
        let thick = self.thickness;
        let mut z = thick;
        for depth in 0..self.max_depth {
            let rr_beta = f.max_element() / pdf;
            if depth > 3 && rr_beta < 0.25 {
                let q = (1.0 - rr_beta).max(0.0);
                if rng.uniform() < q {
                    return None;
                }
                pdf *= 1.0 - q;
            }
            if w.z == 0.0 {
                return None;
            }
            z = if z == thick { 0.0 } else { thick };
            f *= tr(thick, w);
            let (uc, u) = (rng.uniform(), rng.uniform_2d());
            let s = if z == 0.0 {
                base.sample(-w, uc, u)
            } else {
                coat.sample(-w, uc, u, Mode::Radiance, Lobes::All)
            }?;
            if s.pdf == 0.0 || s.wi.z == 0.0 || s.f == Vec3A::ZERO {
                return None;
            }
            f *= s.f;
            pdf *= s.pdf;
            specular &= s.specular;
            w = s.wi;
            if s.transmission {
                // Out through the coat: a reflection of the whole material.
                return out(f, w, pdf, specular);
            }
            f *= s.wi.z.abs();
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::fresnel_dielectric;
    use crate::math::safe_sqrt;
    use crate::sampling::{PixelSampler, SamplerKind};

    fn coated(r: f32, alpha: f32) -> Coated {
        Coated {
            reflectance: Vec3A::splat(r),
            texture: None,
            alpha,
            eta: 1.5,
            thickness: 0.01,
            max_depth: 10,
            samples: 1,
            metal: None,
            mis: LayeredMis::Balanced,
        }
    }

    /// The directional albedo by sampling, and by integrating `eval` over the hemisphere.
    fn albedos(m: &Coated, wo: Vec3A, n: u64) -> (f32, f32) {
        let mut sampled = 0.0;
        let mut integrated = 0.0;
        for i in 0..n {
            let mut s = PixelSampler::new(SamplerKind::Independent, 21, 1, 0, 0, i);
            let uc = s.get_1d();
            if let Some(bs) = m.sample(wo, uc, s.get_2d()) {
                assert!(
                    bs.wi.z * wo.z > 0.0,
                    "light leaves on the side it came from"
                );
                sampled += (bs.f * bs.wi.z.abs() / bs.pdf).x;
            }
            let u = s.get_2d();
            let z = u.x;
            let r = safe_sqrt(1.0 - z * z);
            let (sn, c) = math::sin_cos(2.0 * PI * u.y);
            let wi = Vec3A::new(r * c, r * sn, z);
            integrated += m.eval(wo, wi).0.x * z * (2.0 * PI);
        }
        (sampled / n as f32, integrated / n as f32)
    }

    /// The albedo of a Lambertian base `r` under a smooth coat of index 1.5 and no
    /// thickness, at normal incidence: the coat's reflection F0, plus what enters (1 - F0),
    /// reaches the base and leaves after any number of internal reflections (the
    /// cosine-weighted internal reflectance `fi`): F0 + (1 - F0) r (1 - fi) / (1 - r fi).
    fn analytic_albedo(r: f32) -> f32 {
        let f0 = fresnel_dielectric(1.0, 1.5);
        let n = 200_000;
        let fi: f64 = (0..n)
            .map(|k| {
                let c = (k as f64 + 0.5) / n as f64;
                fresnel_dielectric(-(c as f32), 1.5) as f64 * 2.0 * c / n as f64
            })
            .sum();
        let fi = fi as f32;
        f0 + (1.0 - f0) * r * (1.0 - fi) / (1.0 - r * fi)
    }

    #[test]
    fn a_smooth_coat_reflects_what_the_layer_equations_say() {
        // r = 1 is a white furnace: every path leaves, albedo 1.
        for r in [0.0, 0.5, 1.0] {
            let m = Coated {
                thickness: 1e-7,
                max_depth: 100,
                ..coated(r, 0.0)
            };
            let want = analytic_albedo(r);
            let (s, i) = albedos(&m, Vec3A::Z, 100_000);
            assert!(
                (s - want).abs() < 0.01,
                "r {r}: sampled {s}, analytic {want}"
            );
            // `eval` leaves out the coat's mirror reflection (a delta lobe).
            let diffuse = want - fresnel_dielectric(1.0, 1.5);
            assert!(
                (i - diffuse).abs() < 0.02,
                "r {r}: integrated {i}, analytic {diffuse}"
            );
        }
    }

    #[test]
    fn a_rough_coat_over_white_loses_little_and_creates_nothing() {
        // Single-scattering microfacets (pbrt-v4's model) lose energy to masking, most where
        // light leaves the denser side at grazing angles (about 15% of what the coat
        // transmits from inside at alpha 0.3), and the walk meets the coat from inside
        // several times: about 0.7 of the light comes back at normal incidence. None is made.
        let m = Coated {
            thickness: 1e-7,
            max_depth: 100,
            ..coated(1.0, 0.3)
        };
        for wo in [Vec3A::Z, Vec3A::new(0.8, 0.0, 0.6)] {
            let (s, _) = albedos(&m, wo, 100_000);
            assert!(s > 0.6 && s < 1.005, "wo {wo}: {s}");
        }
    }

    #[test]
    fn sampling_and_evaluation_agree() {
        for (r, alpha) in [(0.5, 0.0), (0.8, 0.2), (0.2, 0.5)] {
            let m = coated(r, alpha);
            for wo in [
                Vec3A::new(0.0, 0.0, 1.0),
                Vec3A::new(0.7, 0.1, 0.4).normalize(),
            ] {
                let (s, i) = albedos(&m, wo, 300_000);
                // A smooth coat's mirror reflection is sampled but not in `eval`.
                let mirror = if alpha == 0.0 {
                    fresnel_dielectric(wo.z, 1.5)
                } else {
                    0.0
                };
                assert!(
                    (s - mirror - i).abs() < 0.015 + 0.03 * s,
                    "r {r} alpha {alpha} wo {wo}: sampled {s}, integrated {i}"
                );
                // Two-sided: from below the same.
                let (s2, _) = albedos(&m, -wo, 20_000);
                assert!((s2 - s).abs() < 0.03, "{s2} vs {s}");
            }
        }
    }

    /// pbrt-v4's exit weight (`LayeredMis::PbrtV4`) weighs a path's two ways out to more
    /// than one at medium roughness: `f` integrates above the albedo that sampling, which
    /// has no weights, finds. The balanced weight agrees with sampling.
    #[test]
    fn pbrt_v4s_exit_weight_integrates_above_the_sampled_albedo() {
        let wo = Vec3A::Z;
        let n = 300_000;
        let balanced = coated(0.8, 0.2);
        let pbrt = Coated {
            mis: LayeredMis::PbrtV4,
            ..balanced
        };
        let (s, i) = albedos(&balanced, wo, n);
        let (s2, i2) = albedos(&pbrt, wo, n);
        eprintln!("balanced: sampled {s} integrated {i}; pbrt-v4: sampled {s2} integrated {i2}");
        assert_eq!(s, s2, "sampling does not weigh");
        assert!((i - s).abs() < 0.01, "balanced: {i} against {s}");
        assert!(i2 - s > 0.02, "pbrt-v4: {i2} against {s}");
    }

    #[test]
    fn a_black_base_leaves_the_coats_fresnel_reflection() {
        // Nothing comes back from the base: the albedo is the coat's specular reflectance.
        let m = coated(0.0, 0.0);
        for cos in [1.0f32, 0.5, 0.2] {
            let wo = Vec3A::new(safe_sqrt(1.0 - cos * cos), 0.0, cos);
            let n = 50_000;
            let (s, _) = albedos(&m, wo, n);
            let f = fresnel_dielectric(cos, 1.5);
            // Each sample reflects (weight 1) with probability F: four standard deviations.
            let tol = 4.0 * (f * (1.0 - f) / n as f32).sqrt();
            assert!((s - f).abs() < tol, "cos {cos}: {s} vs Fresnel {f}");
        }
    }

    fn over_metal(coat_alpha: f32, metal_alpha: f32, k: f32) -> Coated {
        Coated {
            metal: Some(Metal {
                eta: Vec3A::splat(0.2),
                k: Vec3A::splat(k),
                alpha: metal_alpha,
            }),
            ..coated(0.0, coat_alpha)
        }
    }

    #[test]
    fn a_clear_coat_over_a_perfect_mirror_returns_everything_as_a_mirror() {
        // k = 1e4: the metal reflects all; smooth coat, no thickness: every path is
        // specular and all light leaves.
        let m = Coated {
            thickness: 1e-7,
            max_depth: 100,
            ..over_metal(0.0, 0.0, 1e4)
        };
        assert!(m.is_specular());
        for wo in [Vec3A::Z, Vec3A::new(0.6, 0.0, 0.8)] {
            let (s, _) = albedos(&m, wo, 20_000);
            assert!((s - 1.0).abs() < 0.005, "wo {wo}: {s}");
        }
    }

    #[test]
    fn a_coated_metal_samples_as_it_evaluates() {
        for (ca, ma) in [(0.2, 0.3), (0.0, 0.3), (0.3, 0.0)] {
            let m = over_metal(ca, ma, 3.0);
            assert!(!m.is_specular());
            let wo = Vec3A::new(0.5, 0.2, 0.84).normalize();
            let (s, i) = albedos(&m, wo, 300_000);
            // Mirror paths (a smooth coat's reflection, a smooth metal seen through a smooth
            // coat) are sampled but not in `eval`: only compare what both see.
            let mirror = if ca == 0.0 {
                fresnel_dielectric(wo.z, 1.5)
            } else {
                0.0
            };
            assert!(
                (s - mirror - i).abs() < 0.015 + 0.03 * s,
                "coat {ca} metal {ma}: sampled {s}, integrated {i}"
            );
            assert!(s > 0.5 && s < 1.0, "{s}");
        }
    }

    #[test]
    fn the_density_left_for_later_is_the_one_eval_gives() {
        // Rough and smooth coats, diffuse and metal bases, from above and below.
        for m in [
            coated(0.6, 0.25),
            coated(0.3, 0.0),
            over_metal(0.3, 0.2, 3.0),
        ] {
            for (i, wo) in [Vec3A::new(0.2, 0.3, 0.93), Vec3A::new(-0.6, 0.1, -0.79)]
                .into_iter()
                .enumerate()
            {
                let wo = wo.normalize();
                let mut s = PixelSampler::new(SamplerKind::Independent, 5, 1, 0, 0, i as u64);
                for _ in 0..200 {
                    let uc = s.get_1d();
                    let Some(bs) = m.sample(wo, uc, s.get_2d()) else {
                        continue;
                    };
                    if bs.specular {
                        assert_eq!(bs.pdf_mis, bs.pdf);
                        continue;
                    }
                    assert!(bs.pdf_mis.is_nan(), "left for later");
                    let later = m.pdf_mis(wo, bs.wi);
                    assert_eq!(later.to_bits(), m.eval(wo, bs.wi).1.to_bits());
                    assert!(later > 0.0);
                }
            }
        }
    }

    /// Under a uniform white sky, the albedo from `wo` two ways: by the BSDF's samples
    /// alone, and as a path tracer weighs them, each sample's light also sampled uniformly
    /// over the sphere and both weighted by the power heuristic with the material's density
    /// for MIS (`eval`'s and `pdf_mis`, one function of the pair).
    fn albedo_sampled_and_weighed(m: &Coated, wo: Vec3A, n: u64) -> (f64, f64) {
        let light_pdf = 1.0 / (4.0 * PI);
        let (mut sampled, mut weighed) = (0.0f64, 0.0f64);
        for i in 0..n {
            let mut s = PixelSampler::new(SamplerKind::Independent, 33, 1, 0, 0, i);
            let uc = s.get_1d();
            if let Some(bs) = m.sample(wo, uc, s.get_2d()) {
                let w = (bs.f * bs.wi.z.abs() / bs.pdf).x as f64;
                sampled += w;
                let mis = if bs.specular {
                    1.0
                } else {
                    power_heuristic(m.pdf_mis(wo, bs.wi), light_pdf)
                };
                weighed += w * mis as f64;
            }
            let wi = crate::sampling::uniform_sphere(s.get_2d());
            let (f, pdf) = m.eval(wo, wi);
            let mis = power_heuristic(light_pdf, pdf);
            weighed += (f.x * wi.z.abs() / light_pdf * mis) as f64;
        }
        (sampled / n as f64, weighed / n as f64)
    }

    #[test]
    fn light_and_bsdf_samples_weighed_by_the_mis_density_give_the_sampled_albedo() {
        // The two strategies' weights sum to one for any density that is a function of the
        // pair, so the weighed albedo is the sampled one as far as `f` is what `sample`
        // draws from: a check of both, tighter than integrating `f` uniformly.
        for (name, m) in [
            ("smooth coat", coated(0.6, 0.0)),
            ("rough coat", coated(0.6, 0.1)),
            ("rougher coat", coated(0.6, 0.3)),
            ("coated metal", over_metal(0.14, 0.045, 3.0)),
        ] {
            for wo in [Vec3A::Z, Vec3A::new(0.6, 0.2, 0.77).normalize()] {
                let (s, w) = albedo_sampled_and_weighed(&m, wo, 400_000);
                eprintln!(
                    "{name} wo {wo}: sampled {s:.5}, weighed {w:.5}, {:+.3}%",
                    100.0 * (w / s - 1.0)
                );
                assert!(
                    (w - s).abs() < 0.003 * s,
                    "{name} wo {wo}: sampled {s}, weighed {w}"
                );
            }
        }
    }

    /// The walk's estimate of a pair's density, averaged over its randomness: `wi` moved
    /// by a few ulps reseeds the walk and moves the density by next to nothing.
    fn mean_walk_pdf(m: &Coated, wo: Vec3A, wi: Vec3A, n: u32) -> f32 {
        let nudge = |c: f32, k: u32| f32::from_bits(c.to_bits() + k % 64);
        let sum: f64 = (0..n)
            .map(|k| {
                let wi = Vec3A::new(nudge(wi.x, k), nudge(wi.y, k / 64), nudge(wi.z, k / 4096));
                m.walk_pdf(wo, wi) as f64
            })
            .sum();
        (sum / n as f64) as f32
    }

    #[test]
    fn the_mis_density_over_a_diffuse_base_is_the_walks_mean() {
        // The same for a smooth coat (the walk has no randomness there). For rough ones the
        // proxy leaves out what the walk loses to transmissions it cannot sample: little
        // near the normal, up to 8% (alpha 0.1) and 29% (alpha 0.3) towards grazing. Only
        // the MIS weights' balance rests on it, not the image's mean.
        let wo = Vec3A::new(0.3, 0.1, 0.95).normalize();
        for (alpha, tol) in [(0.0, 1e-5), (0.1, 0.1), (0.3, 0.35)] {
            let m = coated(0.5, alpha);
            for wi in [
                Vec3A::new(-0.3, -0.1, 0.95),
                Vec3A::new(-0.5, 0.2, 0.84),
                Vec3A::new(0.6, -0.6, 0.53),
                Vec3A::new(0.1, 0.97, 0.2),
            ] {
                let wi = wi.normalize();
                let walk = mean_walk_pdf(&m, wo, wi, 20_000);
                let pdf = m.pdf(wo, wi);
                eprintln!("alpha {alpha} wi {wi}: pdf {pdf}, walk {walk}");
                assert!(
                    (pdf - walk).abs() <= tol * walk,
                    "alpha {alpha} wi {wi}: pdf {pdf}, the walk's mean {walk}"
                );
            }
        }
    }

    #[test]
    fn values_are_functions_of_their_arguments() {
        let m = coated(0.6, 0.25);
        let (wo, wi) = (Vec3A::new(0.2, 0.3, 0.93), Vec3A::new(-0.5, 0.1, 0.86));
        assert_eq!(m.eval(wo, wi), m.eval(wo, wi));
        let a = m
            .sample(wo, 0.7, Vec2::new(0.3, 0.9))
            .map(|s| (s.f, s.wi, s.pdf));
        let b = m
            .sample(wo, 0.7, Vec2::new(0.3, 0.9))
            .map(|s| (s.f, s.wi, s.pdf));
        assert_eq!(a, b);
    }
}
