//! The scene builder: validates a parsed [`SceneFile`] field by field (each error names
//! the file, line and field) and turns it into the [`Scene`] the renderer traces, in f64
//! relative to the eye before converting to f32.

use crate::format::{
    AnimParam, AnimationDesc, CameraDesc, EnvNee, EnvironmentDesc, FilterKind, ImageDesc, KeyDesc,
    KeyValue, NoiseMode, OutputKind, Scale, SceneFile, TrackDesc, V3,
};
use crate::locate::{Locator, Seg};
use crate::{Overrides, ReadFile, SceneError};
use glam::{DMat4, DVec3, Vec2, Vec3A};
use rackfocus_core::camera::{Camera, FocusSurface};
use rackfocus_core::film::Aovs;
use rackfocus_core::filter::Filter;
use rackfocus_core::geometry::{Geometry, Ray};
use rackfocus_core::light::{EnvMap, Environment, Light, Lights};
use rackfocus_core::scene::{Scene, Settings};
use std::path::Path;
pub(super) struct Builder<'a> {
    pub(super) name: &'a Path,
    pub(super) loc: Locator<'a>,
    pub(super) read: &'a ReadFile<'a>,
    pub(super) base: &'a Path,
    pub(super) hasher: sha2::Sha256,
    /// Conductors' spectra as the materials are built (`Scene::spectra`).
    pub(super) spectra: std::cell::RefCell<Vec<rackfocus_core::spectrum::IndexSpectra>>,
}

