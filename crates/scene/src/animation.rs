//! `[animation]`: keyframed camera tracks, evaluated into one camera per frame at load time.
//!
//! Keys sit at normalised times u = (frame - 1) / (frames - 1); `--frames N` renders frame k
//! at u = (k - 1) / (N - 1), so a retimed animation keeps its shape. Each frame's camera is
//! built by the same code as the still camera, from the camera section with the tracks'
//! values written in, so every check applies to every frame. The geometry stays relative to
//! the still camera's eye; a moving eye is an offset of the camera's origin.

use crate::build::Builder;
use crate::format::{AnimParam, AnimationDesc, CameraDesc, KeyValue};
use crate::locate::Seg;
use crate::SceneError;
use glam::DVec3;
use rackfocus_core::camera::Camera;
use rackfocus_core::geometry::Geometry;
use rackfocus_core::track::Track;

/// Upper bound of an animation's length (the cameras are kept in memory, ~150 bytes each).
const MAX_FRAMES: u32 = 1_000_000;

impl Builder<'_> {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn frame_cameras(
        &self,
        cam: &CameraDesc,
        a: &AnimationDesc,
        retime: Option<u32>,
        width: u32,
        height: u32,
        eye: DVec3,
        geom: &Geometry,
    ) -> Result<Vec<Camera>, SceneError> {
        let (frames, fps) = self.frame_count(a, retime)?;
        let tracks = self.tracks(a, fps)?;
        let shutter = self.shutter(a)?;
        let mut cams = Vec::with_capacity(frames as usize);
        for k in 1..=frames {
            let c = self.frame_camera(
                cam,
                (&tracks, shutter),
                (k, frames),
                (width, height),
                eye,
                geom,
            )?;
            cams.push(c);
        }
        Ok(cams)
    }

    /// The frames to render (the animation's, or `--frames`) and the frame rate.
    fn frame_count(
        &self,
        a: &AnimationDesc,
        retime: Option<u32>,
    ) -> Result<(u32, f64), SceneError> {
        if a.frames == 0 || a.frames > MAX_FRAMES {
            return Err(self.invalid(
                p!["animation", "frames"],
                format!("must be 1..={MAX_FRAMES} (got {})", a.frames),
            ));
        }
        let fps = self.finite(p!["animation", "fps"], a.fps)?;
        if fps <= 0.0 {
            return Err(self.invalid(p!["animation", "fps"], "must be > 0"));
        }
        let frames = match retime {
            Some(0) => {
                return Err(self.invalid(p!["animation", "frames"], "--frames must be at least 1"))
            }
            Some(n) if n > MAX_FRAMES => {
                return Err(self.invalid(
                    p!["animation", "frames"],
                    format!("--frames must be at most {MAX_FRAMES}"),
                ))
            }
            Some(n) => n,
            None => a.frames,
        };
        Ok((frames, fps))
    }

    /// `animation.shutter`, checked.
    fn shutter(&self, a: &AnimationDesc) -> Result<Option<f64>, SceneError> {
        let Some(s) = a.shutter else {
            return Ok(None);
        };
        let s = self.finite(p!["animation", "shutter"], s)?;
        if !(0.0..=1.0).contains(&s) {
            return Err(self.invalid(
                p!["animation", "shutter"],
                format!("is the part of a frame the shutter is open for: 0 to 1 (got {s})"),
            ));
        }
        Ok(Some(s))
    }

    /// Each animated parameter's tracks (three for a vector), keys at normalised times.
    fn tracks(
        &self,
        a: &AnimationDesc,
        fps: f64,
    ) -> Result<Vec<(AnimParam, Vec<Track>)>, SceneError> {
        let norm = |frame: f64| {
            if a.frames == 1 {
                0.0
            } else {
                (frame - 1.0) / (a.frames - 1) as f64
            }
        };
        // Each parameter's tracks (three for a vector), by parameter.
        let mut tracks: Vec<(AnimParam, Vec<Track>)> = Vec::new();
        for (i, t) in a.tracks.iter().enumerate() {
            let at = |f: &'static str| -> Vec<Seg> {
                vec![
                    Seg::from("animation"),
                    Seg::from("tracks"),
                    Seg::Index(i),
                    Seg::from(f),
                ]
            };
            if tracks.iter().any(|(p, _)| *p == t.param) {
                return Err(self.invalid(
                    &at("param"),
                    format!("{} has a track already", t.param.name()),
                ));
            }
            if t.keys.is_empty() {
                return Err(self.invalid(&at("keys"), "a track needs at least one key"));
            }
            let mut keys: Vec<(f64, [f64; 3])> = Vec::new();
            for k in &t.keys {
                let frame = match (k.frame, k.time) {
                    (Some(f), None) => self.finite(&at("keys"), f)?,
                    (None, Some(s)) => self.finite(&at("keys"), s)? * fps + 1.0,
                    _ => {
                        return Err(
                            self.invalid(&at("keys"), "each key needs one of frame and time")
                        )
                    }
                };
                if frame < 1.0 || frame > a.frames as f64 {
                    return Err(self.invalid(
                        &at("keys"),
                        format!("a key at frame {frame} lies outside 1..={}", a.frames),
                    ));
                }
                let v = match (k.value, t.param.is_vector()) {
                    (KeyValue::Scalar(v), false) => [self.finite(&at("keys"), v)?; 3],
                    (KeyValue::Vector(v), true) => self.vec3(&at("keys"), v)?.to_array(),
                    (_, vector) => {
                        return Err(self.invalid(
                            &at("keys"),
                            format!(
                                "{} keys take {}",
                                t.param.name(),
                                if vector {
                                    "[x, y, z] values"
                                } else {
                                    "numbers"
                                }
                            ),
                        ))
                    }
                };
                let u = norm(frame);
                if keys.last().is_some_and(|(lu, _)| *lu >= u) {
                    return Err(self.invalid(&at("keys"), "keys must be in increasing frame order"));
                }
                keys.push((u, v));
            }
            let comps = if t.param.is_vector() { 3 } else { 1 };
            let per: Vec<Track> = (0..comps)
                .map(|c| {
                    Track::new(
                        keys.iter().map(|(u, v)| (*u, v[c])).collect(),
                        t.interpolation,
                    )
                })
                .collect();
            tracks.push((t.param, per));
        }
        let has = |p: AnimParam| tracks.iter().any(|(q, _)| *q == p);
        if has(AnimParam::FocusDistance) && has(AnimParam::FocusPoint) {
            return Err(self.invalid(
                p!["animation", "tracks"],
                "animate focus_distance or focus_point, not both",
            ));
        }
        if has(AnimParam::LensRadius) && has(AnimParam::FNumber) {
            return Err(self.invalid(
                p!["animation", "tracks"],
                "animate lens_radius or f_number, not both",
            ));
        }
        Ok(tracks)
    }

    /// Frame `k` of `frames`' camera: the camera section with the tracks' values at the
    /// frame written in, built and checked as a still camera is (errors name the frame).
    fn frame_camera(
        &self,
        cam: &CameraDesc,
        (tracks, shutter): (&[(AnimParam, Vec<Track>)], Option<f64>),
        (k, frames): (u32, u32),
        (width, height): (u32, u32),
        eye: DVec3,
        geom: &Geometry,
    ) -> Result<Camera, SceneError> {
        let u = if frames == 1 {
            0.0
        } else {
            (k - 1) as f64 / (frames - 1) as f64
        };
        let d = desc_at(cam, tracks, u);
        let in_frame = |e: SceneError| match e {
            SceneError::Invalid {
                path,
                line,
                field,
                message,
            } => SceneError::Invalid {
                path,
                line,
                field,
                message: format!("at animation frame {k}: {message}"),
            },
            e => e,
        };
        let (mut c, eye_k, mut focus) = self.camera(&d, width, height).map_err(in_frame)?;
        if let Some(uv) = d.autofocus {
            focus = self
                .autofocus(&d, uv, &c, geom, width, height)
                .map_err(in_frame)?;
        }
        c.focus_distance = focus as f32;
        if !(c.focus_distance > 0.0 && c.focus_distance.is_finite()) {
            return Err(self.invalid(
                p!["animation", "tracks"],
                format!("at animation frame {k}: the focus distance resolves to {focus}"),
            ));
        }
        c.eye = (eye_k - eye).as_vec3a();
        // With a shutter the camera moves on through the part of the frame it is open for.
        if let Some(open) = shutter.filter(|s| *s > 0.0 && frames > 1) {
            let d_end = desc_at(cam, tracks, u + open / (frames - 1) as f64);
            let (mut end, eye_end, _) = self.camera(&d_end, width, height).map_err(in_frame)?;
            end.eye = (eye_end - eye).as_vec3a();
            // A camera held still over the shutter (a track's end) is a still.
            if (end.eye, end.right, end.up, end.forward) != (c.eye, c.right, c.up, c.forward) {
                c.move_to(&end);
            }
        }
        Ok(c)
    }
}

/// The camera section with the tracks' values at normalised time `u` written in.
fn desc_at(cam: &CameraDesc, tracks: &[(AnimParam, Vec<Track>)], u: f64) -> CameraDesc {
    let mut d = cam.clone();
    for (p, t) in tracks {
        let s = t[0].eval(u);
        let v = || [t[0].eval(u), t[1].eval(u), t[2].eval(u)];
        match p {
            AnimParam::FocusDistance => {
                (d.focus_distance, d.focus_point, d.autofocus) = (Some(s), None, None)
            }
            AnimParam::FocusPoint => {
                (d.focus_distance, d.focus_point, d.autofocus) = (None, Some(v()), None)
            }
            AnimParam::LensRadius => (d.lens_radius, d.f_number) = (Some(s), None),
            AnimParam::FNumber => (d.lens_radius, d.f_number) = (None, Some(s)),
            AnimParam::LookFrom => d.look_from = v(),
            AnimParam::LookAt => d.look_at = v(),
            AnimParam::Vfov => d.vfov = s,
        }
    }
    d
}
