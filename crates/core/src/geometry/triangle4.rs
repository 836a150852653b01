//! A BVH leaf's triangles tested four at a time: the watertight test of `triangle` on the
//! four SSE2 lanes of a register (baseline x86-64: no run-time CPU dispatch), one triangle a
//! lane.
//!
//! Every lane does the scalar test's operations on the same operands in the same order
//! (SSE's lanes round as its scalar operations do; no operation is fused), so each lane's
//! distance and barycentrics are the scalar test's, bit for bit. Where the scalar test
//! would fall back to double precision (an edge function of exactly zero), the leaf is
//! left to the scalar test. Testing a leaf's triangles in turn passes each the closest
//! distance found so far; the tests that depend on that bound are replayed lane by lane in
//! that order, so the hit kept is the one the scalar loop keeps.

use super::triangle::{RayShear, Triangle};
use super::Ray;
use crate::math::gamma;
use glam::Vec4;

/// Up to four triangles in structure-of-arrays form: `v[k][axis]` holds vertex `k`'s
/// coordinate along `axis`, one triangle a lane (a BVH leaf's, in its order). Lanes past
/// the leaf's count repeat the first triangle and are never hit.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(16))]
pub struct TriQuad {
    v: [[Vec4; 3]; 3],
}

/// What testing a quad found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum QuadHit {
    Miss,
    /// The nearest hit kept: `(t, b1, b2)` and its lane.
    Hit(f32, f32, f32, u32),
    /// A lane needs the scalar test's double-precision fallback: test the leaf in turn.
    Scalar,
}

impl TriQuad {
    /// The quad of 1 to 4 triangles, lane `i` holding `tris[i]`.
    pub fn new(tris: &[&Triangle]) -> TriQuad {
        assert!(!tris.is_empty() && tris.len() <= 4);
        let lane = |i: usize| tris.get(i).unwrap_or(&tris[0]);
        let plane =
            |k: usize, axis: usize| Vec4::from_array([0, 1, 2, 3].map(|i| lane(i).p[k][axis]));
        TriQuad {
            v: [0, 1, 2].map(|k| [0, 1, 2].map(|axis| plane(k, axis))),
        }
    }

    /// The nearest of the quad's first `len` triangles hit before `t_max`, as testing them
    /// in lane order with [`Triangle::intersect`] (each against the nearest hit so far)
    /// finds it.
    #[inline]
    pub fn intersect(&self, ray: &Ray, sh: &RayShear, t_max: f32, len: usize) -> QuadHit {
        debug_assert!((1..=4).contains(&len));
        let live = (1u32 << len) - 1;
        match sh.kz {
            0 => self.intersect_permuted::<1, 2, 0>(ray, sh, t_max, live),
            1 => self.intersect_permuted::<2, 0, 1>(ray, sh, t_max, live),
            _ => self.intersect_permuted::<0, 1, 2>(ray, sh, t_max, live),
        }
    }

