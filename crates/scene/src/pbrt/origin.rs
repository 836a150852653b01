//! Where each part of an imported scene came from: the directive, file and line that made
//! a texture, material, light or shape. The scene builder checks the native scene the
//! importer wrote and names native fields (`lights[0].cone_angle`); with these records an
//! error it finds names the pbrt-v4 file, line and parameter instead.

use crate::SceneError;
use std::path::{Path, PathBuf};

/// What kind of directive made a native entry: it decides the parameter names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Texture,
    Material,
    Light,
    Environment,
    Shape,
    Camera,
}

#[derive(Debug)]
struct Origin {
    /// The native field path the entry has (`textures.tex:wood`, `shapes[4]`).
    prefix: String,
    path: PathBuf,
    line: usize,
    /// The directive in pbrt-v4's words: `Texture "wood"`, `LightSource "spot"`.
    what: String,
    kind: Kind,
    /// The image the entry reads, as the builder will name it.
    file: Option<PathBuf>,
}

/// The origins of one import.
#[derive(Debug, Default)]
pub struct Origins(Vec<Origin>);

impl Origins {
    pub(super) fn record(
        &mut self,
        prefix: String,
        (path, line): (&Path, usize),
        what: String,
        kind: Kind,
        file: Option<PathBuf>,
    ) {
        self.0.push(Origin {
            prefix,
            path: path.to_path_buf(),
            line,
            what,
            kind,
            file,
        });
    }

    /// `e` restated at the pbrt-v4 directive that set the value, where one did; otherwise
    /// `e` as it is.
    pub fn locate(&self, e: SceneError) -> SceneError {
        match e {
            SceneError::Invalid {
                field,
                message,
                path,
                line,
            } => match self.by_field(&field) {
                Some((o, rest)) => {
                    let param = rest
                        .split(['.', '['])
                        .next()
                        .filter(|s| !s.is_empty())
                        .map(|native| match pbrt_name(o.kind, native) {
                            Some(p) => format!(" parameter \"{p}\":"),
                            None => format!(" (the converted field `{field}`)"),
                        })
                        .unwrap_or_default();
                    SceneError::Syntax {
                        path: o.path.clone(),
                        line: Some(o.line),
                        message: format!("{}:{param} {message}", o.what),
                    }
                }
                None => SceneError::Invalid {
                    path,
                    line,
                    field,
                    message,
                },
            },
            SceneError::Image {
                path,
                what,
                message,
            } => match self.0.iter().rev().find(|o| o.file.as_ref() == Some(&path)) {
                Some(o) => SceneError::Syntax {
                    path: o.path.clone(),
                    line: Some(o.line),
                    message: format!(
                        "{}: parameter \"filename\": cannot read {what} {}: {message}",
                        o.what,
                        path.display()
                    ),
                },
                None => SceneError::Image {
                    path,
                    what,
                    message,
                },
            },
            e => e,
        }
    }

    /// The entry whose prefix is the longest that `field` starts with (as a whole part),
    /// and what follows it.
    fn by_field<'a>(&self, field: &'a str) -> Option<(&Origin, &'a str)> {
        self.0
            .iter()
            .filter(|o| {
                field.strip_prefix(o.prefix.as_str()).is_some_and(|rest| {
                    rest.is_empty() || rest.starts_with('.') || rest.starts_with('[')
                })
            })
            .max_by_key(|o| o.prefix.len())
            .map(|o| {
                let rest = &field[o.prefix.len()..];
                (o, rest.strip_prefix('.').unwrap_or(rest))
            })
    }
}

/// The pbrt-v4 parameter a native field of a `kind` entry was read from.
fn pbrt_name(kind: Kind, native: &str) -> Option<&'static str> {
    let table: &[(&str, &str)] = match kind {
        Kind::Texture => &[
            ("file", "filename"),
            ("scale", "scale"),
            ("uscale", "uscale"),
            ("vscale", "vscale"),
            ("udelta", "udelta"),
            ("vdelta", "vdelta"),
            ("tex1", "tex1"),
            ("tex2", "tex2"),
        ],
        Kind::Material => &[
            ("albedo", "reflectance"),
            ("texture", "reflectance"),
            ("ior", "eta"),
            ("eta", "eta"),
            ("k", "k"),
            ("roughness", "roughness"),
            ("thickness", "thickness"),
            ("max_depth", "maxdepth"),
            ("samples", "nsamples"),
            ("metal_roughness", "conductor.roughness"),
            ("reflectance", "reflectance"),
            ("transmittance", "transmittance"),
            ("materials", "materials"),
            ("amount", "amount"),
            ("radiance", "L"),
        ],
        Kind::Light => &[
            ("position", "from"),
            ("target", "to"),
            ("direction", "from"),
            ("intensity", "I"),
            ("irradiance", "L"),
            ("cone_angle", "coneangle"),
            ("cone_delta", "conedelta"),
        ],
        Kind::Environment => &[("map", "filename"), ("radiance", "L"), ("scale", "scale")],
        Kind::Shape => &[
            ("positions", "P"),
            ("indices", "indices"),
            ("normals", "N"),
            ("uvs", "uv"),
            ("radius", "radius"),
            ("emission", "L"),
            ("vertices", "P"),
        ],
        Kind::Camera => &[
            ("vfov", "fov"),
            ("lens_radius", "lensradius"),
            ("focus_distance", "focaldistance"),
        ],
    };
    table.iter().find(|(n, _)| *n == native).map(|(_, p)| *p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_invalid_field_is_told_at_its_directive_in_pbrt_words() {
        let mut o = Origins::default();
        let at = (Path::new("s.pbrt"), 7);
        o.record(
            "lights[0]".into(),
            at,
            "LightSource \"spot\"".into(),
            Kind::Light,
            None,
        );
        o.record(
            "lights[10]".into(),
            (Path::new("s.pbrt"), 9),
            "LightSource \"point\"".into(),
            Kind::Light,
            None,
        );
        let e = |field: &str| SceneError::Invalid {
            path: "s.pbrt".into(),
            line: None,
            field: field.into(),
            message: "must lie in (0, 180] degrees (got 200)".into(),
        };
        assert_eq!(
            o.locate(e("lights[0].cone_angle")).to_string(),
            "s.pbrt:7: LightSource \"spot\": parameter \"coneangle\": must lie in (0, 180] degrees (got 200)"
        );
        // lights[10] is not lights[1]'s.
        assert!(o
            .locate(e("lights[10].intensity"))
            .to_string()
            .starts_with("s.pbrt:9: LightSource \"point\": parameter \"I\""));
        assert!(o
            .locate(e("lights[0].odd"))
            .to_string()
            .contains("the converted field `lights[0].odd`"));
        // Nothing recorded for it: unchanged.
        assert!(o
            .locate(e("lights[1].cone_angle"))
            .to_string()
            .contains("field `lights[1].cone_angle`"));
    }
}
