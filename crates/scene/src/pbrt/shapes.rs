//! Shapes, oriented as pbrt-v4 orients their normals.

use super::params::{err, ParamSet};
use super::Importer;
use crate::format::{Emission, MaterialDesc, ShapeDesc, V3};
use crate::SceneError;
use glam::{DMat4, DVec3};
use std::path::Path;
/// What the graphics state gives every shape of one Shape directive: where it is placed,
/// its material and its emission.
struct Placement {
    ctm: DMat4,
    material: String,
    emission: Option<Emission>,
    two_sided: bool,
    /// ReverseOrientation, and a transform that swaps handedness, each flip the normals of
    /// a mesh without shading normals.
    flip: bool,
}

impl Placement {
    /// A triangle mesh given in object space, placed in the world.
    fn mesh(
        &self,
        pos: Vec<DVec3>,
        idx: Vec<[u32; 3]>,
        normals: Option<Vec<DVec3>>,
        uvs: Option<Vec<[f64; 2]>>,
    ) -> ShapeDesc {
        let ctm = self.ctm;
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
        // Orient each triangle as pbrt-v4 orients its normal: towards the shading normals
        // when the mesh has them, else flipped by ReverseOrientation and by a transform that
        // swaps handedness.
        let indices: Vec<[u32; 3]> = idx
            .into_iter()
            .map(|t| {
                let p = t.map(|k| DVec3::from_array(positions[k as usize]));
                let ng = (p[1] - p[0]).cross(p[2] - p[0]);
                let want_flip = match &normals {
                    Some(ns) => {
                        let n: DVec3 = t.iter().map(|&k| DVec3::from_array(ns[k as usize])).sum();
                        ng.dot(n) < 0.0
                    }
                    None => self.flip,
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
            material: self.material.clone(),
            emission: self.emission.clone(),
            emission_two_sided: self.two_sided,
            alpha: None,
            alpha_texture: None,
            medium: None,
            scale: None,
            rotate: None,
            translate: None,
        }
    }
}

/// A flat list of vertex indices as triangles, each index checked against the vertices.
fn triangles(path: &Path, idx: &[i64], n: usize, line: usize) -> Result<Vec<[u32; 3]>, SceneError> {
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
}

/// The cosine and sine of `a` (radians), portable across machines.
fn cos_sin(a: f64) -> (f64, f64) {
    (
        rackfocus_core::math::f64::cos(a),
        rackfocus_core::math::f64::sin(a),
    )
}

/// Points given as a flat list of coordinates.
pub(super) fn points(p: &[f64]) -> Vec<DVec3> {
    p.chunks(3).map(|c| DVec3::new(c[0], c[1], c[2])).collect()
}

impl Importer<'_> {
    pub(super) fn shape(
        &mut self,
        path: &Path,
        ty: &str,
        ps: &ParamSet,
        line: usize,
    ) -> Result<Vec<ShapeDesc>, SceneError> {
        self.check_placement(path, &format!("Shape \"{ty}\""), line)?;
        let mut material = self.gs.material.clone();
        let flip = self.gs.reverse_orientation ^ (self.gs.ctm.determinant() < 0.0);
        let sides = self.shape_sides(flip && ty == "sphere");
        if matches!(self.materials.get(&material), Some(MaterialDesc::Emissive { radiance, .. }) if *radiance == [0.0; 3])
            && self.gs.area_light.is_none()
        {
            // An interface: invisible, and left out unless it bounds media.
            if sides.is_none() {
                for p in &ps.params {
                    p.used.set(true);
                }
                return Ok(Vec::new());
            }
            material = self.interface_material();
        }
        let (mut emission, two_sided) = match self.gs.area_light.clone() {
            Some((l, t)) => (Some(l), t),
            None => (None, false),
        };
        if ty == "curve" && emission.is_some() {
            self.warn(
                path,
                line,
                "an area light on a curve is not supported (pbrt-v4 cannot sample one); the curve does not emit",
            )?;
            emission = None;
        }
        let alpha = self.shape_alpha(path, ps, emission.is_some(), line)?;
        let ctm = self.gs.ctm;
        let at = Placement {
            ctm,
            material,
            emission,
            two_sided,
            flip,
        };
        let mut shape = match ty {
            "sphere" => self.sphere(path, ps, line, at)?,
            "trianglemesh" => triangle_mesh(path, ps, line, &at)?,
            "bilinearmesh" => self.bilinear_mesh(path, ps, line, &at)?,
            "disk" => self.disk(path, ps, line, &at)?,
            "plymesh" => self.ply_mesh(path, ps, line, &at)?,
            "loopsubdiv" => loop_subdiv(path, ps, line, &at)?,
            "curve" => self.curve(path, ps, line, ctm, at.material.clone())?,
            "cylinder" => self.cylinder(path, ps, line, &at)?,
            "cone" | "paraboloid" | "hyperboloid" => {
                // pbrt-v4's shapes not (yet) read here: the scene renders without them.
                for p in &ps.params {
                    p.used.set(true);
                }
                self.warn(
                    path,
                    line,
                    format!("Shape \"{ty}\" is not supported and was left out"),
                )?;
                return Ok(Vec::new());
            }
            other => {
                return Err(err(
                    path,
                    line,
                    format!(
                        "unknown shape \"{other}\" (supported: sphere, trianglemesh, plymesh, \
                         bilinearmesh, disk, cylinder, loopsubdiv, curve)"
                    ),
                ))
            }
        };
        let (value, texture) = shape.alpha_mut();
        (*value, *texture) = alpha;
        if let Some(m) = shape.medium_mut() {
            *m = sides;
        }
        Ok(vec![shape])
    }

    /// A shape's `alpha`, a number or a float texture (1, or none, is no mask). On a shape
    /// that emits light it is warned of and left out: pbrt-v4 would mask the light too.
    fn shape_alpha(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        emits: bool,
        line: usize,
    ) -> Result<(Option<f64>, Option<String>), SceneError> {
        let alpha = match self.float_or_texture(path, ps, "alpha", 1.0, line)? {
            super::floats::Float::Value(a) if a >= 1.0 => return Ok((None, None)),
            super::floats::Float::Value(a) => (Some(a.max(0.0)), None),
            super::floats::Float::Texture(k) => (None, Some(k)),
        };
        if emits {
            self.warn(
                path,
                ps.line_of("alpha").unwrap_or(line),
                "an alpha mask on an area light is not supported; the shape is left whole",
            )?;
            return Ok((None, None));
        }
        Ok(alpha)
    }

    fn sphere(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
        at: Placement,
    ) -> Result<ShapeDesc, SceneError> {
        let r = ps.float("radius", 1.0)?;
        if r <= 0.0 {
            return Err(err(
                path,
                ps.line_of("radius").unwrap_or(line),
                format!("sphere radius must be > 0 (got {r})"),
            ));
        }
        for p in ["zmin", "zmax", "phimax"] {
            if ps.float_opt(p)?.is_some() {
                self.warn(
                    path,
                    line,
                    format!(
                        "sphere \"{p}\": partial spheres are not supported; the full sphere is used"
                    ),
                )?;
            }
        }
        let ctm = at.ctm;
        let c = ctm.transform_point3(DVec3::ZERO);
        let sx = ctm.transform_vector3(DVec3::X).length();
        let sy = ctm.transform_vector3(DVec3::Y).length();
        let sz = ctm.transform_vector3(DVec3::Z).length();
        if (sx - sy).abs() > 1e-6 * sx || (sx - sz).abs() > 1e-6 * sx {
            self.warn(
                path,
                line,
                "sphere under a non-uniform scale: the mean scale is used",
            )?;
        }
        if self.gs.reverse_orientation && at.emission.is_some() {
            self.warn(
                path,
                line,
                "emissive sphere with ReverseOrientation: it emits outward",
            )?;
        }
        Ok(ShapeDesc::Sphere {
            center: c.to_array(),
            radius: r * (sx + sy + sz) / 3.0,
            material: at.material,
            emission: at.emission,
            emission_two_sided: at.two_sided,
            alpha: None,
            alpha_texture: None,
            medium: None,
        })
    }

    fn bilinear_mesh(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
        at: &Placement,
    ) -> Result<ShapeDesc, SceneError> {
        let p = ps
            .floats("P", &["point3", "point"], 3)?
            .ok_or_else(|| err(path, line, "bilinearmesh needs \"point3 P\""))?;
        let n_verts = p.len() / 3;
        let quads: Vec<i64> = match ps.ints("indices")? {
            Some(v) => v,
            None if n_verts == 4 => vec![0, 1, 2, 3],
            None => {
                return Err(err(
                    path,
                    line,
                    "bilinearmesh needs \"integer indices\" unless it has exactly 4 vertices",
                ))
            }
        };
        if !quads.len().is_multiple_of(4) || quads.iter().any(|&k| k < 0 || k as usize >= n_verts) {
            return Err(err(
                path,
                ps.line_of("indices").unwrap_or(line),
                "bilinearmesh indices must come in fours, each within the vertices",
            ));
        }
        // Patch vertices are p00, p10, p01, p11: two triangles each.
        let tris: Vec<[u32; 3]> = quads
            .chunks(4)
            .flat_map(|q| {
                let q = [q[0] as u32, q[1] as u32, q[2] as u32, q[3] as u32];
                [[q[0], q[1], q[3]], [q[0], q[3], q[2]]]
            })
            .collect();
        let normals = ps
            .floats("N", &["normal", "normal3"], 3)?
            .map(|n| points(&n))
            .filter(|n| n.len() == n_verts);
        let uvs = ps
            .floats("uv", &["point2"], 2)?
            .filter(|uv| uv.len() / 2 == n_verts)
            .map(|uv| uv.chunks(2).map(|c| [c[0], c[1]]).collect());
        self.warn(
            path,
            line,
            "bilinearmesh: each patch is rendered as two triangles",
        )?;
        Ok(at.mesh(points(&p), tris, normals, uvs))
    }

    fn disk(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
        at: &Placement,
    ) -> Result<ShapeDesc, SceneError> {
        let r = ps.float("radius", 1.0)?;
        let h = ps.float("height", 0.0)?;
        if r <= 0.0 {
            return Err(err(
                path,
                ps.line_of("radius").unwrap_or(line),
                format!("disk radius must be > 0 (got {r})"),
            ));
        }
        if ps.float("innerradius", 0.0)? != 0.0 {
            self.warn(
                path,
                line,
                "disk \"innerradius\" is not supported; the full disk is used",
            )?;
        }
        const N: usize = 128;
        let mut pos = vec![DVec3::new(0.0, 0.0, h)];
        for k in 0..N {
            let a = 2.0 * std::f64::consts::PI * k as f64 / N as f64;
            let (c, s) = cos_sin(a);
            pos.push(DVec3::new(r * c, r * s, h));
        }
        let tris: Vec<[u32; 3]> = (0..N)
            .map(|k| [0, 1 + k as u32, 1 + ((k + 1) % N) as u32])
            .collect();
        // The fan winds counter-clockwise about +z: its normal is +z, pbrt's disk normal.
        Ok(at.mesh(pos, tris, None, None))
    }

    /// pbrt-v4's `cylinder` (`radius`, `zmin`, `zmax`, `phimax`) as a mesh of up to 128
    /// panels around, with its radial normals and pbrt-v4's (u, v) = (phi / phimax,
    /// (z - zmin) / (zmax - zmin)); ReverseOrientation turns the normals inward.
    fn cylinder(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
        at: &Placement,
    ) -> Result<ShapeDesc, SceneError> {
        let r = ps.float("radius", 1.0)?;
        let (z0, z1) = (ps.float("zmin", -1.0)?, ps.float("zmax", 1.0)?);
        let (z0, z1) = (z0.min(z1), z0.max(z1));
        let phi_max = ps.float("phimax", 360.0)?.clamp(0.0, 360.0);
        if r <= 0.0 || z0 == z1 || phi_max == 0.0 {
            return Err(err(
                path,
                line,
                format!(
                    "cylinder needs a radius > 0, zmin != zmax and phimax > 0 (got radius \
                     {r}, z {z0}..{z1}, phimax {phi_max})"
                ),
            ));
        }
        let n = ((128.0 * phi_max / 360.0).ceil() as usize).max(1);
        let sign = if at.flip { -1.0 } else { 1.0 };
        let (mut pos, mut normals, mut uvs) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..=n {
            let u = k as f64 / n as f64;
            let a = (phi_max * u).to_radians();
            let (c, s) = cos_sin(a);
            for (z, v) in [(z0, 0.0), (z1, 1.0)] {
                pos.push(DVec3::new(r * c, r * s, z));
                normals.push(DVec3::new(c, s, 0.0) * sign);
                uvs.push([u, v]);
            }
        }
        let tris: Vec<[u32; 3]> = (0..n as u32)
            .flat_map(|k| {
                let (a, b) = (2 * k, 2 * k + 2);
                [[a, b, b + 1], [a, b + 1, a + 1]]
            })
            .collect();
        Ok(at.mesh(pos, tris, Some(normals), Some(uvs)))
    }

    fn ply_mesh(
        &mut self,
        path: &Path,
        ps: &ParamSet,
        line: usize,
        at: &Placement,
    ) -> Result<ShapeDesc, SceneError> {
        let f = ps
            .string("filename")?
            .ok_or_else(|| err(path, line, "plymesh needs \"string filename\""))?;
        let full = self.base.join(&f);
        let bytes = (self.read)(Path::new(&f)).map_err(|e| {
            err(
                path,
                line,
                format!("plymesh \"{f}\": cannot read {}: {e}", full.display()),
            )
        })?;
        let m = crate::mesh::load_mesh(&full, &bytes)?;
        self.files.push((full, bytes));
        if ps.string("displacement")?.is_some() {
            self.warn(path, line, "plymesh displacement is not supported")?;
        }
        let _ = ps.float("edgelength", 1.0);
        Ok(at.mesh(m.positions, m.indices, m.normals, m.uvs))
    }
}

/// pbrt-v4's `loopsubdiv`: a control mesh subdivided `levels` times (3 by default) to its
/// limit surface, with the limit's normals.
fn loop_subdiv(
    path: &Path,
    ps: &ParamSet,
    line: usize,
    at: &Placement,
) -> Result<ShapeDesc, SceneError> {
    let p = ps
        .floats("P", &["point3", "point"], 3)?
        .ok_or_else(|| err(path, line, "loopsubdiv needs \"point3 P\""))?;
    let n_verts = p.len() / 3;
    let idx = match ps.ints("indices")? {
        Some(v) => triangles(path, &v, n_verts, ps.line_of("indices").unwrap_or(line))?,
        None => return Err(err(path, line, "loopsubdiv needs \"integer indices\"")),
    };
    let levels = ps.int("levels", 3)?;
    let levels_line = ps.line_of("levels").unwrap_or(line);
    if !(0..=12).contains(&levels) {
        return Err(err(
            path,
            levels_line,
            format!("loopsubdiv \"levels\" must lie in 0..=12 (got {levels})"),
        ));
    }
    // Each level makes four triangles of one; check the result against the budget before
    // building it (about 100 bytes a triangle while subdividing).
    let triangles_after = (idx.len() as u64).saturating_mul(1u64 << (2 * levels));
    let need = triangles_after.saturating_mul(100);
    let budget = rackfocus_core::limits::scene_memory();
    if need > budget {
        return Err(err(
            path,
            levels_line,
            format!(
                "loopsubdiv: {} levels make {triangles_after} triangles, about {}, more than the \
                 scene memory budget of {} (--max-scene-memory)",
                levels,
                rackfocus_core::limits::human(need),
                rackfocus_core::limits::human(budget)
            ),
        ));
    }
    let s = crate::subdiv::loop_subdivide(points(&p), idx, levels as u32).map_err(|e| {
        err(
            path,
            ps.line_of("indices").unwrap_or(line),
            format!("loopsubdiv: {e}"),
        )
    })?;
    Ok(at.mesh(s.positions, s.indices, Some(s.normals), None))
}

fn triangle_mesh(
    path: &Path,
    ps: &ParamSet,
    line: usize,
    at: &Placement,
) -> Result<ShapeDesc, SceneError> {
    let p = ps
        .floats("P", &["point3", "point"], 3)?
        .ok_or_else(|| err(path, line, "trianglemesh needs \"point3 P\""))?;
    let n_verts = p.len() / 3;
    let idx = match ps.ints("indices")? {
        Some(v) => triangles(path, &v, n_verts, ps.line_of("indices").unwrap_or(line))?,
        None if n_verts == 3 => vec![[0, 1, 2]],
        None => {
            return Err(err(
                path,
                line,
                "trianglemesh needs \"integer indices\" unless it has exactly 3 vertices",
            ))
        }
    };
    let normals = match ps.floats("N", &["normal", "normal3"], 3)? {
        Some(n) if n.len() != p.len() => {
            return Err(err(
                path,
                ps.line_of("N").unwrap_or(line),
                format!(
                    "\"normal N\" has {} normals for {n_verts} vertices",
                    n.len() / 3
                ),
            ))
        }
        Some(n) => Some(points(&n)),
        None => None,
    };
    let uvs = match ps.floats("uv", &["point2"], 2)? {
        Some(uv) if uv.len() / 2 == n_verts => Some(uv.chunks(2).map(|c| [c[0], c[1]]).collect()),
        Some(uv) => {
            return Err(err(
                path,
                ps.line_of("uv").unwrap_or(line),
                format!(
                    "\"point2 uv\" has {} values for {n_verts} vertices",
                    uv.len() / 2
                ),
            ))
        }
        None => None,
    };
    let _ = ps.floats("S", &["vector3", "vector"], 3);
    let _ = ps.ints("faceIndices");
    Ok(at.mesh(points(&p), idx, normals, uvs))
}

/// A shape of an object definition placed by an instance transform.
pub(super) fn transform_shape(s: &ShapeDesc, xf: &DMat4) -> ShapeDesc {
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
            alpha,
            alpha_texture,
            medium,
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
                emission: emission.clone(),
                emission_two_sided: *emission_two_sided,
                alpha: *alpha,
                alpha_texture: alpha_texture.clone(),
                medium: medium.clone(),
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
            alpha,
            alpha_texture,
            medium,
        } => {
            let s = (xf.transform_vector3(DVec3::X).length()
                + xf.transform_vector3(DVec3::Y).length()
                + xf.transform_vector3(DVec3::Z).length())
                / 3.0;
            ShapeDesc::Sphere {
                center: tp(center),
                radius: radius * s,
                material: material.clone(),
                emission: emission.clone(),
                emission_two_sided: *emission_two_sided,
                alpha: *alpha,
                alpha_texture: alpha_texture.clone(),
                medium: medium.clone(),
            }
        }
        other => unreachable!("the importer only makes spheres and triangle meshes, not {other:?}"),
    }
}