fn field_name(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Seg::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

impl Builder<'_> {
    /// Refuses a mesh whose triangles would take the scene past its memory budget.
    pub(super) fn check_triangles(
        &self,
        field: &[Seg],
        have: usize,
        more: usize,
    ) -> Result<(), SceneError> {
        let max = rackfocus_core::limits::max_triangles();
        let total = have as u64 + more as u64;
        if total <= max {
            return Ok(());
        }
        Err(self.invalid(
            field,
            format!(
                "{more} more triangles would make {total}, more than the {max} the scene \
                 memory budget of {} holds (--max-scene-memory; about {} bytes a triangle)",
                rackfocus_core::limits::human(rackfocus_core::limits::scene_memory()),
                rackfocus_core::limits::BYTES_PER_TRIANGLE
            ),
        ))
    }

    pub(super) fn invalid(&self, path: &[Seg], message: impl Into<String>) -> SceneError {
        SceneError::Invalid {
            path: self.name.to_path_buf(),
            line: self.loc.line(path),
            field: field_name(path),
            message: message.into(),
        }
    }

    pub(super) fn finite(&self, path: &[Seg], v: f64) -> Result<f64, SceneError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.invalid(path, format!("must be a finite number (got {v})")))
        }
    }

    pub(super) fn vec3(&self, path: &[Seg], v: V3) -> Result<DVec3, SceneError> {
        for c in v {
            if !c.is_finite() {
                return Err(
                    self.invalid(path, format!("every component must be finite (got {v:?})"))
                );
            }
        }
        Ok(DVec3::from_array(v))
    }

    pub(super) fn colour(
        &self,
        path: &[Seg],
        v: V3,
        max: Option<f64>,
    ) -> Result<Vec3A, SceneError> {
        let c = self.vec3(path, v)?;
        if c.min_element() < 0.0 || max.is_some_and(|m| c.max_element() > m) {
            return Err(self.invalid(
                path,
                match max {
                    Some(m) => format!("components must lie in [0, {m}] (got {v:?})"),
                    None => format!("components must be >= 0 (got {v:?})"),
                },
            ));
        }
        Ok(c.as_vec3a())
    }

    pub(super) fn read_file(
        &mut self,
        field: &[Seg],
        rel: &str,
        what: &str,
    ) -> Result<Vec<u8>, SceneError> {
        let p = Path::new(rel);
        let bytes = (self.read)(p).map_err(|e| {
            let shown = self.base.join(p);
            SceneError::Invalid {
                path: self.name.to_path_buf(),
                line: self.loc.line(field),
                field: field_name(field),
                message: format!("cannot read {what} `{}`: {e}", shown.display()),
            }
        })?;
        use sha2::Digest;
        self.hasher.update(rel.as_bytes());
        self.hasher.update((bytes.len() as u64).to_le_bytes());
        self.hasher.update(&bytes);
        Ok(bytes)
    }

    pub(super) fn build(&mut self, file: SceneFile, ov: &Overrides) -> Result<Scene, SceneError> {
        let Some(cam) = &file.camera else {
            return Err(self.invalid(p!["camera"], "the scene needs a [camera] table"));
        };
        let mut settings = self.settings(&file, ov)?;
        let (width, height) = (settings.width, settings.height);

        // --- camera, aperture and focus (world, f64)
        let (mut camera, eye, mut focus) = self.camera(cam, width, height)?;

        // --- textures and materials
        let (textures, materials, names, emission) = self.materials(&file)?;

        // --- media, then shapes and lights, relative to the eye
        let (media, medium_names) = self.media(&file)?;
        let camera_medium = match &cam.medium {
            Some(m) => self.medium_index(p!["camera", "medium"], m, &medium_names)?,
            None => rackfocus_core::medium::NO_MEDIUM,
        };
        let (mut geom, mut lights, (spectrum_of, light_spectra)) =
            self.shapes_and_lights(&file, eye, (&names, &emission), &textures, &medium_names)?;
        let displacement = self.displacements(&file, (&materials, &names), &textures.1)?;
        let textures = textures.0;

        let (environment, environment_spectrum) = match &file.environment {
            None => (None, None),
            Some(e) => {
                let (env, spectrum) = self.environment(e)?;
                (Some(env), spectrum)
            }
        };

        if geom.is_empty() && lights.is_empty() && environment.is_none() {
            return Err(SceneError::Empty {
                path: self.name.to_path_buf(),
            });
        }
        geom.build();
        let env_nee = match (file.render.environment_nee, &environment) {
            (_, None) => false,
            (EnvNee::On, _) => true,
            (EnvNee::Off, _) => false,
            (EnvNee::Auto, Some(Environment::Map(_))) => true,
            (EnvNee::Auto, Some(Environment::Constant(_))) => false,
        };
        if env_nee {
            lights.push(Light::Environment);
        }
        let lights = Lights::new(lights, &geom, environment.as_ref())
            .with_spectra(spectrum_of, light_spectra)
            .with_environment_spectrum(environment_spectrum);
        let env_light_index = lights.environment_index();

        // --- autofocus: trace the pinhole ray through the image position.
        if let Some(uv) = cam.autofocus {
            focus = self.autofocus(cam, uv, &camera, &geom, width, height)?;
        }
        camera.focus_distance = focus as f32;
        if !(camera.focus_distance > 0.0 && camera.focus_distance.is_finite()) {
            return Err(self.invalid(
                p!["camera", "focus_distance"],
                format!("resolves to {focus}, which is not a positive finite distance"),
            ));
        }
        // --- motion, and the animation: one camera per frame, all relative to this eye.
        let animation = self.animation(&file, ov)?;
        let interval = self.camera_motion(cam, &mut camera, eye, animation.is_some())?;
        let (frames, frame_cameras) = match &animation {
            Some(a) => {
                let cams = self.frame_cameras(cam, a, ov.frames, width, height, eye, &geom)?;
                camera = cams[0].clone();
                (cams.len() as u32, cams)
            }
            None => (1, Vec::new()),
        };
        let moves = geom.instances.iter().any(|i| i.moves())
            || camera.motion.is_some()
            || frame_cameras.iter().any(|c| c.motion.is_some());
        let shutter = moves.then_some(interval);
        settings.frames = frames;

        let output = file.image.output.as_ref().map(|o| self.base.join(o));
        let hash = {
            use sha2::Digest;
            std::mem::take(&mut self.hasher).finalize().into()
        };
        Ok(Scene {
            camera,
            settings,
            geometry: geom,
            materials,
            lights,
            environment,
            env_light_index,
            eye_world: eye,
            frame_cameras,
            hash,
            output,
            textures,
            displacement,
            spectra: self.spectra.take(),
            media,
            camera_medium,
            shutter,
        })
    }

    /// The image, sampler and render settings, with the command line's overrides.
    fn settings(&self, file: &SceneFile, ov: &Overrides) -> Result<Settings, SceneError> {
        let img = &file.image;
        let width = ov.width.unwrap_or(img.width);
        let height = ov.height.unwrap_or(img.height);
        for (v, f) in [(width, "width"), (height, "height")] {
            if v == 0 || v > 65536 {
                return Err(self.invalid(p!["image", f], format!("must be in 1..=65536 (got {v})")));
            }
        }
        // The film keeps 88 bytes of exact sums per pixel: 2^27 pixels is 11 GiB.
        const MAX_PIXELS: u64 = 1 << 27;
        if width as u64 * height as u64 > MAX_PIXELS {
            return Err(self.invalid(
                p!["image", "width"],
                format!("{width}x{height} is more than {MAX_PIXELS} pixels (the film would need {} GiB); render it in crops", (width as u64 * height as u64 * 88) >> 30),
            ));
        }
        let spp = ov.spp.unwrap_or(img.spp);
        if spp == 0 {
            return Err(self.invalid(p!["image", "spp"], "must be at least 1"));
        }
        let filter = self.filter(img)?;
        let exposure = self.finite(p!["image", "exposure"], img.exposure)? as f32;
        // The spectral mode's film sums XYZ (`Settings::spectral` reads it from there).
        let mut aovs = Aovs {
            xyz: ov.spectral.unwrap_or(file.render.spectral),
            ..Aovs::default()
        };
        for o in &file.render.outputs {
            match o {
                OutputKind::Depth => aovs.depth = true,
                OutputKind::Normal => aovs.normal = true,
                OutputKind::Albedo => aovs.albedo = true,
            }
        }
        if file.render.max_depth > 1024 {
            return Err(self.invalid(p!["render", "max_depth"], "must be at most 1024"));
        }
        let adaptive = self.adaptive(&file.sampler, ov, spp)?;
        let sensor = self.sensor(img)?;
        Ok(Settings {
            adaptive,
            width,
            height,
            spp,
            frames: 1,
            fps: file.animation.as_ref().map_or(24.0, |a| a.fps),
            fixed_noise: file
                .animation
                .as_ref()
                .is_some_and(|a| a.noise == NoiseMode::Fixed),
            seed: ov.seed.unwrap_or(img.seed),
            sampler: img.sampler,
            filter,
            max_depth: file.render.max_depth,
            rr_depth: file.render.rr_depth,
            aovs,
            exposure,
            tonemap: img.tonemap,
            sensor,
            crop: self.crop(img.crop_window, width, height)?,
        })
    }

    /// The film's sensor: the imaging ratio `exposure_time * iso / 100` and the clamp.
    fn sensor(&self, img: &ImageDesc) -> Result<rackfocus_core::sensor::Sensor, SceneError> {
        let positive = |field: &'static str, v: Option<f64>, default: f64| match v {
            None => Ok(default),
            Some(v) if v.is_finite() && v > 0.0 => Ok(v),
            Some(v) => Err(self.invalid(
                p!["image", field],
                format!("must be a finite number > 0 (got {v})"),
            )),
        };
        let iso = positive("iso", img.iso, 100.0)?;
        let time = positive("exposure_time", img.exposure_time, 1.0)?;
        let scale = time * iso / 100.0;
        if !(1e-9..=1e9).contains(&scale) {
            return Err(self.invalid(
                p!["image", "iso"],
                format!("exposure_time * iso / 100 must lie in [1e-9, 1e9] (got {scale})"),
            ));
        }
        let max_component = match img.max_component_value {
            None => f32::INFINITY,
            Some(v) if v == f64::INFINITY => f32::INFINITY,
            Some(v) => positive("max_component_value", Some(v), 0.0)? as f32,
        };
        let white_balance = match img.white_balance {
            None => None,
            Some(t) if rackfocus_core::spectrum::WHITE_BALANCE_KELVIN.contains(&t) => {
                Some(rackfocus_core::spectrum::white_balance(t))
            }
            Some(t) => {
                return Err(self.invalid(
                    p!["image", "white_balance"],
                    format!("must be a colour temperature from 1000 to 40000 K (got {t})"),
                ))
            }
        };
        Ok(rackfocus_core::sensor::Sensor {
            scale: scale as f32,
            max_component,
            white_balance,
        })
    }

    /// The crop window in pixels, rounded as pbrt-v4 rounds it.
    fn crop(
        &self,
        crop: Option<[f64; 4]>,
        width: u32,
        height: u32,
    ) -> Result<Option<(u32, u32, u32, u32)>, SceneError> {
        Ok(match crop {
            None => None,
            Some(c) => {
                let field = p!["image", "crop_window"];
                if c.iter().any(|v| !v.is_finite() || *v < 0.0 || *v > 1.0)
                    || !(c[0] < c[1] && c[2] < c[3])
                {
                    return Err(self.invalid(
                        field,
                        format!("needs 0 <= x0 < x1 <= 1 and 0 <= y0 < y1 <= 1 (got {c:?})"),
                    ));
                }
                // pbrt-v4's rounding: pixels from ceil(res * lo) to ceil(res * hi).
                let px = |lo: f64, hi: f64, res: u32| {
                    (
                        (res as f64 * lo).ceil() as u32,
                        (res as f64 * hi).ceil() as u32,
                    )
                };
                let (x0, x1) = px(c[0], c[1], width);
                let (y0, y1) = px(c[2], c[3], height);
                if x1 <= x0 || y1 <= y0 {
                    return Err(self.invalid(field, "covers no pixel"));
                }
                Some((x0, y0, x1 - x0, y1 - y0))
            }
        })
    }

    /// The pixel filter, its radius defaulting by kind.
    fn filter(&self, img: &ImageDesc) -> Result<Filter, SceneError> {
        let radius = match img.filter_radius {
            Some(r) => {
                let r = self.finite(p!["image", "filter_radius"], r)?;
                if !(r > 0.0 && r <= 16.0) {
                    return Err(self.invalid(
                        p!["image", "filter_radius"],
                        format!("must be in (0, 16] pixels (got {r})"),
                    ));
                }
                r as f32
            }
            None => match img.filter {
                FilterKind::Box => 0.5,
                FilterKind::Tent => 1.0,
                FilterKind::Gaussian => 1.5,
            },
        };
        let filter = match img.filter {
            FilterKind::Box => Filter::Box { radius },
            FilterKind::Tent => Filter::Tent { radius },
            FilterKind::Gaussian => {
                let s = self.finite(p!["image", "gaussian_sigma"], img.gaussian_sigma)?;
                if s <= 0.0 {
                    return Err(self.invalid(p!["image", "gaussian_sigma"], "must be > 0"));
                }
                Filter::gaussian(radius, s as f32)
            }
        };
        Ok(filter)
    }

    /// The environment: a constant radiance or a map read from an EXR.
    /// The environment, and a constant one's emission spectrum.
    fn environment(
        &mut self,
        e: &EnvironmentDesc,
    ) -> Result<(Environment, Option<rackfocus_core::spectrum::Dense>), SceneError> {
        let scale = self.finite(p!["environment", "scale"], e.scale)?;
        if scale < 0.0 {
            return Err(self.invalid(p!["environment", "scale"], "must be >= 0"));
        }
        match (&e.radiance, &e.map) {
            (Some(r), None) => {
                let (rgb, spectrum) = self.emission(p!["environment", "radiance"], r)?;
                Ok((Environment::Constant(rgb * scale as f32), spectrum))
            }
            (None, Some(m)) => {
                let bytes = self.read_file(p!["environment", "map"], m, "environment map")?;
                let rot = self.finite(p!["environment", "rotation"], e.rotation)?;
                let crate::images::Image {
                    width: w,
                    height: h,
                    pixels: px,
                    ..
                } = crate::images::decode(m, &bytes).map_err(|message| SceneError::Image {
                    path: self.base.join(m),
                    what: "environment map",
                    message,
                })?;
                let from_world = match e.matrix {
                    Some(rows) => {
                        let m = glam::DMat3::from_cols_array_2d(&rows).transpose();
                        if !m.is_finite() || (m.determinant().abs() - 1.0).abs() > 1e-6 {
                            return Err(self.invalid(
                                p!["environment", "matrix"],
                                "must be a rotation (orthonormal, determinant +-1)",
                            ));
                        }
                        glam::Mat3A::from(m.as_mat3())
                    }
                    // Turning the map by `rotation` about +y turns world directions
                    // by minus that.
                    None => glam::Mat3A::from_rotation_y(-(rot.to_radians() as f32)),
                };
                if e.layout == rackfocus_core::light::EnvLayout::Octahedral && w != h {
                    return Err(self.invalid(
                        p!["environment", "layout"],
                        format!("an octahedral map must be square (the image is {w}x{h})"),
                    ));
                }
                let map = EnvMap::new(w, h, px, scale as f32, e.layout, from_world);
                Ok((Environment::Map(map), None))
            }
            (Some(_), Some(_)) => {
                Err(self.invalid(p!["environment", "map"], "give radiance or map, not both"))
            }
            (None, None) => Err(self.invalid(
                p!["environment"],
                "needs radiance = [r, g, b] or map = \"file.exr\"",
            )),
        }
    }

    /// The animation, with a focus pull from the command line replacing any focus track.
    fn animation(
        &self,
        file: &SceneFile,
        ov: &Overrides,
    ) -> Result<Option<AnimationDesc>, SceneError> {
        Ok(match (&file.animation, ov.focus_pull) {
            (a, None) => a.clone(),
            (a, Some((from, to, ease))) => {
                // The pull replaces any focus track, over the whole animation.
                let mut a = match (a, ov.frames) {
                    (Some(a), _) => a.clone(),
                    (None, Some(n)) => AnimationDesc {
                        frames: n,
                        fps: 24.0,
                        noise: NoiseMode::PerFrame,
                        tracks: Vec::new(),
                        shutter: None,
                    },
                    (None, None) => {
                        return Err(self.invalid(
                            p!["animation"],
                            "a focus pull needs an [animation] section or --frames",
                        ))
                    }
                };
                a.tracks.retain(|t| {
                    !matches!(t.param, AnimParam::FocusDistance | AnimParam::FocusPoint)
                });
                let key = |frame: u32, value: f64| KeyDesc {
                    frame: Some(frame as f64),
                    time: None,
                    value: KeyValue::Scalar(value),
                };
                let last = a.frames.max(1);
                a.tracks.push(TrackDesc {
                    param: AnimParam::FocusDistance,
                    interpolation: ease,
                    keys: if last == 1 {
                        vec![key(1, from)]
                    } else {
                        vec![key(1, from), key(last, to)]
                    },
                });
                Some(a)
            }
        })
    }

    /// The focus distance found by tracing the pinhole ray through image position `uv`.
    pub(super) fn autofocus(
        &self,
        cam: &CameraDesc,
        [u, v]: [f64; 2],
        camera: &Camera,
        geom: &Geometry,
        width: u32,
        height: u32,
    ) -> Result<f64, SceneError> {
        let field = p!["camera", "autofocus"];
        if !(0.0..=1.0).contains(&u) || !(0.0..=1.0).contains(&v) {
            return Err(self.invalid(
                field,
                format!("image position must lie in [0, 1] x [0, 1] (got [{u}, {v}])"),
            ));
        }
        let film = Vec2::new(u as f32 * width as f32, v as f32 * height as f32);
        let ray: Ray = camera.primary_ray(film);
        match geom.intersect(&ray, f32::INFINITY) {
            Some(hit) => {
                let t = hit.t as f64;
                Ok(match cam.focus_surface {
                    FocusSurface::Plane => t * ray.d.dot(camera.forward) as f64,
                    FocusSurface::Sphere => t,
                })
            }
            None => Err(self.invalid(
                field,
                format!("the ray through [{u}, {v}] hits nothing to focus on"),
            )),
        }
    }

    pub(super) fn transform(
        &self,
        base: &[Seg],
        scale: Option<Scale>,
        rotate: Option<V3>,
        translate: Option<V3>,
    ) -> Result<DMat4, SceneError> {
        let at = |f: &'static str| -> Vec<Seg> { [base, &[Seg::from(f)]].concat() };
        let s = match scale {
            None => DVec3::ONE,
            Some(Scale::Uniform(s)) => DVec3::splat(self.finite(&at("scale"), s)?),
            Some(Scale::PerAxis(v)) => self.vec3(&at("scale"), v)?,
        };
        if s.x * s.y * s.z == 0.0 {
            return Err(self.invalid(&at("scale"), "a zero scale flattens the shape"));
        }
        let r = match rotate {
            Some(r) => self.vec3(&at("rotate"), r)?,
            None => DVec3::ZERO,
        };
        let t = match translate {
            Some(t) => self.vec3(&at("translate"), t)?,
            None => DVec3::ZERO,
        };
        Ok(DMat4::from_translation(t)
            * DMat4::from_rotation_z(r.z.to_radians())
            * DMat4::from_rotation_y(r.y.to_radians())
            * DMat4::from_rotation_x(r.x.to_radians())
            * DMat4::from_scale(s))
    }
}

