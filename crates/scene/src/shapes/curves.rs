//! `curve` shapes: pbrt-v4's cubic Bezier curves, checked and placed relative to the eye.

use super::{Built, Shaped, Xf};
use crate::build::Builder;
use crate::format::{CurveType, V3};
use crate::SceneError;
use glam::{DMat4, Vec3A};
use rackfocus_core::geometry::{Curve, CurveKind, PrimInfo, NO_LIGHT};

/// What a curve shape gives, as read from the file.
pub(super) struct CurveParts<'a> {
    pub points: &'a [V3],
    pub widths: (Option<f64>, Option<f64>, Option<f64>),
    pub kind: CurveType,
    pub normals: Option<&'a [V3]>,
    pub split_depth: u32,
}

impl Builder<'_> {
    /// A width, finite and not negative.
    fn curve_width(&self, s: &Shaped, field: &'static str, w: f64) -> Result<f64, SceneError> {
        let w = self.finite(&s.at(field), w)?;
        if w < 0.0 {
            return Err(self.invalid(&s.at(field), format!("must be >= 0 (got {w})")));
        }
        Ok(w)
    }

    /// The widths at the curve's two ends.
    fn curve_widths(&self, s: &Shaped, parts: &CurveParts) -> Result<[f64; 2], SceneError> {
        let (width, w0, w1) = parts.widths;
        let w = match width {
            Some(w) => self.curve_width(s, "width", w)?,
            None => 1.0,
        };
        let w0 = match w0 {
            Some(v) => self.curve_width(s, "width0", v)?,
            None => w,
        };
        let w1 = match w1 {
            Some(v) => self.curve_width(s, "width1", v)?,
            None => w,
        };
        if w0 == 0.0 && w1 == 0.0 {
            let field = if parts.widths.1.is_some() || parts.widths.2.is_some() {
                "width0"
            } else {
                "width"
            };
            return Err(self.invalid(
                &s.at(field),
                "a curve needs a width > 0 at one end at least",
            ));
        }
        Ok([w0, w1])
    }

    /// A ribbon's normals, one per segment end, placed by the shape's transform.
    fn curve_normals(
        &self,
        s: &Shaped,
        parts: &CurveParts,
        segments: usize,
        nxf: &DMat4,
    ) -> Result<Vec<Vec3A>, SceneError> {
        let at = s.at("normals");
        let Some(normals) = parts.normals else {
            if parts.kind == CurveType::Ribbon {
                return Err(self.invalid(
                    &s.at("curve_type"),
                    "a ribbon curve needs `normals`, one per segment end",
                ));
            }
            return Ok(Vec::new());
        };
        if parts.kind != CurveType::Ribbon {
            return Err(self.invalid(&at, "only a ribbon curve takes normals"));
        }
        if normals.len() != segments + 1 {
            return Err(self.invalid(
                &at,
                format!(
                    "{} normals for {segments} segments: a ribbon needs {}, one per segment end",
                    normals.len(),
                    segments + 1
                ),
            ));
        }
        let mut out = Vec::with_capacity(normals.len());
        for &n in normals {
            let n = nxf.transform_vector3(self.vec3(&at, n)?);
            if n.length_squared() == 0.0 || !n.is_finite() {
                return Err(self.invalid(&at, "every normal must be nonzero"));
            }
            out.push(n.normalize().as_vec3a());
        }
        Ok(out)
    }

    /// A curve's segments into the geometry, each cut into 2^split_depth pieces.
    pub(super) fn curve(
        &self,
        s: &Shaped,
        parts: &CurveParts,
        (scale, rotate, translate): Xf,
        out: &mut Built,
    ) -> Result<(), SceneError> {
        if s.emit.is_some_and(|(r, _)| r != Vec3A::ZERO) {
            return Err(self.invalid(
                &s.at("material"),
                "a curve cannot emit light (pbrt-v4 cannot sample a curve as a light)",
            ));
        }
        let n = parts.points.len();
        if n < 4 || !(n - 1).is_multiple_of(3) {
            return Err(self.invalid(
                &s.at("points"),
                format!("{n} control points: a cubic Bezier curve needs 3n + 1 (4, 7, 10, ...)"),
            ));
        }
        if parts.split_depth > 10 {
            return Err(self.invalid(
                &s.at("split_depth"),
                format!("must lie in 0..=10 (got {})", parts.split_depth),
            ));
        }
        let segments = (n - 1) / 3;
        let pieces = segments << parts.split_depth;
        let have = out.geom.triangles.len() + out.geom.curve_pieces.len();
        self.check_triangles(&s.at("points"), have, pieces)?;
        let xf = self.transform(&s.base, scale, rotate, translate)?;
        let mut cp = Vec::with_capacity(n);
        for &p in parts.points {
            cp.push(s.rel(xf.transform_point3(self.vec3(&s.at("points"), p)?)));
        }
        // Widths scale with the transform's mean scale (exact for a uniform scale).
        let det = xf.determinant().abs();
        let grow = rackfocus_core::math::f64::cbrt(det);
        let [w0, w1] = self.curve_widths(s, parts)?.map(|w| w * grow);
        let normals = self.curve_normals(s, parts, segments, &xf.inverse().transpose())?;
        let kind = match parts.kind {
            CurveType::Flat => CurveKind::Flat,
            CurveType::Cylinder => CurveKind::Cylinder,
            CurveType::Ribbon => CurveKind::Ribbon,
        };
        let info = PrimInfo {
            material: s.mid,
            light: NO_LIGHT,
        };
        for seg in 0..segments {
            let at = |k: usize| {
                let t = k as f64 / segments as f64;
                ((1.0 - t) * w0 + t * w1) as f32
            };
            let c = [
                cp[3 * seg],
                cp[3 * seg + 1],
                cp[3 * seg + 2],
                cp[3 * seg + 3],
            ];
            let ends = if normals.is_empty() {
                [Vec3A::ZERO; 2]
            } else {
                [normals[seg], normals[seg + 1]]
            };
            let curve = Curve::new(c, [at(seg), at(seg + 1)], kind, ends);
            out.geom.push_curve(curve, info, parts.split_depth);
        }
        Ok(())
    }
}
