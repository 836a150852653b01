//! The thin-lens camera, as derived in distributed ray tracing.
//!
//! For a pixel sample: the primary ray `O + tD` through the jittered film position fixes a
//! focal point `C` on the focal surface; a point `O' = O + r` is drawn on the lens
//! (`r` in the plane of the camera's right and up vectors, `|r| <= R`); the secondary ray
//! starts at `O'` and points at `C`. `R = 0` is a pinhole and skips the lens entirely.
//!
//! Orientation follows pbrt-v4: looking along +z with +y up, world +x is on the right of the
//! image (the basis is `right = up x forward`, not RTIOW's mirrored `up x backward`).

use crate::geometry::Ray;
use crate::math;
use crate::sampling::{concentric_disk, polygon_disk, uniform_radius_disk};
use glam::{Vec2, Vec3A};

/// Where the focal point of a primary ray lies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum FocusSurface {
    /// C is where the primary ray meets the plane at distance f along the view axis: what a
    /// physical lens (and pbrt-v4) focuses on. Everything on that plane is sharp.
    #[default]
    Plane,
    /// C = O + f D: a sphere of radius f around the eye. Off-axis points of the plane at f
    /// are *not* sharp; points at distance f from the eye are.
    Sphere,
}

/// How a 2D sample becomes a point on the lens.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LensSampling {
    /// Shirley–Chiu concentric mapping: uniform over the disc's area.
    #[default]
    Concentric,
    /// Radius uniform in [0, R]: the literal "random length" of the derivation. Its density
    /// falls as 1/r, so bokeh is bright at its centre and dim at its rim.
    UniformRadius,
}

/// The shape of the aperture.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aperture {
    /// Lens radius in scene units; 0 is a pinhole.
    pub radius: f32,
    pub sampling: LensSampling,
    /// Polygonal aperture with this many blades (>= 3), or 0 for a circle.
    pub blades: u32,
    /// Rotation of the first blade vertex, radians.
    pub blade_rotation: f32,
    /// Vertical over horizontal extent of the aperture (anamorphic bokeh); 1 is round.
    pub ratio: f32,
}

#[derive(Clone, Debug)]
pub struct Camera {
    /// Eye position. The renderer works relative to the eye, so this is the origin of render
    /// space; the world position is kept by the scene for reference.
    pub eye: Vec3A,
    pub right: Vec3A,
    pub up: Vec3A,
    pub forward: Vec3A,
    pub width: u32,
    pub height: u32,
    /// tan(fov_y / 2), and the same times the aspect ratio.
    pub tan_half_y: f32,
    pub tan_half_x: f32,
    /// Screen window (pbrt-v4 `screenwindow`) scale and offset of the film plane at z = 1,
    /// in units of `tan_half_*`: x_screen = offset.x + u * scale.x for u in [0,1].
    pub screen_min: Vec2,
    pub screen_max: Vec2,
    pub aperture: Aperture,
    /// Focus distance, measured along the view axis (plane) or from the eye (sphere).
    pub focus_distance: f32,
    pub focus_surface: FocusSurface,
    /// Where the camera goes over the shutter interval, for a moving camera.
    pub motion: Option<Box<CameraMotion>>,
}

/// A moving camera's frame at motion time 1 (its frame at time 0 is the camera's own), and
/// the orientations between, as pbrt-v4 interpolates a camera transform: the eye on the
/// straight line, the orientation by spherical interpolation (`motion::slerp`).
#[derive(Clone, Debug, PartialEq)]
pub struct CameraMotion {
    eye: Vec3A,
    right: Vec3A,
    up: Vec3A,
    forward: Vec3A,
    /// The orientations at times 0 and 1 (with `right` turned back first where the image
    /// is mirrored, which no rotation does).
    rot: [glam::Quat; 2],
}

