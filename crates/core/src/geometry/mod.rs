//! Shapes, their intersection routines and the BVH over them.
//!
//! # Layout
//! - `sphere`: robust ray-sphere intersection and its error bound.
//! - `triangle`: the watertight ray-triangle test of Woop, Benthin and Wald (2013), as in
//!   pbrt-v4, with its error bound.
//! - `triangle4`: the same test on a BVH leaf's two to four triangles at once, in SSE2 lanes,
//!   each lane's result the scalar test's bit for bit.
//! - `bvh`: a binned-SAH bounding-volume hierarchy over both, with closest-hit and any-hit
//!   traversal.
//! - `curve`: pbrt-v4's curves (flat, cylinder, ribbon), under a BVH of their own.
//! - `alpha`: alpha cut-outs, shapes hit only where their mask lets a ray stop.
//! - `tangents`: the surface's derivatives over (u, v) at a hit, for bump mapping.
//! - `instance`: object instances, each an object's own geometry seen through a transform,
//!   under a BVH of their own.
//!
//! All coordinates here are f32 *relative to the camera*: the scene loader subtracts the
//! eye position in f64 first, so a scene far from the origin keeps its precision where the
//! camera looks.

mod alpha;
mod bvh;
mod curve;
mod instance;
mod sphere;
mod tangents;
mod triangle;
mod triangle4;
mod wide;

pub use alpha::{AlphaMask, NO_ALPHA};
pub use bvh::{Aabb, Bvh};
pub use curve::{Curve, CurveKind, CurvePiece, CURVE_BIT};
pub use instance::Instance;
pub use sphere::Sphere;
pub use tangents::Tangents;
pub use triangle::{RayShear, Triangle};

use glam::Vec3A;

/// A ray `o + t d` with `d` of unit length.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub o: Vec3A,
    pub d: Vec3A,
    /// The motion time the ray is traced at (`motion`): what moving instances are placed by.
    /// Every ray of a path keeps its camera ray's.
    pub time: f32,
}

/// A primitive reference: bit 31 set for a sphere, clear for a triangle; in a hit, bit 30
/// (`CURVE_BIT`) marks a curve piece.
pub type PrimRef = u32;
pub const SPHERE_BIT: u32 = 1 << 31;

/// The closest hit found so far.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f32,
    pub prim: PrimRef,
    /// Barycentrics of vertices 1 and 2 (triangles only).
    pub b1: f32,
    pub b2: f32,
    /// The instance hit (`prim` is then its object's), `CURVE_HIT` for a curve of this
    /// geometry (`prim` its piece with `CURVE_BIT`, `b1`, `b2` its u and v), or
    /// `NO_INSTANCE`: the common case, spheres and triangles, is the one test away.
    pub inst: u32,
}
pub const NO_INSTANCE: u32 = u32::MAX;
pub const CURVE_HIT: u32 = u32::MAX - 1;

/// The `inst` of a hit on primitive `r` of a geometry (not through an instance).
pub(super) fn own_hit(r: PrimRef) -> u32 {
    if r & (SPHERE_BIT | CURVE_BIT) == CURVE_BIT {
        CURVE_HIT
    } else {
        NO_INSTANCE
    }
}

/// Per-primitive attributes the integrator looks up after a hit.
#[derive(Clone, Copy, Debug)]
pub struct PrimInfo {
    pub material: u32,
    /// Index into the scene's light list, or `NO_LIGHT`.
    pub light: u32,
}
pub const NO_LIGHT: u32 = u32::MAX;
/// The `material` of a primitive that only bounds media (pbrt-v4's `interface`): a ray
/// passes through it unchanged. Only scenes with media keep such primitives.
pub const INTERFACE_MATERIAL: u32 = u32::MAX - 1;

/// Everything about the surface at a hit point the integrator needs.
#[derive(Clone, Copy, Debug)]
pub struct SurfacePoint {
    pub p: Vec3A,
    /// Conservative bound on the absolute error of `p`, per axis.
    pub p_error: Vec3A,
    /// Geometric normal (unit), facing the side the ray came from is NOT guaranteed.
    pub ng: Vec3A,
    /// Shading normal (unit), on the same side as `ng`.
    pub ns: Vec3A,
    pub info: PrimInfo,
}

