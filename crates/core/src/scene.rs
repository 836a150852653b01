//! A scene ready to render: what the renderer traces and the settings it renders with.
//! Reading scenes from files (the native TOML format, meshes, pbrt-v4) is the
//! `rackfocus-scene` crate's business; this is what it produces.

use crate::camera::Camera;
use crate::film::Aovs;
use crate::filter::Filter;
use crate::geometry::Geometry;
use crate::light::{Environment, Lights};
use crate::material::Material;
use crate::sampling::SamplerKind;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// How the PNG preview maps radiance to 8 bits (the EXR is never changed).
#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Tonemap {
    /// Exposure, then clamp to [0, 1], then the sRGB curve.
    #[default]
    Clamp,
    /// Exposure, then the ACES filmic curve (Narkowicz's fit), then sRGB.
    Filmic,
}

/// Render settings resolved from the file and the command line.
#[derive(Clone, Debug)]
pub struct Settings {
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    /// Frames of the animation (1 without one), after `--frames`, and their rate.
    pub frames: u32,
    pub fps: f64,
    /// Every frame samples with frame 1's pattern (`[animation] noise = "fixed"`).
    pub fixed_noise: bool,
    pub seed: u64,
    pub sampler: SamplerKind,
    pub filter: Filter,
    pub max_depth: u32,
    /// Russian roulette starts after this many scattering events.
    pub rr_depth: u32,
    pub aovs: Aovs,
    pub exposure: f32,
    pub tonemap: Tonemap,
    /// What the film's sensor does to each sample before the film (ISO, exposure time,
    /// the clamp); the default changes nothing.
    pub sensor: crate::sensor::Sensor,
    /// Render only this rectangle (x0, y0, width, height) of the frame.
    pub crop: Option<(u32, u32, u32, u32)>,
    /// Pixels stop sampling once their error is below a threshold (`spp` is the maximum).
    pub adaptive: Option<crate::adaptive::Adaptive>,
}

/// A scene ready to render.
#[derive(Clone, Debug)]
pub struct Scene {
    pub camera: Camera,
    pub settings: Settings,
    pub geometry: Geometry,
    pub materials: Vec<Material>,
    pub lights: Lights,
    pub environment: Option<Environment>,
    /// Index of the environment in `lights` when next-event estimation samples it.
    pub env_light_index: Option<usize>,
    /// The eye in world coordinates (render space is relative to it).
    pub eye_world: DVec3,
    /// One camera per frame of an animation (frame K at index K - 1); empty without one.
    pub frame_cameras: Vec<Camera>,
    /// SHA-256 of the scene file and every file it references.
    pub hash: [u8; 32],
    /// Output file named by the scene, relative paths resolved against the scene's folder.
    pub output: Option<PathBuf>,
    /// Textures that materials (`TexturedDiffuse`, `TexturedTransmission`, `Coated`, `Mix`,
    /// `Textured`) refer to.
    pub textures: Vec<std::sync::Arc<crate::texture::Texture>>,
    /// Per material, the texture that bump-maps it (pbrt-v4's `displacement`), `NO_TEXTURE`,
    /// or for a mix that may choose a bump-mapped material `MIX_DISPLACED`; empty when no
    /// material has one.
    pub displacement: Vec<u32>,
    /// Conductors' complex indices as spectra (`Material::Conductor::spectra`), which the
    /// spectral mode reads.
    pub spectra: Vec<crate::spectrum::IndexSpectra>,
    /// Participating media (empty for most scenes: the path tracer then never looks for
    /// them), and the medium the camera is in (`medium::NO_MEDIUM`: vacuum).
    pub media: Vec<crate::medium::Medium>,
    pub camera_medium: u32,
    /// The motion times the shutter is open over, `[open, close]`, where anything moves (a
    /// moving camera or instance: `motion`); `None` where nothing does, and then no sample
    /// draws a time.
    pub shutter: Option<[f32; 2]>,
}

impl Settings {
    /// Whether paths carry light at sampled wavelengths instead of as RGB (see `spectrum`):
    /// exactly when the film sums XYZ.
    #[inline]
    pub fn spectral(&self) -> bool {
        self.aovs.xyz
    }

    /// The frame number that enters the sample addresses of frame `frame`.
    pub fn sample_frame(&self, frame: u32) -> u32 {
        if self.fixed_noise {
            1
        } else {
            frame
        }
    }
}

impl Scene {
    /// The camera of frame `frame` (from 1). Frames past the animation's end hold its last
    /// camera; a scene without an animation has one camera for every frame.
    pub fn camera_for(&self, frame: u32) -> &Camera {
        match self.frame_cameras.len() {
            0 => &self.camera,
            n => &self.frame_cameras[(frame.max(1) as usize).min(n) - 1],
        }
    }

    /// Whether any material is layered (`coateddiffuse`, `coatedconductor`): the render
    /// loop then traces their shadow rays before their walks (`render::layered_region`).
    pub fn has_layered(&self) -> bool {
        self.materials
            .iter()
            .any(|m| matches!(m, Material::Coated(_)))
    }

