//! Alpha cut-outs, pbrt-v4's `alpha`: a shape with a mask is hit only where the mask lets
//! the ray stop. Where alpha is 1 the surface is there, where it is 0 it is not; in between
//! the ray stops with probability alpha, decided by a hash of the ray and the primitive, so
//! the same ray makes the same choice on every machine and every run, and two masked
//! surfaces along one ray choose independently.
//!
//! Scenes without masks never come here: `Geometry::intersect` and `occluded` take the
//! masked traversal only when `alphas` is not empty.

use super::{bvh::Bvh, Geometry, Hit, PrimRef, Ray, RayShear, CURVE_BIT, NO_INSTANCE, SPHERE_BIT};
use crate::texture::Texture;
use glam::Vec3A;
use std::sync::Arc;

/// One shape's mask: a constant, or a texture read as a number at the hit's (u, v).
#[derive(Clone, Debug)]
pub struct AlphaMask {
    pub value: f32,
    pub texture: Option<Arc<Texture>>,
}

/// A primitive without a mask (in `Geometry::sphere_alpha`, `tri_alpha`, `curve_alpha`).
pub const NO_ALPHA: u32 = u32::MAX;

impl Geometry {
    /// Whether a candidate hit `(t, b1, b2)` on primitive `r` stays, after its mask.
    #[inline]
    pub(super) fn alpha_keeps(&self, ray: &Ray, r: PrimRef, (t, b1, b2): (f32, f32, f32)) -> bool {
        let k = if r & SPHERE_BIT != 0 {
            self.sphere_alpha.get((r & !SPHERE_BIT) as usize)
        } else if r & CURVE_BIT != 0 {
            let piece = self.curve_pieces[(r & !CURVE_BIT) as usize];
            self.curve_alpha.get(piece.curve as usize)
        } else {
            self.tri_alpha.get(r as usize)
        };
        let k = k.copied().unwrap_or(NO_ALPHA);
        if k == NO_ALPHA {
            return true;
        }
        let mask = &self.alphas[k as usize];
        let a = match &mask.texture {
            None => mask.value,
            Some(tex) => {
                let hit = Hit {
                    t,
                    prim: r,
                    b1,
                    b2,
                    inst: super::own_hit(r),
                };
                tex.eval_float(self.uv(ray, &hit))
            }
        };
        if a >= 1.0 {
            return true;
        }
        // NaN and alpha <= 0 cut the surface away.
        if a <= 0.0 || a.is_nan() {
            return false;
        }
        let bits = |v: Vec3A| {
            (u64::from(v.x.to_bits()) << 32 | u64::from(v.y.to_bits()))
                ^ u64::from(v.z.to_bits()).rotate_left(16)
        };
        let h = crate::sampling::hash_words(&[bits(ray.o), bits(ray.d), u64::from(r)]);
        let u = (h >> 40) as f32 * (1.0 / (1u64 << 24) as f32);
        u < a
    }

    /// `intersect` of the shapes (not the instances) when some have masks.
    #[cold]
    #[inline(never)]
    pub(super) fn intersect_masked(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        let sh = RayShear::new_if(ray.d, !self.triangles.is_empty());
        let mut best = None;
        self.bvh.closest(ray, t_max, |r, t_max| {
            let found = Bvh::prim_hit(r, ray, &sh, t_max, &self.spheres, &self.triangles)?;
            if !self.alpha_keeps(ray, r, found) {
                return None;
            }
            let (t, b1, b2) = found;
            best = Some(Hit {
                t,
                prim: r,
                b1,
                b2,
                inst: NO_INSTANCE,
            });
            Some(t)
        });
        best
    }

    /// `occluded` of the shapes (not the instances) when some have masks.
    #[cold]
    #[inline(never)]
    pub(super) fn occluded_masked(&self, ray: &Ray, t_max: f32) -> bool {
        let sh = RayShear::new_if(ray.d, !self.triangles.is_empty());
        self.bvh.any(ray, t_max, |r| {
            Bvh::prim_hit(r, ray, &sh, t_max, &self.spheres, &self.triangles)
                .is_some_and(|found| self.alpha_keeps(ray, r, found))
        })
    }
}
