//! pbrt-v4's curves: cubic Bezier segments with a width, for hair, fur and grass.
//!
//! A `flat` or `cylinder` curve is a ribbon that always faces the ray; a `ribbon` curve is
//! one oriented by normals given at its ends. The intersection is pbrt-v4's: the segment's
//! control points are carried into a frame whose z axis is the ray, the segment is split in
//! halves (as deep as its flatness and width ask, at most 10 times) while the halves' boxes
//! hold the ray, and each final piece, taken as straight, is hit where the ray passes
//! within half the width of it. A `cylinder` curve turns its normal across the width, from
//! one side to the other, so it shades as a tube.
//!
//! Each segment is cut into `2^split_depth` pieces for the BVH, as pbrt-v4 cuts it; a hit
//! names its piece (with `CURVE_BIT`), has `inst` `CURVE_HIT` and carries the curve's
//! (u, v) in `b1`, `b2`.

use super::{
    Aabb, Geometry, Hit, PrimInfo, PrimRef, Ray, SurfacePoint, Tangents, CURVE_HIT, NO_ALPHA,
};
use glam::{Vec2, Vec3A};

/// Marks a hit's `prim` as a curve piece (the index of the piece in `curve_pieces`).
pub const CURVE_BIT: u32 = 1 << 30;

/// pbrt-v4's curve types.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CurveKind {
    Flat,
    Cylinder,
    Ribbon,
}

/// One cubic Bezier segment.
#[derive(Clone, Debug)]
pub struct Curve {
    pub cp: [Vec3A; 4],
    /// The width at u = 0 and u = 1 (linear between).
    pub width: [f32; 2],
    pub kind: CurveKind,
    /// A ribbon's unit normals at u = 0 and u = 1 (zero for the other kinds).
    n: [Vec3A; 2],
    normal_angle: f32,
    inv_sin_normal_angle: f32,
}

/// A part of a segment over `u0..u1`: what the BVH holds.
#[derive(Clone, Copy, Debug)]
pub struct CurvePiece {
    pub curve: u32,
    pub u0: f32,
    pub u1: f32,
}

/// A hit on a piece: the distance, the curve's u (along) and v (across, 0 to 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CurveHit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
}

fn lerp(t: f32, a: Vec3A, b: Vec3A) -> Vec3A {
    a * (1.0 - t) + b * t
}

fn lerp1(t: f32, a: f32, b: f32) -> f32 {
    (1.0 - t) * a + t * b
}

/// The cubic's blossom p(a, b, c).
fn blossom(p: &[Vec3A; 4], a: f32, b: f32, c: f32) -> Vec3A {
    let q = [
        lerp(a, p[0], p[1]),
        lerp(a, p[1], p[2]),
        lerp(a, p[2], p[3]),
    ];
    let r = [lerp(b, q[0], q[1]), lerp(b, q[1], q[2])];
    lerp(c, r[0], r[1])
}

/// The point at `u` and the derivative there (the chord where that vanishes).
pub fn evaluate(cp: &[Vec3A; 4], u: f32) -> (Vec3A, Vec3A) {
    let q = [
        lerp(u, cp[0], cp[1]),
        lerp(u, cp[1], cp[2]),
        lerp(u, cp[2], cp[3]),
    ];
    let r = [lerp(u, q[0], q[1]), lerp(u, q[1], q[2])];
    let d = r[1] - r[0];
    let deriv = if d.length_squared() > 0.0 {
        d * 3.0
    } else {
        cp[3] - cp[0]
    };
    (lerp(u, r[0], r[1]), deriv)
}

/// The control points of the curve restricted to `u0..u1`.
fn restrict(cp: &[Vec3A; 4], u0: f32, u1: f32) -> [Vec3A; 4] {
    [
        blossom(cp, u0, u0, u0),
        blossom(cp, u0, u0, u1),
        blossom(cp, u0, u1, u1),
        blossom(cp, u1, u1, u1),
    ]
}