impl Camera {
    /// A camera at `eye` looking at `target`. `fov_y` in radians; `eye`, `target` and `up`
    /// must not be degenerate (the scene loader checks and reports it).
    pub fn look_at(
        eye: Vec3A,
        target: Vec3A,
        up: Vec3A,
        fov_y: f32,
        width: u32,
        height: u32,
    ) -> Camera {
        let forward = (target - eye).normalize();
        let right = up.cross(forward).normalize();
        let up = forward.cross(right);
        let tan_half_y = math::tan(fov_y * 0.5);
        let aspect = width as f32 / height as f32;
        Camera {
            eye,
            right,
            up,
            forward,
            width,
            height,
            tan_half_y,
            tan_half_x: tan_half_y * aspect,
            screen_min: Vec2::new(-1.0, -1.0),
            screen_max: Vec2::new(1.0, 1.0),
            aperture: Aperture {
                radius: 0.0,
                sampling: LensSampling::Concentric,
                blades: 0,
                blade_rotation: 0.0,
                ratio: 1.0,
            },
            focus_distance: 1.0,
            focus_surface: FocusSurface::Plane,
            motion: None,
        }
    }

    /// Sets the camera to move from its frame to `end`'s over motion times 0 to 1 (only
    /// `end`'s eye and orientation are used; both must mirror the image alike).
    pub fn move_to(&mut self, end: &Camera) {
        let rot = |c: &Camera| {
            let right = if self.mirrored() { -c.right } else { c.right };
            let m = glam::Mat3::from_cols(right.into(), c.up.into(), c.forward.into());
            glam::Quat::from_mat3(&m).normalize()
        };
        let (q0, mut q1) = (rot(self), rot(end));
        if q0.dot(q1) < 0.0 {
            q1 = -q1;
        }
        self.motion = Some(Box::new(CameraMotion {
            eye: end.eye,
            right: end.right,
            up: end.up,
            forward: end.forward,
            rot: [q0, q1],
        }));
    }

    /// Whether the image is mirrored left to right (`right` is then `forward x up`).
    fn mirrored(&self) -> bool {
        self.right.dot(self.up.cross(self.forward)) < 0.0
    }

    /// The camera at motion time `time` (held at the ends outside [0, 1]): itself when it
    /// does not move.
    pub fn at(&self, time: f32) -> Camera {
        // Every field but the motion copied: a clone would allocate the motion's box for
        // each sample, only to drop it.
        let mut c = Camera {
            motion: None,
            ..*self
        };
        let Some(m) = &self.motion else {
            return c;
        };
        if time <= 0.0 {
            return c;
        }
        if time >= 1.0 {
            (c.eye, c.right, c.up, c.forward) = (m.eye, m.right, m.up, m.forward);
            return c;
        }
        c.eye = self.eye + (m.eye - self.eye) * time;
        let r = glam::Mat3A::from_quat(crate::motion::slerp(m.rot[0], m.rot[1], time));
        let mirror = if self.mirrored() { -1.0 } else { 1.0 };
        (c.right, c.up, c.forward) = (r.x_axis * mirror, r.y_axis, r.z_axis);
        c
    }

    /// Direction of the primary ray in camera space (x right, y up, z forward, not
    /// normalised: z = 1) through film position `film` in raster units (x right, y down).
    #[inline]
    pub fn camera_dir(&self, film: Vec2) -> Vec3A {
        let u = film.x / self.width as f32;
        let v = film.y / self.height as f32;
        let sx = self.screen_min.x + (self.screen_max.x - self.screen_min.x) * u;
        let sy = self.screen_max.y - (self.screen_max.y - self.screen_min.y) * v;
        Vec3A::new(sx * self.tan_half_x, sy * self.tan_half_y, 1.0)
    }

    #[inline]
    fn to_world(&self, v: Vec3A) -> Vec3A {
        self.right * v.x + self.up * v.y + self.forward * v.z
    }

    /// The pinhole (primary) ray through a film position.
    #[inline]
    pub fn primary_ray(&self, film: Vec2) -> Ray {
        let d = self.camera_dir(film);
        Ray {
            o: self.eye,
            d: self.to_world(d).normalize(),
            time: 0.0,
        }
    }

