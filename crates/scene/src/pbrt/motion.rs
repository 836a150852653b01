//! Motion blur as pbrt-v4 describes it: two current transforms, at `TransformTimes`' start
//! and end (`ActiveTransform` says which the transform directives change), and what is
//! placed while they differ moves between them over the shutter interval.
//!
//! - A shape under two transforms is written in its own space into an object of its own
//!   (shapes under the same two share one), placed by a moving instance: pbrt-v4's
//!   `AnimatedPrimitive`. An area light that moves is an error, as in pbrt-v4.
//! - An `ObjectInstance` under two transforms is a moving instance.
//! - The camera under two transforms moves (`camera.motion_end`); the shutter's times are
//!   written in the motion's time, where the start time is 0 and the end time 1.
//! - A light under two transforms stays at the start's, with pbrt-v4's warning; a shape in
//!   an object definition does too, with a warning (objects do not move their parts here).

use super::params::err;
use super::Importer;
use crate::format::{CameraDesc, CameraEndDesc, InstanceDesc, ObjectDesc, ShapeDesc};
use crate::SceneError;
use glam::{DMat4, DVec3};
use std::collections::HashMap;
use std::path::Path;

/// `GraphicsState::active`: the transform at the start time, at the end time, or both.
pub(super) const START: u8 = 1;
pub(super) const END: u8 = 2;
pub(super) const ALL: u8 = START | END;

/// The motion state of an import.
pub(super) struct Motion {
    /// `TransformTimes`: the times the start and end transforms hold at.
    times: [f64; 2],
    /// Each pair of transforms moving shapes were placed under, and the object they went into.
    objects: HashMap<[u64; 32], String>,
}

impl Default for Motion {
    fn default() -> Motion {
        Motion {
            times: [0.0, 1.0],
            objects: HashMap::new(),
        }
    }
}

/// The three rows of four of an affine transform, as `[[instances]]` takes it.
pub(super) fn rows(m: &DMat4) -> [[f64; 4]; 3] {
    let row = |r: usize| [m.x_axis[r], m.y_axis[r], m.z_axis[r], m.w_axis[r]];
    [row(0), row(1), row(2)]
}

