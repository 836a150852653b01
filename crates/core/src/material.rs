//! Materials and their BSDFs, in the local shading frame (z along the shading normal).
//!
//! - `Diffuse`: Lambertian reflection.
//! - `Conductor`: metal. Fresnel from an RGB complex index of refraction (`eta`, `k`) or,
//!   when only a colour is given, Schlick's approximation with that colour as normal-incidence
//!   reflectance. Roughness uses the GGX (Trowbridge–Reitz) distribution with Smith masking,
//!   sampled by visible normals (Heitz 2018); `alpha = roughness^2`, and below 1e-3 the metal
//!   is a perfect mirror.
//! - `Dielectric`: smooth glass with exact Fresnel reflection and refraction.
//! - `ThinDielectric`: a thin pane (pbrt-v4's `thindielectric`): reflection or straight
//!   through.
//! - `Emissive`: black; the light it sends is an area light on the shape.
//!
//! Diffuse and conductor surfaces are two-sided, as in pbrt-v4.

pub use crate::coated::Coated;
use crate::math::{self, safe_sqrt, PI};
use crate::sampling::cosine_hemisphere;
use glam::{Vec2, Vec3A};

#[derive(Clone, Debug, PartialEq)]
pub enum Material {
    Diffuse {
        albedo: Vec3A,
    },
    Conductor {
        /// Normal-incidence reflectance (Schlick), used when `eta_k` is `None`.
        albedo: Vec3A,
        eta_k: Option<(Vec3A, Vec3A)>,
        alpha: f32,
        /// The complex index as spectra, `Scene::spectra[spectra]` (a pbrt-v4 spectrum
        /// file's, kept whole), which the spectral mode uses instead of lifting `eta_k`;
        /// `NO_SPECTRA` for none. RGB renders use `eta_k`.
        spectra: u32,
    },
    Dielectric {
        ior: f32,
        tint: Vec3A,
        /// The index as a spectrum, `Scene::spectra[spectra]` (its `eta`; `k` is zero),
        /// which the spectral mode reads at the hero wavelength (dispersion); `NO_SPECTRA`
        /// for none. RGB renders use `ior`. The same for the other dielectrics.
        spectra: u32,
    },
    /// Glass with a Trowbridge-Reitz rough surface (pbrt-v4's rough `dielectric`); `tint`
    /// colours what it transmits, as for smooth glass.
    RoughDielectric {
        ior: f32,
        tint: Vec3A,
        alpha: f32,
        spectra: u32,
    },
    /// pbrt-v4's `thindielectric`: a thin pane of glass, both faces smooth and parallel.
    /// Light reflects with the pane's total reflectance R + T^2 R / (1 - R^2) (every
    /// inner bounce summed) or passes straight through, undeviated, with the rest; `tint`
    /// colours what passes.
    ThinDielectric {
        ior: f32,
        tint: Vec3A,
        spectra: u32,
    },
    Emissive,
    /// Diffuse with its reflectance from `Scene::textures[texture]` at the hit's (u, v);
    /// the integrator resolves it to `Diffuse` at each hit before shading.
    TexturedDiffuse {
        texture: u32,
    },
    /// pbrt-v4's `coateddiffuse`: a dielectric coat over a diffuse base.
    Coated(Coated),
    /// pbrt-v4's `diffusetransmission`: Lambertian reflection on the side light comes
    /// from and Lambertian transmission to the other.
    DiffuseTransmission {
        reflectance: Vec3A,
        transmittance: Vec3A,
    },
    /// `DiffuseTransmission` with its colours from textures at the hit's (u, v): each of
    /// `textures` (reflectance, transmittance) is `Scene::textures[t]`, or for `NO_TEXTURE`
    /// the constant in `colours`; each times `scale`, clamped to [0, 1], as pbrt-v4 does.
    /// The integrator resolves it before shading.
    TexturedTransmission {
        textures: [u32; 2],
        colours: [Vec3A; 2],
        scale: f32,
    },
    /// pbrt-v4's `mix`: at each hit, `Scene::materials[materials[1]]` with probability
    /// `amount`, else `materials[0]`, chosen by a hash of the hit point and the outgoing
    /// direction (see [`Material::choose`]); the integrator resolves it before shading.
    Mix {
        materials: [u32; 2],
        amount: f32,
        /// `Scene::textures[amount_texture]` as a number gives the amount at each hit
        /// instead, unless `NO_TEXTURE`.
        amount_texture: u32,
    },
    /// A material whose roughness comes from textures read as numbers at each hit:
    /// `Scene::materials[base]` (a conductor, rough glass or coated material) with its
    /// alpha from `roughness` (the coat's, for coated ones) and a coated conductor's metal
    /// alpha from `metal_roughness` (`NO_TEXTURE`: the base's own), each through `map`.
    /// The integrator resolves it before shading.
    Textured {
        base: u32,
        roughness: u32,
        metal_roughness: u32,
        map: RoughnessMap,
    },
    /// pbrt-v4's `hair`: a fiber's scattering (`hair`), for curves; its offset across the
    /// fiber is set at each hit (`Scene::shading_material`), and the integrator shades it
    /// in the curve's frame (x along the curve).
    Hair(crate::hair::Hair),
}

