//! Motion over the shutter interval: pbrt-v4's animated transforms.
//!
//! A moving thing has a transform at motion time 0 and one at time 1; in between, as in
//! pbrt-v4's `AnimatedTransform`, each is split (at load, in f64) into a translation `T`, a
//! rotation `R` and a stretch `S` with `M = T R S` (the polar decomposition of the linear
//! part), and those are interpolated apart: `T` and `S` linearly, `R` by spherical linear
//! interpolation of its quaternion. A time outside [0, 1] is held at the nearer end.
//!
//! Each sample's time is a dimension of its address (`integrator::DIM_TIME`), drawn only in
//! scenes where something moves; every value here is plain f32 arithmetic and this crate's
//! portable functions, so a time gives the same transform on any machine.

use crate::math;
use glam::{DMat3, DQuat, DVec3, Mat3A, Quat, Vec3A};

/// A transform `x -> m x + t` at one time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Affine {
    pub m: Mat3A,
    pub t: Vec3A,
}

/// Two transforms, at motion times 0 and 1, decomposed for interpolation.
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    t: [Vec3A; 2],
    r: [Quat; 2],
    s: [Mat3A; 2],
    /// The transforms at the ends, exactly as given (a time at an end, or a motion that
    /// only translates, uses them rather than their decomposition).
    ends: [Affine; 2],
    /// Whether `R` and `S` are the same at both ends: then only `T` moves.
    translates_only: bool,
}

impl Motion {
    /// The motion from `m0 x + t0` at time 0 to `m1 x + t1` at time 1, or `None` when
    /// either linear part is singular or anything is not finite.
    pub fn new(m0: DMat3, t0: DVec3, m1: DMat3, t1: DVec3) -> Option<Motion> {
        let (r0, s0) = polar(m0)?;
        let (r1, s1) = polar(m1)?;
        if !(t0.is_finite() && t1.is_finite()) {
            return None;
        }
        let q0 = DQuat::from_mat3(&r0).normalize();
        let mut q1 = DQuat::from_mat3(&r1).normalize();
        // The shorter way round.
        if q0.dot(q1) < 0.0 {
            q1 = -q1;
        }
        let affine = |m: DMat3, t: DVec3| Affine {
            m: Mat3A::from(m.as_mat3()),
            t: t.as_vec3a(),
        };
        let translates_only = m0 == m1;
        Some(Motion {
            t: [t0.as_vec3a(), t1.as_vec3a()],
            r: [q0.as_quat(), q1.as_quat()],
            s: [Mat3A::from(s0.as_mat3()), Mat3A::from(s1.as_mat3())],
            ends: [affine(m0, t0), affine(m1, t1)],
            translates_only,
        })
    }

    /// The transform at `time` (held at the ends outside [0, 1]).
    #[inline]
    pub fn at(&self, time: f32) -> Affine {
        if time <= 0.0 {
            return self.ends[0];
        }
        if time >= 1.0 {
            return self.ends[1];
        }
        let t = self.t[0] + (self.t[1] - self.t[0]) * time;
        if self.translates_only {
            return Affine {
                m: self.ends[0].m,
                t,
            };
        }
        let r = Mat3A::from_quat(slerp(self.r[0], self.r[1], time));
        let s = self.s[0] + (self.s[1] - self.s[0]) * time;
        Affine { m: r * s, t }
    }

