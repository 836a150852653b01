//! Object instances: one object's shapes and BVH, built once, seen through many
//! transforms. A ray is taken into the object's space, tested there, and the hit brought
//! back, so memory is the object's plus a few words per instance.

use super::{Aabb, Geometry, Hit, Ray, SurfacePoint};
use crate::math::gamma;
use crate::motion::{Affine, Motion};
use glam::{DMat3, DVec3, Mat3A, Vec3A};

/// One placement of an object: render space = `m` * object space + `t`, or, for an instance
/// that moves, the transform of its `motion` at the ray's time.
#[derive(Clone, Debug)]
pub struct Instance {
    pub object: u32,
    at: Placement,
    /// For an instance that moves: its motion, and its placement at motion time 1 (both
    /// ends' placements are made in f64, so a time at an end is exactly the still there).
    motion: Option<Box<(Motion, Placement)>>,
}

/// A transform with what rays, points and normals need of it.
#[derive(Clone, Debug)]
struct Placement {
    m: Mat3A,
    t: Vec3A,
    inv_m: Mat3A,
    inv_t: Vec3A,
    /// The inverse transpose, which carries normals.
    normal_m: Mat3A,
    /// `m` with every entry made positive, for error bounds.
    abs_m: Mat3A,
}

impl Instance {
    /// The instance of `object` placed by `m` and `t` (render space, f64), or `None` when
    /// `m` is singular or not finite.
    pub fn new(object: u32, m: DMat3, t: DVec3) -> Option<Instance> {
        Some(Instance {
            object,
            at: Placement::exact(m, t)?,
            motion: None,
        })
    }

    /// The instance of `object` that moves from `m0`, `t0` at motion time 0 to `m1`, `t1`
    /// at time 1 (`motion::Motion`), or `None` as `new`.
    pub fn moving(object: u32, m0: DMat3, t0: DVec3, m1: DMat3, t1: DVec3) -> Option<Instance> {
        let motion = Motion::new(m0, t0, m1, t1)?;
        let end = Placement::exact(m1, t1)?;
        let mut inst = Instance::new(object, m0, t0)?;
        inst.motion = Some(Box::new((motion, end)));
        Some(inst)
    }

    /// Whether the instance moves.
    pub fn moves(&self) -> bool {
        self.motion.is_some()
    }

    /// `f` of the placement at `time`: the fixed one, or the motion's at that time.
    #[inline]
    fn placed<R>(&self, time: f32, f: impl FnOnce(&Placement) -> R) -> R {
        match &self.motion {
            None => f(&self.at),
            Some(_) if time <= 0.0 => f(&self.at),
            Some(m) if time >= 1.0 => f(&m.1),
            Some(m) => f(&Placement::of(m.0.at(time))),
        }
    }

    /// The ray in object space with a unit direction, and the factor from render-space
    /// distances to object-space ones.
    #[inline]
    pub fn to_object(&self, ray: &Ray) -> (Ray, f32) {
        self.placed(ray.time, |p| p.to_object(ray))
    }

    /// Bounds in render space of an object-space box: its eight corners transformed, grown
    /// by the rounding of that transform; for a moving instance, all it sweeps over.
    pub fn bounds(&self, b: &Aabb) -> Aabb {
        if let Some(m) = &self.motion {
            return m.0.bounds(b);
        }
        let a = &self.at;
        let mut out = Aabb::EMPTY;
        for k in 0..8 {
            let c = Vec3A::new(
                if k & 1 == 0 { b.min.x } else { b.max.x },
                if k & 2 == 0 { b.min.y } else { b.max.y },
                if k & 4 == 0 { b.min.z } else { b.max.z },
            );
            let p = a.m * c + a.t;
            let e = (a.abs_m * c.abs() + a.t.abs()) * (2.0 * gamma(3));
            out = out.grow(p - e).grow(p + e);
        }
        out
    }
}

impl Placement {
    /// The placement by `m` and `t` (f64, its inverse too), or `None` when `m` is singular
    /// or anything is not finite.
    fn exact(m: DMat3, t: DVec3) -> Option<Placement> {
        let det = m.determinant();
        if !(det.is_finite() && det != 0.0 && t.is_finite()) {
            return None;
        }
        let inv = m.inverse();
        let m32 = Mat3A::from(m.as_mat3());
        Some(Placement {
            m: m32,
            t: t.as_vec3a(),
            inv_m: Mat3A::from(inv.as_mat3()),
            inv_t: (-(inv * t)).as_vec3a(),
            normal_m: Mat3A::from(inv.transpose().as_mat3()),
            abs_m: crate::motion::abs(&m32),
        })
    }

    /// The placement of a moving instance between its ends (its inverse in f32).
    fn of(a: Affine) -> Placement {
        let inv = a.m.inverse();
        Placement {
            m: a.m,
            t: a.t,
            inv_m: inv,
            inv_t: -(inv * a.t),
            normal_m: inv.transpose(),
            abs_m: crate::motion::abs(&a.m),
        }
    }

