//! Triangles and the watertight intersection test.

use super::{Aabb, Ray};
use crate::math::gamma;
use glam::Vec3A;

#[derive(Clone, Copy, Debug)]
pub struct Triangle {
    pub p: [Vec3A; 3],
}

/// Per-ray constants of the watertight test: the axis permutation that makes the ray
/// direction's largest component `z`, and the shear that aligns the ray with `+z`.
#[derive(Clone, Copy, Debug)]
pub struct RayShear {
    pub(super) kx: usize,
    pub(super) ky: usize,
    pub(super) kz: usize,
    pub(super) sx: f32,
    pub(super) sy: f32,
    pub(super) sz: f32,
}

impl RayShear {
    /// The shear for `d`, or a placeholder when no triangle will be tested.
    #[inline]
    pub fn new_if(d: Vec3A, needed: bool) -> Self {
        if needed {
            Self::new(d)
        } else {
            RayShear {
                kx: 0,
                ky: 1,
                kz: 2,
                sx: 0.0,
                sy: 0.0,
                sz: 1.0,
            }
        }
    }

    #[inline]
    pub fn new(d: Vec3A) -> Self {
        let a = d.abs();
        let kz = if a.x > a.y {
            if a.x > a.z {
                0
            } else {
                2
            }
        } else if a.y > a.z {
            1
        } else {
            2
        };
        let kx = (kz + 1) % 3;
        let ky = (kx + 1) % 3;
        let d = d.to_array();
        let dz = d[kz];
        RayShear {
            kx,
            ky,
            kz,
            sx: -d[kx] / dz,
            sy: -d[ky] / dz,
            sz: 1.0 / dz,
        }
    }
}

impl Triangle {
    pub fn bounds(&self) -> Aabb {
        Aabb {
            min: self.p[0].min(self.p[1]).min(self.p[2]),
            max: self.p[0].max(self.p[1]).max(self.p[2]),
        }
    }

    pub fn area(&self) -> f32 {
        0.5 * (self.p[1] - self.p[0])
            .cross(self.p[2] - self.p[0])
            .length()
    }

    /// Woop–Benthin–Wald watertight intersection: rays through a shared edge or vertex
    /// hit at least one of the triangles that share it. Returns `(t, b1, b2)`.
    #[inline]
    pub fn intersect(&self, ray: &Ray, sh: &RayShear, t_max: f32) -> Option<(f32, f32, f32)> {
        // One copy of the test per permutation, so the axes are picked by fixed shuffles
        // rather than by indexing each vertex in memory; the arithmetic is the same.
        match sh.kz {
            0 => self.intersect_permuted::<1, 2, 0>(ray, sh, t_max),
            1 => self.intersect_permuted::<2, 0, 1>(ray, sh, t_max),
            _ => self.intersect_permuted::<0, 1, 2>(ray, sh, t_max),
        }
    }

    /// `intersect` with the ray's permutation `(KX, KY, KZ)` (that of `sh`) fixed.
    #[inline(always)]
    fn intersect_permuted<const KX: usize, const KY: usize, const KZ: usize>(
        &self,
        ray: &Ray,
        sh: &RayShear,
        t_max: f32,
    ) -> Option<(f32, f32, f32)> {
        debug_assert_eq!((sh.kx, sh.ky, sh.kz), (KX, KY, KZ));
        let perm = |v: Vec3A| {
            let a = v - ray.o;
            [a[KX], a[KY], a[KZ]]
        };
        let mut p0 = perm(self.p[0]);
        let mut p1 = perm(self.p[1]);
        let mut p2 = perm(self.p[2]);
        for p in [&mut p0, &mut p1, &mut p2] {
            p[0] += sh.sx * p[2];
            p[1] += sh.sy * p[2];
        }
        let mut e0 = p1[0] * p2[1] - p1[1] * p2[0];
        let mut e1 = p2[0] * p0[1] - p2[1] * p0[0];
        let mut e2 = p0[0] * p1[1] - p0[1] * p1[0];
        if e0 == 0.0 || e1 == 0.0 || e2 == 0.0 {
            // Fall back to double precision on an edge, as pbrt-v4 does.
            let d =
                |a: f32, b: f32, c: f32, e: f32| (a as f64 * b as f64 - c as f64 * e as f64) as f32;
            e0 = d(p1[0], p2[1], p1[1], p2[0]);
            e1 = d(p2[0], p0[1], p2[1], p0[0]);
            e2 = d(p0[0], p1[1], p0[1], p1[0]);
        }
        if (e0 < 0.0 || e1 < 0.0 || e2 < 0.0) && (e0 > 0.0 || e1 > 0.0 || e2 > 0.0) {
            return None;
        }
        let det = e0 + e1 + e2;
        if det == 0.0 {
            return None;
        }
        p0[2] *= sh.sz;
        p1[2] *= sh.sz;
        p2[2] *= sh.sz;
        let t_scaled = e0 * p0[2] + e1 * p1[2] + e2 * p2[2];
        if det < 0.0 && (t_scaled >= 0.0 || t_scaled < t_max * det) {
            return None;
        }
        if det > 0.0 && (t_scaled <= 0.0 || t_scaled > t_max * det) {
            return None;
        }
        let inv_det = 1.0 / det;
        let t = t_scaled * inv_det;
        if t.is_nan() || t >= t_max {
            return None;
        }
        // Make sure t is conservatively greater than zero (pbrt-v4 section 6.8.7).
        let max_zt = p0[2].abs().max(p1[2].abs()).max(p2[2].abs());
        let delta_z = gamma(3) * max_zt;
        let max_xt = p0[0].abs().max(p1[0].abs()).max(p2[0].abs());
        let max_yt = p0[1].abs().max(p1[1].abs()).max(p2[1].abs());
        let delta_x = gamma(5) * (max_xt + max_zt);
        let delta_y = gamma(5) * (max_yt + max_zt);
        let delta_e = 2.0 * (gamma(2) * max_xt * max_yt + delta_y * max_xt + delta_x * max_yt);
        let max_e = e0.abs().max(e1.abs()).max(e2.abs());
        let delta_t =
            3.0 * (gamma(3) * max_e * max_zt + delta_e * max_zt + delta_z * max_e) * inv_det.abs();
        if t <= delta_t {
            return None;
        }
        Some((t, e1 * inv_det, e2 * inv_det))
    }