    /// A box containing everything `b` sweeps over the interval (in the moving thing's
    /// space before the transform): the box at 65 times, each grown by how far a point
    /// can stray between two of them, and by the rounding of the transform.
    pub fn bounds(&self, b: &crate::geometry::Aabb) -> crate::geometry::Aabb {
        const STEPS: u32 = 64;
        let reach = b.min.abs().max(b.max.abs()).length();
        let norm = |m: &Mat3A| {
            (m.x_axis.length_squared() + m.y_axis.length_squared() + m.z_axis.length_squared())
                .sqrt()
        };
        // Between two of the times a point's rotation differs by at most the angle step,
        // its stretch and translation by a step of their (linear) change.
        let angle = 2.0 * math::acos(self.r[0].dot(self.r[1]).abs().min(1.0));
        let stretch = norm(&self.s[0]).max(norm(&self.s[1]));
        // Twice that: at small angles `slerp` is a normalised lerp, whose rate varies a little.
        let pad = 2.0
            * (if self.translates_only {
                0.0
            } else {
                (angle * stretch * reach + norm(&(self.s[1] - self.s[0])) * reach) / STEPS as f32
            } + (self.t[1] - self.t[0]).length() / STEPS as f32);
        let mut out = crate::geometry::Aabb::EMPTY;
        for k in 0..=STEPS {
            let a = self.at(k as f32 / STEPS as f32);
            let one = crate::geometry::Aabb::EMPTY;
            let placed = corners(b).fold(one, |acc, c| {
                let p = a.m * c + a.t;
                let e = (abs(&a.m) * c.abs() + a.t.abs()) * (4.0 * math::gamma(3)) + pad;
                acc.grow(p - e).grow(p + e)
            });
            out = out.union(&placed);
        }
        out
    }
}

/// The eight corners of a box.
fn corners(b: &crate::geometry::Aabb) -> impl Iterator<Item = Vec3A> + '_ {
    (0..8).map(move |k| {
        Vec3A::new(
            if k & 1 == 0 { b.min.x } else { b.max.x },
            if k & 2 == 0 { b.min.y } else { b.max.y },
            if k & 4 == 0 { b.min.z } else { b.max.z },
        )
    })
}

/// `m` with every entry made positive.
pub fn abs(m: &Mat3A) -> Mat3A {
    Mat3A::from_cols(m.x_axis.abs(), m.y_axis.abs(), m.z_axis.abs())
}

/// The polar decomposition `m = R S` (R a rotation, S a stretch), by pbrt-v4's iteration
/// of `R <- (R + R^-T) / 2`; a reflection in `m` is left in `S`. `None` when `m` is singular.
fn polar(m: DMat3) -> Option<(DMat3, DMat3)> {
    let det = m.determinant();
    if !(det.is_finite() && det != 0.0) {
        return None;
    }
    // A reflection has no rotation: take it out first, and give it back to S.
    let sign = if det < 0.0 { -1.0 } else { 1.0 };
    let mut r = m * sign;
    for _ in 0..100 {
        let next = (r + r.transpose().inverse()) * 0.5;
        let diff = (next - r).to_cols_array();
        let scale = next.to_cols_array();
        r = next;
        let change = diff.iter().map(|d| d.abs()).fold(0.0, f64::max);
        let size = scale.iter().map(|d| d.abs()).fold(0.0, f64::max);
        if change <= 1e-12 * size {
            break;
        }
    }
    let s = r.transpose() * m;
    Some((r, s))
}