/// No spectra: a conductor whose `eta_k` is all there is, a dielectric of one `ior`.
pub const NO_SPECTRA: u32 = u32::MAX;

/// No texture: a `Mix` amount or a `Textured` roughness that is the material's own.
pub const NO_TEXTURE: u32 = u32::MAX;
/// In `Scene::displacement`: a mix that may choose a bump-mapped material (the chosen
/// one's bump map applies).
pub const MIX_DISPLACED: u32 = u32::MAX - 1;

/// How a roughness texture's value v (clamped to [0, 1]) becomes a Trowbridge-Reitz alpha.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RoughnessMap {
    /// alpha = v^2: v is a roughness, as the native format's `roughness`.
    #[default]
    Square,
    /// alpha = v: pbrt-v4 with `remaproughness` false.
    Identity,
    /// alpha = sqrt(v): pbrt-v4's `remaproughness` (its default).
    Sqrt,
}

impl RoughnessMap {
    #[inline]
    pub fn alpha(self, v: f32) -> f32 {
        let v = if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) };
        match self {
            RoughnessMap::Square => v * v,
            RoughnessMap::Identity => v,
            RoughnessMap::Sqrt => v.sqrt(),
        }
    }
}

pub struct BsdfSample {
    /// BSDF value (not multiplied by the cosine).
    pub f: Vec3A,
    pub wi: Vec3A,
    pub pdf: f32,
    /// A delta lobe: no light sampling, no MIS.
    pub specular: bool,
    /// The density to weigh this direction by in multiple importance sampling: `pdf`, but
    /// for a layered material (whose `f / pdf` is an unbiased weight of a random walk) the
    /// approximation `eval` gives. NaN when that is left to be worked out only if it is
    /// needed (a layered material's, by `Coated::pdf_mis`).
    pub pdf_mis: f32,
}

const SPECULAR_ALPHA: f32 = 1e-3;

impl Material {
    /// True when every lobe is a delta (mirror, smooth glass) or there is none: light
    /// sampling is useless there.
    #[inline]
    pub fn is_specular(&self) -> bool {
        match self {
            Material::Diffuse { .. } => false,
            Material::Conductor { alpha, .. } => *alpha < SPECULAR_ALPHA,
            Material::Dielectric { .. } | Material::ThinDielectric { .. } => true,
            Material::RoughDielectric { alpha, .. } => *alpha < SPECULAR_ALPHA,
            Material::Emissive => true,
            Material::TexturedDiffuse { .. } => false,
            Material::Coated(c) => c.is_specular(),
            Material::DiffuseTransmission { .. } | Material::Hair(_) => false,
            Material::Mix { .. }
            | Material::Textured { .. }
            | Material::TexturedTransmission { .. } => false,
        }
    }

    /// Whether `sample` reads `u_lobe` (a choice between lobes): glass and coats.
    pub fn chooses_lobes(&self) -> bool {
        matches!(
            self,
            Material::Dielectric { .. }
                | Material::ThinDielectric { .. }
                | Material::RoughDielectric { .. }
                | Material::Coated(_)
                | Material::DiffuseTransmission { .. }
                | Material::Hair(_)
        )
    }

    /// Whether the spectral mode reads this material's index at one wavelength only
    /// (a dielectric with an index spectrum: light of each wavelength bends its own way).
    #[inline]
    pub fn disperses(&self) -> bool {
        match self {
            Material::Dielectric { spectra, .. }
            | Material::RoughDielectric { spectra, .. }
            | Material::ThinDielectric { spectra, .. } => *spectra != NO_SPECTRA,
            _ => false,
        }
    }

    /// Whether this surface scatters at all.
    pub fn scatters(&self) -> bool {
        !matches!(self, Material::Emissive)
    }

    /// Colour for the albedo output.
    pub fn albedo(&self) -> Vec3A {
        match self {
            Material::Diffuse { albedo } => *albedo,
            Material::Conductor { albedo, eta_k, .. } => match eta_k {
                Some((eta, k)) => fresnel_complex_rgb(1.0, *eta, *k),
                None => *albedo,
            },
            Material::Dielectric { tint, .. }
            | Material::ThinDielectric { tint, .. }
            | Material::RoughDielectric { tint, .. } => *tint,
            Material::Emissive => Vec3A::ZERO,
            Material::TexturedDiffuse { .. } => Vec3A::splat(0.5),
            Material::Coated(c) => c.reflectance,
            Material::DiffuseTransmission { reflectance, .. } => *reflectance,
            Material::Hair(h) if h.from_reflectance => h.reflectance,
            Material::Hair(_) => Vec3A::splat(0.5),
            Material::Mix { .. }
            | Material::Textured { .. }
            | Material::TexturedTransmission { .. } => Vec3A::splat(0.5),
        }
    }