    /// Point from barycentrics, its error bound and the unit geometric normal.
    #[inline]
    pub fn surface(&self, b1: f32, b2: f32) -> (Vec3A, Vec3A, Vec3A) {
        let b0 = 1.0 - b1 - b2;
        let p = self.p[0] * b0 + self.p[1] * b1 + self.p[2] * b2;
        let abs_sum = (self.p[0] * b0).abs() + (self.p[1] * b1).abs() + (self.p[2] * b2).abs();
        let p_error = abs_sum * gamma(7);
        let n = (self.p[1] - self.p[0]).cross(self.p[2] - self.p[0]);
        (p, p_error, n.normalize_or(Vec3A::Z))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: Vec3A, d: Vec3A) -> Ray {
        Ray {
            o,
            d: d.normalize(),
            time: 0.0,
        }
    }

    #[test]
    fn hits_inside_misses_outside() {
        let t = Triangle {
            p: [
                Vec3A::new(-1.0, -1.0, 5.0),
                Vec3A::new(1.0, -1.0, 5.0),
                Vec3A::new(0.0, 1.0, 5.0),
            ],
        };
        let r = ray(Vec3A::ZERO, Vec3A::Z);
        let (tt, b1, b2) = t.intersect(&r, &RayShear::new(r.d), f32::INFINITY).unwrap();
        assert!((tt - 5.0).abs() < 1e-5);
        assert!(b1 > 0.0 && b2 > 0.0 && b1 + b2 < 1.0);
        let r = ray(Vec3A::new(2.0, 0.0, 0.0), Vec3A::Z);
        assert!(t
            .intersect(&r, &RayShear::new(r.d), f32::INFINITY)
            .is_none());
        let r = ray(Vec3A::ZERO, -Vec3A::Z);
        assert!(t
            .intersect(&r, &RayShear::new(r.d), f32::INFINITY)
            .is_none());
    }

    #[test]
    fn shared_edge_never_leaks() {
        // Two triangles sharing the diagonal of a quad; rays aimed exactly at the diagonal.
        let a = Triangle {
            p: [
                Vec3A::new(0.0, 0.0, 3.0),
                Vec3A::new(1.0, 0.0, 3.0),
                Vec3A::new(1.0, 1.0, 3.0),
            ],
        };
        let b = Triangle {
            p: [
                Vec3A::new(0.0, 0.0, 3.0),
                Vec3A::new(1.0, 1.0, 3.0),
                Vec3A::new(0.0, 1.0, 3.0),
            ],
        };
        for i in 0..1000 {
            let s = (i as f32 + 0.5) / 1000.0;
            let target = Vec3A::new(s, s, 3.0);
            let o = Vec3A::new(0.37, -0.21, 0.0);
            let r = ray(o, target - o);
            let sh = RayShear::new(r.d);
            assert!(
                a.intersect(&r, &sh, f32::INFINITY).is_some()
                    || b.intersect(&r, &sh, f32::INFINITY).is_some(),
                "ray {i} slipped through the shared edge"
            );
        }
    }

    #[test]
    fn degenerate_triangle_is_never_hit() {
        let t = Triangle {
            p: [
                Vec3A::new(0.0, 0.0, 3.0),
                Vec3A::new(1.0, 0.0, 3.0),
                Vec3A::new(2.0, 0.0, 3.0),
            ],
        };
        let r = ray(Vec3A::new(0.5, 0.0, 0.0), Vec3A::Z);
        assert!(t
            .intersect(&r, &RayShear::new(r.d), f32::INFINITY)
            .is_none());
    }
}