/// The two halves' control points, sharing the middle one.
fn halve(cp: &[Vec3A; 4]) -> [Vec3A; 7] {
    [
        cp[0],
        (cp[0] + cp[1]) * 0.5,
        (cp[0] + cp[1] * 2.0 + cp[2]) * 0.25,
        (cp[0] + cp[1] * 3.0 + cp[2] * 3.0 + cp[3]) * 0.125,
        (cp[1] + cp[2] * 2.0 + cp[3]) * 0.25,
        (cp[2] + cp[3]) * 0.5,
        cp[3],
    ]
}

/// pbrt-v4's `Log2Int` of a float: log2 rounded to the nearest integer in log space.
fn log2_int(v: f32) -> i32 {
    if v < 1.0 {
        return -log2_int(1.0 / v);
    }
    let bits = v.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    // The significand of sqrt(2).
    exponent + i32::from(bits & 0x7f_ffff >= 0b011_0101_0000_0100_1111_0011)
}

/// Two unit vectors perpendicular to unit `n` and to each other (Duff et al. 2017).
fn perpendicular(n: Vec3A) -> Vec3A {
    let sign = if n.z >= 0.0 { 1.0 } else { -1.0 };
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    Vec3A::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x)
}

/// The box of control points `cp` widened by `half_width` on every side: it holds the
/// curve and everything within half its width.
fn widened_box(cp: &[Vec3A; 4], half_width: f32) -> Aabb {
    let lo = cp
        .iter()
        .fold(Vec3A::splat(f32::INFINITY), |a, &p| a.min(p));
    let hi = cp
        .iter()
        .fold(Vec3A::splat(f32::NEG_INFINITY), |a, &p| a.max(p));
    Aabb {
        min: lo - half_width,
        max: hi + half_width,
    }
}

/// Whether a box in ray space holds part of the ray's segment `0..t_max` of the z axis.
fn holds_ray(cp: &[Vec3A; 4], half_width: f32, t_max: f32) -> bool {
    let b = widened_box(cp, half_width);
    let (lo, hi) = (b.min, b.max);
    lo.x <= 0.0 && hi.x >= 0.0 && lo.y <= 0.0 && hi.y >= 0.0 && hi.z >= 0.0 && lo.z <= t_max
}

impl Curve {
    /// A segment; a ribbon needs its end normals (nonzero), the other kinds ignore them.
    pub fn new(cp: [Vec3A; 4], width: [f32; 2], kind: CurveKind, normals: [Vec3A; 2]) -> Curve {
        let (mut n, mut normal_angle, mut inv_sin_normal_angle) = ([Vec3A::ZERO; 2], 0.0, 0.0);
        if kind == CurveKind::Ribbon {
            n = normals.map(|v| v.normalize_or(Vec3A::Z));
            // The angle between unit vectors, stable near 0 and pi.
            normal_angle = 2.0 * crate::math::atan2((n[1] - n[0]).length(), (n[1] + n[0]).length());
            let s = crate::math::sin(normal_angle);
            inv_sin_normal_angle = if s > 0.0 { 1.0 / s } else { 0.0 };
            if inv_sin_normal_angle == 0.0 || !inv_sin_normal_angle.is_finite() {
                normal_angle = 0.0;
            }
        }
        Curve {
            cp,
            width,
            kind,
            n,
            normal_angle,
            inv_sin_normal_angle,
        }
    }

    fn width_at(&self, u: f32) -> f32 {
        lerp1(u, self.width[0], self.width[1])
    }

    /// The box of the piece `u0..u1`, widened by half its largest width.
    pub fn bounds(&self, u0: f32, u1: f32) -> Aabb {
        let cp = restrict(&self.cp, u0, u1);
        widened_box(&cp, 0.5 * self.width_at(u0).max(self.width_at(u1)))
    }