    #[inline(always)]
    fn intersect_permuted<const KX: usize, const KY: usize, const KZ: usize>(
        &self,
        ray: &Ray,
        sh: &RayShear,
        t_max: f32,
        live: u32,
    ) -> QuadHit {
        debug_assert_eq!((sh.kx, sh.ky, sh.kz), (KX, KY, KZ));
        let o = ray.o.to_array();
        let (ox, oy, oz) = (Vec4::splat(o[KX]), Vec4::splat(o[KY]), Vec4::splat(o[KZ]));
        let (sx, sy, sz) = (Vec4::splat(sh.sx), Vec4::splat(sh.sy), Vec4::splat(sh.sz));
        // Each vertex moved to the ray's origin, permuted and sheared: [x, y, z] planes.
        let vertex = |k: usize| {
            let v = &self.v[k];
            let (x, y, z) = (v[KX] - ox, v[KY] - oy, v[KZ] - oz);
            [x + sx * z, y + sy * z, z]
        };
        let (p0, p1, p2) = (vertex(0), vertex(1), vertex(2));
        let e0 = p1[0] * p2[1] - p1[1] * p2[0];
        let e1 = p2[0] * p0[1] - p2[1] * p0[0];
        let e2 = p0[0] * p1[1] - p0[1] * p1[0];
        let zero = Vec4::ZERO;
        if (e0.cmpeq(zero) | e1.cmpeq(zero) | e2.cmpeq(zero)).bitmask() & live != 0 {
            return QuadHit::Scalar;
        }
        let neg = e0.cmplt(zero) | e1.cmplt(zero) | e2.cmplt(zero);
        let pos = e0.cmpgt(zero) | e1.cmpgt(zero) | e2.cmpgt(zero);
        let det = e0 + e1 + e2;
        let mut ok = !((neg & pos) | det.cmpeq(zero)).bitmask() & live;
        if ok == 0 {
            return QuadHit::Miss;
        }
        let (z0, z1, z2) = (p0[2] * sz, p1[2] * sz, p2[2] * sz);
        let t_scaled = e0 * z0 + e1 * z1 + e2 * z2;
        let bound = Vec4::splat(t_max) * det;
        let below = det.cmplt(zero) & (t_scaled.cmpge(zero) | t_scaled.cmplt(bound));
        let above = det.cmpgt(zero) & (t_scaled.cmple(zero) | t_scaled.cmpgt(bound));
        let inv_det = Vec4::ONE / det;
        let t = t_scaled * inv_det;
        // t >= t_max is false for NaN, so a NaN is caught as not t < t_max.
        ok &= !(below | above).bitmask() & t.cmplt(Vec4::splat(t_max)).bitmask();
        if ok == 0 {
            return QuadHit::Miss;
        }
        // Conservatively in front of the origin (pbrt-v4 section 6.8.7), as the scalar test.
        let max_zt = z0.abs().max(z1.abs()).max(z2.abs());
        let delta_z = Vec4::splat(gamma(3)) * max_zt;
        let max_xt = p0[0].abs().max(p1[0].abs()).max(p2[0].abs());
        let max_yt = p0[1].abs().max(p1[1].abs()).max(p2[1].abs());
        let delta_x = Vec4::splat(gamma(5)) * (max_xt + max_zt);
        let delta_y = Vec4::splat(gamma(5)) * (max_yt + max_zt);
        let delta_e = Vec4::splat(2.0)
            * (Vec4::splat(gamma(2)) * max_xt * max_yt + delta_y * max_xt + delta_x * max_yt);
        let max_e = e0.abs().max(e1.abs()).max(e2.abs());
        let delta_t = Vec4::splat(3.0)
            * (Vec4::splat(gamma(3)) * max_e * max_zt + delta_e * max_zt + delta_z * max_e)
            * inv_det.abs();
        ok &= !t.cmple(delta_t).bitmask();
        if ok == 0 {
            return QuadHit::Miss;
        }
        // The lanes in the scalar loop's order, each against the nearest hit before it:
        // only the bound's tests can change with it.
        let (t, t_scaled, det) = (t.to_array(), t_scaled.to_array(), det.to_array());
        let mut nearest = t_max;
        let mut kept = None;
        while ok != 0 {
            let i = ok.trailing_zeros() as usize;
            ok &= ok - 1;
            let bound = nearest * det[i];
            let out = if det[i] < 0.0 {
                t_scaled[i] < bound
            } else {
                t_scaled[i] > bound
            };
            if !out && t[i] < nearest {
                nearest = t[i];
                kept = Some(i);
            }
        }
        let Some(i) = kept else {
            return QuadHit::Miss;
        };
        let inv = inv_det.to_array()[i];
        let (e1, e2) = (e1.to_array()[i], e2.to_array()[i]);
        QuadHit::Hit(t[i], e1 * inv, e2 * inv, i as u32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::mix64;
    use glam::Vec3A;

    /// What testing the triangles in turn finds: the nearest hit and its index.
    fn scalar(tris: &[Triangle], ray: &Ray, t_max: f32) -> Option<(f32, f32, f32, u32)> {
        let sh = RayShear::new(ray.d);
        let mut t_max = t_max;
        let mut best = None;
        for (i, tri) in tris.iter().enumerate() {
            if let Some((t, b1, b2)) = tri.intersect(ray, &sh, t_max) {
                t_max = t;
                best = Some((t, b1, b2, i as u32));
            }
        }
        best
    }

    fn bits(h: Option<(f32, f32, f32, u32)>) -> Option<(u32, u32, u32, u32)> {
        h.map(|(t, b1, b2, i)| (t.to_bits(), b1.to_bits(), b2.to_bits(), i))
    }

    struct Rng(u64);
    impl Rng {
        fn f(&mut self) -> f32 {
            self.0 = mix64(self.0);
            (self.0 >> 40) as f32 / (1u64 << 24) as f32
        }
        fn v(&mut self, s: f32) -> Vec3A {
            Vec3A::new(self.f() - 0.5, self.f() - 0.5, self.f() - 0.5) * s
        }
    }

    #[test]
    fn four_triangles_at_once_hit_as_one_at_a_time() {
        let mut rng = Rng(7);
        let (mut hits, mut scalar_leaves) = (0, 0);
        for set in 0..400 {
            // Small triangles around a point, some sharing edges and vertices, some the
            // same triangle twice (equal distances: the first must be kept).
            let n = 1 + set % 4;
            let c = rng.v(4.0);
            let shared = rng.v(1.0) + c;
            let mut tris: Vec<Triangle> = (0..n)
                .map(|_| Triangle {
                    p: [shared, c + rng.v(1.0), c + rng.v(1.0)],
                })
                .collect();
            if set % 5 == 0 && n > 1 {
                tris[n - 1] = tris[0];
            }
            if set % 7 == 0 {
                // A degenerate triangle (a line) and one in the ray's plane, below.
                tris[0].p[2] = tris[0].p[0] + (tris[0].p[1] - tris[0].p[0]) * 0.5;
            }
            let quad = TriQuad::new(&tris.iter().collect::<Vec<_>>());
            for k in 0..300 {
                let o = rng.v(12.0);
                // Aimed at a vertex, an edge or the inside of one of them, or anywhere.
                let tri = &tris[k % n];
                let (a, b) = (rng.f(), rng.f());
                let target = match k % 4 {
                    0 => tri.p[k % 3],
                    1 => tri.p[0] + (tri.p[1] - tri.p[0]) * a,
                    2 => {
                        tri.p[0] * (1.0 - a - b * (1.0 - a))
                            + tri.p[1] * a
                            + tri.p[2] * b * (1.0 - a)
                    }
                    _ => c + rng.v(3.0),
                };
                let ray = Ray {
                    o,
                    d: (target - o).normalize(),
                    time: 0.0,
                };
                let t_max = if k % 3 == 0 {
                    f32::INFINITY
                } else {
                    rng.f() * 20.0
                };
                let want = scalar(&tris, &ray, t_max);
                let got = match quad.intersect(&ray, &RayShear::new(ray.d), t_max, n) {
                    QuadHit::Miss => None,
                    QuadHit::Hit(t, b1, b2, lane) => Some((t, b1, b2, lane)),
                    QuadHit::Scalar => {
                        // Expected of rays through a vertex; rare otherwise.
                        scalar_leaves += (k % 4 != 0) as u32;
                        continue;
                    }
                };
                assert_eq!(bits(got), bits(want), "set {set} ray {k}");
                hits += got.is_some() as u32;
            }
        }
        // The test means something: many hits, and the double-precision case is rare but
        // for rays through a vertex.
        assert!(hits > 20_000, "{hits} hits");
        assert!(
            scalar_leaves < 2_000,
            "{scalar_leaves} leaves left to the scalar test"
        );
    }
}