    /// This material as a spectral path sees it: each colour replaced by its spectrum at
    /// the path's wavelengths, reflectances as reflectances (clamped to [0, 1]) and indices
    /// and tints as unbounded values (see `spectrum`). A material still to be resolved is
    /// returned as it is.
    pub fn at_wavelengths(
        &self,
        w: &crate::spectrum::Wavelengths,
        spectra: &[crate::spectrum::IndexSpectra],
    ) -> Material {
        let mut m = self.clone();
        match &mut m {
            Material::Diffuse { albedo } => *albedo = w.albedo(*albedo),
            Material::Conductor {
                albedo,
                eta_k,
                spectra: index,
                ..
            } => {
                *albedo = w.albedo(*albedo);
                match (eta_k.as_mut(), spectra.get(*index as usize)) {
                    (Some((eta, k)), Some(s)) => (*eta, *k) = (s.eta.at(w), s.k.at(w)),
                    (Some((eta, k)), None) => (*eta, *k) = (w.unbounded(*eta), w.unbounded(*k)),
                    (None, _) => {}
                }
            }
            Material::Dielectric {
                ior,
                tint,
                spectra: index,
            }
            | Material::RoughDielectric {
                ior,
                tint,
                spectra: index,
                ..
            }
            | Material::ThinDielectric {
                ior,
                tint,
                spectra: index,
            } => {
                *tint = w.unbounded(*tint);
                // Dispersion: the index at the hero wavelength (the path then carries only
                // that one, `Wavelengths::terminate_secondary`).
                if let Some(s) = spectra.get(*index as usize) {
                    *ior = s.eta.at(w).x;
                }
            }
            Material::Coated(c) => {
                c.reflectance = w.albedo(c.reflectance);
                if let Some(metal) = &mut c.metal {
                    (metal.eta, metal.k) = (w.unbounded(metal.eta), w.unbounded(metal.k));
                }
            }
            Material::DiffuseTransmission {
                reflectance,
                transmittance,
            } => {
                *reflectance = w.albedo(*reflectance);
                *transmittance = w.albedo(*transmittance);
            }
            Material::Hair(h) => h.at_wavelengths(w),
            Material::Emissive
            | Material::TexturedDiffuse { .. }
            | Material::Mix { .. }
            | Material::Textured { .. }
            | Material::TexturedTransmission { .. } => {}
        }
        m
    }

    /// Whether the integrator must resolve this material at a hit before shading with it
    /// (`Scene::shading_material`): a mix, or a texture to look up.
    #[inline(always)]
    pub fn resolves(&self) -> bool {
        match self {
            Material::TexturedDiffuse { .. }
            | Material::Mix { .. }
            | Material::Textured { .. }
            | Material::TexturedTransmission { .. }
            | Material::Hair(_) => true,
            Material::Coated(c) => c.texture.is_some(),
            _ => false,
        }
    }

    /// The material with its Trowbridge-Reitz alpha set to `alpha` (a coated material's
    /// coat) and a coated conductor's metal alpha to `metal` when given. Materials
    /// without a roughness are unchanged.
    pub fn set_alphas(&mut self, alpha: Option<f32>, metal: Option<f32>) {
        match self {
            Material::Conductor { alpha: a, .. } | Material::RoughDielectric { alpha: a, .. } => {
                if let Some(v) = alpha {
                    *a = v;
                }
            }
            Material::Coated(c) => {
                if let Some(v) = alpha {
                    c.alpha = v;
                }
                if let (Some(v), Some(m)) = (metal, c.metal.as_mut()) {
                    m.alpha = v;
                }
            }
            _ => {}
        }
    }

    /// The material a `Mix` stands for at a hit point `p` seen from direction `wo` (world
    /// space, both): pbrt-v4's rule, `materials[0]` when a hash of `p`, `wo` and the two
    /// indices, uniform in [0, 1), exceeds `amount`. `None` for any other material.
    #[inline]
    pub fn choose(&self, p: Vec3A, wo: Vec3A) -> Option<u32> {
        let Material::Mix {
            materials, amount, ..
        } = self
        else {
            return None;
        };
        Some(Self::mix_choice(*materials, *amount, p, wo))
    }

    /// `choose`'s rule for a mix of `materials` with `amount`.
    #[inline]
    pub fn mix_choice(materials: [u32; 2], amount: f32, p: Vec3A, wo: Vec3A) -> u32 {
        if amount <= 0.0 {
            return materials[0];
        }
        if amount >= 1.0 {
            return materials[1];
        }
        let bits = |v: Vec3A| {
            (u64::from(v.x.to_bits()) << 32 | u64::from(v.y.to_bits()))
                ^ u64::from(v.z.to_bits()).rotate_left(16)
        };
        let h = crate::sampling::hash_words(&[
            bits(p),
            bits(wo),
            u64::from(materials[0]) << 32 | u64::from(materials[1]),
        ]);
        let u = (h >> 40) as f32 * (1.0 / (1u64 << 24) as f32);
        if amount < u {
            materials[0]
        } else {
            materials[1]
        }
    }

