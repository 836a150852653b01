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
    /// Textures that `Material::TexturedDiffuse` refers to.
    pub textures: Vec<crate::texture::Texture>,
}

impl Settings {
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

    /// The material that shades a hit on a surface of material `index` at `p` seen from
    /// `wo`: `Mix` materials resolved to one of theirs.
    #[inline(always)]
    pub fn material_at(&self, index: u32, p: glam::Vec3A, wo: glam::Vec3A) -> &Material {
        let m = &self.materials[index as usize];
        if let Material::Mix { .. } = m {
            return self.resolve_mix(m, p, wo);
        }
        m
    }

    /// Follows mixes to a material that is not one (the scene builder refuses cycles, so
    /// this ends within `materials.len()` steps).
    #[inline(never)]
    fn resolve_mix<'a>(
        &'a self,
        mut m: &'a Material,
        p: glam::Vec3A,
        wo: glam::Vec3A,
    ) -> &'a Material {
        for _ in 0..self.materials.len() {
            match m.choose(p, wo) {
                Some(i) => m = &self.materials[i as usize],
                None => break,
            }
        }
        m
    }

    pub fn hash_hex(&self) -> String {
        self.hash.iter().map(|b| format!("{b:02x}")).collect()
    }
}