    /// The point on the lens, in camera space (z = 0), for a 2D sample.
    #[inline]
    pub fn lens_point(&self, u: Vec2) -> Vec2 {
        let a = &self.aperture;
        let p = if a.blades >= 3 {
            polygon_disk(u, a.blades, a.blade_rotation)
        } else {
            match a.sampling {
                LensSampling::Concentric => concentric_disk(u),
                LensSampling::UniformRadius => uniform_radius_disk(u),
            }
        };
        Vec2::new(p.x * a.radius, p.y * a.radius * a.ratio)
    }

    /// Whether any lens work is done at all: at R = 0 none is.
    #[inline]
    pub fn is_pinhole(&self) -> bool {
        self.aperture.radius == 0.0
    }

    /// The camera ray for a film position and a lens sample.
    #[inline]
    pub fn generate_ray(&self, film: Vec2, lens_u: Vec2) -> Ray {
        // Primary ray O + tD through the film position (camera space, O = 0).
        let d = self.camera_dir(film);
        if self.is_pinhole() {
            return Ray {
                o: self.eye,
                d: self.to_world(d).normalize(),
                time: 0.0,
            };
        }
        // Focal point C on the focal surface.
        let c = self.focal_point_camera(d);
        // Lens point O' = O + r, r in the right/up plane.
        let r = self.lens_point(lens_u);
        let o_lens = Vec3A::new(r.x, r.y, 0.0);
        // Secondary ray from O' towards C.
        Ray {
            o: self.eye + self.to_world(o_lens),
            d: self.to_world(c - o_lens).normalize(),
            time: 0.0,
        }
    }

    /// Focal point in camera space of the primary direction `d` (z = 1).
    #[inline]
    fn focal_point_camera(&self, d: Vec3A) -> Vec3A {
        match self.focus_surface {
            // The plane z = f: d has z = 1, so C = f d.
            FocusSurface::Plane => d * self.focus_distance,
            // The sphere |C| = f.
            FocusSurface::Sphere => d.normalize() * self.focus_distance,
        }
    }

