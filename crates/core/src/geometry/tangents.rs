//! The surface's derivatives at a hit, for bump mapping: how the point and the shading
//! normal change with the surface's (u, v), as pbrt-v4 computes them.
//!
//! - Triangles: dp/du and dp/dv from the texture coordinates (any two perpendicular
//!   tangents when those are degenerate); with vertex normals, pbrt-v4's shading tangents
//!   (dp/du made perpendicular to the shading normal, and their cross product) and dn/du,
//!   dn/dv from the normals; without, the geometric tangents and no change of normal.
//! - Spheres: the derivatives of pbrt-v4's (phi, theta) parameterisation about the z axis,
//!   u = phi / 2 pi, v = 1 - theta / pi; the normal changes as the point does, over r.
//! - Curves: pbrt-v4's dp/du along and dp/dv across (see `curve`), the normal unchanged.
//! - Instances: the object's, carried to render space by the instance's transform.

use super::{Geometry, Hit, Ray, CURVE_HIT, NO_INSTANCE, SPHERE_BIT};
use glam::{Vec2, Vec3A};

/// dp/du, dp/dv of the shading geometry and dn/du, dn/dv of its normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tangents {
    pub dpdu: Vec3A,
    pub dpdv: Vec3A,
    pub dndu: Vec3A,
    pub dndv: Vec3A,
}

/// Two unit vectors perpendicular to unit `n` and to each other (Duff et al. 2017).
fn perpendiculars(n: Vec3A) -> (Vec3A, Vec3A) {
    let sign = if n.z >= 0.0 { 1.0 } else { -1.0 };
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (
        Vec3A::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        Vec3A::new(b, sign + n.y * n.y * a, -n.y),
    )
}

/// The derivatives of `f` at the vertices over (u, v) given the vertices' `uv`: pbrt-v4's
/// solve of the 2x2 system, `None` where the texture coordinates are degenerate.
fn by_uv(f: [Vec3A; 3], uv: [Vec2; 3]) -> Option<(Vec3A, Vec3A)> {
    let (duv02, duv12) = (uv[0] - uv[2], uv[1] - uv[2]);
    let (d02, d12) = (f[0] - f[2], f[1] - f[2]);
    let det = duv02.x * duv12.y - duv02.y * duv12.x;
    if det.abs() < 1e-9 {
        return None;
    }
    let inv = 1.0 / det;
    let du = (d02 * duv12.y - d12 * duv02.y) * inv;
    let dv = (d12 * duv02.x - d02 * duv12.x) * inv;
    (du.is_finite() && dv.is_finite()).then_some((du, dv))
}

impl Geometry {
    /// The derivatives of the surface at a hit whose shading normal is `ns` (the one
    /// `surface` gives).
    #[cold]
    #[inline(never)]
    pub fn tangents(&self, ray: &Ray, hit: &Hit, ns: Vec3A) -> Tangents {
        if hit.inst == CURVE_HIT {
            return self.curve_tangents(ray, hit);
        }
        if hit.inst != NO_INSTANCE {
            return self.instance_tangents(ray, hit, ns);
        }
        if hit.prim & SPHERE_BIT != 0 {
            let s = &self.spheres[(hit.prim & !SPHERE_BIT) as usize];
            let p = ray.o + ray.d * hit.t - s.center;
            let pi = crate::math::PI;
            // dp/dphi = (-y, x, 0); dp/dtheta = (z cos phi, z sin phi, -r sin theta), with
            // cos phi sin theta = x / r, so z cos phi = z x / rho for rho = |(x, y)|.
            let rho = (p.x * p.x + p.y * p.y).sqrt();
            let dpdu = Vec3A::new(-p.y, p.x, 0.0) * (2.0 * pi);
            let dtheta = if rho > 0.0 {
                Vec3A::new(p.z * p.x / rho, p.z * p.y / rho, -rho)
            } else {
                Vec3A::X * p.z.abs()
            };
            // v = 1 - theta / pi: dp/dv = -pi dp/dtheta.
            let dpdv = dtheta * -pi;
            let inv_r = 1.0 / s.radius;
            return Tangents {
                dpdu,
                dpdv,
                dndu: dpdu * inv_r,
                dndv: dpdv * inv_r,
            };
        }
        let i = hit.prim as usize;
        let p = self.triangles[i].p;
        let uv = self
            .tri_uvs
            .get(i)
            .copied()
            .unwrap_or([Vec2::ZERO, Vec2::X, Vec2::ONE]);
        let (dpdu, dpdv) = by_uv(p, uv)
            .filter(|(u, v)| u.cross(*v).length_squared() > 0.0)
            .unwrap_or_else(|| {
                let ng = (p[2] - p[0]).cross(p[1] - p[0]).normalize_or(Vec3A::Z);
                perpendiculars(ng)
            });
        match self.tri_normals.get(i).copied().flatten() {
            None => Tangents {
                dpdu,
                dpdv,
                dndu: Vec3A::ZERO,
                dndv: Vec3A::ZERO,
            },
            Some(n) => {
                let mut ss = dpdu - ns * ns.dot(dpdu);
                let mut ts = ns.cross(ss);
                if ts.length_squared() == 0.0 {
                    (ss, ts) = perpendiculars(ns);
                }
                let (dndu, dndv) = by_uv(n, uv).unwrap_or((Vec3A::ZERO, Vec3A::ZERO));
                Tangents {
                    dpdu: ss,
                    dpdv: ts,
                    dndu,
                    dndv,
                }
            }
        }
    }
}