/// The scene's shapes and their acceleration structure.
#[derive(Clone, Debug, Default)]
pub struct Geometry {
    pub spheres: Vec<Sphere>,
    pub sphere_info: Vec<PrimInfo>,
    pub triangles: Vec<Triangle>,
    pub tri_info: Vec<PrimInfo>,
    /// Vertex normals per triangle, or empty when no mesh has normals; `None` entries use
    /// the geometric normal.
    pub tri_normals: Vec<Option<[Vec3A; 3]>>,
    /// Texture coordinates per triangle, or empty when no shape has any; triangles of
    /// meshes without them get pbrt-v4's (0,0), (1,0), (1,1).
    pub tri_uvs: Vec<[glam::Vec2; 3]>,
    /// Alpha masks, and per sphere and per triangle the index of its mask or `NO_ALPHA`
    /// (both lists empty, or shorter than the shapes, where no shape has one).
    pub alphas: Vec<AlphaMask>,
    pub sphere_alpha: Vec<u32>,
    pub tri_alpha: Vec<u32>,
    /// Per sphere and per triangle its medium interface (`medium::interface`), or
    /// `NO_TRANSITION`; both lists empty, or shorter than the shapes, where none has one.
    pub sphere_media: Vec<u32>,
    pub tri_media: Vec<u32>,
    pub bvh: Bvh,
    /// The objects instances show, each in its own space with its own BVH (and no
    /// instances or lights of its own).
    pub objects: Vec<Geometry>,
    pub instances: Vec<Instance>,
    instance_bvh: Bvh,
    /// Curve segments, with their attributes and masks (`curve_alpha` as `tri_alpha`), and
    /// the pieces they are cut into, under a BVH of their own.
    pub curves: Vec<Curve>,
    pub curve_info: Vec<PrimInfo>,
    pub curve_alpha: Vec<u32>,
    pub curve_pieces: Vec<CurvePiece>,
    curve_bvh: Bvh,
    /// Whether there are instances or curves (set by `build`): one test on the hot path.
    others: bool,
    /// For scenes of a few spheres and nothing else: the spheres four to a SIMD group, whose
    /// four lanes run the exact sphere test at once (each as the scalar test, bit for bit).
    small_spheres: Vec<SphereQuad>,
}

/// Four spheres in structure-of-arrays form; unused lanes are never hit (radius^2 -1).
#[derive(Clone, Debug)]
struct SphereQuad {
    cx: glam::Vec4,
    cy: glam::Vec4,
    cz: glam::Vec4,
    r2: glam::Vec4,
    first: u32,
    count: u32,
}

impl Geometry {
    /// Builds the BVH over every shape added so far.
    pub fn build(&mut self) {
        let mut bounds = Vec::with_capacity(self.spheres.len() + self.triangles.len());
        let mut refs = Vec::with_capacity(bounds.capacity());
        for (i, s) in self.spheres.iter().enumerate() {
            bounds.push(s.bounds());
            refs.push(i as u32 | SPHERE_BIT);
        }
        for (i, t) in self.triangles.iter().enumerate() {
            bounds.push(t.bounds());
            refs.push(i as u32);
        }
        self.bvh = Bvh::build_packed(&bounds, refs, &self.triangles);
        let inst_bounds: Vec<Aabb> = self
            .instances
            .iter()
            .map(|i| i.bounds(&self.objects[i.object as usize].bounds()))
            .collect();
        self.instance_bvh = Bvh::build(&inst_bounds, (0..inst_bounds.len() as u32).collect());
        let curve_bounds = self.curve_bounds();
        self.curve_bvh = Bvh::build(&curve_bounds, (0..curve_bounds.len() as u32).collect());
        assert!(
            self.triangles.len() < CURVE_BIT as usize
                && self.curve_pieces.len() < CURVE_BIT as usize,
            "more than 2^30 triangles or curve pieces"
        );
        self.others = !self.instances.is_empty() || !self.curves.is_empty();
        self.small_spheres.clear();
        if self.triangles.is_empty()
            && !self.others
            && self.alphas.is_empty()
            && !self.spheres.is_empty()
            && self.spheres.len() <= 8
        {
            for (q, chunk) in self.spheres.chunks(4).enumerate() {
                let lane =
                    |k: usize, f: &dyn Fn(&Sphere) -> f32, pad: f32| chunk.get(k).map_or(pad, f);
                let v = |f: &dyn Fn(&Sphere) -> f32, pad: f32| {
                    glam::Vec4::new(
                        lane(0, f, pad),
                        lane(1, f, pad),
                        lane(2, f, pad),
                        lane(3, f, pad),
                    )
                };
                self.small_spheres.push(SphereQuad {
                    cx: v(&|s| s.center.x, 0.0),
                    cy: v(&|s| s.center.y, 0.0),
                    cz: v(&|s| s.center.z, 0.0),
                    r2: v(&|s| s.radius * s.radius, -1.0),
                    first: (q * 4) as u32,
                    count: chunk.len() as u32,
                });
            }
        }
    }

