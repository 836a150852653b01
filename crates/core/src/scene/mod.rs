//! Scenes: the runtime description the renderer traces, and loading it from a TOML file.
//!
//! # Layout
//! - `format`: the serde structures of the TOML format (unknown fields are errors).
//! - `mesh`: OBJ and PLY loading.
//! - `error`: [`SceneError`], which names the file, line and field of every failure.
//! - `locate`: maps a field path such as `shapes[3].radius` to its line in the file.
//! - `build`: the builder that validates a parsed file and produces the [`Scene`].
//! - `camera`: the builder's camera, aperture and focus.
//! - `materials`: the builder's textures and materials.
//! - `shapes`: the builder's shapes and lights (meshes, quads, emission, uv).
//! - `animate`: the builder's `[animation]`: keyframe tracks to one camera per frame.
//!
//! The loader reads numbers and composes transforms in f64, subtracts the eye position,
//! and only then converts to f32: the renderer works relative to the camera, so a scene
//! 1e7 units from the origin keeps its shape where it is seen.

/// A field path such as `shapes[3].radius`, for errors: `p!["shapes", Seg::Index(3), "radius"]`.
macro_rules! p {
    ($($e:expr),*) => { &[$(Seg::from($e)),*] };
}

mod animate;
mod build;
mod camera;
mod error;
pub mod format;
mod locate;
mod materials;
pub mod mesh;
mod shapes;

pub use error::SceneError;

use crate::camera::{Aperture, Camera, FocusSurface};
use crate::film::Aovs;
use crate::filter::Filter;
use crate::geometry::{Geometry, PrimInfo, Ray, Sphere, Triangle, NO_LIGHT};
use crate::light::{EnvMap, Environment, Light, Lights};
use crate::material::Material;
use crate::sampling::SamplerKind;
pub use build::focal_length_mm;
use build::Builder;
use format::*;
use glam::{DMat4, DVec3, Vec2, Vec3A};
use locate::{Locator, Seg};
use std::path::{Path, PathBuf};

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

    pub fn hash_hex(&self) -> String {
        self.hash.iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// Command-line values that replace the file's.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub spp: Option<u32>,
    pub seed: Option<u64>,
    /// Retime the animation to this many frames (its keys keep their normalised times).
    pub frames: Option<u32>,
    /// A focus pull from the first frame to the last, replacing the scene's focus tracks:
    /// (from, to, interpolation).
    pub focus_pull: Option<(f64, f64, crate::animation::Interp)>,
    /// Adaptive sampling's threshold (0 turns it off) and first samples.
    pub noise_threshold: Option<f64>,
    pub min_spp: Option<u32>,
}

/// Loads a TOML scene from disk, reading referenced files relative to its folder.
pub fn load_scene(path: &Path, ov: &Overrides) -> Result<Scene, SceneError> {
    let bytes = crate::limits::read_file(path).map_err(|source| SceneError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    parse_scene(
        path,
        &bytes,
        ov,
        &|p| crate::limits::read_file(&base.join(p)),
        &base,
    )
}

type ReadFile<'a> = dyn Fn(&Path) -> std::io::Result<Vec<u8>> + 'a;

/// Parses scene bytes. `name` is used in messages; `read` fetches a referenced file by the
/// path written in the scene (so a cluster worker can serve them from memory).
pub fn parse_scene(
    name: &Path,
    bytes: &[u8],
    ov: &Overrides,
    read: &ReadFile,
    base: &Path,
) -> Result<Scene, SceneError> {
    let text = std::str::from_utf8(bytes).map_err(|_| SceneError::NotText {
        path: name.to_path_buf(),
    })?;
    if text.contains('\0') {
        return Err(SceneError::NotText {
            path: name.to_path_buf(),
        });
    }
    if text.trim().is_empty() {
        return Err(SceneError::Empty {
            path: name.to_path_buf(),
        });
    }
    let file: SceneFile = toml::from_str(text).map_err(|e| {
        let line = e.span().map(|s| line_of(text, s.start));
        // Quote the offending line: serde's messages name the type, not the field.
        let quoted = line
            .and_then(|l| text.lines().nth(l - 1))
            .map(|l| l.trim())
            .filter(|l| !l.is_empty() && l.len() < 120)
            .map(|l| format!(" (in `{l}`)"))
            .unwrap_or_default();
        SceneError::Syntax {
            path: name.to_path_buf(),
            line,
            message: format!("{}{quoted}", e.message().trim()),
        }
    })?;
    if file.camera.is_none()
        && file.shapes.is_empty()
        && file.lights.is_empty()
        && file.environment.is_none()
    {
        return Err(SceneError::Empty {
            path: name.to_path_buf(),
        });
    }
    let loc = Locator::new(text);
    let mut b = Builder {
        name,
        loc,
        read,
        base,
        hasher: {
            use sha2::Digest;
            let mut h = sha2::Sha256::new();
            h.update(bytes);
            h
        },
    };
    b.build(file, ov)
}

/// The scene file formats rackfocus reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// The native TOML format (`docs/scene-format.md`).
    Toml,
    /// pbrt-v4's scene format.
    Pbrt,
}

impl Format {
    /// By extension: `.pbrt` is pbrt-v4, anything else the native format.
    pub fn of_path(path: &Path) -> Format {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("pbrt") => Format::Pbrt,
            _ => Format::Toml,
        }
    }
}

/// How to read a scene file.
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// `None`: decided by the file's extension.
    pub format: Option<Format>,
    /// Turn every warning (unsupported directive or parameter) into an error.
    pub strict: bool,
}

/// Loads a scene in either format. Returns the scene and the warnings of the import (each
/// names its file and line); the native format has none.
pub fn load_scene_with(
    path: &Path,
    ov: &Overrides,
    opts: &LoadOptions,
) -> Result<(Scene, Vec<String>), SceneError> {
    let format = opts.format.unwrap_or_else(|| Format::of_path(path));
    if format == Format::Toml {
        return load_scene(path, ov).map(|s| (s, Vec::new()));
    }
    let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let imp = crate::pbrt::import_file(path, opts.strict)?;
    let scene = build_imported(
        path,
        imp.file,
        &imp.files,
        ov,
        &|p| crate::limits::read_file(&base.join(p)),
        &base,
    )?;
    Ok((scene, imp.warnings))
}

/// Builds a scene from an already-parsed [`SceneFile`] (an import from another format).
/// `files` are the bytes the import read, for the scene hash.
pub fn build_imported(
    name: &Path,
    file: SceneFile,
    files: &[(PathBuf, Vec<u8>)],
    ov: &Overrides,
    read: &ReadFile,
    base: &Path,
) -> Result<Scene, SceneError> {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    for (p, b) in files {
        h.update(p.to_string_lossy().as_bytes());
        h.update((b.len() as u64).to_le_bytes());
        h.update(b);
    }
    let mut b = Builder {
        name,
        loc: Locator::new(""),
        read,
        base,
        hasher: h,
    };
    b.build(file, ov)
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}