    #[inline]
    fn to_object(&self, ray: &Ray) -> (Ray, f32) {
        let d = self.inv_m * ray.d;
        let len = d.length();
        (
            Ray {
                o: self.inv_m * ray.o + self.inv_t,
                d: d / len,
                time: ray.time,
            },
            len,
        )
    }

    /// A surface point found in object space, in render space: pbrt-v4's bound on the
    /// error of a transformed point, normals by the inverse transpose.
    #[inline]
    fn surface_to_render(&self, s: SurfacePoint) -> SurfacePoint {
        let p = self.m * s.p + self.t;
        let p_error = self.abs_m * s.p_error * (gamma(3) + 1.0)
            + (self.abs_m * s.p.abs() + self.t.abs()) * gamma(3);
        let ng = (self.normal_m * s.ng).normalize_or(Vec3A::Z);
        let ns = (self.normal_m * s.ns).normalize_or(ng);
        SurfacePoint {
            p,
            p_error,
            ng,
            ns: if ns.dot(ng) < 0.0 { -ns } else { ns },
            info: s.info,
        }
    }
}

impl Geometry {
    /// The closest hit among the instances, before `t_max`.
    #[inline(never)]
    pub(super) fn intersect_instances(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        let mut best = None;
        self.instance_bvh.closest(ray, t_max, |k, t_max| {
            let inst = &self.instances[k as usize];
            let (r, len) = inst.to_object(ray);
            let h = self.objects[inst.object as usize].intersect(&r, t_max * len)?;
            let t = h.t / len;
            if t >= t_max {
                return None;
            }
            best = Some(Hit { t, inst: k, ..h });
            Some(t)
        });
        best
    }

    /// Whether an instance blocks the ray before `t_max`.
    #[inline(never)]
    pub(super) fn occluded_instances(&self, ray: &Ray, t_max: f32) -> bool {
        self.instance_bvh.any(ray, t_max, |k| {
            let inst = &self.instances[k as usize];
            let (r, len) = inst.to_object(ray);
            self.objects[inst.object as usize].occluded(&r, t_max * len)
        })
    }

    /// `surface` of an instance hit.
    #[cold]
    #[inline(never)]
    pub(super) fn instance_surface(&self, ray: &Ray, hit: &Hit) -> SurfacePoint {
        let (inst, obj, r, h) = self.in_object(ray, hit);
        inst.placed(ray.time, |p| p.surface_to_render(obj.surface(&r, &h)))
    }

    /// `tangents` of an instance hit: the object's, carried to render space.
    #[cold]
    #[inline(never)]
    pub(super) fn instance_tangents(
        &self,
        ray: &Ray,
        hit: &Hit,
        ns: Vec3A,
    ) -> super::tangents::Tangents {
        let (inst, obj, r, h) = self.in_object(ray, hit);
        inst.placed(ray.time, |p| {
            // The object-space shading normal is the render-space one carried back.
            let ns_obj = (p.m.transpose() * ns).normalize_or(Vec3A::Z);
            let t = obj.tangents(&r, &h, ns_obj);
            super::tangents::Tangents {
                dpdu: p.m * t.dpdu,
                dpdv: p.m * t.dpdv,
                dndu: p.normal_m * t.dndu,
                dndv: p.normal_m * t.dndv,
            }
        })
    }

    /// `uv` of an instance hit.
    #[cold]
    #[inline(never)]
    pub(super) fn instance_uv(&self, ray: &Ray, hit: &Hit) -> glam::Vec2 {
        let (_, obj, r, h) = self.in_object(ray, hit);
        obj.uv(&r, &h)
    }

