//! Materials, textures and lights.

use super::params::{err, ParamSet};
use super::{origin, spectrum, Importer};
use crate::format::LayeredMis;
use crate::format::{
    Emission, EnvironmentDesc, LightDesc, MaterialDesc, MixValue, RoughnessMap, TextureDesc,
};
use crate::SceneError;
use glam::DVec3;
use std::path::Path;

impl Importer<'_> {
    /// A reflectance: a colour, or the native texture a pbrt texture became.
    pub(super) fn reflectance(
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
            Some(
                ps.colour(name, false)?
                    .map_or(default, |c| c.map(|v| v.clamp(0.0, 1.0))),
            ),
            None,
        ))
    }

    /// `Texture "name" "spectrum" "checkerboard" | "imagemap" | "constant" | "scale" |
    /// "mix"`, and float textures (`floats.rs`).
    pub(super) fn texture(
        &mut self,
        path: &Path,
        name: &str,
        ty: &str,
        class: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<(), SceneError> {
        if ty == "float" {
            return self.float_texture(path, name, class, ps, line);
        }
        let desc = match class {
            "checkerboard" => {
                let (su, sv, du, dv) = self.uv_mapping(path, name, ps, line)?;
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
                let mapping = self.uv_mapping(path, name, ps, line)?;
                self.image_desc(path, name, ps, line, mapping)?
            }
            "scale" => return self.scale_texture(path, name, ps, line),
            "mix" => {
                let colour = |this: &mut Self, p: &str, default: f64| {
                    Ok::<_, SceneError>(
                        match this.reflectance(path, ps, p, [default; 3], line)? {
                            (_, Some(key)) => MixValue::Texture(key),
                            (c, None) => MixValue::Colour(c.unwrap_or([default; 3])),
                        },
                    )
                };
                TextureDesc::Mix {
                    tex1: colour(self, "tex1", 0.0)?,
                    tex2: colour(self, "tex2", 1.0)?,
                    amount: self.mix_amount(path, ps, line)?,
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
        self.add_texture(name, desc, (path, line), false);
        Ok(())
    }

    /// A texture's (u, v) mapping: `uscale`, `vscale`, `udelta`, `vdelta` (another mapping
    /// is warned of and read as "uv").
    pub(super) fn uv_mapping(
        &mut self,
        path: &Path,
        name: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<(f64, f64, f64, f64), SceneError> {
        let mapping = ps.string("mapping")?.unwrap_or_else(|| "uv".into());
        if mapping != "uv" {
            self.warn(
                path,
                line,
                format!("Texture \"{name}\": mapping \"{mapping}\" is read as \"uv\""),
            )?;
        }
        Ok((
            ps.float("uscale", 1.0)?,
            ps.float("vscale", 1.0)?,
            ps.float("udelta", 0.0)?,
            ps.float("vdelta", 0.0)?,
        ))
    }

    /// An image texture's `encoding`, pbrt-v4's "sRGB", "linear" or "gamma G", for the
    /// native format (`None`: the default; a floating-point file ignores it, as pbrt-v4
    /// does); another is refused, as pbrt-v4 refuses it.
    fn image_encoding(
        &mut self,
        path: &Path,
        name: &str,
        file: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<Option<String>, SceneError> {
        let Some(encoding) = ps.string("encoding")? else {
            return Ok(None);
        };
        if crate::images::Encoding::parse(&encoding).is_none() {
            return Err(err(
                path,
                ps.line_of("encoding").unwrap_or(line),
                format!(
                    "Texture \"{name}\": {encoding}: unknown color encoding (\"sRGB\", \"linear\" \
                     or \"gamma <value>\")"
                ),
            ));
        }
        let lower = file.to_ascii_lowercase();
        let float = [".exr", ".pfm", ".hdr"].iter().any(|e| lower.ends_with(e));
        Ok((!float && encoding != "sRGB").then_some(encoding))
    }

    /// An `imagemap` texture: `filename`, `scale`, `invert`, `encoding`, pbrt-v4's default
    /// filter (bilinear) and wrapping (repeat); another wrapping is warned of.
    pub(super) fn image_desc(
        &mut self,
        path: &Path,
        name: &str,
        ps: &ParamSet,
        line: usize,
        (su, sv, du, dv): (f64, f64, f64, f64),
    ) -> Result<TextureDesc, SceneError> {
        let f = ps.string("filename")?.ok_or_else(|| {
            err(
                path,
                line,
                format!("Texture \"{name}\": imagemap needs \"string filename\""),
            )
        })?;
        let scale = ps.float("scale", 1.0)?;
        let invert = ps.bool("invert", false)?;
        // pbrt-v4's trilinear and EWA filters differ from its bilinear default only where
        // a texel is smaller than a pixel (MIP levels): bilinear is used for all of them.
        let _ = ps.string("filter");
        if let Some(wrap) = ps.string("wrap")? {
            if wrap != "repeat" {
                self.warn(
                    path,
                    ps.line_of("wrap").unwrap_or(line),
                    format!(
                        "Texture \"{name}\": \"wrap\" \"{wrap}\" is not supported; the image repeats"
                    ),
                )?;
            }
        }
        let encoding = self.image_encoding(path, name, &f, ps, line)?;
        Ok(TextureDesc::Image {
            file: f,
            scale,
            invert,
            encoding,
            uscale: su,
            vscale: sv,
            udelta: du,
            vdelta: dv,
        })
    }

    pub(super) fn material(
        &mut self,
        path: &Path,
        ty: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<MaterialDesc, SceneError> {
        let displacement = self.displacement(path, ps, line)?;
        let mut desc = self.material_of(path, ty, ps, line)?;
        match (desc.displacement_mut(), displacement) {
            (Some(slot), d) => *slot = d,
            (None, Some(_)) => self.warn(
                path,
                ps.line_of("displacement").unwrap_or(line),
                format!(
                    "material \"{ty}\": \"displacement\" is not supported here and was ignored"
                ),
            )?,
            (None, None) => {}
        }
        Ok(desc)
    }

    /// A material's pbrt-v4 `displacement`: the float texture that bump-maps it (a number
    /// displaces nothing a bump map can show).
    fn displacement(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
    ) -> Result<Option<String>, SceneError> {
        if ps.line_of("displacement").is_none() {
            return Ok(None);
        }
        Ok(
            match self.float_or_texture(path, ps, "displacement", 0.0, line)? {
                super::floats::Float::Texture(k) => Some(k),
                super::floats::Float::Value(_) => None,
            },
        )
    }

    fn material_of(
        &mut self,
        path: &Path,
        ty: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<MaterialDesc, SceneError> {
        Ok(match ty {
            "diffuse" => {
                let (albedo, texture) =
                    self.reflectance(path, ps, "reflectance", [0.5; 3], line)?;
                MaterialDesc::Diffuse {
                    albedo,
                    texture,
                    displacement_texture: None,
                }
            }
            "coateddiffuse" => {
                let (albedo, texture) =
                    self.reflectance(path, ps, "reflectance", [0.5; 3], line)?;
                let rough = self.prefixed_alpha(path, ps, ("coateddiffuse", ""), line)?;
                let ior = ps.float("eta", 1.5)?;
                let (thickness, max_depth, samples) =
                    self.coat_layers(path, ps, ty, ("eta", ior), line)?;
                MaterialDesc::CoatedDiffuse {
                    displacement_texture: None,
                    albedo,
                    texture,
                    roughness: rough.native(),
                    ior,
                    thickness,
                    max_depth,
                    samples,
                    mis: LayeredMis::PbrtV4,
                    roughness_texture: rough.texture,
                    roughness_map: rough.map,
                }
            }
            "coatedconductor" => self.coated_conductor(path, ps, line)?,
            "diffusetransmission" => self.diffuse_transmission(path, ps, line)?,
            "hair" => self.hair(path, ps, line)?,
            "mix" => self.mix(path, ps, line)?,
            "conductor" => {
                let rough = self.prefixed_alpha(path, ps, ("conductor", ""), line)?;
                // Our roughness r has alpha = r^2.
                let roughness = rough.native();
                if let Some(a) = ps.colour("reflectance", false)? {
                    MaterialDesc::Conductor {
                        displacement_texture: None,
                        albedo: Some(a.map(|v| v.clamp(0.0, 1.0))),
                        eta: None,
                        k: None,
                        eta_spectrum: None,
                        k_spectrum: None,
                        roughness,
                        roughness_texture: rough.texture,
                        roughness_map: rough.map,
                    }
                } else {
                    let eta = ps.index_rgb("eta")?.unwrap_or(COPPER_ETA);
                    let k = ps.index_rgb("k")?.unwrap_or(COPPER_K);
                    // Sampled spectra are kept whole for the spectral mode, both or neither.
                    let (eta_spectrum, k_spectrum) = match (ps.sampled("eta"), ps.sampled("k")) {
                        (Some(e), Some(k)) => (Some(e), Some(k)),
                        _ => (None, None),
                    };
                    MaterialDesc::Conductor {
                        displacement_texture: None,
                        albedo: None,
                        eta: Some(eta),
                        k: Some(k),
                        eta_spectrum,
                        k_spectrum,
                        roughness,
                        roughness_texture: rough.texture,
                        roughness_map: rough.map,
                    }
                }
            }
            "dielectric" | "thindielectric" => {
                // A float, or a named glass spectrum (its index at the d line).
                let ior = ps.index_rgb("eta")?.map_or(1.5, |c| c[1]);
                if ior <= 0.0 {
                    return Err(err(
                        path,
                        ps.line_of("eta").unwrap_or(line),
                        format!("dielectric: eta must be > 0 (got {ior})"),
                    ));
                }
                // The index as a spectrum, for the spectral mode to disperse light by: a
                // named glass's or a sampled one that varies (pbrt-v4 disperses by any
                // spectrum but a constant; a flat one bends every wavelength alike).
                let ior_spectrum = ps
                    .sampled("eta")
                    .or_else(|| {
                        ps.spectrum_name("eta")
                            .and_then(spectrum::glass_index_spectrum)
                    })
                    .filter(|p| p.iter().any(|q| q[1] != p[0][1]));
                if let Some(q) = ior_spectrum.iter().flatten().find(|q| q[1] <= 0.0) {
                    return Err(err(
                        path,
                        ps.line_of("eta").unwrap_or(line),
                        format!("dielectric: eta must be > 0 (got {} at {} nm)", q[1], q[0]),
                    ));
                }
                let thin = ty == "thindielectric";
                // pbrt-v4's thin dielectric is smooth: it reads no roughness.
                let rough = if thin {
                    Roughness {
                        alpha: 0.0,
                        texture: None,
                        map: RoughnessMap::default(),
                    }
                } else {
                    self.prefixed_alpha(path, ps, ("dielectric", ""), line)?
                };
                MaterialDesc::Dielectric {
                    displacement_texture: None,
                    ior,
                    ior_spectrum,
                    tint: None,
                    thin,
                    roughness: rough.native(),
                    roughness_texture: rough.texture,
                    roughness_map: rough.map,
                }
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
                    displacement_texture: None,
                    albedo: Some([0.5; 3]),
                    texture: None,
                }
            }
        })
    }

    /// pbrt-v4's `hair`: the absorption from `sigma_a`, else `reflectance` (or `color`),
    /// else the melanin concentrations, else pbrt-v4's brown (eumelanin 1.3); the ones
    /// passed over are warned of, as pbrt-v4 does.
    fn hair(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
    ) -> Result<MaterialDesc, SceneError> {
        let sigma_a = ps.colour("sigma_a", false)?;
        let reflectance = match ps.colour("reflectance", false)? {
            Some(c) => Some(c),
            None => ps.colour("color", false)?,
        };
        let eumelanin = ps.float_opt("eumelanin")?.map(|v| v.0);
        let pheomelanin = ps.float_opt("pheomelanin")?.map(|v| v.0);
        let melanin = eumelanin.is_some() || pheomelanin.is_some();
        let given = if sigma_a.is_some() {
            Some("sigma_a")
        } else if reflectance.is_some() {
            Some("reflectance")
        } else {
            None
        };
        if let Some(g) = given {
            let passed = [
                (reflectance.is_some() && g == "sigma_a", "reflectance"),
                (melanin, "eumelanin/pheomelanin"),
            ];
            for (_, name) in passed.iter().filter(|(p, _)| *p) {
                self.warn(
                    path,
                    line,
                    format!("hair: \"{name}\" is ignored since \"{g}\" was given (as in pbrt-v4)"),
                )?;
            }
        }
        Ok(MaterialDesc::Hair {
            sigma_a,
            reflectance: if sigma_a.is_some() { None } else { reflectance },
            eumelanin: if given.is_some() { None } else { eumelanin },
            pheomelanin: if given.is_some() { None } else { pheomelanin },
            eta: ps.float("eta", 1.55)?,
            beta_m: ps.float("beta_m", 0.3)?.clamp(0.0, 1.0),
            beta_n: ps.float("beta_n", 0.3)?.clamp(0.0, 1.0),
            alpha: ps.float("alpha", 2.0)?,
        })
    }

    pub(super) fn light(
        &mut self,
        path: &Path,
        ty: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<(), SceneError> {
        self.check_placement(path, &format!("LightSource \"{ty}\""), line)?;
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
                let i = ps
                    .emission("I", scale)?
                    .unwrap_or(Emission::Rgb([scale; 3]));
                let from = DVec3::from_array(ps.point3("from", [0.0; 3])?);
                self.lights.push(LightDesc::Point {
                    position: ctm.transform_point3(from).to_array(),
                    intensity: i,
                });
            }
            "spot" => {
                let i = ps
                    .emission("I", scale)?
                    .unwrap_or(Emission::Rgb([scale; 3]));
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
                let l = ps
                    .emission("L", scale)?
                    .unwrap_or(Emission::Rgb([scale; 3]));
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
                        layout: rackfocus_core::light::EnvLayout::Octahedral,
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
                    let l = ps.emission("L", 1.0)?.unwrap_or(Emission::Rgb([1.0; 3]));
                    self.environment = Some(EnvironmentDesc {
                        radiance: Some(l),
                        map: None,
                        scale,
                        rotation: 0.0,
                        layout: rackfocus_core::light::EnvLayout::Equirect,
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
}

/// pbrt-v4's default conductor, copper: its eta and k at 650/550/450 nm.
const COPPER_ETA: [f64; 3] = [0.200, 0.924, 1.102];
const COPPER_K: [f64; 3] = [3.912, 2.452, 2.142];

impl Importer<'_> {
    /// The layered walk's parameters of a coated material `what` (`thickness`, `maxdepth`,
    /// `nsamples`), checked with the coat's index `ior` (read from parameter `eta_name`);
    /// a coat medium (`albedo`, `g`) is warned of and left out.
    fn coat_layers(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        what: &str,
        (eta_name, ior): (&str, f64),
        line: usize,
    ) -> Result<(f64, u32, u32), SceneError> {
        let thickness = ps.float("thickness", 0.01)?;
        let max_depth = ps.int("maxdepth", 10)?;
        let samples = ps.int("nsamples", 1)?;
        for (name, ok, want) in [
            (eta_name, ior > 0.0, "> 0"),
            ("thickness", thickness > 0.0, "> 0"),
            ("maxdepth", (1..=100).contains(&max_depth), "in 1..=100"),
            ("nsamples", (1..=100).contains(&samples), "in 1..=100"),
        ] {
            if !ok {
                return Err(err(
                    path,
                    ps.line_of(name).unwrap_or(line),
                    format!("{what}: \"{name}\" must be {want}"),
                ));
            }
        }
        if ps.colour("albedo", false)?.is_some_and(|a| a != [0.0; 3]) {
            self.warn(
                path,
                ps.line_of("albedo").unwrap_or(line),
                format!(
                    "{what}: a scattering medium in the coat (\"albedo\") is not supported; \
                     the coat is clear"
                ),
            )?;
        }
        let _ = ps.float("g", 0.0);
        Ok((thickness, max_depth as u32, samples as u32))
    }
}

/// A material's roughness as pbrt-v4 gives it: a Trowbridge-Reitz alpha, or the float
/// texture that gives the roughness at each hit and how its value becomes an alpha.
pub(super) struct Roughness {
    pub alpha: f64,
    pub texture: Option<String>,
    pub map: RoughnessMap,
}

impl Roughness {
    /// The native format's roughness (alpha = roughness^2; 0 when a texture gives it).
    fn native(&self) -> f64 {
        self.alpha.sqrt().min(1.0)
    }
}

impl Importer<'_> {
    /// The roughness from `PREFIXroughness` (or its u and v parts, averaged) with
    /// `remaproughness`. `what` names the material in the warning that anisotropic
    /// roughness is averaged (and, for textures, that u's is used).
    fn prefixed_alpha(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        (what, prefix): (&str, &str),
        line: usize,
    ) -> Result<Roughness, SceneError> {
        use super::floats::Float;
        let r = self.float_or_texture(path, ps, &format!("{prefix}roughness"), 0.0, line)?;
        let part = |this: &mut Self, n: String| match ps.line_of(&n) {
            Some(_) => this.float_or_texture(path, ps, &n, 0.0, line),
            None => Ok(r.clone()),
        };
        let u = part(self, format!("{prefix}uroughness"))?;
        let v = part(self, format!("{prefix}vroughness"))?;
        let remap = ps.bool("remaproughness", true)?;
        let map = if remap {
            RoughnessMap::Sqrt
        } else {
            RoughnessMap::Identity
        };
        let to_alpha = |x: f64| if remap { x.max(0.0).sqrt() } else { x.max(0.0) };
        let aniso = match (&u, &v) {
            (Float::Value(a), Float::Value(b)) => (a - b).abs() > 1e-9,
            (a, b) => a != b,
        };
        if aniso {
            let how = if matches!((&u, &v), (Float::Value(_), Float::Value(_))) {
                "averaged"
            } else {
                "read from the u roughness"
            };
            self.warn(
                path,
                line,
                format!("{what}: anisotropic roughness is {how}"),
            )?;
        }
        Ok(match (u, v) {
            (Float::Value(a), Float::Value(b)) => Roughness {
                alpha: (to_alpha(a) + to_alpha(b)) * 0.5,
                texture: None,
                // No texture to map: the native default, which convert leaves out.
                map: RoughnessMap::Square,
            },
            (Float::Texture(k), _) | (Float::Value(_), Float::Texture(k)) => Roughness {
                alpha: 0.0,
                texture: Some(k),
                map,
            },
        })
    }
}

impl Importer<'_> {
    /// pbrt-v4's `coatedconductor`: `interface.*` for the coat, `conductor.*` (or
    /// `reflectance`) for the metal.
    fn coated_conductor(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
    ) -> Result<MaterialDesc, SceneError> {
        let what = "coatedconductor";
        let coat = self.prefixed_alpha(path, ps, (what, "interface."), line)?;
        let metal = self.prefixed_alpha(path, ps, (what, "conductor."), line)?;
        let ior = ps.index_rgb("interface.eta")?.map_or(1.5, |c| c[1]);
        let (thickness, max_depth, samples) =
            self.coat_layers(path, ps, "coatedconductor", ("interface.eta", ior), line)?;
        let (albedo, eta, k) = match ps.colour("reflectance", false)? {
            Some(r) => (Some(r.map(|v| v.clamp(0.0, 1.0))), None, None),
            None => (
                None,
                Some(ps.index_rgb("conductor.eta")?.unwrap_or(COPPER_ETA)),
                Some(ps.index_rgb("conductor.k")?.unwrap_or(COPPER_K)),
            ),
        };
        Ok(MaterialDesc::CoatedConductor {
            displacement_texture: None,
            roughness: coat.native(),
            ior,
            thickness,
            max_depth,
            samples,
            mis: LayeredMis::PbrtV4,
            albedo,
            eta,
            k,
            metal_roughness: metal.native(),
            // One `remaproughness` maps both (its Square when neither has a texture).
            roughness_map: if coat.texture.is_some() {
                coat.map
            } else {
                metal.map
            },
            roughness_texture: coat.texture,
            metal_roughness_texture: metal.texture,
        })
    }
}

impl Importer<'_> {
    /// pbrt-v4's `diffusetransmission`: `reflectance` and `transmittance` (0.25 each) times
    /// `scale`.
    fn diffuse_transmission(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
    ) -> Result<MaterialDesc, SceneError> {
        let scale = ps.float("scale", 1.0)?;
        if !(scale >= 0.0 && scale.is_finite()) {
            return Err(err(
                path,
                ps.line_of("scale").unwrap_or(line),
                format!("diffusetransmission: \"scale\" must be >= 0 (got {scale})"),
            ));
        }
        let (r, r_texture) = self.reflectance(path, ps, "reflectance", [0.25; 3], line)?;
        let (t, t_texture) = self.reflectance(path, ps, "transmittance", [0.25; 3], line)?;
        let (r, t) = (r.unwrap_or([0.25; 3]), t.unwrap_or([0.25; 3]));
        if r_texture.is_none() && t_texture.is_none() {
            // Scaled here, as before textures were read (the same bits).
            let scaled = |c: [f64; 3]| c.map(|v| (v * scale).clamp(0.0, 1.0));
            return Ok(MaterialDesc::DiffuseTransmission {
                displacement_texture: None,
                reflectance: scaled(r),
                transmittance: scaled(t),
                reflectance_texture: None,
                transmittance_texture: None,
                scale: 1.0,
            });
        }
        Ok(MaterialDesc::DiffuseTransmission {
            displacement_texture: None,
            reflectance: r,
            transmittance: t,
            reflectance_texture: r_texture,
            transmittance_texture: t_texture,
            scale,
        })
    }

    /// pbrt-v4's `mix` of two named materials, by a number or a float texture.
    fn mix(&mut self, path: &Path, ps: &ParamSet, line: usize) -> Result<MaterialDesc, SceneError> {
        let Some((names, names_line)) = ps.strings("materials", 2)? else {
            return Err(err(
                path,
                line,
                "mix: needs \"string materials\" [ \"a\" \"b\" ]",
            ));
        };
        let mut keys = [String::new(), String::new()];
        for (k, n) in names.iter().enumerate() {
            keys[k] = match self.named_materials.get(n) {
                Some(key) => key.clone(),
                None => {
                    return Err(err(
                        path,
                        names_line,
                        format!("mix: no material named \"{n}\""),
                    ))
                }
            };
        }
        let (amount, amount_texture) = match self.float_or_texture(path, ps, "amount", 0.5, line)? {
            super::floats::Float::Value(a) => (a, None),
            super::floats::Float::Texture(k) => (0.5, Some(k)),
        };
        if !(0.0..=1.0).contains(&amount) {
            return Err(err(
                path,
                ps.line_of("amount").unwrap_or(line),
                format!("mix: \"amount\" must lie in [0, 1] (got {amount})"),
            ));
        }
        Ok(MaterialDesc::Mix {
            materials: keys,
            amount,
            amount_texture,
        })
    }

    /// pbrt-v4's `scale` texture, `tex` times `scale`: of an image or checkerboard texture,
    /// the same texture scaled; of a colour, a constant.
    fn scale_texture(
        &mut self,
        path: &Path,
        name: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<(), SceneError> {
        let s = if ps.is_texture("scale") {
            let _ = ps.string("scale");
            self.warn(
                path,
                ps.line_of("scale").unwrap_or(line),
                format!(
                    "Texture \"{name}\": a texture-valued \"scale\" is not supported; 1 is used"
                ),
            )?;
            1.0
        } else {
            ps.float("scale", 1.0)?
        };
        if !(s >= 0.0 && s.is_finite()) {
            return Err(err(
                path,
                ps.line_of("scale").unwrap_or(line),
                format!("Texture \"{name}\": \"scale\" must be >= 0 (got {s})"),
            ));
        }
        let (c, key) = self.reflectance(path, ps, "tex", [1.0; 3], line)?;
        self.report_unused(path, &format!("Texture \"{name}\""), ps)?;
        let Some(base) = key.and_then(|k| self.texture_descs.get(&k).cloned()) else {
            let c = c.unwrap_or([1.0; 3]).map(|v| (v * s).clamp(0.0, 1.0));
            self.const_textures.insert(name.to_string(), c);
            return Ok(());
        };
        let desc = self.scaled(path, name, base, s, line)?;
        self.add_texture(name, desc, (path, line), false);
        Ok(())
    }

    /// The native texture `tex:NAME` (`ftex:NAME` for a float texture) a pbrt texture
    /// becomes, and where it came from.
    pub(super) fn add_texture(
        &mut self,
        name: &str,
        desc: TextureDesc,
        at: (&Path, usize),
        float: bool,
    ) {
        let key = format!("{}:{name}", if float { "ftex" } else { "tex" });
        let file = match &desc {
            TextureDesc::Image { file, .. } => Some(self.base.join(file)),
            TextureDesc::Checkerboard { .. } | TextureDesc::Mix { .. } => None,
        };
        let what = format!("Texture \"{name}\"");
        let kind = origin::Kind::Texture;
        self.origins
            .record(format!("textures.{key}"), at, what, kind, file);
        self.texture_descs.insert(key.clone(), desc);
        if float {
            self.float_textures.insert(name.to_string(), key);
        } else {
            self.textures.insert(name.to_string(), key);
        }
    }
}