    /// BSDF value and sampling pdf for a pair of directions (zero for delta lobes).
    #[inline]
    pub fn eval(&self, wo: Vec3A, wi: Vec3A) -> (Vec3A, f32) {
        match self {
            Material::Diffuse { albedo } => {
                if wo.z * wi.z <= 0.0 {
                    return (Vec3A::ZERO, 0.0);
                }
                (*albedo * math::INV_PI, wi.z.abs() * math::INV_PI)
            }
            Material::Conductor {
                albedo,
                eta_k,
                alpha,
                ..
            } => {
                if *alpha < SPECULAR_ALPHA || wo.z * wi.z <= 0.0 {
                    return (Vec3A::ZERO, 0.0);
                }
                // Work on the side of wo (two-sided).
                let s = wo.z.signum();
                let wo = Vec3A::new(wo.x, wo.y, wo.z * s);
                let wi = Vec3A::new(wi.x, wi.y, wi.z * s);
                let wm = wo + wi;
                if wm.length_squared() == 0.0 {
                    return (Vec3A::ZERO, 0.0);
                }
                let wm = wm.normalize();
                let d = ggx_d(wm, *alpha);
                let g = 1.0 / (1.0 + ggx_lambda(wo, *alpha) + ggx_lambda(wi, *alpha));
                let f = conductor_fresnel(wo.dot(wm).abs(), *albedo, *eta_k);
                let val = f * (d * g / (4.0 * wo.z * wi.z));
                let pdf = ggx_g1(wo, *alpha) * d / (4.0 * wo.z);
                (val, pdf)
            }
            Material::Coated(c) => c.eval(wo, wi),
            Material::Hair(h) => h.eval(wo, wi),
            Material::RoughDielectric {
                ior, tint, alpha, ..
            } => {
                let (f, pdf) = crate::dielectric::rough_glass_eval(*ior, *alpha, wo, wi);
                let tint = if wo.z * wi.z < 0.0 { *tint } else { Vec3A::ONE };
                (tint * f, pdf)
            }
            Material::DiffuseTransmission {
                reflectance,
                transmittance,
            } => {
                let (pr, pt) = lobe_weights(*reflectance, *transmittance);
                let (c, p) = if wo.z * wi.z > 0.0 {
                    (*reflectance, pr)
                } else {
                    (*transmittance, pt)
                };
                (c * math::INV_PI, p * wi.z.abs() * math::INV_PI)
            }
            Material::Dielectric { .. }
            | Material::ThinDielectric { .. }
            | Material::Emissive
            | Material::TexturedDiffuse { .. }
            | Material::Mix { .. }
            | Material::Textured { .. }
            | Material::TexturedTransmission { .. } => (Vec3A::ZERO, 0.0),
        }
    }

    /// Samples an incident direction. `u_lobe` chooses between reflection and refraction.
    /// Always inlined: left to the compiler, the path tracer's one call site was kept out
    /// of line once media were added beside it (spheres-dof 1533 instructions a sample
    /// against 1524 inlined, by callgrind).
    #[inline(always)]
    pub fn sample(&self, wo: Vec3A, u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        match self {
            Material::Diffuse { albedo } => {
                let mut wi = cosine_hemisphere(u);
                if wo.z < 0.0 {
                    wi.z = -wi.z;
                }
                let pdf = wi.z.abs() * math::INV_PI;
                if pdf == 0.0 {
                    return None;
                }
                Some(BsdfSample {
                    f: *albedo * math::INV_PI,
                    wi,
                    pdf,
                    specular: false,
                    pdf_mis: pdf,
                })
            }
            Material::Conductor {
                albedo,
                eta_k,
                alpha,
                ..
            } => {
                if wo.z == 0.0 {
                    return None;
                }
                if *alpha < SPECULAR_ALPHA {
                    let wi = Vec3A::new(-wo.x, -wo.y, wo.z);
                    let f = conductor_fresnel(wo.z.abs(), *albedo, *eta_k) / wi.z.abs();
                    return Some(BsdfSample {
                        f,
                        wi,
                        pdf: 1.0,
                        specular: true,
                        pdf_mis: 1.0,
                    });
                }
                let s = wo.z.signum();
                let wo_up = Vec3A::new(wo.x, wo.y, wo.z * s);
                let wm = ggx_sample_visible(wo_up, *alpha, u);
                let wi_up = reflect(wo_up, wm);
                if wi_up.z <= 0.0 {
                    return None;
                }
                let wi = Vec3A::new(wi_up.x, wi_up.y, wi_up.z * s);
                let (f, pdf) = self.eval(wo, wi);
                if pdf == 0.0 {
                    return None;
                }
                Some(BsdfSample {
                    f,
                    wi,
                    pdf,
                    specular: false,
                    pdf_mis: pdf,
                })
            }
            Material::Dielectric { ior, tint, .. } => {
                let cos_o = wo.z;
                // eta is the relative index of the side the light refracts into.
                let eta = if cos_o > 0.0 { *ior } else { 1.0 / *ior };
                let r = fresnel_dielectric(cos_o, *ior);
                let t = 1.0 - r;
                if u_lobe < r {
                    let wi = Vec3A::new(-wo.x, -wo.y, wo.z);
                    Some(BsdfSample {
                        f: Vec3A::splat(r / wi.z.abs()),
                        wi,
                        pdf: r,
                        specular: true,
                        pdf_mis: r,
                    })
                } else {
                    let n = Vec3A::new(0.0, 0.0, cos_o.signum());
                    let wi = refract(wo, n, eta)?;
                    // Radiance is scaled by 1/eta^2 crossing the interface (non-symmetric
                    // transport of radiance).
                    let ft = *tint * (t / (eta * eta)) / wi.z.abs();
                    Some(BsdfSample {
                        f: ft,
                        wi,
                        pdf: t,
                        specular: true,
                        pdf_mis: t,
                    })
                }
            }
            Material::ThinDielectric { ior, tint, .. } => {
                Some(sample_thin(wo, *ior, *tint, u_lobe))
            }
            Material::Coated(c) => c.sample(wo, u_lobe, u),
            Material::Hair(h) => h.sample(wo, u_lobe, u),
            Material::RoughDielectric {
                ior, tint, alpha, ..
            } => {
                let (f, wi, pdf, transmitted) =
                    crate::dielectric::rough_glass_sample(*ior, *alpha, wo, u_lobe, u)?;
                let tint = if transmitted { *tint } else { Vec3A::ONE };
                Some(BsdfSample {
                    f: tint * f,
                    wi,
                    pdf,
                    specular: false,
                    pdf_mis: pdf,
                })
            }
            Material::DiffuseTransmission {
                reflectance,
                transmittance,
            } => {
                let (pr, pt) = lobe_weights(*reflectance, *transmittance);
                if pr + pt == 0.0 || wo.z == 0.0 {
                    return None;
                }
                let mut wi = cosine_hemisphere(u);
                // Reflect to wo's side, or transmit to the other.
                let (c, p) = if u_lobe < pr {
                    (*reflectance, pr)
                } else {
                    (*transmittance, pt)
                };
                if (u_lobe < pr) != (wo.z > 0.0) {
                    wi.z = -wi.z;
                }
                let pdf = p * wi.z.abs() * math::INV_PI;
                if pdf == 0.0 {
                    return None;
                }
                Some(BsdfSample {
                    f: c * math::INV_PI,
                    wi,
                    pdf,
                    specular: false,
                    pdf_mis: pdf,
                })
            }
            Material::Emissive
            | Material::TexturedDiffuse { .. }
            | Material::Mix { .. }
            | Material::Textured { .. }
            | Material::TexturedTransmission { .. } => None,
        }
    }
}

