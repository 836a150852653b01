//! Textures and materials of a scene, by name.

use crate::build::Builder;
use crate::format::{MaterialDesc, MixValue, SceneFile, TextureDesc, V3};
use crate::locate::Seg;
use crate::SceneError;
use glam::Vec3A;
use rackfocus_core::material::Material;
use rackfocus_core::material::{RoughnessMap, NO_TEXTURE};
use rackfocus_core::spectrum::Beyond;
use rackfocus_core::texture::{MixInput, Texture};
use std::collections::BTreeMap;
use std::sync::Arc;

/// What `Builder::materials` returns: the textures, the materials, the index of each
/// material name, and each material's emission (radiance, two-sided) if it is emissive.
pub(super) type MaterialSet = (
    Textures,
    Vec<Material>,
    BTreeMap<String, u32>,
    Vec<Option<(Vec3A, bool)>>,
);

/// The scene's textures and the index of each texture name.
pub(super) type Textures = (
    Vec<std::sync::Arc<rackfocus_core::texture::Texture>>,
    BTreeMap<String, u32>,
);

impl Builder<'_> {
    pub(super) fn materials(&mut self, file: &SceneFile) -> Result<MaterialSet, SceneError> {
        let mut textures = Vec::new();
        let mut texture_names = BTreeMap::new();
        for (name, t) in &file.textures {
            if matches!(t, TextureDesc::Mix { .. }) {
                continue;
            }
            let tex = self.texture(name, t)?;
            texture_names.insert(name.clone(), textures.len() as u32);
            textures.push(std::sync::Arc::new(tex));
        }
        // Mixes after the textures they mix (each once, however many mixes use it).
        for (name, t) in &file.textures {
            if matches!(t, TextureDesc::Mix { .. }) {
                self.mix_texture(file, name, (&mut textures, &mut texture_names), 0)?;
            }
        }
        let mut materials = Vec::new();
        let mut names = BTreeMap::new();
        let mut emission: Vec<Option<(Vec3A, bool)>> = Vec::new();
        for (name, m) in &file.materials {
            let (mat, emit) = self.material(name, m, &texture_names)?;
            names.insert(name.clone(), materials.len() as u32);
            materials.push(mat);
            emission.push(emit);
        }
        // A material with a roughness texture shades as its plain self (a base of its own,
        // after the named materials) with the texture's alpha at each hit.
        for (name, m) in &file.materials {
            let Some((roughness, metal_roughness, map)) =
                self.roughness_textures(name, m, &texture_names)?
            else {
                continue;
            };
            let i = names[name] as usize;
            let base = match std::mem::replace(&mut materials[i], Material::Emissive) {
                // Smooth glass is rough glass of the texture's alpha (smooth below 1e-3).
                Material::Dielectric { ior, tint, spectra } => Material::RoughDielectric {
                    ior,
                    tint,
                    alpha: 0.0,
                    spectra,
                },
                other => other,
            };
            materials[i] = Material::Textured {
                base: materials.len() as u32,
                roughness,
                metal_roughness,
                map,
            };
            materials.push(base);
            emission.push(None);
        }
        self.mixes(file, &mut materials, &names, &emission)?;
        Ok(((textures, texture_names), materials, names, emission))
    }

    /// Per material index, the texture that bump-maps it or `NO_TEXTURE` (empty when no
    /// material has one).
    pub(super) fn displacements(
        &self,
        file: &SceneFile,
        (materials, names): (&[Material], &BTreeMap<String, u32>),
        texture_names: &BTreeMap<String, u32>,
    ) -> Result<Vec<u32>, SceneError> {
        let mut out = Vec::new();
        for (name, m) in &file.materials {
            let Some(t) = m.displacement() else {
                continue;
            };
            let at = [
                Seg::from("materials"),
                Seg::Key(name.clone()),
                Seg::from("displacement_texture"),
            ];
            let k = self.texture_index(&at, t, texture_names)?;
            let i = names[name] as usize;
            out.resize(materials.len(), NO_TEXTURE);
            out[i] = k;
        }
        if !out.is_empty() {
            mark_displaced_mixes(materials, &mut out);
        }
        Ok(out)
    }

    /// The roughness textures of material `name`, if it has any: the coat's (or the
    /// material's own) and a coated conductor's metal's, each `NO_TEXTURE` where absent,
    /// and how their values become alphas.
    fn roughness_textures(
        &self,
        name: &str,
        m: &MaterialDesc,
        texture_names: &BTreeMap<String, u32>,
    ) -> Result<Option<(u32, u32, RoughnessMap)>, SceneError> {
        let (roughness, texture, metal, map) = match m {
            MaterialDesc::Conductor {
                roughness,
                roughness_texture,
                roughness_map,
                ..
            }
            | MaterialDesc::Dielectric {
                roughness,
                roughness_texture,
                roughness_map,
                ..
            }
            | MaterialDesc::CoatedDiffuse {
                roughness,
                roughness_texture,
                roughness_map,
                ..
            } => (*roughness, roughness_texture, &None, *roughness_map),
            MaterialDesc::CoatedConductor {
                roughness,
                roughness_texture,
                roughness_map,
                metal_roughness_texture,
                ..
            } => (
                *roughness,
                roughness_texture,
                metal_roughness_texture,
                *roughness_map,
            ),
            _ => return Ok(None),
        };
        if texture.is_none() && metal.is_none() {
            return Ok(None);
        }
        let at =
            |f: &'static str| vec![Seg::from("materials"), Seg::Key(name.into()), Seg::from(f)];
        if texture.is_some() && roughness != 0.0 {
            return Err(self.invalid(
                &at("roughness_texture"),
                "give roughness or roughness_texture, not both",
            ));
        }
        if let MaterialDesc::CoatedConductor {
            metal_roughness, ..
        } = m
        {
            if metal.is_some() && *metal_roughness != 0.0 {
                return Err(self.invalid(
                    &at("metal_roughness_texture"),
                    "give metal_roughness or metal_roughness_texture, not both",
                ));
            }
        }
        let index = |field: &'static str, t: &Option<String>| match t {
            Some(t) => self.texture_index(&at(field), t, texture_names),
            None => Ok(NO_TEXTURE),
        };
        Ok(Some((
            index("roughness_texture", texture)?,
            index("metal_roughness_texture", metal)?,
            map,
        )))
    }

    /// The index of texture `t`, named at `at` in errors.
    pub(super) fn texture_index(
        &self,
        at: &[Seg],
        t: &str,
        texture_names: &BTreeMap<String, u32>,
    ) -> Result<u32, SceneError> {
        match texture_names.get(t) {
            Some(&k) => Ok(k),
            None => {
                let known: Vec<&str> = texture_names.keys().map(|s| s.as_str()).collect();
                Err(self.invalid(
                    at,
                    format!(
                        "no texture named `{t}` (defined: {})",
                        if known.is_empty() {
                            "none".into()
                        } else {
                            known.join(", ")
                        }
                    ),
                ))
            }
        }
    }

    /// Resolves each `mix` material's names to indices, refusing unknown names, emissive
    /// components and cycles.
    fn mixes(
        &self,
        file: &SceneFile,
        materials: &mut [Material],
        names: &BTreeMap<String, u32>,
        emission: &[Option<(Vec3A, bool)>],
    ) -> Result<(), SceneError> {
        for (name, m) in &file.materials {
            let MaterialDesc::Mix {
                materials: parts, ..
            } = m
            else {
                continue;
            };
            let at = vec![
                Seg::from("materials"),
                Seg::Key(name.clone()),
                Seg::from("materials"),
            ];
            let mut idx = [0u32; 2];
            for (k, part) in parts.iter().enumerate() {
                let Some(&i) = names.get(part) else {
                    return Err(self.invalid(&at, format!("no material named `{part}`")));
                };
                if emission[i as usize].is_some() {
                    return Err(self.invalid(
                        &at,
                        format!("`{part}` is emissive; a mix takes only materials that scatter"),
                    ));
                }
                idx[k] = i;
            }
            if let Material::Mix {
                materials: slot, ..
            } = &mut materials[names[name] as usize]
            {
                *slot = idx;
            }
        }
        // A mix reaching itself would never resolve: one depth-first walk over the mixes
        // (linear in their number), a material met again while on the walk's path closes a
        // cycle through it.
        let mut name_of = vec![""; materials.len()];
        for (n, &i) in names {
            name_of[i as usize] = n.as_str();
        }
        let parts = |i: u32| match &materials[i as usize] {
            Material::Mix { materials: p, .. } => Some(*p),
            _ => None,
        };
        // 0: not seen, 1: on the path, 2: done.
        let mut state = vec![0u8; materials.len()];
        for start in 0..materials.len() as u32 {
            if state[start as usize] != 0 || parts(start).is_none() {
                continue;
            }
            let mut path = vec![(start, 0usize)];
            state[start as usize] = 1;
            while let Some((i, k)) = path.last_mut() {
                let (node, next) = (*i, *k);
                match parts(node).filter(|_| next < 2) {
                    Some(p) => {
                        *k += 1;
                        let c = p[next];
                        match state[c as usize] {
                            0 => {
                                state[c as usize] = 1;
                                path.push((c, 0));
                            }
                            1 => {
                                return Err(self.invalid(
                                    &[
                                        Seg::from("materials"),
                                        Seg::Key(name_of[c as usize].to_string()),
                                        Seg::from("materials"),
                                    ],
                                    "this mix contains itself (through the materials it mixes)",
                                ));
                            }
                            _ => {}
                        }
                    }
                    None => {
                        state[node as usize] = 2;
                        path.pop();
                    }
                }
            }
        }
        Ok(())
    }

    /// Mix texture `name` (and the mixes it takes, first), if not built yet: its index.
    fn mix_texture(
        &mut self,
        file: &SceneFile,
        name: &str,
        (textures, names): (&mut Vec<Arc<Texture>>, &mut BTreeMap<String, u32>),
        depth: usize,
    ) -> Result<u32, SceneError> {
        const DEEPEST: usize = 32;
        if let Some(&k) = names.get(name) {
            return Ok(k);
        }
        let Some(TextureDesc::Mix { tex1, tex2, amount }) = file.textures.get(name) else {
            unreachable!("mix_texture is called for mixes only");
        };
        let at = |f: &'static str| vec![Seg::from("textures"), Seg::Key(name.into()), Seg::from(f)];
        if depth >= DEEPEST {
            return Err(self.invalid(
                &at("type"),
                format!("mix textures nest more than {DEEPEST} deep (or a mix contains itself)"),
            ));
        }
        let mut inputs = Vec::with_capacity(3);
        for (field, v) in [("tex1", tex1), ("tex2", tex2), ("amount", amount)] {
            let input = match v {
                MixValue::Number(x) => {
                    let x = self.finite(&at(field), *x)? as f32;
                    MixInput::Constant(Vec3A::splat(x))
                }
                MixValue::Colour(c) => MixInput::Constant(self.colour(&at(field), *c, None)?),
                MixValue::Texture(t) => {
                    let k = match file.textures.get(t) {
                        None => {
                            let known: Vec<&str> =
                                file.textures.keys().map(|k| k.as_str()).collect();
                            return Err(self.invalid(
                                &at(field),
                                format!("no texture named `{t}` (defined: {})", known.join(", ")),
                            ));
                        }
                        Some(TextureDesc::Mix { .. }) => {
                            self.mix_texture(file, t, (&mut *textures, &mut *names), depth + 1)?
                        }
                        Some(_) => names[t.as_str()],
                    };
                    MixInput::Texture(textures[k as usize].clone())
                }
            };
            inputs.push(input);
        }
        let amount = inputs.pop().expect("three inputs");
        let tex2 = inputs.pop().expect("three inputs");
        let tex1 = inputs.pop().expect("three inputs");
        let k = textures.len() as u32;
        textures.push(Arc::new(Texture::Mix {
            inputs: Box::new([tex1, tex2]),
            amount,
        }));
        names.insert(name.to_string(), k);
        Ok(k)
    }

    /// One texture, `textures.NAME` in errors.
    fn texture(
        &mut self,
        name: &str,
        t: &TextureDesc,
    ) -> Result<rackfocus_core::texture::Texture, SceneError> {
        let at = |f: &'static str| -> Vec<Seg> {
            vec![
                Seg::from("textures"),
                Seg::Key(name.to_string()),
                Seg::from(f),
            ]
        };
        let mapping = |b: &Self,
                       su: f64,
                       sv: f64,
                       du: f64,
                       dv: f64|
         -> Result<rackfocus_core::texture::UvMapping, SceneError> {
            Ok(rackfocus_core::texture::UvMapping {
                su: b.finite(&at("uscale"), su)? as f32,
                sv: b.finite(&at("vscale"), sv)? as f32,
                du: b.finite(&at("udelta"), du)? as f32,
                dv: b.finite(&at("vdelta"), dv)? as f32,
            })
        };
        Ok(match t {
            TextureDesc::Checkerboard {
                tex1,
                tex2,
                uscale,
                vscale,
                udelta,
                vdelta,
            } => rackfocus_core::texture::Texture::Checkerboard {
                even: self.colour(&at("tex1"), *tex1, Some(1.0))?,
                odd: self.colour(&at("tex2"), *tex2, Some(1.0))?,
                mapping: mapping(self, *uscale, *vscale, *udelta, *vdelta)?,
            },
            TextureDesc::Image {
                file: f,
                scale,
                invert,
                encoding,
                uscale,
                vscale,
                udelta,
                vdelta,
            } => {
                let encoding = match encoding {
                    None => crate::images::Encoding::Srgb,
                    Some(e) => crate::images::Encoding::parse(e).ok_or_else(|| {
                        self.invalid(
                            &at("encoding"),
                            format!("`{e}` is not an encoding (\"sRGB\", \"linear\" or \"gamma G\", G > 0)"),
                        )
                    })?,
                };
                let bytes = self.read_file(&at("file"), f, "texture")?;
                let crate::images::Image {
                    width: w,
                    height: h,
                    pixels: px,
                    alpha,
                } = crate::images::decode_encoded(f, &bytes, encoding).map_err(|message| {
                    SceneError::Image {
                        path: self.base.join(f),
                        what: "texture",
                        message,
                    }
                })?;
                let sc = self.finite(&at("scale"), *scale)?;
                if sc < 0.0 {
                    return Err(self.invalid(&at("scale"), "must be >= 0"));
                }
                rackfocus_core::texture::Texture::Image {
                    width: w,
                    height: h,
                    pixels: px,
                    alpha,
                    scale: sc as f32,
                    invert: *invert,
                    mapping: mapping(self, *uscale, *vscale, *udelta, *vdelta)?,
                }
            }
            TextureDesc::Mix { .. } => unreachable!("mixes are built by mix_texture"),
        })
    }

    /// One material and its emission, `materials.NAME` in errors.
    fn material(
        &self,
        name: &str,
        m: &MaterialDesc,
        texture_names: &BTreeMap<String, u32>,
    ) -> Result<(Material, Option<(Vec3A, bool)>), SceneError> {
        let base = |f: &'static str| -> Vec<Seg> {
            vec![
                Seg::from("materials"),
                Seg::Key(name.to_string()),
                Seg::from(f),
            ]
        };
        Ok(match m {
            MaterialDesc::Diffuse {
                albedo, texture, ..
            } => (self.diffuse(&base, albedo, texture, texture_names)?, None),
            MaterialDesc::Conductor {
                albedo,
                eta,
                k,
                eta_spectrum,
                k_spectrum,
                roughness,
                ..
            } => {
                let spectra = self.index_spectra(&base, eta_spectrum, k_spectrum)?;
                let mut m = self.conductor(&base, albedo, eta, k, *roughness)?;
                match (&mut m, spectra) {
                    (
                        Material::Conductor {
                            eta_k: Some(_),
                            spectra: s,
                            ..
                        },
                        Some(spectra),
                    ) => {
                        let mut all = self.spectra.borrow_mut();
                        *s = all.len() as u32;
                        all.push(spectra);
                    }
                    (_, Some(_)) => {
                        return Err(self.invalid(
                            &base("eta_spectrum"),
                            "spectra need eta and k (their RGB) beside them",
                        ))
                    }
                    (_, None) => {}
                }
                (m, None)
            }
            MaterialDesc::Dielectric { .. } => (self.dielectric(&base, m)?, None),
            // A placeholder: its shapes' primitives carry `INTERFACE_MATERIAL` instead.
            MaterialDesc::Interface {} => (Material::Emissive, None),
            MaterialDesc::Emissive {
                radiance,
                two_sided,
            } => {
                let r = self.colour(&base("radiance"), *radiance, None)?;
                (Material::Emissive, Some((r, *two_sided)))
            }
            MaterialDesc::CoatedDiffuse { .. } => (self.coated(&base, m, texture_names)?, None),
            MaterialDesc::CoatedConductor { .. } => (self.coated_conductor(&base, m)?, None),
            MaterialDesc::DiffuseTransmission { .. } => {
                (self.diffuse_transmission(&base, m, texture_names)?, None)
            }
            MaterialDesc::Hair { .. } => (self.hair(&base, m)?, None),
            MaterialDesc::Mix {
                amount,
                amount_texture,
                ..
            } => {
                let a = self.finite(&base("amount"), *amount)?;
                if !(0.0..=1.0).contains(&a) {
                    return Err(
                        self.invalid(&base("amount"), format!("must lie in [0, 1] (got {a})"))
                    );
                }
                // The indices are filled in by `mixes` once every material has one.
                let amount_texture = match amount_texture {
                    Some(t) => self.texture_index(&base("amount_texture"), t, texture_names)?,
                    None => NO_TEXTURE,
                };
                let m = Material::Mix {
                    materials: [0, 0],
                    amount: a as f32,
                    amount_texture,
                };
                (m, None)
            }
        })
    }

    /// A coated diffuse material: the base as a diffuse one, the coat checked field by field.
    fn coated(
        &self,
        base: &dyn Fn(&'static str) -> Vec<Seg>,
        m: &MaterialDesc,
        texture_names: &BTreeMap<String, u32>,
    ) -> Result<Material, SceneError> {
        let MaterialDesc::CoatedDiffuse {
            albedo,
            texture,
            roughness,
            ior,
            thickness,
            max_depth,
            samples,
            mis,
            ..
        } = m
        else {
            return Err(self.invalid(&base("type"), "not a coated-diffuse material"));
        };
        let (reflectance, texture) = match self.diffuse(base, albedo, texture, texture_names)? {
            Material::Diffuse { albedo } => (albedo, None),
            Material::TexturedDiffuse { texture } => (Vec3A::splat(0.5), Some(texture)),
            _ => return Err(self.invalid(&base("albedo"), "needs albedo or texture")),
        };
        let (alpha, eta, thickness) =
            self.coat_fields(base, *roughness, *ior, *thickness, *max_depth, *samples)?;
        Ok(Material::Coated(rackfocus_core::coated::Coated {
            reflectance,
            texture,
            alpha,
            eta,
            thickness,
            max_depth: *max_depth,
            samples: *samples,
            metal: None,
            mis: *mis,
        }))
    }

    /// The coat's fields, checked: its alpha, index and thickness.
    fn coat_fields(
        &self,
        base: &dyn Fn(&'static str) -> Vec<Seg>,
        roughness: f64,
        ior: f64,
        thickness: f64,
        max_depth: u32,
        samples: u32,
    ) -> Result<(f32, f32, f32), SceneError> {
        let r = self.finite(&base("roughness"), roughness)?;
        if !(0.0..=1.0).contains(&r) {
            return Err(self.invalid(&base("roughness"), format!("must lie in [0, 1] (got {r})")));
        }
        let ior = self.finite(&base("ior"), ior)?;
        if ior <= 0.0 {
            return Err(self.invalid(&base("ior"), format!("must be > 0 (got {ior})")));
        }
        let thickness = self.finite(&base("thickness"), thickness)?;
        if thickness <= 0.0 {
            return Err(self.invalid(&base("thickness"), format!("must be > 0 (got {thickness})")));
        }
        for (field, v) in [("max_depth", max_depth), ("samples", samples)] {
            if !(1..=100).contains(&v) {
                return Err(self.invalid(&base(field), format!("must lie in 1..=100 (got {v})")));
            }
        }
        Ok(((r * r) as f32, ior as f32, thickness as f32))
    }

    /// A coated conductor: the coat as for a coated diffuse material, the metal's index
    /// relative to the coat (divided by its index, as pbrt-v4 does); a reflectance becomes
    /// pbrt-v4's eta = 1, k = 2 sqrt(r) / sqrt(1 - r).
    fn coated_conductor(
        &self,
        base: &dyn Fn(&'static str) -> Vec<Seg>,
        m: &MaterialDesc,
    ) -> Result<Material, SceneError> {
        let MaterialDesc::CoatedConductor {
            roughness,
            ior,
            thickness,
            max_depth,
            samples,
            albedo,
            eta,
            k,
            metal_roughness,
            mis,
            ..
        } = m
        else {
            return Err(self.invalid(&base("type"), "not a coated-conductor material"));
        };
        let (alpha, coat_eta, thickness) =
            self.coat_fields(base, *roughness, *ior, *thickness, *max_depth, *samples)?;
        let (metal_eta, metal_k) = match (albedo, eta, k) {
            (Some(a), None, None) => {
                let r = self
                    .colour(&base("albedo"), *a, Some(1.0))?
                    .min(Vec3A::splat(0.9999));
                let k = r.to_array().map(|r| 2.0 * r.sqrt() / (1.0 - r).sqrt());
                (Vec3A::ONE, Vec3A::from_array(k))
            }
            (None, Some(e), Some(k)) => (
                self.colour(&base("eta"), *e, None)?,
                self.colour(&base("k"), *k, None)?,
            ),
            _ => {
                return Err(self.invalid(
                    &base("albedo"),
                    "a coated conductor needs albedo, or eta and k (not both)",
                ))
            }
        };
        let mr = self.finite(&base("metal_roughness"), *metal_roughness)?;
        if !(0.0..=1.0).contains(&mr) {
            return Err(self.invalid(
                &base("metal_roughness"),
                format!("must lie in [0, 1] (got {mr})"),
            ));
        }
        Ok(Material::Coated(rackfocus_core::coated::Coated {
            reflectance: Vec3A::ZERO,
            texture: None,
            alpha,
            eta: coat_eta,
            thickness,
            max_depth: *max_depth,
            samples: *samples,
            metal: Some(rackfocus_core::coated::Metal {
                eta: metal_eta / coat_eta,
                k: metal_k / coat_eta,
                alpha: (mr * mr) as f32,
            }),
            mis: *mis,
        }))
    }

    /// pbrt-v4's `hair`, checked: one way of giving the absorption, each number in range.
    fn hair(
        &self,
        base: &dyn Fn(&'static str) -> Vec<Seg>,
        m: &MaterialDesc,
    ) -> Result<Material, SceneError> {
        let MaterialDesc::Hair {
            sigma_a,
            reflectance,
            eumelanin,
            pheomelanin,
            eta,
            beta_m,
            beta_n,
            alpha,
        } = m
        else {
            return Err(self.invalid(&base("type"), "not a hair material"));
        };
        let melanin = eumelanin.is_some() || pheomelanin.is_some();
        let ways = [sigma_a.is_some(), reflectance.is_some(), melanin];
        if ways.iter().filter(|w| **w).count() > 1 {
            let field = if sigma_a.is_some() {
                "sigma_a"
            } else {
                "reflectance"
            };
            return Err(self.invalid(
                &base(field),
                "give the fiber's absorption one way: sigma_a, reflectance, or \
                 eumelanin/pheomelanin",
            ));
        }
        let ranged = |f: &'static str, v: f64, (lo, hi): (f64, f64)| {
            let v = self.finite(&base(f), v)?;
            if !(lo..=hi).contains(&v) {
                return Err(self.invalid(&base(f), format!("must lie in [{lo}, {hi}] (got {v})")));
            }
            Ok(v as f32)
        };
        let eta = ranged("eta", *eta, (1.0, 10.0))?;
        let bm = ranged("beta_m", *beta_m, (0.0, 1.0))?;
        let bn = ranged("beta_n", *beta_n, (0.0, 1.0))?;
        let alpha = ranged("alpha", *alpha, (-90.0, 90.0))?;
        let concentration = |f: &'static str, v: Option<f64>| match v {
            Some(v) => ranged(f, v, (0.0, 1e4)),
            None => Ok(0.0),
        };
        let (sigma, refl) = match (sigma_a, reflectance) {
            (Some(s), _) => (self.colour(&base("sigma_a"), *s, None)?, None),
            (None, Some(r)) => {
                let r = self.colour(&base("reflectance"), *r, Some(1.0))?;
                (Vec3A::ZERO, Some(r))
            }
            (None, None) if melanin => {
                let ce = concentration("eumelanin", *eumelanin)?;
                let cp = concentration("pheomelanin", *pheomelanin)?;
                (
                    rackfocus_core::hair::sigma_a_from_concentration(ce, cp),
                    None,
                )
            }
            (None, None) => (
                rackfocus_core::hair::sigma_a_from_concentration(1.3, 0.0),
                None,
            ),
        };
        let fiber = rackfocus_core::hair::Hair::new(sigma, refl, eta, (bm, bn), alpha);
        Ok(Material::Hair(fiber))
    }

    /// pbrt-v4's `diffusetransmission`: constant colours, or textures for either.
    fn diffuse_transmission(
        &self,
        base: &dyn Fn(&'static str) -> Vec<Seg>,
        m: &MaterialDesc,
        texture_names: &BTreeMap<String, u32>,
    ) -> Result<Material, SceneError> {
        let MaterialDesc::DiffuseTransmission {
            reflectance,
            transmittance,
            reflectance_texture,
            transmittance_texture,
            scale,
            ..
        } = m
        else {
            return Err(self.invalid(&base("type"), "not a diffuse-transmission material"));
        };
        let scale = self.finite(&base("scale"), *scale)?;
        if scale < 0.0 {
            return Err(self.invalid(&base("scale"), format!("must be >= 0 (got {scale})")));
        }
        let r = self.colour(&base("reflectance"), *reflectance, Some(1.0))?;
        let t = self.colour(&base("transmittance"), *transmittance, Some(1.0))?;
        let texture = |field: &'static str, name: &Option<String>| match name {
            Some(n) => self.texture_index(&base(field), n, texture_names),
            None => Ok(rackfocus_core::material::NO_TEXTURE),
        };
        let textures = [
            texture("reflectance_texture", reflectance_texture)?,
            texture("transmittance_texture", transmittance_texture)?,
        ];
        if textures == [rackfocus_core::material::NO_TEXTURE; 2] {
            // Scaled in f64, from the file's numbers.
            let scaled = |c: &V3| Vec3A::from_array(c.map(|v| (v * scale).clamp(0.0, 1.0) as f32));
            return Ok(Material::DiffuseTransmission {
                reflectance: if scale == 1.0 { r } else { scaled(reflectance) },
                transmittance: if scale == 1.0 {
                    t
                } else {
                    scaled(transmittance)
                },
            });
        }
        Ok(Material::TexturedTransmission {
            textures,
            colours: [r, t],
            scale: scale as f32,
        })
    }

    /// A diffuse material: a constant albedo or a texture by name.
    fn diffuse(
        &self,
        base: &dyn Fn(&'static str) -> Vec<Seg>,
        albedo: &Option<V3>,
        texture: &Option<String>,
        texture_names: &BTreeMap<String, u32>,
    ) -> Result<Material, SceneError> {
        Ok(match (albedo, texture) {
            (Some(a), None) => Material::Diffuse {
                albedo: self.colour(&base("albedo"), *a, Some(1.0))?,
            },
            (None, Some(t)) => Material::TexturedDiffuse {
                texture: self.texture_index(&base("texture"), t, texture_names)?,
            },
            (Some(_), Some(_)) => {
                return Err(self.invalid(&base("texture"), "give albedo or texture, not both"))
            }
            (None, None) => {
                return Err(self.invalid(
                    &base("albedo"),
                    "a diffuse material needs albedo = [r, g, b] or texture = \"name\"",
                ))
            }
        })
    }

    /// A conductor: an albedo (Schlick's Fresnel) or complex eta and k, with a roughness.
    fn conductor(
        &self,
        base: &dyn Fn(&'static str) -> Vec<Seg>,
        albedo: &Option<V3>,
        eta: &Option<V3>,
        k: &Option<V3>,
        roughness: f64,
    ) -> Result<Material, SceneError> {
        let r = self.finite(&base("roughness"), roughness)?;
        if !(0.0..=1.0).contains(&r) {
            return Err(self.invalid(&base("roughness"), format!("must lie in [0, 1] (got {r})")));
        }
        let eta_k = match (eta, k) {
            (Some(e), Some(k)) => Some((
                self.colour(&base("eta"), *e, None)?,
                self.colour(&base("k"), *k, None)?,
            )),
            (None, None) => None,
            _ => return Err(self.invalid(&base("eta"), "give both eta and k, or neither")),
        };
        let albedo = match albedo {
            Some(a) => self.colour(&base("albedo"), *a, Some(1.0))?,
            None if eta_k.is_some() => Vec3A::ONE,
            None => {
                return Err(self.invalid(&base("albedo"), "a conductor needs albedo, or eta and k"))
            }
        };
        Ok(Material::Conductor {
            albedo,
            eta_k,
            alpha: (r * r) as f32,
            spectra: rackfocus_core::material::NO_SPECTRA,
        })
    }

    /// A `dielectric`: smooth, rough or thin glass, its index one number or a spectrum.
    fn dielectric(
        &self,
        base: &dyn Fn(&'static str) -> Vec<Seg>,
        m: &MaterialDesc,
    ) -> Result<Material, SceneError> {
        let MaterialDesc::Dielectric {
            ior,
            ior_spectrum,
            tint,
            thin,
            roughness,
            roughness_texture,
            ..
        } = m
        else {
            return Err(self.invalid(&base("type"), "not a dielectric material"));
        };
        let i = self.finite(&base("ior"), *ior)?;
        if i <= 0.0 {
            return Err(self.invalid(&base("ior"), format!("must be > 0 (got {i})")));
        }
        let spectra = match ior_spectrum {
            Some(pairs) => {
                let eta =
                    self.sampled_spectrum(&base("ior_spectrum"), pairs, true, Beyond::Ends)?;
                let k = rackfocus_core::spectrum::Dense::from_pairs(&[(0.0, 0.0)]);
                let mut all = self.spectra.borrow_mut();
                all.push(rackfocus_core::spectrum::IndexSpectra { eta, k });
                all.len() as u32 - 1
            }
            None => rackfocus_core::material::NO_SPECTRA,
        };
        let tint = match tint {
            Some(t) => self.colour(&base("tint"), *t, Some(1.0))?,
            None => Vec3A::ONE,
        };
        if *thin {
            if *roughness != 0.0 || roughness_texture.is_some() {
                let field = if *roughness != 0.0 {
                    "roughness"
                } else {
                    "roughness_texture"
                };
                return Err(self.invalid(&base(field), "a thin dielectric is smooth"));
            }
            return Ok(Material::ThinDielectric {
                ior: i as f32,
                tint,
                spectra,
            });
        }
        let r = self.finite(&base("roughness"), *roughness)?;
        if !(0.0..=1.0).contains(&r) {
            return Err(self.invalid(&base("roughness"), format!("must lie in [0, 1] (got {r})")));
        }
        let alpha = (r * r) as f32;
        // Below the conductor's mirror threshold glass is smooth.
        let m = if alpha < 1e-3 {
            Material::Dielectric {
                ior: i as f32,
                tint,
                spectra,
            }
        } else {
            Material::RoughDielectric {
                ior: i as f32,
                tint,
                alpha,
                spectra,
            }
        };
        Ok(m)
    }

    /// A conductor's `eta_spectrum` and `k_spectrum`: both or neither, each (nm, value)
    /// pairs, wavelengths increasing, values finite and >= 0.
    fn index_spectra(
        &self,
        base: &dyn Fn(&'static str) -> Vec<Seg>,
        eta: &Option<Vec<[f64; 2]>>,
        k: &Option<Vec<[f64; 2]>>,
    ) -> Result<Option<rackfocus_core::spectrum::IndexSpectra>, SceneError> {
        match (eta, k) {
            (None, None) => Ok(None),
            (Some(e), Some(k)) => Ok(Some(rackfocus_core::spectrum::IndexSpectra {
                eta: self.sampled_spectrum(&base("eta_spectrum"), e, false, Beyond::Ends)?,
                k: self.sampled_spectrum(&base("k_spectrum"), k, false, Beyond::Ends)?,
            })),
            _ => Err(self.invalid(
                &base("eta_spectrum"),
                "give both eta_spectrum and k_spectrum, or neither",
            )),
        }
    }

    /// A sampled spectrum at `path`: 1 to `MAX_SPD_PAIRS` (nm, value) pairs, wavelengths
    /// increasing, values finite and >= 0 (> 0 if `positive`), `beyond` them as it says.
    pub(super) fn sampled_spectrum(
        &self,
        path: &[Seg],
        pairs: &[[f64; 2]],
        positive: bool,
        beyond: Beyond,
    ) -> Result<rackfocus_core::spectrum::Dense, SceneError> {
        let bad = |why: String| Err(self.invalid(path, why));
        if pairs.is_empty() || pairs.len() > crate::pbrt::spectrum::MAX_SPD_PAIRS {
            return bad(format!(
                "needs 1 to {} [nm, value] pairs (got {})",
                crate::pbrt::spectrum::MAX_SPD_PAIRS,
                pairs.len()
            ));
        }
        let least = if positive { "> 0" } else { ">= 0" };
        for (i, p) in pairs.iter().enumerate() {
            if !(p[0].is_finite() && p[1].is_finite() && (p[1] > 0.0 || !positive && p[1] == 0.0)) {
                return bad(format!(
                    "pair {i} must be finite, its value {least} (got {p:?})"
                ));
            }
            if i > 0 && p[0] <= pairs[i - 1][0] {
                return bad(format!(
                    "pair {i}: wavelengths must increase (got {})",
                    p[0]
                ));
            }
        }
        let pairs: Vec<(f64, f64)> = pairs.iter().map(|p| (p[0], p[1])).collect();
        Ok(rackfocus_core::spectrum::Dense::from_pairs_beyond(
            &pairs, beyond,
        ))
    }
}

/// Marks each mix that may choose a bump-mapped material (through other mixes too) with
/// `MIX_DISPLACED`: a depth-first walk, each mix finished after the materials it mixes
/// (the mixes are acyclic, checked before), linear in their number.
fn mark_displaced_mixes(materials: &[Material], out: &mut [u32]) {
    let parts = |i: usize| match &materials[i] {
        Material::Mix { materials: p, .. } => Some(*p),
        _ => None,
    };
    let mut done = vec![false; materials.len()];
    for start in 0..materials.len() {
        let mut stack = vec![(start, false)];
        while let Some((i, expanded)) = stack.pop() {
            if done[i] {
                continue;
            }
            match parts(i) {
                None => done[i] = true,
                Some(p) if !expanded => {
                    stack.push((i, true));
                    stack.extend(p.iter().map(|&c| (c as usize, false)));
                }
                Some(p) => {
                    if out[i] == NO_TEXTURE && p.iter().any(|&c| out[c as usize] != NO_TEXTURE) {
                        out[i] = rackfocus_core::material::MIX_DISPLACED;
                    }
                    done[i] = true;
                }
            }
        }
    }
}