/// Focal length in mm from the field of view, the way Blender's automatic sensor fit does
/// it: the sensor width spans the larger image dimension.
pub fn focal_length_mm(vfov_deg: f64, width: u32, height: u32, sensor_mm: f64) -> f64 {
    // Pure-Rust tan: the platform maths library may round differently.
    let tan_y = libm::tan(vfov_deg.to_radians() * 0.5);
    let aspect = width as f64 / height as f64;
    let tan_larger = tan_y * aspect.max(1.0);
    sensor_mm * 0.5 / tan_larger
}

impl Builder<'_> {
    /// `[sampler]` with the command line's `--noise-threshold` / `--min-spp` over it. A
    /// threshold of 0 (or none) samples every pixel `spp` times.
    fn adaptive(
        &self,
        s: &super::format::SamplerDesc,
        ov: &Overrides,
        spp: u32,
    ) -> Result<Option<rackfocus_core::adaptive::Adaptive>, SceneError> {
        // The command line's values are checked here too: they may come over the network.
        let t = ov.noise_threshold.or(s.noise_threshold).unwrap_or(0.0);
        if !(t.is_finite() && (0.0..=10.0).contains(&t)) {
            return Err(self.invalid(
                p!["sampler", "noise_threshold"],
                format!("must be between 0 (off) and 10 (got {t})"),
            ));
        }
        let min_spp = ov
            .min_spp
            .or(s.min_spp)
            .unwrap_or(rackfocus_core::adaptive::DEFAULT_MIN_SPP);
        if min_spp == 0 {
            return Err(self.invalid(p!["sampler", "min_spp"], "must be at least 1"));
        }
        let min_spp = min_spp.min(spp);
        Ok((t > 0.0).then_some(rackfocus_core::adaptive::Adaptive {
            threshold: t,
            min_spp,
        }))
    }
}
