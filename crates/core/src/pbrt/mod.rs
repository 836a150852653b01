//! Reading pbrt-v4 scene files.
//!
//! The importer walks the directives with pbrt-v4's semantics (current transform composed
//! in f64, attribute stack, named materials, object instances flattened, area lights
//! attached to the shapes that follow them) and produces the native
//! [`SceneFile`](crate::scene::format::SceneFile), which the ordinary scene builder then
//! validates and turns into a [`Scene`](crate::Scene). Every directive or parameter it does
//! not support is reported as a warning naming it and its line (or as an error in strict
//! mode).
//!
//! # Layout
//! - `lexer`: tokens with their lines.
//! - `params`: typed parameter lists and their conversions.
//! - `spectrum`: spectral values to RGB.

mod lexer;
mod params;
pub mod spectrum;

use crate::scene::format::*;
use crate::scene::SceneError;
use glam::{DMat4, DVec3};
use lexer::{Tok, Token};
use params::{err, Colour, ParamSet};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

impl SceneError {
    pub(crate) fn syntax(path: &Path, line: usize, msg: impl Into<String>) -> SceneError {
        err(path, line, msg)
    }
}
pub(crate) use crate::scene::SceneError as PbrtError;

/// The result of reading a pbrt-v4 file.
pub struct PbrtImport {
    pub file: SceneFile,
    /// One line per unsupported or approximated directive or parameter, with its place.
    pub warnings: Vec<String>,
    /// Every file read (the scene, includes, PLY meshes), for the scene hash.
    pub files: Vec<(PathBuf, Vec<u8>)>,
}

type ReadFile<'a> = dyn Fn(&Path) -> std::io::Result<Vec<u8>> + 'a;

#[derive(Clone)]
struct GraphicsState {
    ctm: DMat4,
    reverse_orientation: bool,
    material: String,
    area_light: Option<([f64; 3], bool)>,
}

struct ObjectDef {
    shapes: Vec<ShapeDesc>,
}

struct Importer<'a> {
    read: &'a ReadFile<'a>,
    base: PathBuf,
    strict: bool,
    warnings: Vec<String>,
    files: Vec<(PathBuf, Vec<u8>)>,
    gs: GraphicsState,
    stack: Vec<(GraphicsState, PathBuf, usize)>,
    named_cs: HashMap<String, DMat4>,
    named_materials: HashMap<String, String>,
    materials: BTreeMap<String, MaterialDesc>,
    shapes: Vec<ShapeDesc>,
    lights: Vec<LightDesc>,
    environment: Option<EnvironmentDesc>,
    camera: Option<(ParamSet, DMat4, PathBuf, usize)>,
    film: Option<ParamSet>,
    sampler: Option<(String, ParamSet)>,
    integrator: Option<(String, ParamSet, usize)>,
    filter: Option<(String, ParamSet)>,
    objects: HashMap<String, ObjectDef>,
    /// pbrt texture name to native texture key.
    textures: HashMap<String, String>,
    texture_descs: BTreeMap<String, TextureDesc>,
    const_textures: HashMap<String, [f64; 3]>,
    current_object: Option<(String, Vec<ShapeDesc>)>,
    in_world: bool,
    anon: usize,
    depth: usize,
}

