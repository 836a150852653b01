//! Spheres.

use super::{Aabb, Ray};
use crate::math::gamma;
use glam::Vec3A;

#[derive(Clone, Copy, Debug)]
pub struct Sphere {
    pub center: Vec3A,
    pub radius: f32,
}

impl Sphere {
    pub fn bounds(&self) -> Aabb {
        let r = Vec3A::splat(self.radius);
        Aabb {
            min: self.center - r,
            max: self.center + r,
        }
    }

    pub fn area(&self) -> f32 {
        4.0 * crate::math::PI * self.radius * self.radius
    }

    /// Nearest `t` in `(0, t_max)`. Uses the form of the discriminant from "Precision
    /// Improvements for Ray/Sphere Intersection" (Haines et al., Ray Tracing Gems 2019):
    /// `r^2 - |f + b d|^2` does not cancel catastrophically for small spheres far away, and
    /// the smaller root comes from `c / q`, not from a difference of near-equal numbers.
    #[inline(always)]
    pub fn intersect(&self, ray: &Ray, t_max: f32) -> Option<f32> {
        let f = ray.o - self.center;
        let b = -f.dot(ray.d);
        let l = f + ray.d * b;
        let r2 = self.radius * self.radius;
        let disc = r2 - l.dot(l);
        if disc < 0.0 {
            return None;
        }
        let c = f.dot(f) - r2;
        let q = b + disc.sqrt().copysign(b);
        let (t0, t1) = if q == 0.0 {
            (0.0, 0.0)
        } else {
            let a = c / q;
            if a < q {
                (a, q)
            } else {
                (q, a)
            }
        };
        if t0 > 0.0 && t0 < t_max {
            Some(t0)
        } else if t1 > 0.0 && t1 < t_max {
            Some(t1)
        } else {
            None
        }
    }

    /// Hit point re-projected onto the surface, its error bound and the outward normal.
    #[inline]
    pub fn surface(&self, ray: &Ray, t: f32) -> (Vec3A, Vec3A, Vec3A) {
        let local = ray.o + ray.d * t - self.center;
        let len2 = local.length_squared();
        // One square root gives both the unit normal and the re-projected point.
        let n = if len2 > 0.0 {
            local * (1.0 / len2.sqrt())
        } else {
            Vec3A::Z
        };
        let local = n * self.radius;
        let p = self.center + local;
        // Error of the re-projection (pbrt-v4: gamma(5) |p_obj|) plus that of adding the
        // centre back.
        let p_error = local.abs() * gamma(5) + (self.center.abs() + local.abs()) * gamma(1);
        (p, p_error, n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hits_front_then_inside() {
        let s = Sphere {
            center: Vec3A::new(0.0, 0.0, 5.0),
            radius: 1.0,
        };
        let r = Ray {
            o: Vec3A::ZERO,
            d: Vec3A::Z,
            time: 0.0,
        };
        assert!((s.intersect(&r, f32::INFINITY).unwrap() - 4.0).abs() < 1e-6);
        let inside = Ray {
            o: Vec3A::new(0.0, 0.0, 5.0),
            d: Vec3A::Z,
            time: 0.0,
        };
        assert!((s.intersect(&inside, f32::INFINITY).unwrap() - 1.0).abs() < 1e-6);
        assert!(s.intersect(&r, 3.0).is_none());
    }

    #[test]
    fn tiny_far_sphere_is_hit() {
        let s = Sphere {
            center: Vec3A::new(0.0, 0.0, 1e4),
            radius: 1e-3,
        };
        let r = Ray {
            o: Vec3A::ZERO,
            d: Vec3A::Z,
            time: 0.0,
        };
        let t = s.intersect(&r, f32::INFINITY).unwrap();
        assert!((t - (1e4 - 1e-3)).abs() < 2e-3, "{t}");
    }
}