    /// A ribbon's normal at `u`: the end normals' spherical interpolation.
    fn ribbon_normal(&self, u: f32) -> Vec3A {
        if self.normal_angle == 0.0 {
            return self.n[0];
        }
        let s0 = crate::math::sin((1.0 - u) * self.normal_angle) * self.inv_sin_normal_angle;
        let s1 = crate::math::sin(u * self.normal_angle) * self.inv_sin_normal_angle;
        self.n[0] * s0 + self.n[1] * s1
    }

    /// The closest hit on the piece `u0..u1` before `t_max`, or with `any`, the first found.
    pub fn intersect(
        &self,
        ray: &Ray,
        (u0, u1): (f32, f32),
        t_max: f32,
        any: bool,
    ) -> Option<CurveHit> {
        let world = restrict(&self.cp, u0, u1);
        // The ray's frame: z along the ray, x across the piece's chord seen from the ray.
        let mut up = ray.d.cross(world[3] - world[0]);
        if up.length_squared() == 0.0 {
            up = perpendicular(ray.d);
        }
        let x = up.normalize().cross(ray.d).normalize();
        let y = ray.d.cross(x);
        let cp = world.map(|p| {
            let q = p - ray.o;
            Vec3A::new(q.dot(x), q.dot(y), q.dot(ray.d))
        });
        let half = 0.5 * self.width_at(u0).max(self.width_at(u1));
        if !holds_ray(&cp, half, t_max) {
            return None;
        }
        // Split until each piece is within a twentieth of the width of straight.
        let mut l0 = 0.0f32;
        for i in 0..2 {
            let d = cp[i] - cp[i + 1] * 2.0 + cp[i + 2];
            l0 = l0.max(d.x.abs().max(d.y.abs()).max(d.z.abs()));
        }
        let mut depth = 0;
        if l0 > 0.0 {
            let eps = self.width[0].max(self.width[1]) * 0.05;
            depth = (log2_int(std::f32::consts::SQRT_2 * 6.0 * l0 / (8.0 * eps)) / 2).clamp(0, 10);
        }
        let mut best = None;
        self.recurse(ray, &cp, (u0, u1), depth, t_max, any, &mut best);
        best
    }

    #[allow(clippy::too_many_arguments)]
    fn recurse(
        &self,
        ray: &Ray,
        cp: &[Vec3A; 4],
        (u0, u1): (f32, f32),
        depth: i32,
        mut t_max: f32,
        any: bool,
        best: &mut Option<CurveHit>,
    ) {
        if depth == 0 {
            if let Some(h) = self.leaf(ray, cp, (u0, u1), t_max) {
                *best = Some(h);
            }
            return;
        }
        let split = halve(cp);
        let um = 0.5 * (u0 + u1);
        for (k, (a, b)) in [(u0, um), (um, u1)].into_iter().enumerate() {
            let half_cp = [
                split[3 * k],
                split[3 * k + 1],
                split[3 * k + 2],
                split[3 * k + 3],
            ];
            let half = 0.5 * self.width_at(a).max(self.width_at(b));
            if !holds_ray(&half_cp, half, t_max) {
                continue;
            }
            self.recurse(ray, &half_cp, (a, b), depth - 1, t_max, any, best);
            if let Some(h) = best {
                if any {
                    return;
                }
                t_max = h.t;
            }
        }
    }