    /// The material that shades a hit on a surface of material `index` at `p` seen from
    /// `wo`, with surface coordinates `uv()`: mixes resolved to one of theirs and textures
    /// looked up, into `slot` when the material is made for this hit.
    #[inline(always)]
    pub fn shading_material<'a>(
        &'a self,
        index: u32,
        (p, wo): (glam::Vec3A, glam::Vec3A),
        uv: &dyn Fn() -> glam::Vec2,
        slot: &'a mut Material,
    ) -> &'a Material {
        let m = &self.materials[index as usize];
        if !m.resolves() {
            return m;
        }
        self.resolve(index, (p, wo), uv, slot)
    }

    /// The material a hit on material `index` at `p` seen from `wo` is shaded by when
    /// mixes are followed (`index` itself when it is not a mix): the scene builder refuses
    /// cycles, so this ends within `materials.len()` steps. `number(t)` is texture `t` at
    /// the hit, as a number.
    #[inline(never)]
    fn mix_target(
        &self,
        mut index: u32,
        (p, wo): (glam::Vec3A, glam::Vec3A),
        number: &dyn Fn(u32) -> f32,
    ) -> u32 {
        for _ in 0..self.materials.len() {
            let Material::Mix {
                materials,
                amount,
                amount_texture,
            } = &self.materials[index as usize]
            else {
                break;
            };
            let a = match *amount_texture {
                crate::material::NO_TEXTURE => *amount,
                t => number(t).clamp(0.0, 1.0),
            };
            index = Material::mix_choice(*materials, a, p, wo);
        }
        index
    }

    /// `shading_material`'s work for the materials that need it. Mixes are followed to a
    /// material that is not one (`mix_target`); a textured material's base is a plain one.
    #[inline(never)]
    fn resolve<'a>(
        &'a self,
        index: u32,
        (p, wo): (glam::Vec3A, glam::Vec3A),
        uv: &dyn Fn() -> glam::Vec2,
        slot: &'a mut Material,
    ) -> &'a Material {
        let uv_once = std::cell::OnceCell::new();
        let uv = || *uv_once.get_or_init(uv);
        let number = |t: u32| self.textures[t as usize].eval_float(uv());
        let m = &self.materials[self.mix_target(index, (p, wo), &number) as usize];
        let (base, alphas) = match m {
            Material::Textured {
                base,
                roughness,
                metal_roughness,
                map,
            } => {
                let alpha =
                    |t: u32| (t != crate::material::NO_TEXTURE).then(|| map.alpha(number(t)));
                (
                    &self.materials[*base as usize],
                    Some((alpha(*roughness), alpha(*metal_roughness))),
                )
            }
            _ => (m, None),
        };
        let made = match base {
            Material::TexturedDiffuse { texture } => Material::Diffuse {
                albedo: self.textures[*texture as usize].eval(uv()),
            },
            Material::TexturedTransmission {
                textures,
                colours,
                scale,
            } => {
                let colour = |k: usize| {
                    let c = match textures[k] {
                        crate::material::NO_TEXTURE => colours[k],
                        t => self.textures[t as usize].eval(uv()),
                    };
                    (c * *scale).clamp(glam::Vec3A::ZERO, glam::Vec3A::ONE)
                };
                Material::DiffuseTransmission {
                    reflectance: colour(0),
                    transmittance: colour(1),
                }
            }
            Material::Coated(c) if c.texture.is_some() => {
                let t = c.texture.unwrap_or_default() as usize;
                Material::Coated(crate::coated::Coated {
                    reflectance: self.textures[t].eval(uv()),
                    texture: None,
                    ..*c
                })
            }
            // pbrt-v4's offset across the fiber: -1 + 2 v.
            Material::Hair(h) => {
                let mut h = h.clone();
                h.h = (2.0 * uv().y - 1.0).clamp(-1.0, 1.0);
                Material::Hair(h)
            }
            _ if alphas.is_some() => base.clone(),
            _ => return base,
        };
        *slot = made;
        if let Some((alpha, metal)) = alphas {
            slot.set_alphas(alpha, metal);
        }
        slot
    }

    /// Bump-maps the shading normal of a hit `sp` on a material with a displacement
    /// texture (see `Texture::bump`); other hits are left as they are.
    #[inline]
    pub fn bump(
        &self,
        ray: &crate::geometry::Ray,
        hit: &crate::geometry::Hit,
        sp: &mut crate::geometry::SurfacePoint,
    ) {
        let Some(&t) = self.displacement.get(sp.info.material as usize) else {
            return;
        };
        if t != crate::material::NO_TEXTURE {
            self.bump_with(t, ray, hit, sp);
        }
    }

    #[cold]
    #[inline(never)]
    fn bump_with(
        &self,
        t: u32,
        ray: &crate::geometry::Ray,
        hit: &crate::geometry::Hit,
        sp: &mut crate::geometry::SurfacePoint,
    ) {
        let uv = self.geometry.uv(ray, hit);
        let mut t = t;
        if t == crate::material::MIX_DISPLACED {
            // The bump map of the material the mix chooses here, as shading will choose.
            let number = |k: u32| self.textures[k as usize].eval_float(uv);
            let m = self.mix_target(sp.info.material, (sp.p, -ray.d), &number);
            match self.displacement.get(m as usize) {
                Some(&k) if k != crate::material::NO_TEXTURE => t = k,
                _ => return,
            }
        }
        let tangents = self.geometry.tangents(ray, hit, sp.ns);
        sp.ns = self.textures[t as usize].bump(uv, &tangents, sp.ns, sp.ng);
    }

    pub fn hash_hex(&self) -> String {
        self.hash.iter().map(|b| format!("{b:02x}")).collect()
    }
}
