//! The camera, film, sampler, integrator and filter, resolved once every directive is read.

use super::params::{err, ParamSet};
use super::Importer;
use crate::format::{CameraDesc, EnvNee, FilterKind, ImageDesc, RenderDesc, SceneFile, Tonemap};
use crate::SceneError;
use glam::{DMat4, DVec3};
use rackfocus_core::sampling::SamplerKind;
use std::path::{Path, PathBuf};

impl Importer<'_> {
    pub(super) fn finish(&mut self, main: &Path) -> Result<SceneFile, SceneError> {
        let directive = self
            .camera
            .take()
            .ok_or_else(|| err(main, 1, "no Camera directive"))?;
        let film = self.film()?;
        let (exposure_time, shutter) = exposure_time(&directive)?;
        let ends = directive.1;
        let (ps, _, cam_path, cam_line) = directive;
        let aspect = film.width as f64 / film.height as f64;
        let mut camera = self.camera((ps, ends[0], cam_path.clone(), cam_line), aspect)?;
        self.camera_motion(&mut camera, ends, shutter, (&cam_path, cam_line))?;
        let (sampler, spp, seed) = self.sampler()?;
        let (max_depth, volpath) = self.integrator()?;
        let mut shapes = std::mem::take(&mut self.shapes);
        let (media, camera_medium) = self.resolve_media(volpath, &mut shapes)?;
        camera.medium = camera_medium;
        let (filter, filter_radius, sigma) = self.filter()?;
        let image = ImageDesc {
            width: film.width,
            height: film.height,
            spp,
            seed,
            sampler,
            filter,
            filter_radius: Some(filter_radius),
            gaussian_sigma: sigma,
            exposure: 0.0,
            tonemap: Tonemap::Clamp,
            output: film.output,
            crop_window: film.crop_window,
            iso: film.iso,
            exposure_time: (exposure_time != 1.0).then_some(exposure_time),
            max_component_value: film.max_component,
            white_balance: film.white_balance,
        };
        // rackfocus's Russian roulette default differs from pbrt-v4's (which starts after
        // the first bounce); both are unbiased.
        let render = RenderDesc {
            max_depth,
            outputs: Vec::new(),
            environment_nee: EnvNee::Auto,
            rr_depth: 3,
            // pbrt-v4 is spectral; its files render in RGB unless asked (`--spectral`).
            spectral: false,
        };
        Ok(SceneFile {
            camera: Some(camera),
            image,
            render,
            environment: self.environment.take(),
            materials: std::mem::take(&mut self.materials),
            shapes,
            lights: std::mem::take(&mut self.lights),
            textures: std::mem::take(&mut self.texture_descs),
            animation: None,
            sampler: Default::default(),
            objects: std::mem::take(&mut self.instanced),
            instances: std::mem::take(&mut self.instances),
            media,
        })
    }

    /// The film's size, output name and crop window; its sensor parameters are warned of.
    fn film(&mut self) -> Result<Film, SceneError> {
        let film = self.film.take().unwrap_or_default();
        let width = film.int("xresolution", 1280)?;
        let height = film.int("yresolution", 720)?;
        for (n, v) in [("xresolution", width), ("yresolution", height)] {
            if !(1..=65536).contains(&v) {
                return Err(err(
                    &film.file,
                    film.line_of(n).unwrap_or(1),
                    format!("Film \"{n}\" must lie in 1..=65536 (got {v})"),
                ));
            }
        }
        let output = film.string("filename")?.map(|f| {
            let p = Path::new(&f);
            p.with_extension("exr").to_string_lossy().to_string()
        });
        let crop_window = match film.floats("cropwindow", &["float"], 4)? {
            Some(c) if c == [0.0, 1.0, 0.0, 1.0] => None,
            Some(c) => Some([c[0], c[1], c[2], c[3]]),
            None => None,
        };
        let (iso, max_component, white_balance) = self.sensor(&film)?;
        for (p, why) in [
            ("savefp16", "rackfocus writes 32-bit floats"),
            ("diagonal", "it matters only to pbrt-v4's realistic camera"),
        ] {
            if let Some(line) = film.line_of(p) {
                self.warn(
                    &film.file,
                    line,
                    format!("Film parameter \"{p}\" is ignored: {why}"),
                )?;
                film.params
                    .iter()
                    .filter(|q| q.name == p)
                    .for_each(|q| q.used.set(true));
            }
        }
        self.report_unused(&film.file.clone(), "Film", &film)?;

        Ok(Film {
            width: width as u32,
            height: height as u32,
            output,
            crop_window,
            iso,
            max_component,
            white_balance,
        })
    }

    /// The film's sensor parameters as pbrt-v4 reads them (`PixelSensor::Create`,
    /// `RGBFilm::Create`): `iso`, `maxcomponentvalue` and `whitebalance` are kept; a camera's
    /// `sensor` is the CIE 1931 observer here, which gives it the same brightness (pbrt-v4
    /// fits the camera's response to XYZ), white-balanced as pbrt-v4 balances it (6500 K
    /// unless `whitebalance` says otherwise).
    fn sensor(&mut self, film: &ParamSet) -> Result<SensorParams, SceneError> {
        let positive = |name: &str| -> Result<Option<f64>, SceneError> {
            match film.float_opt(name)? {
                Some((v, _)) if v.is_finite() && v > 0.0 => Ok(Some(v)),
                Some((v, line)) => Err(err(
                    &film.file,
                    line,
                    format!("Film parameter \"{name}\" must be a finite number > 0 (got {v})"),
                )),
                None => Ok(None),
            }
        };
        let iso = positive("iso")?;
        let max_component = match film.float_opt("maxcomponentvalue")? {
            Some((v, _)) if v == f64::INFINITY => None,
            _ => positive("maxcomponentvalue")?,
        };
        let sensor = film.string("sensor")?;
        let balance = film.float_opt("whitebalance")?;
        let named = sensor.as_deref().filter(|s| *s != "cie1931");
        if let Some(name) = named {
            self.warn(
                &film.file,
                film.line_of("sensor").unwrap_or(1),
                format!(
                    "Film \"sensor\" \"{name}\": a camera's spectral response is approximated \
                     by the CIE 1931 observer (the same brightness; colours may differ slightly)"
                ),
            )?;
        }
        // pbrt-v4: 0 means none for the CIE 1931 sensor and 6500 K for a camera's.
        let kelvin = match balance {
            Some((t, _)) if t != 0.0 => Some(t),
            _ => named.map(|_| 6500.0),
        };
        if let (Some(t), Some((_, line))) = (kelvin, balance) {
            if !rackfocus_core::spectrum::WHITE_BALANCE_KELVIN.contains(&t) {
                return Err(err(
                    &film.file,
                    line,
                    format!(
                        "Film parameter \"whitebalance\" must be a colour temperature from \
                         1000 to 40000 K, or 0 for none (got {t})"
                    ),
                ));
            }
        }
        Ok((iso, max_component, kelvin))
    }

    /// The camera, placed by the transform in force at its directive.
    fn camera(
        &mut self,
        (cam_ps, camera_from_world, cam_path, cam_line): (ParamSet, DMat4, PathBuf, usize),
        aspect: f64,
    ) -> Result<CameraDesc, SceneError> {
        // Camera: pbrt's camera space looks along +z with +y up and +x to the right of the
        // image; `fov` spans the shorter image axis.
        let cf = |name: &str, default: f64| cam_ps.float(name, default);
        let fov = cf("fov", 90.0)?;
        if !(fov > 0.0 && fov < 180.0) {
            return Err(err(
                &cam_path,
                cam_ps.line_of("fov").unwrap_or(cam_line),
                format!("Camera \"fov\" must lie in (0, 180) degrees (got {fov})"),
            ));
        }
        let lens = cf("lensradius", 0.0)?;
        if lens < 0.0 {
            return Err(err(
                &cam_path,
                cam_ps.line_of("lensradius").unwrap_or(cam_line),
                format!("Camera \"lensradius\" must be >= 0 (got {lens})"),
            ));
        }
        let focus = cf("focaldistance", 1e6)?;
        if focus <= 0.0 {
            return Err(err(
                &cam_path,
                cam_ps.line_of("focaldistance").unwrap_or(cam_line),
                format!("Camera \"focaldistance\" must be > 0 (got {focus})"),
            ));
        }
        let screen_window = match cam_ps.floats("screenwindow", &["float"], 4)? {
            Some(w) if w.len() == 4 => Some([w[0], w[1], w[2], w[3]]),
            Some(_) => {
                return Err(err(
                    &cam_path,
                    cam_ps.line_of("screenwindow").unwrap_or(cam_line),
                    "Camera \"screenwindow\" needs 4 values",
                ))
            }
            None => None,
        };
        if let Some((_, l)) = cam_ps.float_opt("frameaspectratio")? {
            self.warn(
                &cam_path,
                l,
                "Camera parameter \"frameaspectratio\" is not supported; the film's aspect is used",
            )?;
        }
        self.report_unused(&cam_path, "Camera", &cam_ps)?;
        let vfov = if aspect >= 1.0 {
            fov
        } else {
            use rackfocus_core::math::f64::{atan, tan};
            2.0 * atan(tan(fov.to_radians() * 0.5) / aspect).to_degrees()
        };
        let wfc = camera_from_world.inverse();
        let eye = wfc.transform_point3(DVec3::ZERO);
        let fwd = wfc.transform_vector3(DVec3::Z).normalize();
        let up = wfc.transform_vector3(DVec3::Y).normalize();
        let right = wfc.transform_vector3(DVec3::X);
        let flip_x = up.cross(fwd).dot(right) < 0.0;
        let camera = CameraDesc {
            look_from: eye.to_array(),
            look_at: (eye + fwd).to_array(),
            up: up.to_array(),
            vfov,
            lens_radius: Some(lens),
            f_number: None,
            sensor_width: 36.0,
            focus_distance: Some(focus),
            focus_point: None,
            autofocus: None,
            focus_surface: rackfocus_core::camera::FocusSurface::Plane,
            lens_sampling: rackfocus_core::camera::LensSampling::Concentric,
            blades: 0,
            blade_rotation: 0.0,
            aperture_ratio: 1.0,
            flip_x,
            screen_window,
            medium: None,
            motion_end: None,
            shutter: None,
        };

        Ok(camera)
    }

    /// The sampler's kind, samples per pixel and seed.
    fn sampler(&mut self) -> Result<(SamplerKind, u32, u64), SceneError> {
        let mut seed = 0u64;
        let (sampler, spp) = match self.sampler.take() {
            Some((ty, ps, line)) => {
                let kind = match ty.as_str() {
                    "independent" | "stratified" => SamplerKind::Independent,
                    "sobol" | "zsobol" | "paddedsobol" | "halton" | "pmj02bn" => SamplerKind::Sobol,
                    other => {
                        self.warn(
                            &ps.file.clone(),
                            line,
                            format!("Sampler \"{other}\" is unknown; Owen-scrambled Sobol is used"),
                        )?;
                        SamplerKind::Sobol
                    }
                };
                // pbrt-v4's stratified sampler takes xsamples x ysamples per pixel.
                let spp = if ty == "stratified" {
                    ps.int("xsamples", 4)? * ps.int("ysamples", 4)?
                } else {
                    ps.int("pixelsamples", 16)?
                };
                if spp < 1 {
                    return Err(err(
                        &ps.file,
                        ps.line_of("pixelsamples")
                            .or(ps.line_of("xsamples"))
                            .unwrap_or(line),
                        format!("Sampler: samples per pixel must be >= 1 (got {spp})"),
                    ));
                }
                let s = ps.int("seed", 0)?;
                if s < 0 {
                    return Err(err(
                        &ps.file,
                        ps.line_of("seed").unwrap_or(line),
                        "Sampler \"seed\" must be >= 0",
                    ));
                }
                seed = s as u64;
                let _ = ps.string("randomization");
                let _ = ps.bool("jitter", true);
                self.report_unused(&ps.file.clone(), &format!("Sampler \"{ty}\""), &ps)?;
                (kind, spp as u32)
            }
            None => (SamplerKind::Sobol, 16),
        };
        Ok((sampler, spp, seed))
    }

    /// The path depth, and whether paths go through media (every integrator but `path`
    /// and the default `volpath` reads them; the others are approximated by a path
    /// tracer, through media where they have them).
    fn integrator(&mut self) -> Result<(u32, bool), SceneError> {
        let volpath = self
            .integrator
            .as_ref()
            .is_none_or(|(ty, _, _)| ty != "path");
        let max_depth = match self.integrator.take() {
            Some((ty, ps, line)) => {
                if ty != "path" && ty != "volpath" {
                    self.warn(
                        &ps.file.clone(),
                        line,
                        format!("Integrator \"{ty}\" is approximated by \"path\""),
                    )?;
                }
                let d = ps.int("maxdepth", 5)?;
                if d < 0 {
                    return Err(err(
                        &ps.file,
                        ps.line_of("maxdepth").unwrap_or(line),
                        "Integrator parameter \"maxdepth\" must be >= 0",
                    ));
                }
                if ps.bool("regularize", false)? {
                    self.warn(
                        &ps.file.clone(),
                        ps.line_of("regularize").unwrap_or(line),
                        "Integrator parameter \"regularize\" is not supported: paths are not regularized",
                    )?;
                }
                if let Some(ls) = ps.string("lightsampler")? {
                    if ls != "power" && ls != "bvh" {
                        self.warn(
                            &ps.file.clone(),
                            ps.line_of("lightsampler").unwrap_or(line),
                            format!(
                                "Integrator \"lightsampler\" \"{ls}\": lights are chosen by power"
                            ),
                        )?;
                    }
                }
                self.report_unused(&ps.file.clone(), &format!("Integrator \"{ty}\""), &ps)?;
                d.min(1024) as u32
            }
            None => 5,
        };
        Ok((max_depth, volpath))
    }

    /// The pixel filter, its radius and (for a Gaussian) its sigma.
    fn filter(&mut self) -> Result<(FilterKind, f64, f64), SceneError> {
        // pbrt-v4's default filter is a Gaussian of radius 1.5 and sigma 0.5.
        let (filter, filter_radius, sigma) = match self.filter.take() {
            Some((ty, ps, line)) => {
                let (kind, def) = match ty.as_str() {
                    "box" => (FilterKind::Box, 0.5),
                    "triangle" => (FilterKind::Tent, 2.0),
                    "gaussian" => (FilterKind::Gaussian, 1.5),
                    other => {
                        self.warn(
                            &ps.file.clone(),
                            line,
                            format!("PixelFilter \"{other}\" is approximated by a Gaussian"),
                        )?;
                        (FilterKind::Gaussian, 1.5)
                    }
                };
                let xr = ps.float("xradius", def)?;
                let yr = ps.float("yradius", def)?;
                if xr != yr {
                    self.warn(
                        &ps.file.clone(),
                        ps.line_of("xradius").unwrap_or(1),
                        "PixelFilter: different x and y radii; the larger is used",
                    )?;
                }
                let s = ps.float("sigma", 0.5)?;
                // Parameters of the filters approximated by a Gaussian (Mitchell's B and C,
                // Lanczos' tau) are read so they are not reported twice.
                let _ = ps.float("B", 1.0 / 3.0);
                let _ = ps.float("C", 1.0 / 3.0);
                let _ = ps.float("tau", 3.0);
                if xr <= 0.0 || yr <= 0.0 || s <= 0.0 {
                    return Err(err(
                        &ps.file,
                        line,
                        "PixelFilter radii and sigma must be > 0",
                    ));
                }
                self.report_unused(&ps.file.clone(), &format!("PixelFilter \"{ty}\""), &ps)?;
                (kind, xr.max(yr), s)
            }
            None => (FilterKind::Gaussian, 1.5, 0.5),
        };
        Ok((filter, filter_radius, sigma))
    }
}

