//! Participating media: `MakeNamedMedium`, `MediumInterface` (the graphics state's inside
//! and outside media, which the shapes after it bound and the camera is in), and their
//! resolution once the integrator is known: pbrt-v4's `path` integrator ignores media, so
//! under it they are left out with a warning, as everything else that renders differently.

use super::params::{err, ParamSet};
use super::Importer;
use crate::format::{MaterialDesc, MediumDesc, MediumSides, ShapeDesc};
use crate::SceneError;
use std::path::{Path, PathBuf};

/// The material key interface shapes that bound media get (pbrt-v4's `interface`).
pub(super) const INTERFACE: &str = "interface (medium boundary)";

/// What the importer gathers of media.
#[derive(Default)]
pub(super) struct Media {
    /// The media read, by name.
    pub(super) defined: std::collections::BTreeMap<String, MediumDesc>,
    /// Media of types not read here (grids, clouds): treated as vacuum, with a warning.
    pub(super) unsupported: std::collections::BTreeSet<String>,
    /// Where each medium name was first used (by `MediumInterface`).
    pub(super) used: std::collections::BTreeMap<String, (PathBuf, usize)>,
    /// The first `MakeNamedMedium` or `MediumInterface`, for the warning that drops them.
    pub(super) first: Option<(PathBuf, usize)>,
    /// The camera's medium (the outside medium when `Camera` came).
    pub(super) camera: Option<String>,
}

