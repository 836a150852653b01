//! pbrt-v4's float textures (`Texture "name" "float" ...`) and the parameters that take a
//! number or a float texture: roughness, a mix's amount, a shape's alpha.
//!
//! Float and spectrum textures have names of their own in pbrt-v4 (a float and a spectrum
//! texture may share one); here a float texture `NAME` becomes the native texture
//! `ftex:NAME`, a spectrum one `tex:NAME`.

use super::params::{err, ParamSet};
use super::Importer;
use crate::format::{MixValue, TextureDesc};
use crate::SceneError;
use std::path::Path;
/// A float parameter's value: a number, or the native key of the texture that gives it.
#[derive(Clone, Debug, PartialEq)]
pub(super) enum Float {
    Value(f64),
    Texture(String),
}

impl Importer<'_> {
    /// Parameter `name` as a number or a float texture; a texture not defined (or of a
    /// class not read) is warned of and gives `default`.
    pub(super) fn float_or_texture(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        name: &str,
        default: f64,
        line: usize,
    ) -> Result<Float, SceneError> {
        if !ps.is_texture(name) {
            return Ok(Float::Value(ps.float(name, default)?));
        }
        let tex = ps.string(name)?.unwrap_or_default();
        if let Some(key) = self.float_textures.get(&tex) {
            return Ok(Float::Texture(key.clone()));
        }
        if let Some(v) = self.const_floats.get(&tex) {
            return Ok(Float::Value(*v));
        }
        self.warn(
            path,
            ps.line_of(name).unwrap_or(line),
            format!("no supported float texture named \"{tex}\" for \"{name}\"; {default} is used"),
        )?;
        Ok(Float::Value(default))
    }

    /// `Texture "name" "float" "imagemap" | "checkerboard" | "constant" | "scale" | "mix"`.
    pub(super) fn float_texture(
        &mut self,
        path: &Path,
        name: &str,
        class: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<(), SceneError> {
        let desc = match class {
            "constant" => {
                let v = ps.float("value", 1.0)?;
                self.const_floats.insert(name.to_string(), v);
                return self.report_unused(path, &format!("Texture \"{name}\""), ps);
            }
            "imagemap" => {
                let mapping = self.uv_mapping(path, name, ps, line)?;
                self.image_desc(path, name, ps, line, mapping)?
            }
            "checkerboard" => {
                let mapping = self.uv_mapping(path, name, ps, line)?;
                if ps.int("dimension", 2)? != 2 {
                    self.warn(path, line, "checkerboard \"dimension\" 3 is read as 2")?;
                }
                let value = |this: &mut Self, p: &str, default: f64| match this
                    .float_or_texture(path, ps, p, default, line)?
                {
                    Float::Value(v) => Ok([v.clamp(0.0, 1.0); 3]),
                    Float::Texture(_) => {
                        this.warn(
                            path,
                            ps.line_of(p).unwrap_or(line),
                            format!(
                                "Texture \"{name}\": a texture-valued \"{p}\" is not \
                                     supported; {default} is used"
                            ),
                        )?;
                        Ok::<_, SceneError>([default; 3])
                    }
                };
                let (su, sv, du, dv) = mapping;
                TextureDesc::Checkerboard {
                    tex1: value(self, "tex1", 1.0)?,
                    tex2: value(self, "tex2", 0.0)?,
                    uscale: su,
                    vscale: sv,
                    udelta: du,
                    vdelta: dv,
                }
            }
            "scale" => return self.float_scale(path, name, ps, line),
            "mix" => {
                let number = |this: &mut Self, p: &str, default: f64| {
                    Ok::<_, SceneError>(
                        match this.float_or_texture(path, ps, p, default, line)? {
                            Float::Value(v) => MixValue::Number(v),
                            Float::Texture(k) => MixValue::Texture(k),
                        },
                    )
                };
                TextureDesc::Mix {
                    tex1: number(self, "tex1", 0.0)?,
                    tex2: number(self, "tex2", 1.0)?,
                    amount: self.mix_amount(path, ps, line)?,
                }
            }
            other => {
                for p in &ps.params {
                    p.used.set(true);
                }
                return self.warn(
                    path,
                    line,
                    format!(
                        "float Texture class \"{other}\" is not supported; what uses \"{name}\" \
                         keeps its default"
                    ),
                );
            }
        };
        self.report_unused(path, &format!("Texture \"{name}\""), ps)?;
        self.add_texture(name, desc, (path, line), true);
        Ok(())
    }

    /// A mix texture's `amount`: a number (0.5) or a float texture.
    pub(super) fn mix_amount(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
    ) -> Result<MixValue, SceneError> {
        Ok(
            match self.float_or_texture(path, ps, "amount", 0.5, line)? {
                Float::Value(v) => MixValue::Number(v),
                Float::Texture(k) => MixValue::Texture(k),
            },
        )
    }

    /// pbrt-v4's float `scale` texture, `tex` times `scale`, where at most one is a texture.
    fn float_scale(
        &mut self,
        path: &Path,
        name: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<(), SceneError> {
        let tex = self.float_or_texture(path, ps, "tex", 1.0, line)?;
        let scale = self.float_or_texture(path, ps, "scale", 1.0, line)?;
        self.report_unused(path, &format!("Texture \"{name}\""), ps)?;
        let (key, s) = match (tex, scale) {
            (Float::Value(a), Float::Value(b)) => {
                self.const_floats.insert(name.to_string(), a * b);
                return Ok(());
            }
            (Float::Texture(k), Float::Value(s)) | (Float::Value(s), Float::Texture(k)) => (k, s),
            (Float::Texture(k), Float::Texture(_)) => {
                self.warn(
                    path,
                    ps.line_of("scale").unwrap_or(line),
                    format!(
                        "Texture \"{name}\": a product of two textures is not supported; \
                         \"tex\" is used unscaled"
                    ),
                )?;
                (k, 1.0)
            }
        };
        if !(s >= 0.0 && s.is_finite()) {
            return Err(err(
                path,
                ps.line_of("scale").unwrap_or(line),
                format!("Texture \"{name}\": \"scale\" must be >= 0 (got {s})"),
            ));
        }
        if let Some(base) = self.texture_descs.get(&key).cloned() {
            let desc = self.scaled(path, name, base, s, line)?;
            self.add_texture(name, desc, (path, line), true);
        }
        Ok(())
    }
}

impl Importer<'_> {
    /// Texture `desc` times `s`: an image's scale, a checkerboard's two values (clamped to
    /// 1). An inverted image (1 - scale v) has no such form: it is warned of and unscaled.
    pub(super) fn scaled(
        &mut self,
        path: &Path,
        name: &str,
        desc: TextureDesc,
        s: f64,
        line: usize,
    ) -> Result<TextureDesc, SceneError> {
        Ok(match desc {
            TextureDesc::Image { invert: true, .. } if s != 1.0 => {
                self.warn(
                    path,
                    line,
                    format!(
                        "Texture \"{name}\": scaling an inverted image is not supported; it is \
                         used unscaled"
                    ),
                )?;
                desc
            }
            TextureDesc::Image {
                file,
                scale,
                invert,
                encoding,
                uscale,
                vscale,
                udelta,
                vdelta,
            } => TextureDesc::Image {
                file,
                scale: scale * s,
                invert,
                encoding,
                uscale,
                vscale,
                udelta,
                vdelta,
            },
            TextureDesc::Checkerboard {
                tex1,
                tex2,
                uscale,
                vscale,
                udelta,
                vdelta,
            } => {
                let c = |c: [f64; 3]| c.map(|v| (v * s).clamp(0.0, 1.0));
                TextureDesc::Checkerboard {
                    tex1: c(tex1),
                    tex2: c(tex2),
                    uscale,
                    vscale,
                    udelta,
                    vdelta,
                }
            }
            // A mix of two constants scales as they do; one of textures is left unscaled.
            TextureDesc::Mix { tex1, tex2, amount } => {
                let times = |v: &MixValue| match v {
                    MixValue::Number(x) => Some(MixValue::Number(x * s)),
                    MixValue::Colour(c) => Some(MixValue::Colour(c.map(|x| x * s))),
                    MixValue::Texture(_) => None,
                };
                match (times(&tex1), times(&tex2)) {
                    (Some(tex1), Some(tex2)) => TextureDesc::Mix { tex1, tex2, amount },
                    _ => {
                        if s != 1.0 {
                            self.warn(
                                path,
                                line,
                                format!(
                                    "Texture \"{name}\": scaling a mix of textures is not \
                                     supported; it is used unscaled"
                                ),
                            )?;
                        }
                        TextureDesc::Mix { tex1, tex2, amount }
                    }
                }
            }
        })
    }
}