/// `diffusetransmission`'s lobe probabilities, pbrt-v4's: in proportion to the largest
/// component of each colour, summing to 1 (both 0 for a black surface).
#[inline]
fn lobe_weights(r: Vec3A, t: Vec3A) -> (f32, f32) {
    let (pr, pt) = (r.max_element(), t.max_element());
    if pr + pt <= 0.0 {
        return (0.0, 0.0);
    }
    (pr / (pr + pt), pt / (pr + pt))
}

#[inline]
pub(crate) fn reflect(wo: Vec3A, n: Vec3A) -> Vec3A {
    -wo + n * (2.0 * wo.dot(n))
}

/// Refracts `wi` about `n` (same side as `wi`) into a medium `eta` times denser.
#[inline]
fn refract(wi: Vec3A, n: Vec3A, eta: f32) -> Option<Vec3A> {
    let cos_i = n.dot(wi);
    let sin2_i = (1.0 - cos_i * cos_i).max(0.0);
    let sin2_t = sin2_i / (eta * eta);
    if sin2_t >= 1.0 {
        return None;
    }
    let cos_t = safe_sqrt(1.0 - sin2_t);
    Some((-wi / eta + n * (cos_i / eta - cos_t)).normalize())
}

/// pbrt-v4's thin dielectric: reflection with the pane's total reflectance (its inner
/// bounces summed) or straight through with the rest, chosen by `u_lobe`.
#[inline]
fn sample_thin(wo: Vec3A, ior: f32, tint: Vec3A, u_lobe: f32) -> BsdfSample {
    let mut r = fresnel_dielectric(wo.z.abs(), ior);
    if r < 1.0 {
        r += (1.0 - r) * (1.0 - r) * r / (1.0 - r * r);
    }
    let t = 1.0 - r;
    let (wi, f, pdf) = if u_lobe < r {
        (Vec3A::new(-wo.x, -wo.y, wo.z), Vec3A::splat(r), r)
    } else {
        (-wo, tint * t, t)
    };
    BsdfSample {
        f: f / wi.z.abs(),
        wi,
        pdf,
        specular: true,
        pdf_mis: pdf,
    }
}

/// Unpolarised Fresnel reflectance of a dielectric interface; `cos_i` signed (negative from
/// inside), `eta` the index of the inside relative to the outside.
#[inline]
pub fn fresnel_dielectric(cos_i: f32, eta: f32) -> f32 {
    let mut cos_i = cos_i.clamp(-1.0, 1.0);
    let mut eta = eta;
    if cos_i < 0.0 {
        eta = 1.0 / eta;
        cos_i = -cos_i;
    }
    let sin2_i = 1.0 - cos_i * cos_i;
    let sin2_t = sin2_i / (eta * eta);
    if sin2_t >= 1.0 {
        return 1.0;
    }
    let cos_t = safe_sqrt(1.0 - sin2_t);
    let r_parl = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    let r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    (r_parl * r_parl + r_perp * r_perp) * 0.5
}