    /// `Sphere::intersect` of the quad's four spheres at once: each lane's distance (+inf
    /// where it is missed) and the lanes hit before `t_max`. Every lane does the scalar
    /// test's operations in its order (SSE's lanes round as its scalar operations do, and
    /// glam's `dot` adds x, y, then z), so each distance is the scalar test's, bit for bit.
    #[inline(always)]
    fn quad_hits(q: &SphereQuad, ray: &Ray, t_max: f32) -> (glam::Vec4, u32) {
        use glam::Vec4;
        let (fx, fy, fz) = (
            Vec4::splat(ray.o.x) - q.cx,
            Vec4::splat(ray.o.y) - q.cy,
            Vec4::splat(ray.o.z) - q.cz,
        );
        let (dx, dy, dz) = (
            Vec4::splat(ray.d.x),
            Vec4::splat(ray.d.y),
            Vec4::splat(ray.d.z),
        );
        let b = -(fx * dx + fy * dy + fz * dz);
        let (lx, ly, lz) = (fx + dx * b, fy + dy * b, fz + dz * b);
        let disc = q.r2 - (lx * lx + ly * ly + lz * lz);
        let live = disc.cmpge(Vec4::ZERO).bitmask() & ((1u32 << q.count) - 1);
        if live == 0 {
            return (Vec4::INFINITY, 0);
        }
        let c = (fx * fx + fy * fy + fz * fz) - q.r2;
        let qq = b + crate::math::sqrt4(disc).copysign(b);
        let a = c / qq;
        let a_first = a.cmplt(qq);
        let on_q = qq.cmpeq(Vec4::ZERO);
        let t0 = Vec4::select(on_q, Vec4::ZERO, Vec4::select(a_first, a, qq));
        let t1 = Vec4::select(on_q, Vec4::ZERO, Vec4::select(a_first, qq, a));
        let tm = Vec4::splat(t_max);
        let ok0 = t0.cmpgt(Vec4::ZERO) & t0.cmplt(tm);
        let ok1 = t1.cmpgt(Vec4::ZERO) & t1.cmplt(tm);
        let t = Vec4::select(ok0, t0, Vec4::select(ok1, t1, Vec4::INFINITY));
        (t, (ok0 | ok1).bitmask() & live)
    }

    /// The quad's nearest hit before `t_max`: its distance and lane, the first lane of
    /// equal distances (as testing the lanes in turn, each against the nearest so far).
    #[inline(always)]
    fn quad_nearest(q: &SphereQuad, ray: &Ray, t_max: f32) -> Option<(f32, u32)> {
        let (t, hit) = Self::quad_hits(q, ray, t_max);
        if hit == 0 {
            return None;
        }
        let nearest = t.min_element();
        let lane = (t.cmpeq(glam::Vec4::splat(nearest)).bitmask() & hit).trailing_zeros();
        Some((nearest, lane))
    }

    pub fn is_empty(&self) -> bool {
        self.spheres.is_empty()
            && self.triangles.is_empty()
            && self.instances.is_empty()
            && self.curves.is_empty()
    }

    pub fn bounds(&self) -> Aabb {
        self.bvh
            .bounds()
            .union(&self.instance_bvh.bounds())
            .union(&self.curve_bvh.bounds())
    }

