//! pbrt-v4's `Shape "curve"`: Bezier or uniform B-spline curves of degree 2 or 3, turned
//! into the cubic Bezier segments the native `curve` shape holds, as pbrt-v4 turns them.

use super::params::{err, ParamSet};
use super::shapes::points;
use super::Importer;
use crate::format::{CurveType, ShapeDesc};
use crate::SceneError;
use glam::{DMat4, DVec3};
use std::path::Path;

/// pbrt-v4's linear interpolation, (1 - t) a + t b.
fn lerp(t: f64, a: DVec3, b: DVec3) -> DVec3 {
    a * (1.0 - t) + b * t
}

/// A quadratic Bezier segment as the cubic it is.
fn elevate(p: [DVec3; 3]) -> [DVec3; 4] {
    [
        p[0],
        lerp(2.0 / 3.0, p[0], p[1]),
        lerp(1.0 / 3.0, p[1], p[2]),
        p[2],
    ]
}

/// The cubic Bezier control points of segment `seg` of a curve of `degree` in `basis`.
fn segment(cp: &[DVec3], basis: &str, degree: usize, seg: usize) -> [DVec3; 4] {
    match (basis, degree) {
        ("bezier", 2) => elevate([cp[2 * seg], cp[2 * seg + 1], cp[2 * seg + 2]]),
        ("bezier", _) => [
            cp[3 * seg],
            cp[3 * seg + 1],
            cp[3 * seg + 2],
            cp[3 * seg + 3],
        ],
        (_, 2) => {
            let p = &cp[seg..seg + 3];
            elevate([lerp(0.5, p[0], p[1]), p[1], lerp(0.5, p[1], p[2])])
        }
        _ => {
            // Blossoms of the uniform cubic B-spline p012, p123, p234, p345.
            let p = &cp[seg..seg + 4];
            let p122 = lerp(2.0 / 3.0, p[0], p[1]);
            let p223 = lerp(1.0 / 3.0, p[1], p[2]);
            let p233 = lerp(2.0 / 3.0, p[1], p[2]);
            let p334 = lerp(1.0 / 3.0, p[2], p[3]);
            [lerp(0.5, p122, p223), p223, p233, lerp(0.5, p233, p334)]
        }
    }
}

impl Importer<'_> {
    /// The curve's degree, basis and number of segments, checked as pbrt-v4 checks them.
    fn curve_form(
        &self,
        path: &Path,
        ps: &ParamSet,
        n: usize,
        line: usize,
    ) -> Result<(String, usize, usize), SceneError> {
        let degree = ps.int("degree", 3)?;
        if degree != 2 && degree != 3 {
            return Err(err(
                path,
                ps.line_of("degree").unwrap_or(line),
                format!("Invalid degree {degree}: only degree 2 and 3 curves are supported."),
            ));
        }
        let degree = degree as usize;
        let basis = ps.string("basis")?.unwrap_or_else(|| "bezier".into());
        let segments = match basis.as_str() {
            "bezier" if n > degree && (n - 1).is_multiple_of(degree) => (n - 1) / degree,
            "bezier" => {
                return Err(err(
                    path,
                    ps.line_of("P").unwrap_or(line),
                    format!(
                        "Invalid number of control points {n}: for the degree {degree} Bezier \
                         basis {} + n * {degree} are required, for n >= 0.",
                        degree + 1
                    ),
                ))
            }
            "bspline" if n > degree => n - degree,
            "bspline" => {
                return Err(err(
                    path,
                    ps.line_of("P").unwrap_or(line),
                    format!(
                        "Invalid number of control points {n}: for the degree {degree} \
                         b-spline basis, must have >= {}.",
                        degree + 1
                    ),
                ))
            }
            other => {
                return Err(err(
                    path,
                    ps.line_of("basis").unwrap_or(line),
                    format!(
                        "Invalid basis \"{other}\": only \"bezier\" and \"bspline\" are supported."
                    ),
                ))
            }
        };
        Ok((basis, degree, segments))
    }

    /// The curve type and a ribbon's normals (object space), checked as pbrt-v4 checks them.
    fn curve_type(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        segments: usize,
        line: usize,
    ) -> Result<(CurveType, Option<Vec<DVec3>>), SceneError> {
        let kind = match ps.string("type")?.as_deref().unwrap_or("flat") {
            "flat" => CurveType::Flat,
            "cylinder" => CurveType::Cylinder,
            "ribbon" => CurveType::Ribbon,
            other => {
                return Err(err(
                    path,
                    ps.line_of("type").unwrap_or(line),
                    format!("Unknown curve type \"{other}\" (flat, cylinder, ribbon)."),
                ))
            }
        };
        let n_line = ps.line_of("N").unwrap_or(line);
        let normals = ps.floats("N", &["normal", "normal3"], 3)?;
        match normals {
            Some(_) if kind != CurveType::Ribbon => {
                self.warn(
                    path,
                    n_line,
                    "Curve normals are only used with \"ribbon\" type curves; discarded",
                )?;
                Ok((kind, None))
            }
            Some(n) if n.len() / 3 != segments + 1 => Err(err(
                path,
                n_line,
                format!(
                    "Invalid number of normals {}: must provide {} normals for ribbon curves \
                     with {segments} segments.",
                    n.len() / 3,
                    segments + 1
                ),
            )),
            Some(n) => Ok((kind, Some(points(&n)))),
            None if kind == CurveType::Ribbon => Err(err(
                path,
                line,
                "Must provide normals \"N\" at curve endpoints with ribbon curves.",
            )),
            None => Ok((kind, None)),
        }
    }

    /// A `curve` as the native cubic Bezier curve, placed in the world: control points and
    /// normals by the transform, widths by its mean scale.
    pub(super) fn curve(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
        ctm: DMat4,
        material: String,
    ) -> Result<ShapeDesc, SceneError> {
        let cp = ps
            .floats("P", &["point3", "point"], 3)?
            .ok_or_else(|| err(path, line, "curve needs \"point3 P\""))?;
        let cp = points(&cp);
        let (basis, degree, segments) = self.curve_form(path, ps, cp.len(), line)?;
        let (kind, normals) = self.curve_type(path, ps, segments, line)?;
        let split_depth = ps.int("splitdepth", 3)?;
        if !(0..=10).contains(&split_depth) {
            return Err(err(
                path,
                ps.line_of("splitdepth").unwrap_or(line),
                format!("curve \"splitdepth\" must lie in 0..=10 (got {split_depth})"),
            ));
        }
        let grow = rackfocus_core::math::f64::cbrt(ctm.determinant().abs());
        let width = ps.float("width", 1.0)?;
        let w0 = ps.float("width0", width)? * grow;
        let w1 = ps.float("width1", width)? * grow;
        let mut points = Vec::with_capacity(3 * segments + 1);
        for seg in 0..segments {
            let c = segment(&cp, &basis, degree, seg);
            let first = if seg == 0 { 0 } else { 1 };
            for p in &c[first..] {
                points.push(ctm.transform_point3(*p).to_array());
            }
        }
        let nxf = ctm.inverse().transpose();
        let normals = normals.map(|ns| {
            ns.iter()
                .map(|&n| nxf.transform_vector3(n).to_array())
                .collect()
        });
        Ok(ShapeDesc::Curve {
            points,
            width: None,
            width0: Some(w0),
            width1: Some(w1),
            curve_type: kind,
            normals,
            split_depth: split_depth as u32,
            material,
            alpha: None,
            alpha_texture: None,
            scale: None,
            rotate: None,
            translate: None,
        })
    }
}
