//! Directives: the transform stack, attributes, includes, instances, and the typed
//! directives dispatched to their readers.

use super::lexer::{Tok, Token};
use super::params::Values;
use super::params::{err, ParamSet};
use super::shapes::transform_shape;
use super::spectrum;
use super::{lexer, motion, origin, params, word, Importer, ObjectDef};
use crate::format::{Emission, InstanceDesc, MaterialDesc, ObjectDesc, ShapeDesc};
use crate::SceneError;
use glam::{DMat4, DVec3};
use std::path::Path;

impl Importer<'_> {
    pub(super) fn run_file(&mut self, path: &Path, bytes: &[u8]) -> Result<(), SceneError> {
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

    pub(super) fn nums<const N: usize>(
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

    pub(super) fn string_arg(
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

    pub(super) fn directive(
        &mut self,
        path: &Path,
        toks: &[Token],
        i: &mut usize,
        dir: &str,
        line: usize,
    ) -> Result<(), SceneError> {
        self.check_block(path, dir, line)?;
        if self.transform(path, toks, i, dir, line)?
            || self.block(path, toks, i, dir, line)?
            || self.named(path, toks, i, dir, line)?
            || self.unsupported(path, toks, i, dir, line)?
        {
            return Ok(());
        }
        match dir {
            "Camera" | "Film" | "Sampler" | "Integrator" | "PixelFilter" | "Shape" | "Material"
            | "LightSource" | "AreaLightSource" | "Accelerator" | "ColorSpace"
            | "MakeNamedMedium" => {
                let ty = Self::string_arg(path, toks, i, dir, line)?;
                let ps = self.spectrum_files(path, params::parse(path, toks, i)?)?;
                self.typed(path, dir, &ty, ps, line)?;
            }
            other => return Err(err(path, line, format!("unknown directive `{other}`"))),
        }
        Ok(())
    }

    /// The transform directives: each changes the current transformation matrix or a named one.
    fn transform(
        &mut self,
        path: &Path,
        toks: &[Token],
        i: &mut usize,
        dir: &str,
        line: usize,
    ) -> Result<bool, SceneError> {
        match dir {
            "Identity" => self.set_active(DMat4::IDENTITY),
            "Translate" => {
                let [x, y, z] = Self::nums::<3>(path, toks, i, dir, line)?;
                self.concat_active(DMat4::from_translation(DVec3::new(x, y, z)));
            }
            "Scale" => {
                let [x, y, z] = Self::nums::<3>(path, toks, i, dir, line)?;
                self.concat_active(DMat4::from_scale(DVec3::new(x, y, z)));
            }
            "Rotate" => {
                let [a, x, y, z] = Self::nums::<4>(path, toks, i, dir, line)?;
                let axis = DVec3::new(x, y, z);
                if axis.length() == 0.0 {
                    return Err(err(path, line, "Rotate about a zero axis"));
                }
                self.concat_active(DMat4::from_axis_angle(axis.normalize(), a.to_radians()));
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
                self.concat_active(world_from_camera.inverse());
            }
            "Transform" | "ConcatTransform" => {
                let m = Self::nums::<16>(path, toks, i, dir, line)?;
                // pbrt-v4 transposes the row-major list: the list is column-major.
                let t = DMat4::from_cols_array(&m);
                // pbrt-v4 takes a singular matrix (it may sit over an empty group); what is
                // placed under one is refused where it is placed.
                if !t.is_finite() {
                    return Err(err(path, line, format!("{dir}: the matrix is not finite")));
                }
                if dir == "Transform" {
                    self.set_active(t);
                } else {
                    self.concat_active(t);
                }
            }
            "CoordinateSystem" => {
                let n = Self::string_arg(path, toks, i, dir, line)?;
                self.named_cs.insert(n, [self.gs.ctm, self.gs.ctm_end]);
            }
            "CoordSysTransform" => {
                let n = Self::string_arg(path, toks, i, dir, line)?;
                match self.named_cs.get(&n) {
                    Some(m) => [self.gs.ctm, self.gs.ctm_end] = *m,
                    None => self.warn(
                        path,
                        line,
                        format!("CoordSysTransform: no coordinate system named \"{n}\""),
                    )?,
                }
            }
            "ReverseOrientation" => self.gs.reverse_orientation = !self.gs.reverse_orientation,
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// The directives that open or close a block, read another file or place an object.
    fn block(
        &mut self,
        path: &Path,
        toks: &[Token],
        i: &mut usize,
        dir: &str,
        line: usize,
    ) -> Result<bool, SceneError> {
        match dir {
            "WorldBegin" => {
                self.in_world = true;
                self.named_cs.insert("world".into(), [DMat4::IDENTITY; 2]);
                (self.gs.ctm, self.gs.ctm_end) = (DMat4::IDENTITY, DMat4::IDENTITY);
                self.gs.active = motion::ALL;
            }
            "WorldEnd" => {}
            "AttributeBegin" | "TransformBegin" => {
                self.stack.push((self.gs.clone(), path.to_path_buf(), line));
            }
            "AttributeEnd" | "TransformEnd" => match self.stack.pop() {
                Some((gs, _, _)) => {
                    if dir == "TransformEnd" {
                        (self.gs.ctm, self.gs.ctm_end) = (gs.ctm, gs.ctm_end);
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
                match self.stack.pop() {
                    Some((gs, begin_path, begin_line)) => {
                        self.gs = gs;
                        let at = (begin_path, begin_line);
                        self.objects.insert(n, ObjectDef { shapes, at });
                    }
                    None => return Err(err(path, line, "ObjectEnd without ObjectBegin")),
                }
            }
            "ObjectInstance" => {
                let n = Self::string_arg(path, toks, i, dir, line)?;
                self.check_placement(path, "ObjectInstance", line)?;
                let Some(obj) = self.objects.get(&n) else {
                    return Err(err(
                        path,
                        line,
                        format!("ObjectInstance: no object named \"{n}\""),
                    ));
                };
                let emits = obj.shapes.iter().any(|s| self.emits(s));
                if emits && self.moving() {
                    self.warn(
                        path,
                        line,
                        format!(
                            "ObjectInstance \"{n}\" has area lights, which cannot move: it \
                             stays at the start time's transform"
                        ),
                    )?;
                }
                let obj = &self.objects[&n];
                if !emits {
                    if self.moving() {
                        let ends = [self.gs.ctm, self.gs.ctm_end];
                        self.warn_mirrored(path, line, "an ObjectInstance", ends)?;
                    }
                    self.instance(path, line, &n);
                    return Ok(true);
                }
                // An object with area lights is copied into the scene, as pbrt-v4 does not
                // instance area lights either.
                self.instanced_triangles = instance_budget(
                    path,
                    line,
                    &n,
                    self.instanced_triangles,
                    obj.shapes.iter().map(shape_triangles).sum(),
                )?;
                let xf = self.gs.ctm;
                let inst: Vec<ShapeDesc> =
                    obj.shapes.iter().map(|s| transform_shape(s, &xf)).collect();
                for i in self.shapes.len()..self.shapes.len() + inst.len() {
                    let (k, w) = (origin::Kind::Shape, format!("ObjectInstance \"{n}\""));
                    self.origins
                        .record(format!("shapes[{i}]"), (path, line), w, k, None);
                }
                self.shapes.extend(inst);
            }
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// Named materials and textures.
    fn named(
        &mut self,
        path: &Path,
        toks: &[Token],
        i: &mut usize,
        dir: &str,
        line: usize,
    ) -> Result<bool, SceneError> {
        match dir {
            "MakeNamedMaterial" => {
                let name = Self::string_arg(path, toks, i, dir, line)?;
                let ps = self.spectrum_files(path, params::parse(path, toks, i)?)?;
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
                self.origins.record(
                    format!("materials.{key}"),
                    (path, line),
                    format!("MakeNamedMaterial \"{name}\""),
                    origin::Kind::Material,
                    None,
                );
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
                let ps = self.spectrum_files(path, params::parse(path, toks, i)?)?;
                self.texture(path, &name, &ty, &class, &ps, line)?;
            }
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// Directives read past with a warning: what they set is not supported.
    fn unsupported(
        &mut self,
        path: &Path,
        toks: &[Token],
        i: &mut usize,
        dir: &str,
        line: usize,
    ) -> Result<bool, SceneError> {
        match dir {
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
                let inside = Self::string_arg(path, toks, i, dir, line)?;
                let mut outside = None;
                if let Some(Token {
                    tok: Tok::Str(s), ..
                }) = toks.get(*i)
                {
                    outside = Some(s.clone());
                    *i += 1;
                }
                self.medium_interface(path, (inside, outside), line);
            }
            "TransformTimes" => {
                let [start, end] = Self::nums::<2>(path, toks, i, dir, line)?;
                self.transform_times(path, line, start, end)?;
            }
            "ActiveTransform" => {
                let w = toks.get(*i).and_then(word).unwrap_or("").to_string();
                *i += 1;
                self.active_transform(path, line, &w)?;
            }
            _ => return Ok(false),
        }
        Ok(true)
    }

    pub(super) fn typed(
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
                self.check_placement(path, "Camera", line)?;
                let ends = [self.gs.ctm.inverse(), self.gs.ctm_end.inverse()];
                self.named_cs.insert("camera".into(), ends);
                self.media.camera = Some(self.gs.media.1.clone());
                let ends = [self.gs.ctm, self.gs.ctm_end];
                self.camera = Some((ps, ends, path.to_path_buf(), line));
                let what = "Camera \"perspective\"".to_string();
                self.origins.record(
                    "camera".into(),
                    (path, line),
                    what,
                    origin::Kind::Camera,
                    None,
                );
            }
            "Film" => {
                if ty != "rgb" {
                    self.warn(path, line, format!("Film \"{ty}\" is read as \"rgb\""))?;
                }
                self.film = Some(ps);
            }
            "Sampler" => self.sampler = Some((ty.to_string(), ps, line)),
            "Integrator" => self.integrator = Some((ty.to_string(), ps, line)),
            "PixelFilter" => self.filter = Some((ty.to_string(), ps, line)),
            "MakeNamedMedium" => self.make_medium(path, ty, ps, line)?,
            "Accelerator" | "ColorSpace" => {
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
                self.origins.record(
                    format!("materials.{key}"),
                    (path, line),
                    format!("Material \"{ty}\""),
                    origin::Kind::Material,
                    None,
                );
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
                let l = ps
                    .emission("L", scale)?
                    .unwrap_or(Emission::Rgb([scale; 3]));
                self.report_unused(path, "AreaLightSource", &ps)?;
                self.gs.area_light = Some((l, two));
            }
            "LightSource" => {
                if self.moving() {
                    self.warn(
                        path,
                        line,
                        format!(
                            "LightSource \"{ty}\" under two transforms (ActiveTransform): \
                             lights cannot move, it stays at the start time's transform"
                        ),
                    )?;
                }
                let n = self.lights.len();
                self.light(path, ty, &ps, line)?;
                let what = format!("LightSource \"{ty}\"");
                for i in n..self.lights.len() {
                    let (k, w) = (origin::Kind::Light, what.clone());
                    self.origins
                        .record(format!("lights[{i}]"), (path, line), w, k, None);
                }
                if ty == "infinite" {
                    let map = self.environment.as_ref().and_then(|e| e.map.as_ref());
                    let file = map.map(|m| self.base.join(m));
                    let k = origin::Kind::Environment;
                    self.origins
                        .record("environment".into(), (path, line), what, k, file);
                }
            }
            "Shape" => {
                let moved = self.moving_shapes(path, line, |im| im.shape(path, ty, &ps, line))?;
                if moved.is_some() {
                    self.report_unused(path, &format!("Shape \"{ty}\""), &ps)?;
                    return Ok(());
                }
                let shapes = self.shape(path, ty, &ps, line)?;
                self.report_unused(path, &format!("Shape \"{ty}\""), &ps)?;
                match &mut self.current_object {
                    Some((_, list)) => list.extend(shapes),
                    None => {
                        for i in self.shapes.len()..self.shapes.len() + shapes.len() {
                            let (k, w) = (origin::Kind::Shape, format!("Shape \"{ty}\""));
                            self.origins
                                .record(format!("shapes[{i}]"), (path, line), w, k, None);
                        }
                        self.shapes.extend(shapes);
                    }
                }
            }
            _ => unreachable!("typed() is called only for the directives listed"),
        }
        Ok(())
    }
}

/// Triangles a shape description makes: an inline mesh its indices, anything else one (a
/// mesh file's triangles are counted when the scene is built and the file is read).
impl Importer<'_> {
    /// An instance of object `n` (which has no area light): the object is written once,
    /// into `objects`, and each instance is its name and the transform.
    fn instance(&mut self, path: &Path, line: usize, n: &str) {
        if !self.instanced.contains_key(n) {
            let obj = &self.objects[n];
            let shapes = obj
                .shapes
                .iter()
                .map(|s| transform_shape(s, &DMat4::IDENTITY))
                .collect();
            let (p, l) = (obj.at.0.clone(), obj.at.1);
            self.origins.record(
                format!("objects.{n}"),
                (&p, l),
                format!("ObjectBegin \"{n}\""),
                origin::Kind::Shape,
                None,
            );
            self.instanced.insert(n.to_string(), ObjectDesc { shapes });
        }
        self.origins.record(
            format!("instances[{}]", self.instances.len()),
            (path, line),
            format!("ObjectInstance \"{n}\""),
            origin::Kind::Shape,
            None,
        );
        self.instances.push(InstanceDesc {
            object: n.to_string(),
            matrix: super::motion::rows(&self.gs.ctm),
            matrix_end: self.moving().then(|| super::motion::rows(&self.gs.ctm_end)),
        });
    }

    /// Whether a shape is an area light: its own emission, or an emissive material's.
    fn emits(&self, s: &ShapeDesc) -> bool {
        let ShapeDesc::Curve { material, .. } = s else {
            return self.emits_light(s);
        };
        matches!(self.materials.get(material),
            Some(MaterialDesc::Emissive { radiance, .. }) if *radiance != [0.0; 3])
    }

    /// `emits` of a shape that can carry an emission of its own.
    fn emits_light(&self, s: &ShapeDesc) -> bool {
        let (ShapeDesc::Sphere {
            emission, material, ..
        }
        | ShapeDesc::Quad {
            emission, material, ..
        }
        | ShapeDesc::Triangle {
            emission, material, ..
        }
        | ShapeDesc::Mesh {
            emission, material, ..
        }
        | ShapeDesc::TriangleMesh {
            emission, material, ..
        }) = s
        else {
            return false;
        };
        emission.is_some()
            || matches!(self.materials.get(material),
                Some(MaterialDesc::Emissive { radiance, .. }) if *radiance != [0.0; 3])
    }
}

fn shape_triangles(s: &ShapeDesc) -> u64 {
    match s {
        ShapeDesc::TriangleMesh { indices, .. } => indices.len() as u64,
        // Each segment is 2^split_depth pieces, each about a triangle's cost.
        ShapeDesc::Curve {
            points,
            split_depth,
            ..
        } => (points.len().saturating_sub(1) / 3) as u64 * (1u64 << (*split_depth).min(10)),
        _ => 1,
    }
}

/// The triangles instances make with one more of `tris`, refused past the budget.
fn instance_budget(
    path: &Path,
    line: usize,
    name: &str,
    so_far: u64,
    tris: u64,
) -> Result<u64, SceneError> {
    let total = so_far + tris;
    let max = rackfocus_core::limits::max_triangles();
    if total <= max {
        return Ok(total);
    }
    Err(err(
        path,
        line,
        format!(
            "ObjectInstance \"{name}\": instances would make {total} triangles ({tris} each), \
             more than the {max} the scene memory budget of {} holds (--max-scene-memory; \
             instances are copied, about {} bytes a triangle)",
            rackfocus_core::limits::human(rackfocus_core::limits::scene_memory()),
            rackfocus_core::limits::BYTES_PER_TRIANGLE
        ),
    ))
}

impl Importer<'_> {
    /// Reads the spectrum files a parameter list names (`"spectrum eta" "spds/Au.eta.spd"`)
    /// into sampled spectra, so they are read as pbrt-v4's inline ones are. Named spectra
    /// stay names.
    pub(super) fn spectrum_files(
        &mut self,
        path: &Path,
        mut ps: ParamSet,
    ) -> Result<ParamSet, SceneError> {
        for p in &mut ps.params {
            let Values::Strs(s) = &p.values else { continue };
            if p.ty != "spectrum" || s.len() != 1 || spectrum::named_rgb(&s[0]).is_some() {
                continue;
            }
            let f = s[0].clone();
            let full = self.base.join(&f);
            let bytes = (self.read)(Path::new(&f)).map_err(|e| {
                err(
                    path,
                    p.line,
                    format!(
                        "parameter `{}`: \"{f}\" is no named spectrum, and as a spectrum file \
                         it cannot be read ({}: {e})",
                        p.name,
                        full.display()
                    ),
                )
            })?;
            let pairs = std::str::from_utf8(&bytes)
                .map_err(|_| "not text".to_string())
                .and_then(spectrum::read_spd)
                .map_err(|e| {
                    err(
                        path,
                        p.line,
                        format!(
                            "parameter `{}`: spectrum file {}: {e}",
                            p.name,
                            full.display()
                        ),
                    )
                })?;
            p.values = Values::Nums(pairs.iter().flat_map(|&(l, v)| [l, v]).collect());
            self.files.push((full, bytes));
        }
        Ok(ps)
    }
}

impl Importer<'_> {
    /// pbrt-v4's block rules, in its words: options only before WorldBegin, the scene only
    /// after it, no instance definitions or uses inside a definition.
    fn check_block(&self, path: &Path, dir: &str, line: usize) -> Result<(), SceneError> {
        const OPTIONS: [&str; 7] = [
            "Camera",
            "Film",
            "Sampler",
            "Integrator",
            "PixelFilter",
            "Accelerator",
            "WorldBegin",
        ];
        const WORLD: [&str; 10] = [
            "Shape",
            "Material",
            "MakeNamedMaterial",
            "NamedMaterial",
            "LightSource",
            "AreaLightSource",
            "Texture",
            "ObjectBegin",
            "ObjectEnd",
            "ObjectInstance",
        ];
        let msg = if self.in_world && OPTIONS.contains(&dir) {
            format!("Options cannot be set inside world block; \"{dir}\" not allowed.")
        } else if !self.in_world && WORLD.contains(&dir) {
            format!("Scene description must be inside world block; \"{dir}\" not allowed.")
        } else if self.current_object.is_some() && dir == "ObjectInstance" {
            "ObjectInstance can't be called inside instance definition".to_string()
        } else if self.current_object.is_some() && dir == "ObjectBegin" {
            "ObjectBegin called inside of instance definition".to_string()
        } else {
            return Ok(());
        };
        Err(err(path, line, msg))
    }

    /// Refuses to place a camera, shape or light under a singular transform.
    pub(super) fn check_placement(
        &self,
        path: &Path,
        what: &str,
        line: usize,
    ) -> Result<(), SceneError> {
        if self.gs.ctm.determinant() == 0.0 {
            return Err(err(
                path,
                line,
                format!("{what}: the current transformation matrix is singular"),
            ));
        }
        Ok(())
    }
}