/// Fresnel reflectance of a conductor with complex index `eta + i k` (pbrt-v4 `FrComplex`).
#[inline]
fn fresnel_complex(cos_i: f32, eta: f32, k: f32) -> f32 {
    let cos_i = cos_i.clamp(0.0, 1.0);
    // Complex arithmetic in (re, im) pairs.
    let sin2_i = 1.0 - cos_i * cos_i;
    // eta^2 = (eta + ik)^2
    let (e2r, e2i) = (eta * eta - k * k, 2.0 * eta * k);
    // sin2_t = sin2_i / eta^2
    let den = e2r * e2r + e2i * e2i;
    let (s2r, s2i) = (sin2_i * e2r / den, -sin2_i * e2i / den);
    // cos_t = sqrt(1 - sin2_t)
    let (ar, ai) = (1.0 - s2r, -s2i);
    let (ctr, cti) = complex_sqrt(ar, ai);
    // r_parl = (eta cos_i - cos_t) / (eta cos_i + cos_t)
    let (nr, ni) = (eta * cos_i - ctr, k * cos_i - cti);
    let (dr, di) = (eta * cos_i + ctr, k * cos_i + cti);
    let r_parl = (nr * nr + ni * ni) / (dr * dr + di * di);
    // r_perp = (cos_i - eta cos_t) / (cos_i + eta cos_t)
    let (ecr, eci) = (eta * ctr - k * cti, eta * cti + k * ctr);
    let (nr, ni) = (cos_i - ecr, -eci);
    let (dr, di) = (cos_i + ecr, eci);
    let r_perp = (nr * nr + ni * ni) / (dr * dr + di * di);
    ((r_parl + r_perp) * 0.5).clamp(0.0, 1.0)
}

#[inline]
fn complex_sqrt(re: f32, im: f32) -> (f32, f32) {
    let n = (re * re + im * im).sqrt();
    if n == 0.0 {
        return (0.0, 0.0);
    }
    let t1 = safe_sqrt(0.5 * (n + re.abs()));
    let t2 = 0.5 * im / t1;
    if re >= 0.0 {
        (t1, t2)
    } else {
        (t2.abs(), t1.copysign(im))
    }
}

pub fn fresnel_complex_rgb(cos_i: f32, eta: Vec3A, k: Vec3A) -> Vec3A {
    Vec3A::new(
        fresnel_complex(cos_i, eta.x, k.x),
        fresnel_complex(cos_i, eta.y, k.y),
        fresnel_complex(cos_i, eta.z, k.z),
    )
}

#[inline]
fn conductor_fresnel(cos_i: f32, f0: Vec3A, eta_k: Option<(Vec3A, Vec3A)>) -> Vec3A {
    match eta_k {
        Some((eta, k)) => fresnel_complex_rgb(cos_i, eta, k),
        None => {
            let m = (1.0 - cos_i.clamp(0.0, 1.0)).max(0.0);
            let m5 = m * m * m * m * m;
            f0 + (Vec3A::ONE - f0) * m5
        }
    }
}

#[inline]
pub(crate) fn ggx_d(wm: Vec3A, alpha: f32) -> f32 {
    let a2 = alpha * alpha;
    let c2 = wm.z * wm.z;
    let t = c2 * (a2 - 1.0) + 1.0;
    a2 / (PI * t * t)
}

#[inline]
pub(crate) fn ggx_lambda(w: Vec3A, alpha: f32) -> f32 {
    let c2 = w.z * w.z;
    if c2 == 0.0 {
        return f32::INFINITY;
    }
    let t2 = (1.0 - c2).max(0.0) / c2;
    ((1.0 + alpha * alpha * t2).sqrt() - 1.0) * 0.5
}

#[inline]
fn ggx_g1(w: Vec3A, alpha: f32) -> f32 {
    1.0 / (1.0 + ggx_lambda(w, alpha))
}