    /// Closest hit with `t < t_max`.
    #[inline]
    pub fn intersect(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        if !self.small_spheres.is_empty() {
            // Same spheres, same order, same exact test as the BVH's single leaf, four
            // lanes at a time: a quad's nearest hit is what testing its lanes in turn finds.
            let mut best = None;
            let mut t_max = t_max;
            for q in &self.small_spheres {
                if let Some((t, k)) = Self::quad_nearest(q, ray, t_max) {
                    t_max = t;
                    best = Some(Hit {
                        t,
                        prim: (q.first + k) | SPHERE_BIT,
                        b1: 0.0,
                        b2: 0.0,
                        inst: NO_INSTANCE,
                    });
                }
            }
            return best;
        }
        let hit = if self.alphas.is_empty() {
            self.bvh
                .intersect(ray, t_max, &self.spheres, &self.triangles)
        } else {
            self.intersect_masked(ray, t_max)
        };
        if !self.others {
            return hit;
        }
        self.intersect_others(ray, t_max, hit)
    }

    /// `intersect` of the curves and instances, given the shapes' closest hit.
    #[inline(never)]
    fn intersect_others(&self, ray: &Ray, t_max: f32, mut hit: Option<Hit>) -> Option<Hit> {
        if !self.curves.is_empty() {
            hit = self
                .intersect_curves(ray, hit.map_or(t_max, |h| h.t))
                .or(hit);
        }
        if self.instances.is_empty() {
            return hit;
        }
        self.intersect_instances(ray, hit.map_or(t_max, |h| h.t))
            .or(hit)
    }

    /// Whether anything blocks the ray before `t_max`.
    #[inline]
    pub fn occluded(&self, ray: &Ray, t_max: f32) -> bool {
        if !self.small_spheres.is_empty() {
            return self
                .small_spheres
                .iter()
                .any(|q| Self::quad_hits(q, ray, t_max).1 != 0);
        }
        let shapes = if self.alphas.is_empty() {
            self.bvh
                .occluded(ray, t_max, &self.spheres, &self.triangles)
        } else {
            self.occluded_masked(ray, t_max)
        };
        shapes
            || (self.others
                && ((!self.curves.is_empty() && self.occluded_curves(ray, t_max))
                    || (!self.instances.is_empty() && self.occluded_instances(ray, t_max))))
    }

    /// Surface (u, v) at a hit, for textures. Spheres use pbrt-v4's parameterisation about
    /// the world z axis: u = phi / 2 pi, v = 1 - theta / pi.
    pub fn uv(&self, ray: &Ray, hit: &Hit) -> glam::Vec2 {
        if hit.inst == CURVE_HIT {
            return glam::Vec2::new(hit.b1, hit.b2);
        }
        if hit.inst != NO_INSTANCE {
            return self.instance_uv(ray, hit);
        }
        if hit.prim & SPHERE_BIT != 0 {
            let s = &self.spheres[(hit.prim & !SPHERE_BIT) as usize];
            let d = (ray.o + ray.d * hit.t - s.center).normalize_or(Vec3A::Z);
            let phi = crate::math::atan2(d.y, d.x);
            let u = (phi / (2.0 * crate::math::PI)).rem_euclid(1.0);
            let v = 1.0 - crate::math::acos(d.z) / crate::math::PI;
            glam::Vec2::new(u, v)
        } else {
            let uv = self.tri_uvs.get(hit.prim as usize).copied().unwrap_or([
                glam::Vec2::ZERO,
                glam::Vec2::X,
                glam::Vec2::ONE,
            ]);
            let b0 = 1.0 - hit.b1 - hit.b2;
            uv[0] * b0 + uv[1] * hit.b1 + uv[2] * hit.b2
        }
    }

    /// `surface` of a curve or an instance hit.
    #[cold]
    #[inline(never)]
    fn other_surface(&self, ray: &Ray, hit: &Hit) -> SurfacePoint {
        if hit.inst == CURVE_HIT {
            self.curve_surface(ray, hit)
        } else {
            self.instance_surface(ray, hit)
        }
    }

    /// The medium interface of the primitive hit (`medium::NO_TRANSITION` for curves and
    /// instances, which bound no media).
    #[inline]
    pub fn medium_interface(&self, hit: &Hit) -> u32 {
        let none = crate::medium::NO_TRANSITION;
        if hit.inst != NO_INSTANCE {
            return none;
        }
        if hit.prim & SPHERE_BIT != 0 {
            let i = (hit.prim & !SPHERE_BIT) as usize;
            self.sphere_media.get(i).copied().unwrap_or(none)
        } else {
            self.tri_media
                .get(hit.prim as usize)
                .copied()
                .unwrap_or(none)
        }
    }