    /// The hit on a piece taken as straight from its first to its last control point.
    fn leaf(
        &self,
        ray: &Ray,
        cp: &[Vec3A; 4],
        (u0, u1): (f32, f32),
        t_max: f32,
    ) -> Option<CurveHit> {
        // Beyond the perpendiculars to the tangents at the ends: another piece's.
        let edge = (cp[1].y - cp[0].y) * -cp[0].y + cp[0].x * (cp[0].x - cp[1].x);
        if edge < 0.0 {
            return None;
        }
        let edge = (cp[2].y - cp[3].y) * -cp[3].y + cp[3].x * (cp[3].x - cp[2].x);
        if edge < 0.0 {
            return None;
        }
        let chord = Vec2::new(cp[3].x - cp[0].x, cp[3].y - cp[0].y);
        let denom = chord.length_squared();
        if denom == 0.0 {
            return None;
        }
        let w = -Vec2::new(cp[0].x, cp[0].y).dot(chord) / denom;
        let u = lerp1(w, u0, u1).clamp(u0, u1);
        let mut width = self.width_at(u);
        if self.kind == CurveKind::Ribbon {
            width *= self.ribbon_normal(u).dot(ray.d).abs();
        }
        let (pc, dpcdw) = evaluate(cp, w.clamp(0.0, 1.0));
        let dist2 = pc.x * pc.x + pc.y * pc.y;
        if dist2 > width * width * 0.25 || pc.z < 0.0 || pc.z > t_max {
            return None;
        }
        let dist = dist2.sqrt();
        let side = dpcdw.x * -pc.y + pc.x * dpcdw.y;
        let v = if side > 0.0 {
            0.5 + dist / width
        } else {
            0.5 - dist / width
        };
        Some(CurveHit { t: pc.z, u, v })
    }

    /// dp/du and dp/dv at a hit, and the width there: pbrt-v4's, dp/dv across the curve
    /// (perpendicular to the ray for flat and cylinder curves, turned about dp/du across
    /// a cylinder; along the normal's cross for a ribbon).
    pub fn derivatives(&self, ray: &Ray, u: f32, v: f32) -> (Vec3A, Vec3A, f32) {
        let (_, mut dpdu) = evaluate(&self.cp, u);
        if dpdu.length_squared() == 0.0 {
            dpdu = perpendicular(ray.d);
        }
        let mut width = self.width_at(u);
        let across = match self.kind {
            CurveKind::Ribbon => {
                let n = self.ribbon_normal(u);
                width *= n.dot(ray.d).abs();
                n.cross(dpdu)
            }
            CurveKind::Flat | CurveKind::Cylinder => ray.d.cross(dpdu),
        };
        let across = across
            .try_normalize()
            .unwrap_or_else(|| perpendicular(dpdu.normalize()));
        let mut dpdv = across * width;
        if self.kind == CurveKind::Cylinder {
            // Turn by -theta about dp/du, theta from -90 to 90 degrees across.
            let theta = (v - 0.5) * crate::math::PI;
            let (s, c) = crate::math::sin_cos(-theta);
            let axis = dpdu.normalize();
            dpdv = dpdv * c + axis.cross(dpdv) * s;
        }
        (dpdu, dpdv, width)
    }
}

impl Geometry {
    /// Adds a segment cut into `2^split_depth` pieces (pbrt-v4's `splitdepth`, at most 10).
    pub fn push_curve(&mut self, curve: Curve, info: PrimInfo, split_depth: u32) {
        let k = self.curves.len() as u32;
        let n = 1u32 << split_depth.min(10);
        for i in 0..n {
            self.curve_pieces.push(CurvePiece {
                curve: k,
                u0: i as f32 / n as f32,
                u1: (i + 1) as f32 / n as f32,
            });
        }
        self.curves.push(curve);
        self.curve_info.push(info);
    }

    pub(super) fn curve_bounds(&self) -> Vec<Aabb> {
        self.curve_pieces
            .iter()
            .map(|p| self.curves[p.curve as usize].bounds(p.u0, p.u1))
            .collect()
    }

    /// A piece's hit, if its mask keeps it.
    fn piece_hit(&self, ray: &Ray, r: PrimRef, t_max: f32, any: bool) -> Option<CurveHit> {
        let piece = self.curve_pieces[r as usize];
        let c = &self.curves[piece.curve as usize];
        let h = c.intersect(ray, (piece.u0, piece.u1), t_max, any)?;
        let masked = self
            .curve_alpha
            .get(piece.curve as usize)
            .is_some_and(|&k| k != NO_ALPHA);
        (!masked || self.alpha_keeps(ray, r | CURVE_BIT, (h.t, h.u, h.v))).then_some(h)
    }

