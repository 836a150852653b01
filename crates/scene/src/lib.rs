//! # rackfocus-scene
//!
//! Reading scenes: the native TOML format, OBJ and PLY meshes, image textures and
//! environment maps, and the pbrt-v4 importer, all producing the
//! [`rackfocus_core::Scene`] the renderer traces.
//!
//! ```no_run
//! use rackfocus_core::{render, RenderOptions};
//! let scene = rackfocus_scene::load_scene("scenes/spheres-dof.toml".as_ref(), &Default::default()).unwrap();
//! let opts = RenderOptions { threads: 0, tile: 16, frame: 1, s0: 0, s1: scene.settings.spp as u64 };
//! let (film, _stats) = render(&scene, &opts, None, None).unwrap();
//! println!("{} samples", film.total_samples());
//! ```
//!
//! # Layout
//! - `format`: the serde structures of the TOML format (unknown fields are errors).
//! - `mesh`: OBJ and PLY loading.
//! - `error`: [`SceneError`], which names the file, line and field of every failure.
//! - `locate`: maps a field path such as `shapes[3].radius` to its line in the file.
//! - `build`: the builder that validates a parsed file and produces the [`Scene`].
//! - `camera`: the builder's camera, aperture and focus.
//! - `materials`: the builder's textures and materials.
//! - `media`: the builder's participating media and the media shapes bound.
//! - `shapes`: the builder's shapes and lights (meshes, quads, emission, uv).
//! - `animation`: the builder's `[animation]`: keyframe tracks to one camera per frame.
//! - `images`: reading texture and environment images (EXR, PFM, HDR, TGA, PNG, GIF).
//! - `subdiv`: pbrt-v4's Loop subdivision (`loopsubdiv`) to limit positions and normals.
//! - `pbrt`: reading pbrt-v4 scene files into the native scene description.
//!
//! The loader reads numbers and composes transforms in f64, subtracts the eye position,
//! and only then converts to f32: the renderer works relative to the camera, so a scene
//! 1e7 units from the origin keeps its shape where it is seen.

/// A field path such as `shapes[3].radius`, for errors: `p!["shapes", Seg::Index(3), "radius"]`.
macro_rules! p {
    ($($e:expr),*) => { &[$($crate::locate::Seg::from($e)),*] };
}

mod animation;
mod build;
mod camera;
mod error;
pub mod format;
pub mod images;
mod locate;
mod materials;
mod media;
pub mod mesh;
pub mod pbrt;
mod shapes;
mod subdiv;

pub use error::SceneError;

pub use build::focal_length_mm;
use build::Builder;
use format::*;
use locate::Locator;
pub use rackfocus_core::scene::{Scene, Settings};
use std::path::{Path, PathBuf};

/// Command-line values that replace the file's: the one overrides type. The command line
/// builds it (`ImageArgs::overrides`), the wire carries it (`rackfocus_bundle`'s
/// `overrides_to_wire` and `overrides_from_wire`), and the coordinator keeps it in each
/// job's stored specification as JSON (every field may be absent there).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Overrides {
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub spp: Option<u32>,
    pub seed: Option<u64>,
    /// Retime the animation to this many frames (its keys keep their normalised times).
    pub frames: Option<u32>,
    /// A focus pull from the first frame to the last, replacing the scene's focus tracks:
    /// (from, to, interpolation).
    pub focus_pull: Option<(f64, f64, rackfocus_core::track::Interp)>,
    /// Adaptive sampling's threshold (0 turns it off) and first samples.
    pub noise_threshold: Option<f64>,
    pub min_spp: Option<u32>,
    /// The spectral mode on or off (`[render] spectral`).
    pub spectral: Option<bool>,
}

/// Loads a TOML scene from disk, reading referenced files relative to its folder.
pub fn load_scene(path: &Path, ov: &Overrides) -> Result<Scene, SceneError> {
    let opts = LoadOptions {
        format: Some(Format::Toml),
        strict: false,
    };
    load_from(path, &opts, ov, &rackfocus_core::limits::read_file).map(|(s, _)| s)
}

/// Reads a file by path: from disk, or from memory (a scene bundle).
pub type ReadFile<'a> = dyn Fn(&Path) -> std::io::Result<Vec<u8>> + 'a;

/// The one entry point every reader of scenes goes through (the command line, scene
/// bundles, workers): the scene `name` in either format, every byte read through `read`
/// (`name` itself, then each referenced file by the path the scene wrote, joined to the
/// scene's folder). Returns the scene and the import's warnings (the native format has
/// none).
pub fn load_from(
    name: &Path,
    opts: &LoadOptions,
    ov: &Overrides,
    read: &ReadFile,
) -> Result<(Scene, Vec<String>), SceneError> {
    let format = opts.format.unwrap_or_else(|| Format::of_path(name));
    let base = name.parent().unwrap_or(Path::new(".")).to_path_buf();
    let main = read(name).map_err(|source| SceneError::Io {
        path: name.to_path_buf(),
        source,
    })?;
    let rel = |p: &Path| read(&base.join(p));
    match format {
        Format::Toml => Ok((parse_scene(name, &main, ov, &rel, &base)?, Vec::new())),
        Format::Pbrt => {
            let imp = pbrt::import(name, &main, &rel, opts.strict)?;
            let scene = build_imported(name, imp.file, &imp.files, ov, &rel, &base)
                .map_err(|e| imp.origins.locate(e))?;
            Ok((scene, imp.warnings))
        }
    }
}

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
        spectra: Default::default(),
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

/// Loads a scene in either format from disk. Returns the scene and the warnings of the
/// import (each names its file and line); the native format has none.
pub fn load_scene_with(
    path: &Path,
    ov: &Overrides,
    opts: &LoadOptions,
) -> Result<(Scene, Vec<String>), SceneError> {
    load_from(path, opts, ov, &rackfocus_core::limits::read_file)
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
        spectra: Default::default(),
    };
    b.build(file, ov)
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}