/// What the Film directive sets.
struct Film {
    width: u32,
    height: u32,
    output: Option<String>,
    crop_window: Option<[f64; 4]>,
    iso: Option<f64>,
    max_component: Option<f64>,
    white_balance: Option<f64>,
}

/// The film's `iso`, `maxcomponentvalue` and white balance in kelvin.
type SensorParams = (Option<f64>, Option<f64>, Option<f64>);

/// The camera's exposure time, `shutterclose - shutteropen`, which pbrt-v4's imaging ratio
/// multiplies, and the two times (over which what moves is seen).
fn exposure_time(
    (ps, _, path, line): &(ParamSet, [DMat4; 2], PathBuf, usize),
) -> Result<(f64, [f64; 2]), SceneError> {
    let open = ps.float("shutteropen", 0.0)?;
    let close = ps.float("shutterclose", 1.0)?;
    let t = close - open;
    if !(t.is_finite() && t > 0.0) {
        return Err(err(
            path,
            ps.line_of("shutterclose")
                .or(ps.line_of("shutteropen"))
                .unwrap_or(*line),
            format!(
                "Camera \"shutterclose\" ({close}) must be later than \"shutteropen\" \
                 ({open}): the shutter would never open"
            ),
        ));
    }
    Ok((t, [open, close]))
}