    /// Reconstructs the surface at a hit.
    #[inline]
    pub fn surface(&self, ray: &Ray, hit: &Hit) -> SurfacePoint {
        if hit.inst != NO_INSTANCE {
            return self.other_surface(ray, hit);
        }
        if hit.prim & SPHERE_BIT != 0 {
            let i = (hit.prim & !SPHERE_BIT) as usize;
            let (p, p_error, n) = self.spheres[i].surface(ray, hit.t);
            SurfacePoint {
                p,
                p_error,
                ng: n,
                ns: n,
                info: self.sphere_info[i],
            }
        } else {
            let i = hit.prim as usize;
            let tri = &self.triangles[i];
            let (p, p_error, ng) = tri.surface(hit.b1, hit.b2);
            let ns = match self.tri_normals.get(i).copied().flatten() {
                Some(n) => {
                    let b0 = 1.0 - hit.b1 - hit.b2;
                    let ns = n[0] * b0 + n[1] * hit.b1 + n[2] * hit.b2;
                    let len = ns.length();
                    if len > 0.0 && len.is_finite() {
                        let ns = ns / len;
                        if ns.dot(ng) < 0.0 {
                            -ns
                        } else {
                            ns
                        }
                    } else {
                        ng
                    }
                }
                None => ng,
            };
            // The geometric normal follows the shading normal's side (pbrt-v4 convention
            // flips ng toward ns; here ns was flipped toward ng, which is equivalent).
            SurfacePoint {
                p,
                p_error,
                ng,
                ns,
                info: self.tri_info[i],
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The four-lane test of a few spheres gives the scalar tests' nearest hit, bit for bit
    /// and on ties the first sphere, and blocks exactly the rays they block: rays from
    /// outside, inside and on spheres large and small, some grazing, some cut short.
    #[test]
    fn spheres_four_at_a_time_hit_as_one_at_a_time() {
        let mut rng = 11u64;
        let mut unit = || {
            rng = crate::sampling::mix64(rng);
            (rng >> 40) as f32 / (1u64 << 24) as f32
        };
        for (scene, count) in (0..40).map(|k| (k, 1 + k % 8)) {
            let mut g = Geometry::default();
            g.spheres.push(Sphere {
                center: Vec3A::new(0.0, -1000.0, 0.0),
                radius: 1000.0,
            });
            for _ in 1..count {
                let c = Vec3A::new(unit() * 8.0 - 4.0, unit() * 3.0, unit() * 12.0);
                g.spheres.push(Sphere {
                    center: c,
                    radius: 0.01 + unit() * 1.5,
                });
            }
            if scene % 5 == 0 && count > 2 {
                // Two spheres the same: equal distances, the first must win.
                g.spheres[count as usize - 1] = g.spheres[1];
            }
            g.build();
            assert!(!g.small_spheres.is_empty());
            let mut hits = 0;
            for i in 0..2000 {
                let o = if i % 4 == 0 {
                    // On or inside a sphere.
                    let s = g.spheres[i % g.spheres.len()];
                    s.center + Vec3A::new(0.0, s.radius * unit(), 0.0)
                } else {
                    Vec3A::new(unit() * 10.0 - 5.0, unit() * 4.0, unit() * 4.0 - 6.0)
                };
                let to = g.spheres[i % g.spheres.len()].center
                    + Vec3A::new(unit() - 0.5, unit() - 0.5, unit() - 0.5) * 2.0;
                let ray = Ray {
                    o,
                    d: (to - o).normalize_or(Vec3A::Z),
                    time: 0.0,
                };
                let t_max = if i % 3 == 0 {
                    2.0 + unit() * 8.0
                } else {
                    f32::INFINITY
                };
                let mut want = None;
                let mut tm = t_max;
                for (k, s) in g.spheres.iter().enumerate() {
                    if let Some(t) = s.intersect(&ray, tm) {
                        tm = t;
                        want = Some((t.to_bits(), k as u32 | SPHERE_BIT));
                    }
                }
                let got = g.intersect(&ray, t_max).map(|h| (h.t.to_bits(), h.prim));
                assert_eq!(got, want, "scene {scene} ray {i}");
                assert_eq!(
                    g.occluded(&ray, t_max),
                    want.is_some(),
                    "scene {scene} ray {i}"
                );
                hits += want.is_some() as u32;
            }
            assert!(hits > 200 && hits < 1990, "scene {scene}: {hits} hits");
        }
    }
}