/// Spherical linear interpolation of unit quaternions (the shorter way: `a.dot(b) >= 0`),
/// as pbrt-v4's `Slerp`.
#[inline]
pub fn slerp(a: Quat, b: Quat, t: f32) -> Quat {
    let cos = a.dot(b);
    if cos > 0.9995 {
        return (a * (1.0 - t) + b * t).normalize();
    }
    let theta = math::acos(cos.clamp(-1.0, 1.0));
    let perp = (b - a * cos).normalize();
    let (s, c) = math::sin_cos(theta * t);
    a * c + perp * s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Aabb;

    fn rot_z(deg: f64) -> DMat3 {
        DMat3::from_rotation_z(deg.to_radians())
    }

    #[test]
    fn the_ends_are_the_transforms_given() {
        let m0 = rot_z(10.0) * DMat3::from_diagonal(DVec3::new(2.0, 1.0, 1.0));
        let m1 = rot_z(80.0);
        let m = Motion::new(m0, DVec3::X, m1, DVec3::Y).unwrap();
        assert_eq!(m.at(0.0).m, Mat3A::from(m0.as_mat3()));
        assert_eq!(m.at(-1.0).t, Vec3A::X);
        assert_eq!(m.at(1.0).m, Mat3A::from(m1.as_mat3()));
        assert_eq!(m.at(2.0).t, Vec3A::Y);
        // Just inside the ends, the decomposition gives the transforms back.
        let near = m.at(1e-6);
        assert!((near.m * Vec3A::X - Vec3A::from(m0.as_mat3() * glam::Vec3::X)).length() < 1e-4);
    }

    #[test]
    fn a_rotation_turns_at_a_constant_rate_and_a_translation_moves_linearly() {
        let m = Motion::new(
            rot_z(0.0),
            DVec3::ZERO,
            rot_z(90.0),
            DVec3::new(0.0, 0.0, 4.0),
        )
        .unwrap();
        for k in 1..10 {
            let t = k as f32 / 10.0;
            let a = m.at(t);
            let x = a.m * Vec3A::X;
            let want = 90.0 * t;
            let got = math::atan2(x.y, x.x).to_degrees();
            assert!((got - want).abs() < 1e-3, "{t}: {got} against {want}");
            assert!((x.length() - 1.0).abs() < 1e-5);
            assert!((a.t.z - 4.0 * t).abs() < 1e-6);
        }
    }

    #[test]
    fn a_stretch_is_interpolated_apart_from_the_rotation() {
        let s0 = DMat3::from_diagonal(DVec3::new(1.0, 1.0, 1.0));
        let s1 = DMat3::from_diagonal(DVec3::new(3.0, 1.0, 1.0));
        let m = Motion::new(s0, DVec3::ZERO, rot_z(90.0) * s1, DVec3::ZERO).unwrap();
        // Half way: x stretched by 2 and turned by 45 degrees.
        let x = m.at(0.5).m * Vec3A::X;
        assert!((x.length() - 2.0).abs() < 1e-4, "{x}");
        assert!((math::atan2(x.y, x.x).to_degrees() - 45.0).abs() < 1e-3);
    }

    #[test]
    fn a_mirror_image_keeps_its_reflection_and_singular_ones_are_refused() {
        let flip = DMat3::from_diagonal(DVec3::new(-1.0, 1.0, 1.0));
        let m = Motion::new(flip, DVec3::ZERO, rot_z(40.0) * flip, DVec3::ZERO).unwrap();
        assert!(m.at(0.5).m.determinant() < 0.0);
        assert!(Motion::new(DMat3::ZERO, DVec3::ZERO, flip, DVec3::ZERO).is_none());
        let inf = DVec3::new(f64::INFINITY, 0.0, 0.0);
        assert!(Motion::new(flip, inf, flip, DVec3::ZERO).is_none());
    }

    #[test]
    fn the_bounds_hold_every_corner_at_every_time() {
        let b = Aabb {
            min: Vec3A::new(-1.0, 2.0, -0.5),
            max: Vec3A::new(3.0, 2.5, 0.5),
        };
        let moves = [
            (rot_z(0.0), rot_z(170.0), DVec3::new(5.0, 0.0, 1.0)),
            (rot_z(0.0), rot_z(0.0), DVec3::new(-50.0, 3.0, 0.0)),
            (
                DMat3::from_diagonal(DVec3::splat(0.5)),
                DMat3::from_rotation_x(2.0) * DMat3::from_diagonal(DVec3::new(4.0, 1.0, 2.0)),
                DVec3::ZERO,
            ),
        ];
        for (m0, m1, t1) in moves {
            let m = Motion::new(m0, DVec3::ZERO, m1, t1).unwrap();
            let bound = m.bounds(&b);
            for k in 0..=1000 {
                let a = m.at(k as f32 / 1000.0);
                for c in corners(&b) {
                    let p = a.m * c + a.t;
                    assert!(p.cmpge(bound.min).all() && p.cmple(bound.max).all(), "{p}");
                }
            }
        }
    }
}