/// Heitz 2018, "Sampling the GGX Distribution of Visible Normals".
#[inline]
fn ggx_sample_visible(wo: Vec3A, alpha: f32, u: Vec2) -> Vec3A {
    let vh = Vec3A::new(alpha * wo.x, alpha * wo.y, wo.z).normalize();
    let lensq = vh.x * vh.x + vh.y * vh.y;
    let t1 = if lensq > 0.0 {
        Vec3A::new(-vh.y, vh.x, 0.0) / lensq.sqrt()
    } else {
        Vec3A::X
    };
    let t2 = vh.cross(t1);
    let r = u.x.sqrt();
    let (s, c) = math::sin_cos(2.0 * PI * u.y);
    let p1 = r * c;
    let mut p2 = r * s;
    let sh = 0.5 * (1.0 + vh.z);
    p2 = (1.0 - sh) * safe_sqrt(1.0 - p1 * p1) + sh * p2;
    let nh = t1 * p1 + t2 * p2 + vh * safe_sqrt(1.0 - p1 * p1 - p2 * p2);
    Vec3A::new(alpha * nh.x, alpha * nh.y, nh.z.max(1e-6)).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{PixelSampler, SamplerKind};

    /// Estimates the directional albedo by sampling; compares with numerical integration of
    /// eval over the hemisphere, which checks that sample() and eval() agree.
    fn check_sample_matches_eval(m: &Material, wo: Vec3A) {
        let n = 200_000u64;
        let mut est = Vec3A::ZERO;
        for i in 0..n {
            let mut s = PixelSampler::new(SamplerKind::Independent, 9, 1, 0, 0, i);
            let ul = s.get_1d();
            if let Some(bs) = m.sample(wo, ul, s.get_2d()) {
                est += bs.f * bs.wi.z.abs() / bs.pdf;
                // pdf from eval agrees with the sampled one.
                let (f, pdf) = m.eval(wo, bs.wi);
                assert!(
                    (pdf - bs.pdf).abs() <= 1e-3 * bs.pdf.max(1.0),
                    "{pdf} {}",
                    bs.pdf
                );
                assert!((f - bs.f).abs().max_element() <= 1e-3 * bs.f.max_element().max(1.0));
            }
        }
        est /= n as f32;
        // Brute-force integral of f cos over the hemisphere with uniform sampling.
        let mut brute = Vec3A::ZERO;
        let m2 = 400_000u64;
        for i in 0..m2 {
            let u = PixelSampler::new(SamplerKind::Independent, 10, 1, 0, 0, i).get_2d();
            let z = u.x;
            let r = safe_sqrt(1.0 - z * z);
            let (sn, c) = math::sin_cos(2.0 * PI * u.y);
            let wi = Vec3A::new(r * c, r * sn, z);
            brute += m.eval(wo, wi).0 * z * (2.0 * PI);
        }
        brute /= m2 as f32;
        assert!(
            (est - brute).abs().max_element() < 0.02,
            "sampled {est} vs integrated {brute}"
        );
    }

    #[test]
    fn diffuse_sampling_matches_eval() {
        check_sample_matches_eval(
            &Material::Diffuse {
                albedo: Vec3A::new(0.8, 0.5, 0.2),
            },
            Vec3A::new(0.3, 0.1, 0.9).normalize(),
        );
    }

    #[test]
    fn rough_conductor_sampling_matches_eval() {
        check_sample_matches_eval(
            &Material::Conductor {
                albedo: Vec3A::new(0.9, 0.6, 0.3),
                eta_k: None,
                alpha: 0.3,
                spectra: NO_SPECTRA,
            },
            Vec3A::new(0.5, 0.0, 0.7).normalize(),
        );
    }

    /// Sampled against integrated over the whole sphere (rough glass transmits), split into
    /// the reflected and the transmitted parts.
    fn sphere_albedos(m: &Material, wo: Vec3A, n: u64, check: bool) -> [(f32, f32); 2] {
        let mut out = [(0.0, 0.0); 2];
        for i in 0..n {
            let mut s = PixelSampler::new(SamplerKind::Independent, 31, 1, 0, 0, i);
            let ul = s.get_1d();
            if let Some(bs) = m.sample(wo, ul, s.get_2d()) {
                let side = (bs.wi.z * wo.z < 0.0) as usize;
                out[side].0 += (bs.f * bs.wi.z.abs() / bs.pdf).x;
                if !check {
                    continue;
                }
                // The half vector is found again from the two directions: f32 rounding
                // moves the density a little; in a lobe as peaked as alpha 0.01's, by 0.5%.
                let (f, pdf) = m.eval(wo, bs.wi);
                assert!(
                    (pdf - bs.pdf).abs() <= 5e-3 * bs.pdf.max(1.0),
                    "{pdf} {}",
                    bs.pdf
                );
                assert!((f - bs.f).abs().max_element() <= 5e-3 * bs.f.max_element().max(1.0));
            }
            let wi = crate::sampling::uniform_sphere(s.get_2d());
            let side = (wi.z * wo.z < 0.0) as usize;
            out[side].1 += m.eval(wo, wi).0.x * wi.z.abs() * 4.0 * PI;
        }
        out.map(|(a, b)| (a / n as f32, b / n as f32))
    }

    #[test]
    fn diffuse_transmission_reflects_r_and_transmits_t_from_either_side() {
        // The analytic albedos are R and T themselves (a Lambertian lobe integrates to its
        // colour); the lobe choice follows the larger components, pbrt-v4's rule.
        for (r, t) in [(0.6, 0.3), (0.1, 0.9), (0.0, 0.5)] {
            let m = Material::DiffuseTransmission {
                reflectance: Vec3A::new(r, 0.2, 0.1),
                transmittance: Vec3A::new(t, 0.2, 0.1),
            };
            assert!(!m.is_specular() && m.chooses_lobes());
            for wo in [
                Vec3A::new(0.3, 0.2, 0.9).normalize(),
                Vec3A::new(-0.5, 0.1, -0.6).normalize(),
            ] {
                let [(rs, ri), (ts, ti)] = sphere_albedos(&m, wo, 200_000, true);
                for (what, sampled, integrated, want) in [("R", rs, ri, r), ("T", ts, ti, t)] {
                    assert!(
                        (sampled - want).abs() < 0.005,
                        "{what} sampled {sampled} vs {want} (wo {wo})"
                    );
                    assert!(
                        (integrated - want).abs() < 0.01,
                        "{what} integrated {integrated} vs {want} (wo {wo})"
                    );
                }
                // Reciprocal: f(wo, wi) = f(wi, wo).
                let wi = Vec3A::new(0.1, -0.4, -0.8).normalize();
                assert_eq!(m.eval(wo, wi).0, m.eval(wi, wo).0);
            }
        }
    }

    #[test]
    fn a_mix_chooses_its_second_material_with_probability_amount() {
        for amount in [0.0f32, 0.25, 0.7, 1.0] {
            let m = Material::Mix {
                materials: [3, 8],
                amount,
                amount_texture: NO_TEXTURE,
            };
            let n = 100_000;
            let mut second = 0;
            for i in 0..n {
                let mut s = PixelSampler::new(SamplerKind::Independent, 5, 1, 0, 0, i);
                let p = Vec3A::new(s.get_1d(), s.get_1d(), s.get_1d()) * 10.0;
                let wo = crate::sampling::uniform_sphere(s.get_2d());
                let c = m.choose(p, wo).unwrap();
                assert!(c == 3 || c == 8);
                // Deterministic: the same point and direction choose the same.
                assert_eq!(m.choose(p, wo), Some(c));
                second += (c == 8) as u32;
            }
            let f = second as f32 / n as f32;
            assert!(
                (f - amount).abs() < 0.006,
                "amount {amount}: chose the second {f}"
            );
        }
        let d = Material::Diffuse { albedo: Vec3A::ONE };
        assert_eq!(d.choose(Vec3A::ZERO, Vec3A::Z), None);
    }

    #[test]
    fn rough_glass_samples_as_it_evaluates_and_reflects_by_fresnel() {
        // (Uniform sphere points integrate a sharper lobe too noisily.)
        for alpha in [0.3, 0.6] {
            let m = Material::RoughDielectric {
                ior: 1.5,
                tint: Vec3A::ONE,
                alpha,
                spectra: NO_SPECTRA,
            };
            for wo in [
                Vec3A::new(0.3, 0.0, 0.954).normalize(),
                Vec3A::new(0.4, 0.1, -0.9).normalize(),
            ] {
                let [(rs, ri), (ts, ti)] = sphere_albedos(&m, wo, 400_000, true);
                assert!(
                    (rs - ri).abs() < 0.01 + 0.05 * rs,
                    "alpha {alpha} wo {wo}: R {rs} vs {ri}"
                );
                assert!(
                    (ts - ti).abs() < 0.02 + 0.05 * ts,
                    "alpha {alpha} wo {wo}: T {ts} vs {ti}"
                );
            }
        }
        // Nearly smooth: the reflected part is Fresnel's, the transmitted radiance scaled by
        // 1/eta^2 (less what masking loses).
        let m = Material::RoughDielectric {
            ior: 1.5,
            tint: Vec3A::ONE,
            alpha: 0.01,
            spectra: NO_SPECTRA,
        };
        let wo = Vec3A::new(0.6, 0.0, 0.8);
        let [(r, _), (t, _)] = sphere_albedos(&m, wo, 100_000, false);
        let f = fresnel_dielectric(0.8, 1.5);
        assert!((r - f).abs() < 0.005, "{r} vs Fresnel {f}");
        assert!(
            (t - (1.0 - f) / 2.25).abs() < 0.01,
            "{t} vs {}",
            (1.0 - f) / 2.25
        );
    }

    #[test]
    fn glass_conserves_energy() {
        let m = Material::Dielectric {
            ior: 1.5,
            tint: Vec3A::ONE,
            spectra: NO_SPECTRA,
        };
        let r = fresnel_dielectric(1.0, 1.5);
        assert!((r - 0.04).abs() < 1e-4);
        // Total internal reflection beyond the critical angle from inside.
        assert_eq!(fresnel_dielectric(-0.2, 1.5), 1.0);
        let wo = Vec3A::new(0.0, 0.6, 0.8);
        let refl = m.sample(wo, 0.0, Vec2::ZERO).unwrap();
        assert!((refl.wi - Vec3A::new(0.0, -0.6, 0.8)).length() < 1e-6);
        let refr = m.sample(wo, 0.99, Vec2::ZERO).unwrap();
        assert!(refr.wi.z < 0.0);
        // Snell: sin_t = sin_i / 1.5
        let sin_t = (refr.wi.x * refr.wi.x + refr.wi.y * refr.wi.y).sqrt();
        assert!((sin_t - 0.6 / 1.5).abs() < 1e-5);
    }

    #[test]
    fn complex_fresnel_of_gold_is_yellow() {
        // pbrt's Au at roughly 650/550/450 nm.
        let f = fresnel_complex_rgb(
            1.0,
            Vec3A::new(0.143, 0.374, 1.442),
            Vec3A::new(3.983, 2.385, 1.603),
        );
        assert!(f.x > 0.9 && f.x > f.y && f.y > f.z, "{f}");
    }
}
