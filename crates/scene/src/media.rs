//! The builder's participating media: `[media.NAME]`, the media each shape bounds and the
//! camera's medium.

use crate::build::Builder;
use crate::format::{MediumDesc, SceneFile, ShapeDesc};
use crate::locate::Seg;
use crate::SceneError;
use glam::Vec3A;
use rackfocus_core::geometry::Geometry;
use rackfocus_core::medium::{interface, Medium, MAX_MEDIA, NO_MEDIUM, NO_TRANSITION};
use std::collections::BTreeMap;

/// Each medium name's index into the scene's media.
pub(super) type MediumNames = BTreeMap<String, u32>;

impl Builder<'_> {
    /// The media, in name order, and their indices by name.
    pub(super) fn media(&self, file: &SceneFile) -> Result<(Vec<Medium>, MediumNames), SceneError> {
        if file.media.len() > MAX_MEDIA {
            return Err(self.invalid(
                p!["media"],
                format!(
                    "{} media are more than the {MAX_MEDIA} a scene may have",
                    file.media.len()
                ),
            ));
        }
        let mut media = Vec::new();
        let mut names = BTreeMap::new();
        for (name, m) in &file.media {
            if name.is_empty() {
                return Err(self.invalid(p!["media"], "a medium needs a name (\"\" is vacuum)"));
            }
            let at =
                |f: &'static str| vec![Seg::from("media"), Seg::Key(name.clone()), Seg::from(f)];
            let MediumDesc::Homogeneous {
                sigma_a,
                sigma_s,
                scale,
                g,
                le,
            } = m;
            let scale = self.finite(&at("scale"), *scale)?;
            if scale < 0.0 {
                return Err(self.invalid(&at("scale"), format!("must be >= 0 (got {scale})")));
            }
            let g = self.finite(&at("g"), *g)?;
            if g.abs() >= 1.0 {
                return Err(self.invalid(&at("g"), format!("must lie in (-1, 1) (got {g})")));
            }
            let sigma_a = self.colour(&at("sigma_a"), *sigma_a, None)?.as_dvec3() * scale;
            let sigma_s = self.colour(&at("sigma_s"), *sigma_s, None)?.as_dvec3() * scale;
            let le = match le {
                Some(le) => self.colour(&at("le"), *le, None)?,
                None => Vec3A::ZERO,
            };
            let sigma_t = sigma_a + sigma_s;
            if !sigma_t.is_finite() || sigma_t.as_vec3a().max_element() == f32::INFINITY {
                return Err(self.invalid(
                    &at("sigma_a"),
                    "sigma_a + sigma_s times scale overflows single precision",
                ));
            }
            names.insert(name.clone(), media.len() as u32);
            media.push(Medium {
                sigma_a: sigma_a.as_vec3a(),
                sigma_s: sigma_s.as_vec3a(),
                le,
                g: g as f32,
            });
        }
        Ok((media, names))
    }

    /// The index of medium `name` ("" is vacuum, `NO_MEDIUM`), or an error at `field`.
    pub(super) fn medium_index(
        &self,
        field: &[Seg],
        name: &str,
        names: &MediumNames,
    ) -> Result<u32, SceneError> {
        if name.is_empty() {
            return Ok(NO_MEDIUM);
        }
        names.get(name).copied().ok_or_else(|| {
            let known: Vec<&str> = names.keys().map(|s| s.as_str()).collect();
            self.invalid(
                field,
                format!(
                    "no medium named `{name}` (defined: {})",
                    if known.is_empty() {
                        "none".to_string()
                    } else {
                        known.join(", ")
                    }
                ),
            )
        })
    }

    /// Gives the primitives the shape at `base` just added (the spheres and triangles from
    /// `first` on) the medium interface it names, if it bounds two different media.
    pub(super) fn shape_media(
        &self,
        base: &[Seg],
        shape: &ShapeDesc,
        names: &MediumNames,
        geom: &mut Geometry,
        first: (usize, usize),
    ) -> Result<(), SceneError> {
        let Some(sides) = shape.medium() else {
            return Ok(());
        };
        let field = |f: &'static str| [base, p!["medium", f]].concat();
        let inside = self.medium_index(&field("inside"), &sides.inside, names)?;
        let outside = self.medium_index(&field("outside"), &sides.outside, names)?;
        let iface = interface(inside, outside);
        if iface == NO_TRANSITION {
            return Ok(());
        }
        let (spheres, triangles) = (geom.spheres.len(), geom.triangles.len());
        geom.sphere_media.resize(first.0, NO_TRANSITION);
        geom.sphere_media.resize(spheres, iface);
        geom.tri_media.resize(first.1, NO_TRANSITION);
        geom.tri_media.resize(triangles, iface);
        Ok(())
    }
}
