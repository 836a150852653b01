//! Reading pbrt-v4 scene files.
//!
//! The importer walks the directives with pbrt-v4's semantics (current transform composed
//! in f64, attribute stack, named materials, object instances flattened, area lights
//! attached to the shapes that follow them) and produces the native
//! [`SceneFile`](crate::format::SceneFile), which the ordinary scene builder then
//! validates and turns into a [`Scene`](crate::Scene). Every directive or parameter it does
//! not support is reported as a warning naming it and its line (or as an error in strict
//! mode).
//!
//! # Layout
//! - `lexer`: tokens with their lines.
//! - `params`: typed parameter lists and their conversions.
//! - `spectrum`: spectral values to RGB.
//! - `directives`: transforms, attributes, includes, instances; dispatch of typed directives.
//! - `materials`: materials, textures and lights.
//! - `media`: participating media and the medium interfaces of shapes and the camera.
//! - `shapes`: shapes and object instances.
//! - `motion`: motion blur: the transforms at the start and end times, moving shapes,
//!   instances and cameras.
//! - `finish`: camera, film, sampler, integrator and filter, resolved at the end.

mod curves;
mod directives;
mod finish;
mod floats;
mod lexer;
mod materials;
mod media;
mod motion;
pub mod origin;
mod params;
mod shapes;
pub mod spectrum;

use crate::format::*;
use crate::SceneError;
use glam::DMat4;
use lexer::{Tok, Token};
use params::{err, ParamSet};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

impl SceneError {
    pub(crate) fn syntax(path: &Path, line: usize, msg: impl Into<String>) -> SceneError {
        err(path, line, msg)
    }
}
pub(crate) use crate::SceneError as PbrtError;

/// The result of reading a pbrt-v4 file.
pub struct PbrtImport {
    pub file: SceneFile,
    /// One line per unsupported or approximated directive or parameter, with its place.
    pub warnings: Vec<String>,
    /// Every file read (the scene, includes, PLY meshes), for the scene hash.
    pub files: Vec<(PathBuf, Vec<u8>)>,
    /// Where each texture, material, light and shape came from: `origins.locate` restates
    /// an error the scene builder finds in them at their pbrt-v4 directive.
    pub origins: origin::Origins,
}

type ReadFile<'a> = dyn Fn(&Path) -> std::io::Result<Vec<u8>> + 'a;

#[derive(Clone)]
struct GraphicsState {
    /// The current transform at the start time, and at the end time (`motion`).
    ctm: DMat4,
    ctm_end: DMat4,
    /// Which of the two transform directives change (`ActiveTransform`): bit 0 the start's,
    /// bit 1 the end's.
    active: u8,
    reverse_orientation: bool,
    material: String,
    area_light: Option<(Emission, bool)>,
    /// The current `MediumInterface`: inside and outside media ("" is vacuum).
    media: (String, String),
}

struct ObjectDef {
    shapes: Vec<ShapeDesc>,
    /// Where its ObjectBegin is.
    at: (PathBuf, usize),
}

struct Importer<'a> {
    read: &'a ReadFile<'a>,
    base: PathBuf,
    strict: bool,
    warnings: Vec<String>,
    files: Vec<(PathBuf, Vec<u8>)>,
    gs: GraphicsState,
    stack: Vec<(GraphicsState, PathBuf, usize)>,
    named_cs: HashMap<String, [DMat4; 2]>,
    named_materials: HashMap<String, String>,
    materials: BTreeMap<String, MaterialDesc>,
    shapes: Vec<ShapeDesc>,
    lights: Vec<LightDesc>,
    environment: Option<EnvironmentDesc>,
    /// The camera's parameters, its transforms at the start and end times, and its place.
    camera: Option<(ParamSet, [DMat4; 2], PathBuf, usize)>,
    film: Option<ParamSet>,
    sampler: Option<(String, ParamSet, usize)>,
    integrator: Option<(String, ParamSet, usize)>,
    filter: Option<(String, ParamSet, usize)>,
    objects: HashMap<String, ObjectDef>,
    /// Triangles object instances have added: instancing is flattened, so 20,000 instances
    /// of a 20,000-triangle object are 400 million triangles, checked against the budget
    /// before they are copied.
    instanced_triangles: u64,
    /// pbrt texture name to native texture key.
    textures: HashMap<String, String>,
    texture_descs: BTreeMap<String, TextureDesc>,
    const_textures: HashMap<String, [f64; 3]>,
    /// pbrt float texture name to native texture key, and float constants by name.
    float_textures: HashMap<String, String>,
    const_floats: HashMap<String, f64>,
    current_object: Option<(String, Vec<ShapeDesc>)>,
    in_world: bool,
    anon: usize,
    depth: usize,
    origins: origin::Origins,
    /// Objects that instances show, as written to the native scene.
    instanced: BTreeMap<String, ObjectDesc>,
    instances: Vec<InstanceDesc>,
    media: media::Media,
    motion: motion::Motion,
}