    /// The object, the ray in its space and the hit as it found it, of an instance hit.
    fn in_object(&self, ray: &Ray, hit: &Hit) -> (&Instance, &Geometry, Ray, Hit) {
        let inst = &self.instances[hit.inst as usize];
        let (r, len) = inst.to_object(ray);
        let h = Hit {
            t: hit.t * len,
            inst: super::own_hit(hit.prim),
            ..*hit
        };
        (inst, &self.objects[inst.object as usize], r, h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{PrimInfo, Sphere};

    fn one_sphere() -> Geometry {
        let mut g = Geometry::default();
        g.spheres.push(Sphere {
            center: Vec3A::ZERO,
            radius: 1.0,
        });
        g.sphere_info.push(PrimInfo {
            material: 7,
            light: crate::geometry::NO_LIGHT,
        });
        g.build();
        g
    }

    #[test]
    fn an_unevenly_scaled_sphere_is_an_ellipsoid() {
        // The unit sphere scaled (3, 1, 2) and moved to (0, 0, 10).
        let mut g = Geometry {
            objects: vec![one_sphere()],
            ..Default::default()
        };
        let m = DMat3::from_diagonal(DVec3::new(3.0, 1.0, 2.0));
        g.instances
            .push(Instance::new(0, m, DVec3::new(0.0, 0.0, 10.0)).unwrap());
        g.build();
        let along = |o: Vec3A, d: Vec3A| {
            let ray = Ray { o, d, time: 0.0 };
            let h = g.intersect(&ray, f32::INFINITY)?;
            Some((h.t, g.surface(&ray, &h)))
        };
        // Down the z axis: the near pole at z = 10 - 2.
        let (t, s) = along(Vec3A::ZERO, Vec3A::Z).unwrap();
        assert!((t - 8.0).abs() < 1e-5, "{t}");
        assert!((s.ng.dot(Vec3A::Z)).abs() > 0.9999, "{}", s.ng);
        assert_eq!(s.info.material, 7);
        assert!(
            s.p_error.max_element() < 1e-4 && (s.p - Vec3A::new(0.0, 0.0, 8.0)).length() < 1e-5
        );
        // Along x from far: the equator's end at x = 3.
        let (t, s) = along(Vec3A::new(-20.0, 0.0, 10.0), Vec3A::X).unwrap();
        assert!((t - 17.0).abs() < 1e-4, "{t}");
        assert!((s.ng.dot(Vec3A::X)).abs() > 0.9999, "{}", s.ng);
        // On the ellipsoid at 45 degrees in x-z the normal is (x/9, 0, z/4) normalised.
        let p = Vec3A::new(3.0 * 0.6, 0.0, 10.0 + 2.0 * 0.8);
        let c = Vec3A::new(0.0, 0.0, 10.0);
        let o = c + (p - c) * 3.0;
        let (_, s) = along(o, (c - o).normalize()).unwrap();
        assert!((s.p - p).length() < 1e-4, "{} vs {p}", s.p);
        let want = Vec3A::new(0.6 / 3.0, 0.0, 0.8 / 2.0).normalize();
        assert!(s.ng.dot(want).abs() > 0.9999, "{} vs {want}", s.ng);
        // Past the side: nothing; and the shadow test agrees with the hit test.
        assert!(along(Vec3A::new(3.1, 0.0, 0.0), Vec3A::Z).is_none());
        assert!(g.occluded(
            &Ray {
                o: Vec3A::ZERO,
                d: Vec3A::Z,
                time: 0.0,
            },
            8.5
        ));
        assert!(!g.occluded(
            &Ray {
                o: Vec3A::ZERO,
                d: Vec3A::Z,
                time: 0.0,
            },
            7.5
        ));
        assert!(Instance::new(0, DMat3::ZERO, DVec3::ZERO).is_none());
    }

    #[test]
    fn a_moving_sphere_is_hit_where_its_motion_has_it_at_the_rays_time() {
        // The unit sphere moves from x = -4 to x = 4 at z = 10, turning and growing to
        // radius 2 on its way.
        let mut g = Geometry {
            objects: vec![one_sphere()],
            ..Default::default()
        };
        let m1 = DMat3::from_rotation_y(1.0) * 2.0;
        let (t0, t1) = (DVec3::new(-4.0, 0.0, 10.0), DVec3::new(4.0, 0.0, 10.0));
        g.instances
            .push(Instance::moving(0, DMat3::IDENTITY, t0, m1, t1).unwrap());
        g.build();
        let hit = |x: f32, time: f32| {
            let ray = Ray {
                o: Vec3A::new(x, 0.0, 0.0),
                d: Vec3A::Z,
                time,
            };
            g.intersect(&ray, f32::INFINITY).map(|h| {
                let s = g.surface(&ray, &h);
                assert!((s.p - ray.o - ray.d * h.t).length() <= 1e-4 + s.p_error.length());
                assert!(g.occluded(&ray, h.t * 1.001) && !g.occluded(&ray, h.t * 0.999));
                h.t
            })
        };
        for k in 0..=8 {
            let time = k as f32 / 8.0;
            let (x, r) = (-4.0 + 8.0 * time, 1.0 + time);
            let t = hit(x, time).unwrap_or_else(|| panic!("no hit at time {time}"));
            assert!(
                (t - (10.0 - r)).abs() < 1e-4,
                "time {time}: {t}, not {}",
                10.0 - r
            );
            assert!(hit(x + r + 0.05, time).is_none() && hit(x - r - 0.05, time).is_none());
        }
        // Outside the interval the sphere is held at its ends.
        assert_eq!(hit(-4.0, -1.0), hit(-4.0, 0.0));
        assert_eq!(hit(4.0, 3.0), hit(4.0, 1.0));
        // At the ends it is exactly the still there.
        let mut still = Geometry {
            objects: vec![one_sphere()],
            ..Default::default()
        };
        still.instances.push(Instance::new(0, m1, t1).unwrap());
        still.build();
        let ray = Ray {
            o: Vec3A::new(4.3, 0.2, 0.0),
            d: Vec3A::new(0.01, 0.0, 1.0).normalize(),
            time: 1.0,
        };
        let (a, b) = (
            g.intersect(&ray, 1e9).unwrap(),
            still.intersect(&ray, 1e9).unwrap(),
        );
        assert_eq!(a.t.to_bits(), b.t.to_bits());
        assert_eq!(g.surface(&ray, &a).p, still.surface(&ray, &b).p);
    }
}