    /// The closest curve hit before `t_max`.
    #[cold]
    #[inline(never)]
    pub(super) fn intersect_curves(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        let mut best = None;
        self.curve_bvh.closest(ray, t_max, |r, t_max| {
            let h = self.piece_hit(ray, r, t_max, false)?;
            best = Some(Hit {
                t: h.t,
                prim: r | CURVE_BIT,
                b1: h.u,
                b2: h.v,
                inst: CURVE_HIT,
            });
            Some(h.t)
        });
        best
    }

    #[cold]
    #[inline(never)]
    pub(super) fn occluded_curves(&self, ray: &Ray, t_max: f32) -> bool {
        self.curve_bvh.any(ray, t_max, |r| {
            self.piece_hit(ray, r, t_max, true).is_some()
        })
    }

    fn hit_curve(&self, hit: &Hit) -> usize {
        self.curve_pieces[(hit.prim & !CURVE_BIT) as usize].curve as usize
    }

    /// The surface at a curve hit: pbrt-v4's normal dp/du x dp/dv, and an error bound of
    /// the width there.
    pub(super) fn curve_surface(&self, ray: &Ray, hit: &Hit) -> SurfacePoint {
        let i = self.hit_curve(hit);
        let (dpdu, dpdv, width) = self.curves[i].derivatives(ray, hit.b1, hit.b2);
        let n = dpdu.cross(dpdv).normalize_or(-ray.d);
        SurfacePoint {
            p: ray.o + ray.d * hit.t,
            p_error: Vec3A::splat(width),
            ng: n,
            ns: n,
            info: self.curve_info[i],
        }
    }