impl Importer<'_> {
    /// `Transform`, `Identity`: the active transforms become `m`.
    pub(super) fn set_active(&mut self, m: DMat4) {
        if self.gs.active & START != 0 {
            self.gs.ctm = m;
        }
        if self.gs.active & END != 0 {
            self.gs.ctm_end = m;
        }
    }

    /// `Translate`, `Rotate` and the others: the active transforms are multiplied by `m`.
    pub(super) fn concat_active(&mut self, m: DMat4) {
        if self.gs.active & START != 0 {
            self.gs.ctm *= m;
        }
        if self.gs.active & END != 0 {
            self.gs.ctm_end *= m;
        }
    }

    /// Whether what is placed now moves.
    pub(super) fn moving(&self) -> bool {
        self.gs.ctm != self.gs.ctm_end
    }

    pub(super) fn active_transform(
        &mut self,
        path: &Path,
        line: usize,
        word: &str,
    ) -> Result<(), SceneError> {
        self.gs.active = match word {
            "All" => ALL,
            "StartTime" => START,
            "EndTime" => END,
            other => {
                return Err(err(
                    path,
                    line,
                    format!("ActiveTransform takes All, StartTime or EndTime (got `{other}`)"),
                ))
            }
        };
        Ok(())
    }

    pub(super) fn transform_times(
        &mut self,
        path: &Path,
        line: usize,
        start: f64,
        end: f64,
    ) -> Result<(), SceneError> {
        if self.in_world {
            return Err(err(
                path,
                line,
                "TransformTimes must come before WorldBegin",
            ));
        }
        if !(start.is_finite() && end.is_finite() && end > start) {
            return Err(err(
                path,
                line,
                format!(
                    "TransformTimes: the end time ({end}) must be later than the start ({start})"
                ),
            ));
        }
        self.motion.times = [start, end];
        Ok(())
    }

    /// Shapes made under two transforms (in their own space, by `make` under the identity),
    /// into the moving object of those transforms, or `None` when nothing moves (or the
    /// shapes go into an object definition, which stays at the start's, with a warning).
    pub(super) fn moving_shapes(
        &mut self,
        path: &Path,
        line: usize,
        make: impl FnOnce(&mut Self) -> Result<Vec<ShapeDesc>, SceneError>,
    ) -> Result<Option<()>, SceneError> {
        if !self.moving() {
            return Ok(None);
        }
        if self.current_object.is_some() {
            self.warn(
                path,
                line,
                "a moving shape inside ObjectBegin is not supported: it stays at the start \
                 time's transform (move the instance instead)",
            )?;
            return Ok(None);
        }
        if self.gs.area_light.is_some() {
            return Err(err(
                path,
                line,
                "Animated area lights are not supported (as in pbrt-v4)",
            ));
        }
        let (ctm, ctm_end) = (self.gs.ctm, self.gs.ctm_end);
        self.warn_mirrored(path, line, "a shape", [ctm, ctm_end])?;
        self.gs.ctm = DMat4::IDENTITY;
        self.gs.ctm_end = DMat4::IDENTITY;
        let media = std::mem::take(&mut self.gs.media);
        let made = make(self);
        (self.gs.ctm, self.gs.ctm_end, self.gs.media) = (ctm, ctm_end, media.clone());
        let shapes = made?;
        if media != Default::default() {
            self.warn(
                path,
                line,
                "a moving shape cannot bound media here: its MediumInterface is left out",
            )?;
        }
        let mut key = [0u64; 32];
        for (k, v) in ctm
            .to_cols_array()
            .iter()
            .chain(&ctm_end.to_cols_array())
            .enumerate()
        {
            key[k] = v.to_bits();
        }
        let name = match self.motion.objects.get(&key) {
            Some(n) => n.clone(),
            None => {
                let n = format!("moving-{}", self.motion.objects.len() + 1);
                self.motion.objects.insert(key, n.clone());
                self.instanced
                    .insert(n.clone(), ObjectDesc { shapes: Vec::new() });
                self.origins.record(
                    format!("instances[{}]", self.instances.len()),
                    (path, line),
                    "a shape under two transforms (ActiveTransform)".to_string(),
                    super::origin::Kind::Shape,
                    None,
                );
                self.instances.push(InstanceDesc {
                    object: n.clone(),
                    matrix: rows(&ctm),
                    matrix_end: Some(rows(&ctm_end)),
                });
                n
            }
        };
        let obj = self.instanced.get_mut(&name).expect("made above");
        obj.shapes.extend(shapes);
        Ok(Some(()))
    }

    /// The camera's motion from `camera_from_world` at the start time to `end` at the end
    /// time, and the shutter's `[open, close]` in the motion's time.
    pub(super) fn camera_motion(
        &mut self,
        camera: &mut CameraDesc,
        [start, end]: [DMat4; 2],
        [open, close]: [f64; 2],
        (path, line): (&Path, usize),
    ) -> Result<(), SceneError> {
        let [t0, t1] = self.motion.times;
        let shutter = [(open - t0) / (t1 - t0), (close - t0) / (t1 - t0)];
        if shutter != [0.0, 1.0] {
            camera.shutter = Some(shutter);
        }
        if start == end {
            return Ok(());
        }
        self.warn_mirrored(path, line, "the camera", [start, end])?;
        let wfc = end.inverse();
        let eye = wfc.transform_point3(DVec3::ZERO);
        let fwd = wfc.transform_vector3(DVec3::Z).normalize();
        let up = wfc.transform_vector3(DVec3::Y).normalize();
        camera.motion_end = Some(CameraEndDesc {
            look_from: eye.to_array(),
            look_at: (eye + fwd).to_array(),
            up: up.to_array(),
        });
        Ok(())
    }

    /// A warning where a moving transform mirrors: pbrt-v4's `AnimatedTransform` takes no
    /// reflection apart (`Transform::Decompose`: "XXX TODO FIXME deal with flip"), so between
    /// the ends it renders a turned, unmirrored transform, where rackfocus keeps the mirror
    /// (docs/pbrt-v4.md).
    pub(super) fn warn_mirrored(
        &mut self,
        path: &Path,
        line: usize,
        what: &str,
        ends: [DMat4; 2],
    ) -> Result<(), SceneError> {
        if ends.iter().all(|m| m.determinant() > 0.0) {
            return Ok(());
        }
        self.warn(
            path,
            line,
            format!(
                "{what} moves under a mirroring transform, which pbrt-v4 does not interpolate \
                 (it drops the mirror between the ends): rackfocus keeps the mirror, so the \
                 image differs from pbrt-v4's"
            ),
        )
    }
}