/// Reads a pbrt-v4 file from disk; included files, meshes and textures are read relative
/// to its folder.
pub fn import_file(path: &Path, strict: bool) -> Result<PbrtImport, SceneError> {
    let bytes = rackfocus_core::limits::read_file(path).map_err(|source| SceneError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    import(
        path,
        &bytes,
        &|p| rackfocus_core::limits::read_file(&base.join(p)),
        strict,
    )
}

/// Reads pbrt-v4 scene bytes; `read` fetches every file the scene refers to by the path
/// written in it (relative to the scene's folder), so the files may come from memory.
pub fn import(
    path: &Path,
    bytes: &[u8],
    read: &ReadFile,
    strict: bool,
) -> Result<PbrtImport, SceneError> {
    let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let mut im = Importer {
        read,
        base,
        strict,
        warnings: Vec::new(),
        files: Vec::new(),
        gs: GraphicsState {
            ctm: DMat4::IDENTITY,
            ctm_end: DMat4::IDENTITY,
            active: motion::ALL,
            reverse_orientation: false,
            material: String::new(),
            area_light: None,
            media: Default::default(),
        },
        stack: Vec::new(),
        named_cs: HashMap::new(),
        named_materials: HashMap::new(),
        materials: BTreeMap::new(),
        shapes: Vec::new(),
        lights: Vec::new(),
        environment: None,
        camera: None,
        film: None,
        sampler: None,
        integrator: None,
        filter: None,
        objects: HashMap::new(),
        instanced_triangles: 0,
        textures: HashMap::new(),
        texture_descs: BTreeMap::new(),
        const_textures: HashMap::new(),
        float_textures: HashMap::new(),
        const_floats: HashMap::new(),
        current_object: None,
        in_world: false,
        anon: 0,
        depth: 0,
        origins: origin::Origins::default(),
        instanced: BTreeMap::new(),
        instances: Vec::new(),
        media: Default::default(),
        motion: Default::default(),
    };
    // pbrt-v4's default material: diffuse, reflectance 0.5.
    im.materials.insert(
        "default".into(),
        MaterialDesc::Diffuse {
            displacement_texture: None,
            albedo: Some([0.5; 3]),
            texture: None,
        },
    );
    im.gs.material = "default".into();
    im.run_file(path, bytes)?;
    if let Some((_, path, line)) = im.stack.last() {
        return Err(err(
            path,
            *line,
            "AttributeBegin without a matching AttributeEnd",
        ));
    }
    let file = im.finish(path)?;
    Ok(PbrtImport {
        file,
        warnings: im.warnings,
        files: im.files,
        origins: im.origins,
    })
}

fn word(t: &Token) -> Option<&str> {
    match &t.tok {
        Tok::Word(w) => Some(w),
        _ => None,
    }
}

impl Importer<'_> {
    fn warn(&mut self, path: &Path, line: usize, msg: impl Into<String>) -> Result<(), SceneError> {
        let msg = msg.into();
        if self.strict {
            return Err(err(path, line, format!("{msg} (an error under --strict)")));
        }
        self.warnings
            .push(format!("{}:{line}: warning: {msg}", path.display()));
        Ok(())
    }

    fn report_unused(&mut self, path: &Path, what: &str, ps: &ParamSet) -> Result<(), SceneError> {
        for (p, line) in ps.unused() {
            self.warn(
                path,
                line,
                format!("{what}: parameter {p} is not supported and was ignored"),
            )?;
        }
        Ok(())
    }
}