    /// The focal point (world) of the primary ray through `film`.
    pub fn focal_point(&self, film: Vec2) -> Vec3A {
        self.eye + self.to_world(self.focal_point_camera(self.camera_dir(film)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{PixelSampler, SamplerKind};

    fn cam(radius: f32, surface: FocusSurface) -> Camera {
        let mut c = Camera::look_at(
            Vec3A::new(0.0, 1.0, 0.0),
            Vec3A::new(0.0, 1.0, 5.0),
            Vec3A::Y,
            45f32.to_radians(),
            320,
            240,
        );
        c.aperture.radius = radius;
        c.focus_distance = 5.0;
        c.focus_surface = surface;
        c
    }

    #[test]
    fn a_moving_camera_travels_the_line_and_turns_the_short_way_at_a_steady_rate() {
        for mirror in [false, true] {
            let mut c = cam(0.1, FocusSurface::Plane);
            // The end: 4 further along x, turned 60 degrees about y.
            let mut end = Camera::look_at(
                Vec3A::new(4.0, 1.0, 0.0),
                Vec3A::new(4.0 + 3f32.sqrt(), 1.0, 1.0),
                Vec3A::Y,
                1.0,
                320,
                240,
            );
            if mirror {
                c.right = -c.right;
                end.right = -end.right;
            }
            c.move_to(&end);
            let first = c.at(0.0);
            assert!(first.motion.is_none());
            assert_eq!(
                (first.eye, first.forward, first.right),
                (c.eye, c.forward, c.right)
            );
            let last = c.at(1.0);
            assert_eq!(
                (last.eye, last.forward, last.right),
                (end.eye, end.forward, end.right)
            );
            for k in 1..8 {
                let t = k as f32 / 8.0;
                let m = c.at(t);
                assert!((m.eye - Vec3A::new(4.0 * t, 1.0, 0.0)).length() < 1e-5);
                let angle = math::atan2(m.forward.x, m.forward.z).to_degrees();
                assert!((angle - 60.0 * t).abs() < 1e-3, "{t}: {angle}");
                assert!((m.up - Vec3A::Y).length() < 1e-5, "{}", m.up);
                // A mirrored camera stays mirrored.
                let handed = m.right.dot(m.up.cross(m.forward)) > 0.0;
                assert_eq!(handed, !mirror);
                assert_eq!((m.focus_distance, m.aperture.radius), (5.0, 0.1));
            }
        }
    }

    #[test]
    fn world_x_is_on_the_right() {
        let c = Camera::look_at(Vec3A::ZERO, Vec3A::Z, Vec3A::Y, 1.0, 100, 100);
        assert!(c.primary_ray(Vec2::new(99.0, 50.0)).d.x > 0.0);
        assert!(c.primary_ray(Vec2::new(50.0, 1.0)).d.y > 0.0);
    }

    #[test]
    fn every_secondary_ray_passes_through_its_focal_point() {
        for surface in [FocusSurface::Plane, FocusSurface::Sphere] {
            let c = cam(0.3, surface);
            for i in 0..500u64 {
                let mut s = PixelSampler::new(SamplerKind::Independent, 1, 1, 0, 0, i);
                let film = s.get_2d() * Vec2::new(320.0, 240.0);
                let ray = c.generate_ray(film, s.get_2d());
                let focal = c.focal_point(film);
                // Distance from the focal point to the ray line, relative to the distance.
                let v = focal - ray.o;
                let along = v.dot(ray.d);
                let miss = (v - ray.d * along).length();
                assert!(miss / v.length() < 1e-5, "{surface:?}: miss {miss}");
            }
        }
    }

    #[test]
    fn zero_radius_is_exactly_the_pinhole_ray() {
        let c = cam(0.0, FocusSurface::Plane);
        for i in 0..100 {
            let film = Vec2::new(i as f32 * 3.1, i as f32 * 2.3);
            let a = c.generate_ray(film, Vec2::new(0.9, 0.1));
            let b = c.primary_ray(film);
            assert_eq!(a.o, b.o);
            assert_eq!(a.d, b.d);
        }
    }

    #[test]
    fn plane_and_sphere_focus_agree_on_axis_and_differ_off_axis() {
        let p = cam(0.2, FocusSurface::Plane);
        let s = cam(0.2, FocusSurface::Sphere);
        let centre = Vec2::new(160.0, 120.0);
        assert!((p.focal_point(centre) - s.focal_point(centre)).length() < 1e-5);
        let corner = Vec2::new(0.0, 0.0);
        let fp = p.focal_point(corner);
        let fs = s.focal_point(corner);
        // Plane: the corner's focal point is at depth 5 along the view axis.
        assert!(((fp - p.eye).dot(p.forward) - 5.0).abs() < 1e-5);
        // Sphere: at distance 5 from the eye, so nearer the lens than the plane.
        assert!(((fs - s.eye).length() - 5.0).abs() < 1e-5);
        assert!((fs - s.eye).dot(s.forward) < 4.9);
    }

    #[test]
    fn lens_points_stay_within_the_aperture() {
        let mut c = cam(0.5, FocusSurface::Plane);
        for (blades, ratio) in [(0, 1.0), (6, 1.0), (0, 2.0)] {
            c.aperture.blades = blades;
            c.aperture.ratio = ratio;
            for i in 0..1000 {
                let u = PixelSampler::new(SamplerKind::Independent, 4, 1, 0, 0, i).get_2d();
                let r = c.lens_point(u);
                let e = Vec2::new(r.x / 0.5, r.y / (0.5 * ratio));
                assert!(e.length() <= 1.0 + 1e-5);
            }
        }
    }
}
