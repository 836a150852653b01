//! The camera: its frame in f64, the aperture and the focus.

use crate::build::{focal_length_mm, Builder};
use crate::format::{CameraDesc, V3};
use crate::locate::Seg;
use crate::SceneError;
use glam::{DVec3, Vec2, Vec3A};
use rackfocus_core::camera::{Aperture, Camera, FocusSurface};
impl Builder<'_> {
    /// Returns the camera (relative to the eye), the eye in world space, and the focus
    /// distance before autofocus (which needs the geometry) is applied.
    pub(super) fn camera(
        &self,
        cam: &CameraDesc,
        width: u32,
        height: u32,
    ) -> Result<(Camera, DVec3, f64), SceneError> {
        // --- camera frame (world, f64)
        let (eye, target, up, fwd) = self.camera_frame(&[], cam.look_from, cam.look_at, cam.up)?;
        let vfov = self.finite(p!["camera", "vfov"], cam.vfov)?;
        if !(vfov > 0.0 && vfov < 180.0) {
            return Err(self.invalid(
                p!["camera", "vfov"],
                format!("must lie in (0, 180) degrees (got {vfov})"),
            ));
        }
        let mut camera = Camera::look_at(
            Vec3A::ZERO,
            (target - eye).as_vec3a(),
            up.as_vec3a(),
            vfov.to_radians() as f32,
            width,
            height,
        );
        // Re-derive the basis in f64 for accuracy, then store it.
        {
            let right = up.cross(fwd).normalize();
            let true_up = fwd.cross(right);
            camera.forward = fwd.as_vec3a();
            camera.right = right.as_vec3a();
            camera.up = true_up.as_vec3a();
        }
        // --- aperture
        let lens_radius = self.lens_radius(cam, vfov, width, height)?;
        camera.aperture = self.aperture(cam, lens_radius)?;
        camera.focus_surface = cam.focus_surface;
        if cam.flip_x {
            camera.right = -camera.right;
        }
        if let Some(w) = cam.screen_window {
            self.screen_window(w, &mut camera)?;
        }
        let focus = self.focus(cam, eye, fwd, target)?;
        Ok((camera, eye, focus))
    }

    /// The camera's eye, target, up and unit forward (world, f64) from `look_from`,
    /// `look_at` and `up` under `camera.<under>`, checked.
    fn camera_frame(
        &self,
        under: &[&'static str],
        look_from: V3,
        look_at: V3,
        up: V3,
    ) -> Result<(DVec3, DVec3, DVec3, DVec3), SceneError> {
        let at = |f: &'static str| -> Vec<Seg> {
            std::iter::once("camera")
                .chain(under.iter().copied())
                .chain(std::iter::once(f))
                .map(Seg::from)
                .collect()
        };
        let eye = self.vec3(&at("look_from"), look_from)?;
        let target = self.vec3(&at("look_at"), look_at)?;
        let up_v = self.vec3(&at("up"), up)?;
        let fwd = target - eye;
        if fwd.length() == 0.0 || fwd.length() <= eye.abs().max_element() * 1e-12 {
            return Err(self.invalid(
                &at("look_at"),
                "look_at equals look_from: the camera has no view direction",
            ));
        }
        let fwd = fwd.normalize();
        if up_v.length() == 0.0 || up_v.normalize().cross(fwd).length() < 1e-9 {
            return Err(self.invalid(
                &at("up"),
                format!("up {up:?} is parallel to the view direction (or zero)"),
            ));
        }
        Ok((eye, target, up_v, fwd))
    }

    /// A moving camera's motion (`camera.motion_end`; `eye` is the render-space origin) and
    /// the shutter interval (`camera.shutter`).
    pub(super) fn camera_motion(
        &self,
        cam: &CameraDesc,
        camera: &mut Camera,
        eye: DVec3,
        animated: bool,
    ) -> Result<[f32; 2], SceneError> {
        if let Some(end) = &cam.motion_end {
            if animated {
                return Err(self.invalid(
                    p!["camera", "motion_end"],
                    "an animated camera moves as its tracks go: give `animation.shutter` \
                     instead",
                ));
            }
            let (from, _, up, fwd) =
                self.camera_frame(&["motion_end"], end.look_from, end.look_at, end.up)?;
            let mut to = camera.clone();
            to.eye = (from - eye).as_vec3a();
            let right = up.cross(fwd).normalize();
            (to.forward, to.up) = (fwd.as_vec3a(), fwd.cross(right).as_vec3a());
            to.right = if cam.flip_x { -right } else { right }.as_vec3a();
            camera.move_to(&to);
        }
        let [open, close] = cam.shutter.unwrap_or([0.0, 1.0]);
        for v in [open, close] {
            self.finite(p!["camera", "shutter"], v)?;
        }
        if open > close {
            return Err(self.invalid(
                p!["camera", "shutter"],
                format!("opens at {open}, after it closes at {close}"),
            ));
        }
        Ok([open as f32, close as f32])
    }

    /// The lens radius from `lens_radius` or from `f_number` (with the sensor's width).
    fn lens_radius(
        &self,
        cam: &CameraDesc,
        vfov: f64,
        width: u32,
        height: u32,
    ) -> Result<f64, SceneError> {
        Ok(match (cam.lens_radius, cam.f_number) {
            (Some(_), Some(_)) => {
                return Err(self.invalid(
                    p!["camera", "f_number"],
                    "give lens_radius or f_number, not both",
                ))
            }
            (Some(r), None) => {
                let r = self.finite(p!["camera", "lens_radius"], r)?;
                if r < 0.0 {
                    return Err(self.invalid(
                        p!["camera", "lens_radius"],
                        format!("must be >= 0 (got {r})"),
                    ));
                }
                r
            }
            (None, Some(n)) => {
                let n = self.finite(p!["camera", "f_number"], n)?;
                if n <= 0.0 {
                    return Err(
                        self.invalid(p!["camera", "f_number"], format!("must be > 0 (got {n})"))
                    );
                }
                let sensor = self.finite(p!["camera", "sensor_width"], cam.sensor_width)?;
                if sensor <= 0.0 {
                    return Err(self.invalid(p!["camera", "sensor_width"], "must be > 0 mm"));
                }
                focal_length_mm(vfov, width, height, sensor) / 1000.0 / (2.0 * n)
            }
            (None, None) => 0.0,
        })
    }

    /// The aperture's shape: blades, their rotation, the anamorphic ratio.
    fn aperture(&self, cam: &CameraDesc, lens_radius: f64) -> Result<Aperture, SceneError> {
        if cam.blades != 0 && cam.blades < 3 {
            return Err(self.invalid(
                p!["camera", "blades"],
                format!("must be 0 (round) or at least 3 (got {})", cam.blades),
            ));
        }
        let ratio = self.finite(p!["camera", "aperture_ratio"], cam.aperture_ratio)?;
        if ratio <= 0.0 {
            return Err(self.invalid(p!["camera", "aperture_ratio"], "must be > 0"));
        }
        Ok(Aperture {
            radius: lens_radius as f32,
            sampling: cam.lens_sampling,
            blades: cam.blades,
            blade_rotation: self
                .finite(p!["camera", "blade_rotation"], cam.blade_rotation)?
                .to_radians() as f32,
            ratio: ratio as f32,
        })
    }

    /// A pbrt-style screen window: the part of the image plane the frame shows.
    fn screen_window(&self, w: [f64; 4], camera: &mut Camera) -> Result<(), SceneError> {
        let field = p!["camera", "screen_window"];
        if w.iter().any(|v| !v.is_finite()) || !(w[0] < w[1] && w[2] < w[3]) {
            return Err(self.invalid(
                field,
                format!("needs finite xmin < xmax and ymin < ymax (got {w:?})"),
            ));
        }
        let t = camera.tan_half_x.min(camera.tan_half_y) as f64;
        let sx = t / camera.tan_half_x as f64;
        let sy = t / camera.tan_half_y as f64;
        camera.screen_min = Vec2::new((w[0] * sx) as f32, (w[2] * sy) as f32);
        camera.screen_max = Vec2::new((w[1] * sx) as f32, (w[3] * sy) as f32);
        Ok(())
    }

    /// The focus distance from `focus_distance` or `focus_point` (default: the look_at
    /// point), along the view axis for a focal plane, from the eye for a focal sphere.
    fn focus(
        &self,
        cam: &CameraDesc,
        eye: DVec3,
        fwd: DVec3,
        target: DVec3,
    ) -> Result<f64, SceneError> {
        let focus_given = [
            cam.focus_distance.is_some(),
            cam.focus_point.is_some(),
            cam.autofocus.is_some(),
        ]
        .iter()
        .filter(|&&b| b)
        .count();
        if focus_given > 1 {
            return Err(self.invalid(
                p!["camera"],
                "give one of focus_distance, focus_point and autofocus",
            ));
        }
        let focus_of_point = |p: DVec3| match cam.focus_surface {
            FocusSurface::Plane => (p - eye).dot(fwd),
            FocusSurface::Sphere => (p - eye).length(),
        };
        let focus = if let Some(f) = cam.focus_distance {
            let f = self.finite(p!["camera", "focus_distance"], f)?;
            if f <= 0.0 {
                return Err(self.invalid(
                    p!["camera", "focus_distance"],
                    format!("must be > 0 (got {f})"),
                ));
            }
            f
        } else if let Some(fp) = cam.focus_point {
            let fp = self.vec3(p!["camera", "focus_point"], fp)?;
            let f = focus_of_point(fp);
            if f <= 0.0 {
                return Err(self.invalid(
                    p!["camera", "focus_point"],
                    "the point lies behind the camera",
                ));
            }
            f
        } else {
            // Default: focus on look_at.
            focus_of_point(target)
        };
        Ok(focus)
    }
}