/// Reads a pbrt-v4 file and everything it includes.
pub fn import(path: &Path, read: &ReadFile, strict: bool) -> Result<PbrtImport, SceneError> {
    let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let mut im = Importer {
        read,
        base,
        strict,
        warnings: Vec::new(),
        files: Vec::new(),
        gs: GraphicsState {
            ctm: DMat4::IDENTITY,
            reverse_orientation: false,
            material: String::new(),
            area_light: None,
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
        textures: HashMap::new(),
        texture_descs: BTreeMap::new(),
        const_textures: HashMap::new(),
        current_object: None,
        in_world: false,
        anon: 0,
        depth: 0,
    };
    // pbrt-v4's default material: diffuse, reflectance 0.5.
    im.materials.insert(
        "default".into(),
        MaterialDesc::Diffuse {
            albedo: Some([0.5; 3]),
            texture: None,
        },
    );
    im.gs.material = "default".into();
    let bytes = (im.read)(path).map_err(|source| SceneError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    im.run_file(path, &bytes)?;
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

    fn run_file(&mut self, path: &Path, bytes: &[u8]) -> Result<(), SceneError> {
        self.depth += 1;
        if self.depth > 32 {
            return Err(err(
                path,
                1,
                "Include nesting deeper than 32 (an include cycle?)",
            ));
        }
        let text = std::str::from_utf8(bytes).map_err(|_| SceneError::NotText {
            path: path.to_path_buf(),
        })?;
        self.files.push((path.to_path_buf(), bytes.to_vec()));
        let toks = lexer::tokenize(path, text)?;
        let mut i = 0;
        while i < toks.len() {
            let t = &toks[i];
            let line = t.line;
            let Some(dir) = word(t) else {
                return Err(err(
                    path,
                    line,
                    format!("expected a directive, found {:?}", t.tok),
                ));
            };
            let dir = dir.to_string();
            i += 1;
            self.directive(path, &toks, &mut i, &dir, line)?;
        }
        self.depth -= 1;
        Ok(())
    }

    fn nums<const N: usize>(
        path: &Path,
        toks: &[Token],
        i: &mut usize,
        dir: &str,
        line: usize,
    ) -> Result<[f64; N], SceneError> {
        let mut out = [0.0; N];
        let bracketed = matches!(toks.get(*i), Some(Token { tok: Tok::Open, .. }));
        if bracketed {
            *i += 1;
        }
        for (k, o) in out.iter_mut().enumerate() {
            match toks.get(*i) {
                Some(Token {
                    tok: Tok::Num(v), ..
                }) => {
                    *o = *v;
                    *i += 1;
                }
                _ => {
                    return Err(err(
                        path,
                        line,
                        format!("{dir} needs {N} numbers, found {k}"),
                    ))
                }
            }
        }
        if bracketed {
            match toks.get(*i) {
                Some(Token {
                    tok: Tok::Close, ..
                }) => *i += 1,
                _ => {
                    return Err(err(
                        path,
                        line,
                        format!("{dir}: expected `]` after {N} numbers"),
                    ))
                }
            }
        }
        Ok(out)
    }

    fn string_arg(
        path: &Path,
        toks: &[Token],
        i: &mut usize,
        dir: &str,
        line: usize,
    ) -> Result<String, SceneError> {
        match toks.get(*i) {
            Some(Token {
                tok: Tok::Str(s), ..
            }) => {
                *i += 1;
                Ok(s.clone())
            }
            _ => Err(err(path, line, format!("{dir} needs a quoted name"))),
        }
    }

    fn directive(
        &mut self,
        path: &Path,
        toks: &[Token],
        i: &mut usize,
        dir: &str,
        line: usize,
    ) -> Result<(), SceneError> {
        match dir {
            "Identity" => self.gs.ctm = DMat4::IDENTITY,
            "Translate" => {
                let [x, y, z] = Self::nums::<3>(path, toks, i, dir, line)?;
                self.gs.ctm *= DMat4::from_translation(DVec3::new(x, y, z));
            }
            "Scale" => {
                let [x, y, z] = Self::nums::<3>(path, toks, i, dir, line)?;
                self.gs.ctm *= DMat4::from_scale(DVec3::new(x, y, z));
            }
            "Rotate" => {
                let [a, x, y, z] = Self::nums::<4>(path, toks, i, dir, line)?;
                let axis = DVec3::new(x, y, z);
                if axis.length() == 0.0 {
                    return Err(err(path, line, "Rotate about a zero axis"));
                }
                self.gs.ctm *= DMat4::from_axis_angle(axis.normalize(), a.to_radians());
            }
            "LookAt" => {
                let v = Self::nums::<9>(path, toks, i, dir, line)?;
                let eye = DVec3::new(v[0], v[1], v[2]);
                let look = DVec3::new(v[3], v[4], v[5]);
                let up = DVec3::new(v[6], v[7], v[8]);
                let d = look - eye;
                if d.length() == 0.0 {
                    return Err(err(
                        path,
                        line,
                        "LookAt: the eye is at the target (no view direction)",
                    ));
                }
                let d = d.normalize();
                if up.length() == 0.0 || up.normalize().cross(d).length() < 1e-9 {
                    return Err(err(
                        path,
                        line,
                        "LookAt: the up vector is parallel to the view direction",
                    ));
                }
                let right = up.normalize().cross(d).normalize();
                let new_up = d.cross(right);
                let world_from_camera = DMat4::from_cols(
                    right.extend(0.0),
                    new_up.extend(0.0),
                    d.extend(0.0),
                    eye.extend(1.0),
                );
                self.gs.ctm *= world_from_camera.inverse();
            }
            "Transform" | "ConcatTransform" => {
                let m = Self::nums::<16>(path, toks, i, dir, line)?;
                // pbrt-v4 transposes the row-major list: the list is column-major.
                let t = DMat4::from_cols_array(&m);
                if t.determinant() == 0.0 || !t.is_finite() {
                    return Err(err(path, line, format!("{dir}: the matrix is singular")));
                }
                if dir == "Transform" {
                    self.gs.ctm = t;
                } else {
                    self.gs.ctm *= t;
                }
            }
            "CoordinateSystem" => {
                let n = Self::string_arg(path, toks, i, dir, line)?;
                self.named_cs.insert(n, self.gs.ctm);
            }
            "CoordSysTransform" => {
                let n = Self::string_arg(path, toks, i, dir, line)?;
                match self.named_cs.get(&n) {
                    Some(m) => self.gs.ctm = *m,
                    None => self.warn(
                        path,
                        line,
                        format!("CoordSysTransform: no coordinate system named \"{n}\""),
                    )?,
                }
            }
            "ReverseOrientation" => self.gs.reverse_orientation = !self.gs.reverse_orientation,
            "WorldBegin" => {
                self.in_world = true;
                self.named_cs.insert("world".into(), DMat4::IDENTITY);
                self.gs.ctm = DMat4::IDENTITY;
            }
            "WorldEnd" => {}
            "AttributeBegin" | "TransformBegin" => {
                self.stack.push((self.gs.clone(), path.to_path_buf(), line));
            }
            "AttributeEnd" | "TransformEnd" => match self.stack.pop() {
                Some((gs, _, _)) => {
                    if dir == "TransformEnd" {
                        self.gs.ctm = gs.ctm;
                    } else {
                        self.gs = gs;
                    }
                }
                None => {
                    return Err(err(
                        path,
                        line,
                        format!("{dir} without a matching {}", dir.replace("End", "Begin")),
                    ))
                }
            },
            "Include" | "Import" => {
                let f = Self::string_arg(path, toks, i, dir, line)?;
                let p = self.base.join(&f);
                let bytes = (self.read)(Path::new(&f)).map_err(|e| {
                    err(
                        path,
                        line,
                        format!("{dir} \"{f}\": cannot read {}: {e}", p.display()),
                    )
                })?;
                self.run_file(&p, &bytes)?;
            }
            "ObjectBegin" => {
                let n = Self::string_arg(path, toks, i, dir, line)?;
                self.stack.push((self.gs.clone(), path.to_path_buf(), line));
                self.current_object = Some((n, Vec::new()));
            }
            "ObjectEnd" => {
                let Some((n, shapes)) = self.current_object.take() else {
                    return Err(err(path, line, "ObjectEnd without ObjectBegin"));
                };
                self.objects.insert(n, ObjectDef { shapes });
                match self.stack.pop() {
                    Some((gs, _, _)) => self.gs = gs,
                    None => return Err(err(path, line, "ObjectEnd without ObjectBegin")),
                }
            }
            "ObjectInstance" => {
                let n = Self::string_arg(path, toks, i, dir, line)?;
                let Some(obj) = self.objects.get(&n) else {
                    return Err(err(
                        path,
                        line,
                        format!("ObjectInstance: no object named \"{n}\""),
                    ));
                };
                let xf = self.gs.ctm;
                let inst: Vec<ShapeDesc> =
                    obj.shapes.iter().map(|s| transform_shape(s, &xf)).collect();
                self.shapes.extend(inst);
            }
            "Camera" | "Film" | "Sampler" | "Integrator" | "PixelFilter" | "Shape" | "Material"
            | "LightSource" | "AreaLightSource" | "Accelerator" | "ColorSpace"
            | "MakeNamedMedium" => {
                let ty = Self::string_arg(path, toks, i, dir, line)?;
                let ps = params::parse(path, toks, i)?;
                self.typed(path, dir, &ty, ps, line)?;
            }
            "MakeNamedMaterial" => {
                let name = Self::string_arg(path, toks, i, dir, line)?;
                let ps = params::parse(path, toks, i)?;
                let ty = ps.string("type")?.ok_or_else(|| {
                    err(
                        path,
                        line,
                        format!("MakeNamedMaterial \"{name}\" has no \"string type\""),
                    )
                })?;
                let key = format!("named:{name}");
                let m = self.material(path, &ty, &ps, line)?;
                self.report_unused(path, &format!("material \"{name}\""), &ps)?;
                self.materials.insert(key.clone(), m);
                self.named_materials.insert(name, key);
            }
            "NamedMaterial" => {
                let name = Self::string_arg(path, toks, i, dir, line)?;
                match self.named_materials.get(&name) {
                    Some(k) => self.gs.material = k.clone(),
                    None => {
                        return Err(err(
                            path,
                            line,
                            format!("NamedMaterial: no material named \"{name}\""),
                        ))
                    }
                }
            }
            "Texture" => {
                let name = Self::string_arg(path, toks, i, dir, line)?;
                let ty = Self::string_arg(path, toks, i, dir, line)?;
                let class = Self::string_arg(path, toks, i, dir, line)?;
                let ps = params::parse(path, toks, i)?;
                self.texture(path, &name, &ty, &class, &ps, line)?;
            }
            "Attribute" => {
                let _ = Self::string_arg(path, toks, i, dir, line)?;
                let _ = params::parse(path, toks, i)?;
                self.warn(path, line, "Attribute is not supported and was ignored")?;
            }
            "Option" => {
                let _ = params::parse(path, toks, i)?;
                self.warn(path, line, "Option is not supported and was ignored")?;
            }
            "MediumInterface" => {
                let _ = Self::string_arg(path, toks, i, dir, line)?;
                if let Some(Token {
                    tok: Tok::Str(_), ..
                }) = toks.get(*i)
                {
                    *i += 1;
                }
                self.warn(
                    path,
                    line,
                    "MediumInterface: participating media are not supported",
                )?;
            }
            "TransformTimes" => {
                let _ = Self::nums::<2>(path, toks, i, dir, line)?;
                self.warn(path, line, "TransformTimes: motion blur is not supported")?;
            }
            "ActiveTransform" => {
                let w = toks.get(*i).and_then(word).unwrap_or("").to_string();
                *i += 1;
                if w != "All" {
                    self.warn(
                        path,
                        line,
                        format!("ActiveTransform {w}: motion blur is not supported"),
                    )?;
                }
            }
            other => return Err(err(path, line, format!("unknown directive `{other}`"))),
        }
        Ok(())
    }

    fn typed(
        &mut self,
        path: &Path,
        dir: &str,
        ty: &str,
        ps: ParamSet,
        line: usize,
    ) -> Result<(), SceneError> {
        match dir {
            "Camera" => {
                if ty != "perspective" {
                    return Err(err(
                        path,
                        line,
                        format!("Camera \"{ty}\" is not supported (only \"perspective\")"),
                    ));
                }
                self.named_cs.insert("camera".into(), self.gs.ctm.inverse());
                self.camera = Some((ps, self.gs.ctm, path.to_path_buf(), line));
            }
            "Film" => {
                if ty != "rgb" {
                    self.warn(path, line, format!("Film \"{ty}\" is read as \"rgb\""))?;
                }
                self.film = Some(ps);
            }
            "Sampler" => self.sampler = Some((ty.to_string(), ps)),
            "Integrator" => self.integrator = Some((ty.to_string(), ps, line)),
            "PixelFilter" => self.filter = Some((ty.to_string(), ps)),
            "Accelerator" | "ColorSpace" | "MakeNamedMedium" => {
                self.warn(
                    path,
                    line,
                    format!("{dir} \"{ty}\" is not supported and was ignored"),
                )?;
            }
            "Material" => {
                let m = self.material(path, ty, &ps, line)?;
                self.report_unused(path, &format!("Material \"{ty}\""), &ps)?;
                self.anon += 1;
                let key = format!("m{}", self.anon);
                self.materials.insert(key.clone(), m);
                self.gs.material = key;
            }
            "AreaLightSource" => {
                if ty != "diffuse" {
                    return Err(err(
                        path,
                        line,
                        format!("AreaLightSource \"{ty}\" is not supported (only \"diffuse\")"),
                    ));
                }
                let l = self.emission(&ps, "L")?.unwrap_or([1.0; 3]);
                let scale = ps.float("scale", 1.0)?;
                let two = ps.bool("twosided", false)?;
                if scale < 0.0 {
                    return Err(err(
                        path,
                        ps.line_of("scale").unwrap_or(line),
                        "AreaLightSource: scale must be >= 0",
                    ));
                }
                if ps.float_opt("power")?.is_some() {
                    self.warn(
                        path,
                        line,
                        "AreaLightSource: \"float power\" is not supported; L and scale are used",
                    )?;
                }
                self.report_unused(path, "AreaLightSource", &ps)?;
                self.gs.area_light = Some((l.map(|v| v * scale), two));
            }
            "LightSource" => self.light(path, ty, &ps, line)?,
            "Shape" => {
                let shapes = self.shape(path, ty, &ps, line)?;
                self.report_unused(path, &format!("Shape \"{ty}\""), &ps)?;
                match &mut self.current_object {
                    Some((_, list)) => list.extend(shapes),
                    None => self.shapes.extend(shapes),
                }
            }
            _ => unreachable!("typed() is called only for the directives listed"),
        }
        Ok(())
    }

    fn emission(&self, ps: &ParamSet, name: &str) -> Result<Option<[f64; 3]>, SceneError> {
        Ok(ps.colour(name, true)?.map(|c| match c {
            Colour::Rgb(c) | Colour::Emission(c) => c,
        }))
    }

    /// A reflectance: a colour, or the native texture a pbrt texture became.
    fn reflectance(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        name: &str,
        default: [f64; 3],
        line: usize,
    ) -> Result<(Option<[f64; 3]>, Option<String>), SceneError> {
        if ps.is_texture(name) {
            let tex = ps.string(name)?.unwrap_or_default();
            if let Some(key) = self.textures.get(&tex) {
                return Ok((None, Some(key.clone())));
            }
            if let Some(c) = self.const_textures.get(&tex) {
                return Ok((Some(*c), None));
            }
            self.warn(
                path,
                ps.line_of(name).unwrap_or(line),
                format!("no supported texture named \"{tex}\" for \"{name}\"; using 0.5"),
            )?;
            return Ok((Some([0.5; 3]), None));
        }
        Ok((
            Some(match ps.colour(name, false)? {
                Some(Colour::Rgb(c)) | Some(Colour::Emission(c)) => c.map(|v| v.clamp(0.0, 1.0)),
                None => default,
            }),
            None,
        ))
    }

    /// `Texture "name" "spectrum" "checkerboard" | "imagemap" | "constant"`.
    fn texture(
        &mut self,
        path: &Path,
        name: &str,
        ty: &str,
        class: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<(), SceneError> {
        if ty == "float" {
            for p in &ps.params {
                p.used.set(true);
            }
            return self.warn(
                path,
                line,
                format!("float Texture \"{name}\" is not supported (only reflectance textures)"),
            );
        }
        let mapping = ps.string("mapping")?.unwrap_or_else(|| "uv".into());
        if mapping != "uv" {
            self.warn(
                path,
                line,
                format!("Texture \"{name}\": mapping \"{mapping}\" is read as \"uv\""),
            )?;
        }
        let (su, sv, du, dv) = (
            ps.float("uscale", 1.0)?,
            ps.float("vscale", 1.0)?,
            ps.float("udelta", 0.0)?,
            ps.float("vdelta", 0.0)?,
        );
        let desc = match class {
            "checkerboard" => {
                if ps.int("dimension", 2)? != 2 {
                    self.warn(path, line, "checkerboard \"dimension\" 3 is read as 2")?;
                }
                let (t1, _) = self.reflectance(path, ps, "tex1", [1.0; 3], line)?;
                let (t2, _) = self.reflectance(path, ps, "tex2", [0.0; 3], line)?;
                TextureDesc::Checkerboard {
                    tex1: t1.unwrap_or([0.5; 3]),
                    tex2: t2.unwrap_or([0.5; 3]),
                    uscale: su,
                    vscale: sv,
                    udelta: du,
                    vdelta: dv,
                }
            }
            "imagemap" => {
                let f = ps.string("filename")?.ok_or_else(|| {
                    err(
                        path,
                        line,
                        format!("Texture \"{name}\": imagemap needs \"string filename\""),
                    )
                })?;
                let scale = ps.float("scale", 1.0)?;
                if ps.bool("invert", false)? {
                    self.warn(path, line, "imagemap \"invert\" is not supported")?;
                }
                let _ = ps.string("filter");
                let _ = ps.string("wrap");
                let _ = ps.string("encoding");
                TextureDesc::Image {
                    file: f,
                    scale,
                    uscale: su,
                    vscale: sv,
                    udelta: du,
                    vdelta: dv,
                }
            }
            "constant" => {
                let (c, _) = self.reflectance(path, ps, "value", [1.0; 3], line)?;
                self.const_textures
                    .insert(name.to_string(), c.unwrap_or([1.0; 3]));
                return self.report_unused(path, &format!("Texture \"{name}\""), ps);
            }
            other => {
                for p in &ps.params {
                    p.used.set(true);
                }
                return self.warn(path, line, format!("Texture class \"{other}\" is not supported; materials that use \"{name}\" get 0.5"));
            }
        };
        self.report_unused(path, &format!("Texture \"{name}\""), ps)?;
        let key = format!("tex:{name}");
        self.texture_descs.insert(key.clone(), desc);
        self.textures.insert(name.to_string(), key);
        Ok(())
    }

    fn material(
        &mut self,
        path: &Path,
        ty: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<MaterialDesc, SceneError> {
        let roughness_alpha = |ps: &ParamSet| -> Result<(f64, bool), SceneError> {
            let r = ps.float("roughness", 0.0)?;
            let u = ps.float("uroughness", r)?;
            let v = ps.float("vroughness", r)?;
            let remap = ps.bool("remaproughness", true)?;
            let to_alpha = |x: f64| if remap { x.max(0.0).sqrt() } else { x.max(0.0) };
            Ok(((to_alpha(u) + to_alpha(v)) * 0.5, (u - v).abs() > 1e-9))
        };
        Ok(match ty {
            "diffuse" => {
                let (albedo, texture) =
                    self.reflectance(path, ps, "reflectance", [0.5; 3], line)?;
                MaterialDesc::Diffuse { albedo, texture }
            }
            "coateddiffuse" => {
                let (albedo, texture) =
                    self.reflectance(path, ps, "reflectance", [0.5; 3], line)?;
                let _ = ps.float("roughness", 0.0);
                let _ = ps.float("thickness", 0.01);
                let _ = ps.float("eta", 1.5);
                self.warn(path, line, "coateddiffuse is approximated as diffuse with its reflectance (the varnish layer's gloss is dropped)")?;
                MaterialDesc::Diffuse { albedo, texture }
            }
            "conductor" => {
                let (alpha, aniso) = roughness_alpha(ps)?;
                if aniso {
                    self.warn(path, line, "conductor: anisotropic roughness is averaged")?;
                }
                // Our roughness r has alpha = r^2.
                let roughness = alpha.sqrt().min(1.0);
                if let Some(c) = ps.colour("reflectance", false)? {
                    let (Colour::Rgb(a) | Colour::Emission(a)) = c;
                    MaterialDesc::Conductor {
                        albedo: Some(a.map(|v| v.clamp(0.0, 1.0))),
                        eta: None,
                        k: None,
                        roughness,
                    }
                } else {
                    let eta = match ps.colour("eta", false)? {
                        Some(Colour::Rgb(c)) | Some(Colour::Emission(c)) => c,
                        None => spectrum::named_rgb("metal-Cu-eta").unwrap_or([0.2, 0.92, 1.1]),
                    };
                    let k = match ps.colour("k", false)? {
                        Some(Colour::Rgb(c)) | Some(Colour::Emission(c)) => c,
                        None => spectrum::named_rgb("metal-Cu-k").unwrap_or([3.9, 2.45, 2.14]),
                    };
                    MaterialDesc::Conductor {
                        albedo: None,
                        eta: Some(eta),
                        k: Some(k),
                        roughness,
                    }
                }
            }
            "dielectric" | "thindielectric" => {
                let ior = match ps.params.iter().rev().find(|p| p.name == "eta") {
                    Some(p) if p.ty == "float" => ps.float("eta", 1.5)?,
                    Some(_) => match ps.colour("eta", false)? {
                        Some(Colour::Rgb(c)) | Some(Colour::Emission(c)) => c[1],
                        None => 1.5,
                    },
                    None => 1.5,
                };
                if ior <= 0.0 {
                    return Err(err(
                        path,
                        ps.line_of("eta").unwrap_or(line),
                        format!("dielectric: eta must be > 0 (got {ior})"),
                    ));
                }
                let (alpha, _) = roughness_alpha(ps)?;
                if alpha > 0.0 {
                    self.warn(path, line, "dielectric: rough glass is rendered smooth")?;
                }
                if ty == "thindielectric" {
                    self.warn(
                        path,
                        line,
                        "thindielectric is rendered as a solid dielectric",
                    )?;
                }
                MaterialDesc::Dielectric { ior, tint: None }
            }
            "interface" | "" | "none" => MaterialDesc::Emissive {
                radiance: [0.0; 3],
                two_sided: false,
            },
            other => {
                self.warn(
                    path,
                    line,
                    format!("material \"{other}\" is not supported; using diffuse 0.5"),
                )?;
                for p in &ps.params {
                    p.used.set(true);
                }
                MaterialDesc::Diffuse {
                    albedo: Some([0.5; 3]),
                    texture: None,
                }
            }
        })
    }

    fn light(
        &mut self,
        path: &Path,
        ty: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<(), SceneError> {
        let scale = ps.float("scale", 1.0)?;
        if ps.float_opt("power")?.is_some() {
            self.warn(
                path,
                line,
                format!("LightSource \"{ty}\": \"float power\" is not supported"),
            )?;
        }
        let ctm = self.gs.ctm;
        match ty {
            "point" => {
                let i = self
                    .emission(ps, "I")?
                    .unwrap_or([1.0; 3])
                    .map(|v| v * scale);
                let from = DVec3::from_array(ps.point3("from", [0.0; 3])?);
                self.lights.push(LightDesc::Point {
                    position: ctm.transform_point3(from).to_array(),
                    intensity: i,
                });
            }
            "spot" => {
                let i = self
                    .emission(ps, "I")?
                    .unwrap_or([1.0; 3])
                    .map(|v| v * scale);
                let from = ctm.transform_point3(DVec3::from_array(ps.point3("from", [0.0; 3])?));
                let to = ctm.transform_point3(DVec3::from_array(ps.point3("to", [0.0, 0.0, 1.0])?));
                let angle = ps.float("coneangle", 30.0)?;
                let delta = ps.float("conedelta", 5.0)?;
                self.lights.push(LightDesc::Spot {
                    position: from.to_array(),
                    target: to.to_array(),
                    intensity: i,
                    cone_angle: angle,
                    cone_delta: delta,
                });
            }
            "distant" => {
                let l = self
                    .emission(ps, "L")?
                    .unwrap_or([1.0; 3])
                    .map(|v| v * scale);
                let from = DVec3::from_array(ps.point3("from", [0.0; 3])?);
                let to = DVec3::from_array(ps.point3("to", [0.0, 0.0, 1.0])?);
                let d = ctm.transform_vector3(to - from);
                self.lights.push(LightDesc::Distant {
                    direction: d.to_array(),
                    irradiance: l,
                });
            }
            "infinite" => {
                if let Some(f) = ps.string("filename")? {
                    // pbrt-v4 reads equal-area octahedral squares, +z up in light space;
                    // the light's transform turns light space into world space.
                    let m3 = glam::DMat3::from_mat4(ctm);
                    let r = glam::DMat3::from_cols(
                        m3.x_axis.normalize(),
                        m3.y_axis.normalize(),
                        m3.z_axis.normalize(),
                    );
                    let from_world = r.inverse();
                    let rows = [
                        from_world.row(0).to_array(),
                        from_world.row(1).to_array(),
                        from_world.row(2).to_array(),
                    ];
                    self.environment = Some(EnvironmentDesc {
                        radiance: None,
                        map: Some(f),
                        scale,
                        rotation: 0.0,
                        layout: crate::light::EnvLayout::Octahedral,
                        matrix: Some(rows),
                    });
                    if ps.colour("L", true)?.is_some() {
                        self.warn(
                            path,
                            line,
                            "LightSource \"infinite\": \"L\" is ignored when a filename is given",
                        )?;
                    }
                } else {
                    let l = self.emission(ps, "L")?.unwrap_or([1.0; 3]);
                    self.environment = Some(EnvironmentDesc {
                        radiance: Some(l),
                        map: None,
                        scale,
                        rotation: 0.0,
                        layout: crate::light::EnvLayout::Equirect,
                        matrix: None,
                    });
                }
                let _ = ps.float("illuminance", 0.0);
            }
            other => {
                self.warn(
                    path,
                    line,
                    format!("LightSource \"{other}\" is not supported and was ignored"),
                )?;
                return Ok(());
            }
        }
        self.report_unused(path, &format!("LightSource \"{ty}\""), ps)
    }

    fn shape(
        &mut self,
        path: &Path,
        ty: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<Vec<ShapeDesc>, SceneError> {
        let ctm = self.gs.ctm;
        let material = self.gs.material.clone();
        if matches!(self.materials.get(&material), Some(MaterialDesc::Emissive { radiance, .. }) if *radiance == [0.0; 3])
            && self.gs.area_light.is_none()
        {
            // An interface: it bounds media and is invisible.
            for p in &ps.params {
                p.used.set(true);
            }
            return Ok(Vec::new());
        }
        let (emission, two_sided) = match self.gs.area_light {
            Some((l, t)) => (Some(l), t),
            None => (None, false),
        };
        let swaps = ctm.determinant() < 0.0;
        let flip = self.gs.reverse_orientation ^ swaps;
        let mesh = |pos: Vec<DVec3>,
                    idx: Vec<[u32; 3]>,
                    normals: Option<Vec<DVec3>>,
                    uvs: Option<Vec<[f64; 2]>>|
         -> ShapeDesc {
            let nxf = ctm.inverse().transpose();
            let positions: Vec<V3> = pos
                .iter()
                .map(|&p| ctm.transform_point3(p).to_array())
                .collect();
            let normals: Option<Vec<V3>> = normals.map(|ns| {
                ns.iter()
                    .map(|&n| nxf.transform_vector3(n).normalize_or_zero().to_array())
                    .collect()
            });
            // Orient each triangle as pbrt-v4 orients its normal: towards the shading
            // normals when the mesh has them, else flipped by ReverseOrientation and by a
            // transform that swaps handedness.
            let indices: Vec<[u32; 3]> = idx
                .into_iter()
                .map(|t| {
                    let p = t.map(|k| DVec3::from_array(positions[k as usize]));
                    let ng = (p[1] - p[0]).cross(p[2] - p[0]);
                    let want_flip = match &normals {
                        Some(ns) => {
                            let n: DVec3 =
                                t.iter().map(|&k| DVec3::from_array(ns[k as usize])).sum();
                            ng.dot(n) < 0.0
                        }
                        None => flip,
                    };
                    if want_flip {
                        [t[0], t[2], t[1]]
                    } else {
                        t
                    }
                })
                .collect();
            ShapeDesc::TriangleMesh {
                positions,
                uvs,
                indices,
                normals,
                material: material.clone(),
                emission,
                emission_two_sided: two_sided,
                scale: None,
                rotate: None,
                translate: None,
            }
        };
        let check_indices =
            |idx: &[i64], n: usize, line: usize| -> Result<Vec<[u32; 3]>, SceneError> {
                if !idx.len().is_multiple_of(3) {
                    return Err(err(
                        path,
                        line,
                        format!(
                            "\"integer indices\" holds {} values, not a multiple of 3",
                            idx.len()
                        ),
                    ));
                }
                if let Some(bad) = idx.iter().find(|&&k| k < 0 || k as usize >= n) {
                    return Err(err(
                        path,
                        line,
                        format!("index {bad} is out of range for {n} vertices"),
                    ));
                }
                Ok(idx
                    .chunks(3)
                    .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
                    .collect())
            };
        Ok(match ty {
            "sphere" => {
                let r = ps.float("radius", 1.0)?;
                if r <= 0.0 {
                    return Err(err(path, ps.line_of("radius").unwrap_or(line), format!("sphere radius must be > 0 (got {r})")));
                }
                for p in ["zmin", "zmax", "phimax"] {
                    if ps.float_opt(p)?.is_some() {
                        self.warn(path, line, format!("sphere \"{p}\": partial spheres are not supported; the full sphere is used"))?;
                    }
                }
                let c = ctm.transform_point3(DVec3::ZERO);
                let sx = ctm.transform_vector3(DVec3::X).length();
                let sy = ctm.transform_vector3(DVec3::Y).length();
                let sz = ctm.transform_vector3(DVec3::Z).length();
                if (sx - sy).abs() > 1e-6 * sx || (sx - sz).abs() > 1e-6 * sx {
                    self.warn(path, line, "sphere under a non-uniform scale: the mean scale is used")?;
                }
                if self.gs.reverse_orientation && emission.is_some() {
                    self.warn(path, line, "emissive sphere with ReverseOrientation: it emits outward")?;
                }
                vec![ShapeDesc::Sphere { center: c.to_array(), radius: r * (sx + sy + sz) / 3.0, material, emission, emission_two_sided: two_sided }]
            }
            "trianglemesh" => {
                let p = ps.floats("P", &["point3", "point"], 3)?.ok_or_else(|| err(path, line, "trianglemesh needs \"point3 P\""))?;
                let n_verts = p.len() / 3;
                let idx = match ps.ints("indices")? {
                    Some(v) => check_indices(&v, n_verts, ps.line_of("indices").unwrap_or(line))?,
                    None if n_verts == 3 => vec![[0, 1, 2]],
                    None => return Err(err(path, line, "trianglemesh needs \"integer indices\" unless it has exactly 3 vertices")),
                };
                let normals = match ps.floats("N", &["normal", "normal3"], 3)? {
                    Some(n) if n.len() != p.len() => return Err(err(path, ps.line_of("N").unwrap_or(line), format!("\"normal N\" has {} normals for {n_verts} vertices", n.len() / 3))),
                    Some(n) => Some(n.chunks(3).map(|c| DVec3::new(c[0], c[1], c[2])).collect()),
                    None => None,
                };
                let uvs = match ps.floats("uv", &["point2"], 2)? {
                    Some(uv) if uv.len() / 2 == n_verts => Some(uv.chunks(2).map(|c| [c[0], c[1]]).collect()),
                    Some(uv) => {
                        return Err(err(path, ps.line_of("uv").unwrap_or(line), format!("\"point2 uv\" has {} values for {n_verts} vertices", uv.len() / 2)))
                    }
                    None => None,
                };
                let _ = ps.floats("S", &["vector3", "vector"], 3);
                let _ = ps.ints("faceIndices");
                vec![mesh(p.chunks(3).map(|c| DVec3::new(c[0], c[1], c[2])).collect(), idx, normals, uvs)]
            }
            "bilinearmesh" => {
                let p = ps.floats("P", &["point3", "point"], 3)?.ok_or_else(|| err(path, line, "bilinearmesh needs \"point3 P\""))?;
                let n_verts = p.len() / 3;
                let quads: Vec<i64> = match ps.ints("indices")? {
                    Some(v) => v,
                    None if n_verts == 4 => vec![0, 1, 2, 3],
                    None => return Err(err(path, line, "bilinearmesh needs \"integer indices\" unless it has exactly 4 vertices")),
                };
                if !quads.len().is_multiple_of(4) || quads.iter().any(|&k| k < 0 || k as usize >= n_verts) {
                    return Err(err(path, ps.line_of("indices").unwrap_or(line), "bilinearmesh indices must come in fours, each within the vertices"));
                }
                // Patch vertices are p00, p10, p01, p11: two triangles each.
                let tris: Vec<[u32; 3]> = quads.chunks(4).flat_map(|q| [[q[0] as u32, q[1] as u32, q[3] as u32], [q[0] as u32, q[3] as u32, q[2] as u32]]).collect();
                let normals = ps.floats("N", &["normal", "normal3"], 3)?.map(|n| n.chunks(3).map(|c| DVec3::new(c[0], c[1], c[2])).collect::<Vec<_>>()).filter(|n: &Vec<DVec3>| n.len() == n_verts);
                let uvs = ps.floats("uv", &["point2"], 2)?.filter(|uv| uv.len() / 2 == n_verts).map(|uv| uv.chunks(2).map(|c| [c[0], c[1]]).collect());
                self.warn(path, line, "bilinearmesh: each patch is rendered as two triangles")?;
                vec![mesh(p.chunks(3).map(|c| DVec3::new(c[0], c[1], c[2])).collect(), tris, normals, uvs)]
            }
            "disk" => {
                let r = ps.float("radius", 1.0)?;
                let h = ps.float("height", 0.0)?;
                if r <= 0.0 {
                    return Err(err(path, ps.line_of("radius").unwrap_or(line), format!("disk radius must be > 0 (got {r})")));
                }
                if ps.float("innerradius", 0.0)? != 0.0 {
                    self.warn(path, line, "disk \"innerradius\" is not supported; the full disk is used")?;
                }
                const N: usize = 128;
                let mut pos = vec![DVec3::new(0.0, 0.0, h)];
                for k in 0..N {
                    let a = 2.0 * std::f64::consts::PI * k as f64 / N as f64;
                    pos.push(DVec3::new(r * a.cos(), r * a.sin(), h));
                }
                let tris: Vec<[u32; 3]> = (0..N).map(|k| [0, 1 + k as u32, 1 + ((k + 1) % N) as u32]).collect();
                // The fan winds counter-clockwise about +z: its normal is +z, pbrt's disk normal.
                vec![mesh(pos, tris, None, None)]
            }
            "plymesh" => {
                let f = ps.string("filename")?.ok_or_else(|| err(path, line, "plymesh needs \"string filename\""))?;
                let full = self.base.join(&f);
                let bytes = (self.read)(Path::new(&f)).map_err(|e| err(path, line, format!("plymesh \"{f}\": cannot read {}: {e}", full.display())))?;
                let m = crate::scene::mesh::load_mesh(&full, &bytes)?;
                self.files.push((full, bytes));
                if ps.string("displacement")?.is_some() {
                    self.warn(path, line, "plymesh displacement is not supported")?;
                }
                let _ = ps.float("edgelength", 1.0);
                vec![mesh(m.positions, m.indices, m.normals, m.uvs)]
            }
            other => return Err(err(path, line, format!("unknown shape \"{other}\" (supported: sphere, trianglemesh, plymesh, bilinearmesh, disk)"))),
        })
    }

    fn finish(&mut self, main: &Path) -> Result<SceneFile, SceneError> {
        let (cam_ps, camera_from_world, cam_path, cam_line) = self
            .camera
            .take()
            .ok_or_else(|| err(main, 1, "no Camera directive"))?;
        let film = self.film.take().unwrap_or_default();
        let width = film.int("xresolution", 1280)?;
        let height = film.int("yresolution", 720)?;
        for (n, v) in [("xresolution", width), ("yresolution", height)] {
            if !(1..=65536).contains(&v) {
                return Err(err(
                    &film.file,
                    film.line_of(n).unwrap_or(1),
                    format!("Film \"{n}\" must lie in 1..=65536 (got {v})"),
                ));
            }
        }
        let output = film.string("filename")?.map(|f| {
            let p = Path::new(&f);
            p.with_extension("exr").to_string_lossy().to_string()
        });
        let crop_window = match film.floats("cropwindow", &["float"], 4)? {
            Some(c) if c == [0.0, 1.0, 0.0, 1.0] => None,
            Some(c) => Some([c[0], c[1], c[2], c[3]]),
            None => None,
        };
        for p in [
            "iso",
            "exposuretime",
            "whitebalance",
            "sensor",
            "savefp16",
            "maxcomponentvalue",
            "diagonal",
        ] {
            if film.params.iter().any(|q| q.name == p) {
                self.warn(
                    &film.file,
                    film.line_of(p).unwrap_or(1),
                    format!("Film \"{p}\" is not supported (the default exposure, 1, is used)"),
                )?;
                film.params
                    .iter()
                    .filter(|q| q.name == p)
                    .for_each(|q| q.used.set(true));
            }
        }
        self.report_unused(&film.file.clone(), "Film", &film)?;

        // Camera: pbrt's camera space looks along +z with +y up and +x to the right of the
        // image; `fov` spans the shorter image axis.
        let cf = |name: &str, default: f64| cam_ps.float(name, default);
        let fov = cf("fov", 90.0)?;
        if !(fov > 0.0 && fov < 180.0) {
            return Err(err(
                &cam_path,
                cam_ps.line_of("fov").unwrap_or(cam_line),
                format!("Camera \"fov\" must lie in (0, 180) degrees (got {fov})"),
            ));
        }
        let lens = cf("lensradius", 0.0)?;
        if lens < 0.0 {
            return Err(err(
                &cam_path,
                cam_ps.line_of("lensradius").unwrap_or(cam_line),
                format!("Camera \"lensradius\" must be >= 0 (got {lens})"),
            ));
        }
        let focus = cf("focaldistance", 1e6)?;
        if focus <= 0.0 {
            return Err(err(
                &cam_path,
                cam_ps.line_of("focaldistance").unwrap_or(cam_line),
                format!("Camera \"focaldistance\" must be > 0 (got {focus})"),
            ));
        }
        let screen_window = match cam_ps.floats("screenwindow", &["float"], 4)? {
            Some(w) if w.len() == 4 => Some([w[0], w[1], w[2], w[3]]),
            Some(_) => {
                return Err(err(
                    &cam_path,
                    cam_ps.line_of("screenwindow").unwrap_or(cam_line),
                    "Camera \"screenwindow\" needs 4 values",
                ))
            }
            None => None,
        };
        let _ = cf("frameaspectratio", 0.0);
        self.report_unused(&cam_path, "Camera", &cam_ps)?;
        let aspect = width as f64 / height as f64;
        let vfov = if aspect >= 1.0 {
            fov
        } else {
            2.0 * ((fov.to_radians() * 0.5).tan() / aspect)
                .atan()
                .to_degrees()
        };
        let wfc = camera_from_world.inverse();
        let eye = wfc.transform_point3(DVec3::ZERO);
        let fwd = wfc.transform_vector3(DVec3::Z).normalize();
        let up = wfc.transform_vector3(DVec3::Y).normalize();
        let right = wfc.transform_vector3(DVec3::X);
        let flip_x = up.cross(fwd).dot(right) < 0.0;
        let camera = CameraDesc {
            look_from: eye.to_array(),
            look_at: (eye + fwd * focus.min(1.0)).to_array(),
            up: up.to_array(),
            vfov,
            lens_radius: Some(lens),
            f_number: None,
            sensor_width: 36.0,
            focus_distance: Some(focus),
            focus_point: None,
            autofocus: None,
            focus_surface: crate::camera::FocusSurface::Plane,
            lens_sampling: crate::camera::LensSampling::Concentric,
            blades: 0,
            blade_rotation: 0.0,
            aperture_ratio: 1.0,
            flip_x,
            screen_window,
        };

        let (sampler, spp) = match self.sampler.take() {
            Some((ty, ps)) => {
                let spp = ps.int("pixelsamples", 16)?;
                if spp < 1 {
                    return Err(err(
                        &ps.file,
                        ps.line_of("pixelsamples").unwrap_or(1),
                        format!("Sampler \"pixelsamples\" must be >= 1 (got {spp})"),
                    ));
                }
                let kind = match ty.as_str() {
                    "independent" | "stratified" => crate::sampling::SamplerKind::Independent,
                    _ => crate::sampling::SamplerKind::Sobol,
                };
                let _ = ps.int("seed", 0);
                let _ = ps.string("randomization");
                let _ = ps.bool("jitter", true);
                let _ = ps.int("xsamples", 4);
                let _ = ps.int("ysamples", 4);
                (kind, spp as u32)
            }
            None => (crate::sampling::SamplerKind::Sobol, 16),
        };
        let max_depth = match self.integrator.take() {
            Some((ty, ps, line)) => {
                if ty != "path" && ty != "volpath" {
                    self.warn(
                        &ps.file.clone(),
                        line,
                        format!("Integrator \"{ty}\" is approximated by \"path\""),
                    )?;
                }
                let d = ps.int("maxdepth", 5)?;
                if d < 0 {
                    return Err(err(
                        &ps.file,
                        ps.line_of("maxdepth").unwrap_or(line),
                        "Integrator \"maxdepth\" must be >= 0",
                    ));
                }
                let _ = ps.bool("regularize", false);
                let _ = ps.string("lightsampler");
                self.report_unused(&ps.file.clone(), &format!("Integrator \"{ty}\""), &ps)?;
                d.min(1024) as u32
            }
            None => 5,
        };
        // pbrt-v4's default filter is a Gaussian of radius 1.5 and sigma 0.5.
        let (filter, filter_radius, sigma) = match self.filter.take() {
            Some((ty, ps)) => {
                let (kind, def) = match ty.as_str() {
                    "box" => (FilterKind::Box, 0.5),
                    "triangle" => (FilterKind::Tent, 2.0),
                    "gaussian" => (FilterKind::Gaussian, 1.5),
                    other => {
                        self.warn(
                            &ps.file.clone(),
                            1,
                            format!("PixelFilter \"{other}\" is approximated by a Gaussian"),
                        )?;
                        (FilterKind::Gaussian, 1.5)
                    }
                };
                let xr = ps.float("xradius", def)?;
                let yr = ps.float("yradius", def)?;
                if xr != yr {
                    self.warn(
                        &ps.file.clone(),
                        ps.line_of("xradius").unwrap_or(1),
                        "PixelFilter: different x and y radii; the larger is used",
                    )?;
                }
                let s = ps.float("sigma", 0.5)?;
                for p in &ps.params {
                    p.used.set(true);
                }
                (kind, xr.max(yr), s)
            }
            None => (FilterKind::Gaussian, 1.5, 0.5),
        };
        let image = ImageDesc {
            width: width as u32,
            height: height as u32,
            spp,
            seed: 0,
            sampler,
            filter,
            filter_radius: Some(filter_radius),
            gaussian_sigma: sigma,
            exposure: 0.0,
            tonemap: Tonemap::Clamp,
            output,
            crop_window,
        };
        // rackfocus's Russian roulette default differs from pbrt-v4's (which starts after
        // the first bounce); both are unbiased.
        let render = RenderDesc {
            max_depth,
            outputs: Vec::new(),
            environment_nee: EnvNee::Auto,
            rr_depth: 3,
        };
        Ok(SceneFile {
            camera: Some(camera),
            image,
            render,
            environment: self.environment.take(),
            materials: std::mem::take(&mut self.materials),
            shapes: std::mem::take(&mut self.shapes),
            lights: std::mem::take(&mut self.lights),
            textures: std::mem::take(&mut self.texture_descs),
        })
    }
}

/// A shape of an object definition placed by an instance transform.
fn transform_shape(s: &ShapeDesc, xf: &DMat4) -> ShapeDesc {
    let tp = |p: &V3| xf.transform_point3(DVec3::from_array(*p)).to_array();
    match s {
        ShapeDesc::TriangleMesh {
            positions,
            indices,
            uvs,
            normals,
            material,
            emission,
            emission_two_sided,
            ..
        } => {
            let nxf = xf.inverse().transpose();
            let swap = xf.determinant() < 0.0 && normals.is_none();
            ShapeDesc::TriangleMesh {
                uvs: uvs.clone(),
                positions: positions.iter().map(tp).collect(),
                indices: if swap {
                    indices.iter().map(|t| [t[0], t[2], t[1]]).collect()
                } else {
                    indices.clone()
                },
                normals: normals.as_ref().map(|ns| {
                    ns.iter()
                        .map(|n| {
                            nxf.transform_vector3(DVec3::from_array(*n))
                                .normalize_or_zero()
                                .to_array()
                        })
                        .collect()
                }),
                material: material.clone(),
                emission: *emission,
                emission_two_sided: *emission_two_sided,
                scale: None,
                rotate: None,
                translate: None,
            }
        }
        ShapeDesc::Sphere {
            center,
            radius,
            material,
            emission,
            emission_two_sided,
        } => {
            let s = (xf.transform_vector3(DVec3::X).length()
                + xf.transform_vector3(DVec3::Y).length()
                + xf.transform_vector3(DVec3::Z).length())
                / 3.0;
            ShapeDesc::Sphere {
                center: tp(center),
                radius: radius * s,
                material: material.clone(),
                emission: *emission,
                emission_two_sided: *emission_two_sided,
            }
        }
        other => unreachable!("the importer only makes spheres and triangle meshes, not {other:?}"),
    }
}