impl Importer<'_> {
    /// `MakeNamedMedium "name" "string type" ...`.
    pub(super) fn make_medium(
        &mut self,
        path: &Path,
        name: &str,
        ps: ParamSet,
        line: usize,
    ) -> Result<(), SceneError> {
        self.media.first.get_or_insert((path.to_path_buf(), line));
        if self.media.defined.contains_key(name) || self.media.unsupported.contains(name) {
            return Err(err(
                path,
                line,
                format!("named medium \"{name}\" redefined"),
            ));
        }
        let ty = ps.string("type")?.unwrap_or_default();
        if ty == "nanovdb" {
            // Its volume is all in a .nvdb file this importer cannot read: vacuum in its
            // place would be another scene, so it is refused, not warned of.
            return Err(err(
                path,
                line,
                format!(
                    "MakeNamedMedium \"{name}\": medium type \"nanovdb\" is not supported \
                     (its .nvdb volume is not read; only \"homogeneous\" media are)"
                ),
            ));
        }
        if ty != "homogeneous" {
            for p in &ps.params {
                p.used.set(true);
            }
            let what = if ty.is_empty() {
                "MakeNamedMedium needs a \"string type\"".to_string()
            } else {
                format!("MakeNamedMedium \"{name}\": medium type \"{ty}\" is not supported (only \"homogeneous\")")
            };
            self.warn(path, line, format!("{what}; it renders as vacuum"))?;
            self.media.unsupported.insert(name.to_string());
            return Ok(());
        }
        if let Some(preset) = ps.string("preset")? {
            self.warn(
                path,
                ps.line_of("preset").unwrap_or(line),
                format!("MakeNamedMedium \"{name}\": preset \"{preset}\" is not supported; sigma_a and sigma_s are used"),
            )?;
        }
        let sigma = |n: &str| -> Result<[f64; 3], SceneError> {
            Ok(ps.colour(n, false)?.unwrap_or([1.0; 3]))
        };
        let (sigma_a, sigma_s) = (sigma("sigma_a")?, sigma("sigma_s")?);
        let le_scale = ps.float("Lescale", 1.0)?;
        let le = ps
            .colour("Le", true)?
            .map(|c| c.map(|v| v * le_scale))
            .filter(|c| c.iter().any(|v| *v != 0.0));
        let scale = ps.float("scale", 1.0)?;
        let g = ps.float("g", 0.0)?;
        let bad = |p: &str, m: String| err(path, ps.line_of(p).unwrap_or(line), m);
        if !(scale >= 0.0 && scale.is_finite()) {
            return Err(bad(
                "scale",
                format!("medium \"scale\" must be >= 0 (got {scale})"),
            ));
        }
        if g.is_nan() || g.abs() >= 1.0 {
            return Err(bad(
                "g",
                format!("medium \"g\" must lie in (-1, 1) (got {g})"),
            ));
        }
        if le.is_some_and(|c| c.iter().any(|v| *v < 0.0 || !v.is_finite())) {
            return Err(bad("Le", "medium \"Le\" must be finite and >= 0".into()));
        }
        self.report_unused(path, &format!("MakeNamedMedium \"{name}\""), &ps)?;
        self.media.defined.insert(
            name.to_string(),
            MediumDesc::Homogeneous {
                sigma_a,
                sigma_s,
                scale,
                g,
                le,
            },
        );
        Ok(())
    }

    /// `MediumInterface "inside" "outside"` (one name: both sides).
    pub(super) fn medium_interface(
        &mut self,
        path: &Path,
        names: (String, Option<String>),
        line: usize,
    ) {
        self.media.first.get_or_insert((path.to_path_buf(), line));
        let (inside, outside) = (names.0.clone(), names.1.unwrap_or(names.0));
        for n in [&inside, &outside] {
            if !n.is_empty() {
                self.media
                    .used
                    .entry(n.clone())
                    .or_insert((path.to_path_buf(), line));
            }
        }
        self.gs.media = (inside, outside);
    }

    /// The media a shape made now bounds, if they differ (`flip`: its normals are
    /// reversed, which swaps the sides); none inside an object, whose instances bound none.
    pub(super) fn shape_sides(&self, flip: bool) -> Option<MediumSides> {
        let (inside, outside) = &self.gs.media;
        if inside == outside || self.current_object.is_some() {
            return None;
        }
        let (inside, outside) = if flip {
            (outside.clone(), inside.clone())
        } else {
            (inside.clone(), outside.clone())
        };
        Some(MediumSides { inside, outside })
    }

    /// The material of shapes that only bound media, made on first use.
    pub(super) fn interface_material(&mut self) -> String {
        self.materials
            .entry(INTERFACE.to_string())
            .or_insert(MaterialDesc::Interface {});
        INTERFACE.to_string()
    }

    /// Resolves the media once every directive is read: under `path` they are warned of
    /// and left out; else every name used must be defined, and those of unsupported types
    /// become vacuum. Returns the media and the camera's medium.
    pub(super) fn resolve_media(
        &mut self,
        volpath: bool,
        shapes: &mut [ShapeDesc],
    ) -> Result<
        (
            std::collections::BTreeMap<String, MediumDesc>,
            Option<String>,
        ),
        SceneError,
    > {
        let Some((first, line)) = self.media.first.clone() else {
            return Ok(Default::default());
        };
        if !volpath {
            self.warn(
                &first,
                line,
                "participating media are ignored by Integrator \"path\", as pbrt-v4's path \
                 integrator ignores them (use \"volpath\")",
            )?;
            for s in shapes.iter_mut() {
                if let Some(m) = s.medium_mut() {
                    *m = None;
                }
            }
            return Ok(Default::default());
        }
        for (name, (path, line)) in &self.media.used {
            if !self.media.defined.contains_key(name) && !self.media.unsupported.contains(name) {
                return Err(err(
                    path,
                    *line,
                    format!(
                        "MediumInterface: no medium named \"{name}\" (MakeNamedMedium defines one)"
                    ),
                ));
            }
        }
        let known = |n: &mut String, defined: &std::collections::BTreeMap<String, MediumDesc>| {
            if !defined.contains_key(n.as_str()) {
                n.clear();
            }
        };
        let defined = std::mem::take(&mut self.media.defined);
        for s in shapes.iter_mut() {
            if let Some(Some(m)) = s.medium_mut() {
                known(&mut m.inside, &defined);
                known(&mut m.outside, &defined);
            }
        }
        let mut camera = self.media.camera.take();
        if let Some(c) = camera.as_mut() {
            known(c, &defined);
        }
        Ok((defined, camera.filter(|c| !c.is_empty())))
    }
}