    pub(super) fn curve_tangents(&self, ray: &Ray, hit: &Hit) -> Tangents {
        let (dpdu, dpdv, _) = self.curves[self.hit_curve(hit)].derivatives(ray, hit.b1, hit.b2);
        Tangents {
            dpdu,
            dpdv,
            dndu: Vec3A::ZERO,
            dndv: Vec3A::ZERO,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(kind: CurveKind) -> Curve {
        let cp = [-1.0, -0.3, 0.3, 1.0].map(|x| Vec3A::new(x, 0.0, 0.0));
        Curve::new(cp, [0.2, 0.2], kind, [Vec3A::Z; 2])
    }

    fn down(x: f32, y: f32) -> Ray {
        Ray {
            o: Vec3A::new(x, y, 5.0),
            d: Vec3A::NEG_Z,
            time: 0.0,
        }
    }

    #[test]
    fn a_straight_flat_curve_is_hit_within_half_its_width() {
        let c = straight(CurveKind::Flat);
        let h = c
            .intersect(&down(0.5, 0.05), (0.0, 1.0), f32::INFINITY, false)
            .unwrap();
        assert!((h.t - 5.0).abs() < 1e-4, "{h:?}");
        assert!((h.u - 0.75).abs() < 0.02, "{h:?}");
        assert!(
            (h.v - 0.75).abs() < 0.01 || (h.v - 0.25).abs() < 0.01,
            "{h:?}"
        );
        assert!(c
            .intersect(&down(0.5, 0.11), (0.0, 1.0), f32::INFINITY, false)
            .is_none());
        assert!(c
            .intersect(&down(1.2, 0.0), (0.0, 1.0), f32::INFINITY, false)
            .is_none());
        assert!(c
            .intersect(&down(0.5, 0.0), (0.0, 1.0), 4.0, false)
            .is_none());
        // A piece only holds its own part of the curve.
        assert!(c
            .intersect(&down(0.5, 0.0), (0.0, 0.5), f32::INFINITY, false)
            .is_none());
        assert!(c
            .intersect(&down(0.5, 0.0), (0.5, 1.0), f32::INFINITY, false)
            .is_some());
    }

    #[test]
    fn a_bent_curve_is_hit_along_its_arc() {
        // A quarter-circle-like arc in the xy plane, seen from above.
        let cp = [
            Vec3A::new(1.0, 0.0, 0.0),
            Vec3A::new(1.0, 0.55, 0.0),
            Vec3A::new(0.55, 1.0, 0.0),
            Vec3A::new(0.0, 1.0, 0.0),
        ];
        let c = Curve::new(cp, [0.05, 0.05], CurveKind::Flat, [Vec3A::Z; 2]);
        for k in 1..10 {
            let u = k as f32 / 10.0;
            let (p, _) = evaluate(&cp, u);
            let h = c.intersect(&down(p.x, p.y), (0.0, 1.0), f32::INFINITY, false);
            let h = h.unwrap_or_else(|| panic!("missed at u = {u}"));
            assert!((h.u - u).abs() < 0.03, "u {u}: {h:?}");
            assert!((h.v - 0.5).abs() < 0.1, "u {u}: {h:?}");
            // The chord of the arc's middle is off the curve by more than its width.
        }
        let (mid, _) = evaluate(&cp, 0.5);
        let inside = mid * 0.9;
        assert!(c
            .intersect(&down(inside.x, inside.y), (0.0, 1.0), f32::INFINITY, false)
            .is_none());
    }

    #[test]
    fn a_cylinder_turns_its_normal_across_the_width_and_a_flat_one_does_not() {
        let ray = down(0.0, 0.0);
        for (kind, edge_dot) in [(CurveKind::Flat, 1.0), (CurveKind::Cylinder, 0.0)] {
            let c = straight(kind);
            let n_at = |v: f32| {
                let (dpdu, dpdv, _) = c.derivatives(&ray, 0.5, v);
                dpdu.cross(dpdv).normalize()
            };
            assert!((n_at(0.5).dot(ray.d).abs() - 1.0).abs() < 1e-5);
            assert!(
                (n_at(0.0).dot(ray.d).abs() - edge_dot).abs() < 1e-5,
                "{kind:?}"
            );
            assert!(
                (n_at(1.0).dot(ray.d).abs() - edge_dot).abs() < 1e-5,
                "{kind:?}"
            );
        }
    }

    #[test]
    fn a_ribbon_seen_edge_on_vanishes_and_face_on_is_full_width() {
        let cp = [-1.0, -0.3, 0.3, 1.0].map(|x| Vec3A::new(x, 0.0, 0.0));
        let face = Curve::new(cp, [0.2, 0.2], CurveKind::Ribbon, [Vec3A::Z; 2]);
        assert!(face
            .intersect(&down(0.0, 0.09), (0.0, 1.0), f32::INFINITY, false)
            .is_some());
        let edge = Curve::new(cp, [0.2, 0.2], CurveKind::Ribbon, [Vec3A::Y; 2]);
        assert!(edge
            .intersect(&down(0.0, 0.01), (0.0, 1.0), f32::INFINITY, false)
            .is_none());
        // Twisting from face-on to edge-on narrows the ribbon along u.
        let twist = Curve::new(cp, [0.2, 0.2], CurveKind::Ribbon, [Vec3A::Z, Vec3A::Y]);
        assert!(twist
            .intersect(&down(-0.9, 0.08), (0.0, 1.0), f32::INFINITY, false)
            .is_some());
        assert!(twist
            .intersect(&down(0.9, 0.08), (0.0, 1.0), f32::INFINITY, false)
            .is_none());
    }

    #[test]
    fn log2_int_rounds_in_log_space_as_pbrt_v4() {
        assert_eq!(log2_int(1.0), 0);
        assert_eq!(log2_int(1.4), 0);
        assert_eq!(log2_int(1.5), 1);
        assert_eq!(log2_int(8.0), 3);
        assert_eq!(log2_int(0.25), -2);
    }
}
