//! Shapes, their intersection routines and the BVH over them.
//!
//! # Layout
//! - `sphere`: robust ray-sphere intersection and its error bound.
//! - `triangle`: the watertight ray-triangle test of Woop, Benthin and Wald (2013), as in
//!   pbrt-v4, with its error bound.
//! - `bvh`: a binned-SAH bounding-volume hierarchy over both, with closest-hit and any-hit
//!   traversal.
//!
//! All coordinates here are f32 *relative to the camera*: the scene loader subtracts the
//! eye position in f64 first, so a scene far from the origin keeps its precision where the
//! camera looks.

mod bvh;
mod sphere;
mod triangle;

pub use bvh::{Aabb, Bvh};
pub use sphere::Sphere;
pub use triangle::{RayShear, Triangle};

use glam::Vec3A;

/// A ray `o + t d` with `d` of unit length.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub o: Vec3A,
    pub d: Vec3A,
}

/// A primitive reference: bit 31 set for a sphere, clear for a triangle.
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
}

/// Per-primitive attributes the integrator looks up after a hit.
#[derive(Clone, Copy, Debug)]
pub struct PrimInfo {
    pub material: u32,
    /// Index into the scene's light list, or `NO_LIGHT`.
    pub light: u32,
}
pub const NO_LIGHT: u32 = u32::MAX;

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
    pub bvh: Bvh,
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
        self.bvh = Bvh::build(&bounds, refs);
    }

    pub fn is_empty(&self) -> bool {
        self.spheres.is_empty() && self.triangles.is_empty()
    }

    pub fn bounds(&self) -> Aabb {
        self.bvh.bounds()
    }

    /// Closest hit with `t < t_max`.
    #[inline]
    pub fn intersect(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        self.bvh
            .intersect(ray, t_max, &self.spheres, &self.triangles)
    }

    /// Whether anything blocks the ray before `t_max`.
    #[inline]
    pub fn occluded(&self, ray: &Ray, t_max: f32) -> bool {
        self.bvh
            .occluded(ray, t_max, &self.spheres, &self.triangles)
    }

    /// Surface (u, v) at a hit, for textures. Spheres use pbrt-v4's parameterisation about
    /// the world z axis: u = phi / 2 pi, v = 1 - theta / pi.
    pub fn uv(&self, ray: &Ray, hit: &Hit) -> glam::Vec2 {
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

    /// Reconstructs the surface at a hit.
    #[inline]
    pub fn surface(&self, ray: &Ray, hit: &Hit) -> SurfacePoint {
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
