//! The flags `render`, `submit` and `cluster` share: they mean the same on each.

use anyhow::{bail, Result};
use rackfocus_core::scene::Tonemap;
use rackfocus_core::Scene;
use rackfocus_scene::Format;
use rackfocus_scene::{LoadOptions, Overrides};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Clone, Debug)]
pub struct ImageArgs {
    /// Output EXR (default: the scene's `image.output`, else SCENE-NAME.exr here).
    #[arg(short, long, value_name = "FILE.exr")]
    pub output: Option<PathBuf>,
    /// Also write an sRGB PNG preview.
    #[arg(long, value_name = "FILE.png")]
    pub png: Option<PathBuf>,
    /// Samples per pixel (overrides the scene).
    #[arg(long)]
    pub spp: Option<u32>,
    /// Seed of the sample sequences (overrides the scene).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Adaptive sampling: a pixel stops once the relative standard error of its mean is
    /// below T (0.01: about 1% noise; 0: off); --spp is then the most a pixel takes.
    #[arg(long, value_name = "T", value_parser = parse_threshold)]
    pub noise_threshold: Option<f64>,
    /// Samples every pixel takes before adaptive sampling's first decision (default 32).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub min_spp: Option<u32>,
    /// Trace light at sampled wavelengths, as pbrt-v4 does, instead of as RGB (overrides
    /// `[render] spectral`; RGB is the default and the faster).
    #[arg(long)]
    pub spectral: bool,
    #[arg(long)]
    pub width: Option<u32>,
    #[arg(long)]
    pub height: Option<u32>,
    /// PNG preview exposure in stops (overrides `image.exposure`; the EXR is never changed).
    #[arg(long, allow_hyphen_values = true)]
    pub exposure: Option<f32>,
    /// PNG preview tone map: `clamp` or `filmic` (overrides `image.tonemap`).
    #[arg(long, value_parser = ["clamp", "filmic"])]
    pub tonemap: Option<String>,
    /// The EXR's lossless compression: none, rle, zips, zip or piz [default: zip]
    /// (docs/perf/exr-compression.txt measures them).
    #[arg(long, value_name = "NAME", value_parser = EXR_COMPRESSIONS)]
    pub exr_compression: Option<String>,
    /// Animation frame (1-based); part of every sample's address.
    #[arg(long, default_value_t = 1)]
    pub frame: u32,
    /// Retime the scene's animation to N frames (its keys keep their normalised times).
    #[arg(long, value_name = "N")]
    pub frames: Option<u32>,
    #[command(flatten)]
    pub pull: PullArgs,
    /// Scene format: `toml` or `pbrt` (default: by extension, `.pbrt` is pbrt-v4).
    #[arg(long, value_parser = ["toml", "pbrt"])]
    pub format: Option<String>,
    /// Treat every warning of a pbrt-v4 import (an unsupported directive or parameter) as an
    /// error.
    #[arg(long)]
    pub strict: bool,
}

/// The names `--exr-compression` takes.
pub const EXR_COMPRESSIONS: [&str; 5] = ["none", "rle", "zips", "zip", "piz"];

/// The compression `--exr-compression` names (clap has checked it is one).
pub fn exr_compression(name: Option<&str>) -> rackfocus_core::output::ExrCompression {
    name.and_then(rackfocus_core::output::ExrCompression::from_name)
        .unwrap_or_default()
}

/// A focus pull from the command line, replacing the scene's focus tracks.
#[derive(clap::Args, Clone, Debug)]
pub struct PullArgs {
    /// Focus distance at the first frame of a pull (with --focus-to).
    #[arg(long, requires = "focus_to", allow_hyphen_values = true)]
    pub focus_from: Option<f64>,
    /// Focus distance at the last frame of a pull (with --focus-from).
    #[arg(long, requires = "focus_from", allow_hyphen_values = true)]
    pub focus_to: Option<f64>,
    /// Interpolation of the pull.
    #[arg(
        long,
        default_value = "smooth",
        value_parser = clap::builder::PossibleValuesParser::new(
            rackfocus_core::track::Interp::ALL.map(rackfocus_core::track::Interp::name)
        )
    )]
    pub ease: String,
}

impl PullArgs {
    pub fn focus_pull(&self) -> Option<(f64, f64, rackfocus_core::track::Interp)> {
        let ease = rackfocus_core::track::Interp::parse(&self.ease)?;
        Some((self.focus_from?, self.focus_to?, ease))
    }
}

/// `--format` and `--strict` as loader options.
pub fn load_options(format: Option<&str>, strict: bool) -> LoadOptions {
    LoadOptions {
        format: format.map(|f| {
            if f == "pbrt" {
                Format::Pbrt
            } else {
                Format::Toml
            }
        }),
        strict,
    }
}

/// The PNG preview's exposure and tone map: the flags, else the scene's.
pub fn preview(exposure: Option<f32>, tonemap: Option<&str>, scene: &Scene) -> (f32, Tonemap) {
    let tonemap = match tonemap {
        Some("filmic") => Tonemap::Filmic,
        Some(_) => Tonemap::Clamp,
        None => scene.settings.tonemap,
    };
    (exposure.unwrap_or(scene.settings.exposure), tonemap)
}

impl ImageArgs {
    pub fn overrides(&self) -> Overrides {
        Overrides {
            width: self.width,
            height: self.height,
            spp: self.spp,
            seed: self.seed,
            frames: self.frames,
            focus_pull: self.pull.focus_pull(),
            noise_threshold: self.noise_threshold,
            min_spp: self.min_spp,
            spectral: self.spectral.then_some(true),
        }
    }

    pub fn load_options(&self) -> LoadOptions {
        load_options(self.format.as_deref(), self.strict)
    }

    /// The EXR to write (`-o`, else the scene's `image.output`, else SCENE-NAME.exr here)
    /// and the PNG preview, both checked before any work starts.
    pub fn outputs(&self, scene_path: &Path, scene: &Scene) -> Result<(PathBuf, Option<PathBuf>)> {
        if self.frame == 0 {
            bail!("--frame counts from 1");
        }
        // A still scene renders any frame number (it only changes the sample pattern).
        if !scene.frame_cameras.is_empty() && self.frame > scene.settings.frames {
            bail!(
                "--frame {}: the scene has {} frame{}",
                self.frame,
                scene.settings.frames,
                if scene.settings.frames == 1 { "" } else { "s" }
            );
        }
        if self.exposure.is_some_and(|e| !e.is_finite()) {
            bail!("--exposure must be a finite number of stops");
        }
        let output = self
            .output
            .clone()
            .or_else(|| scene.output.clone())
            .unwrap_or_else(|| {
                let stem = scene_path
                    .file_stem()
                    .map(|s| s.to_string_lossy().to_string())
                    .unwrap_or("render".into());
                PathBuf::from(format!("{stem}.exr"))
            });
        check_ext(&output, "exr", "-o")?;
        check_dir(&output, "-o")?;
        if let Some(p) = &self.png {
            check_ext(p, "png", "--png")?;
            check_dir(p, "--png")?;
        }
        Ok((output, self.png.clone()))
    }

    /// The PNG preview's exposure and tone map: the flags, else the scene's.
    pub fn preview(&self, scene: &Scene) -> (f32, Tonemap) {
        preview(self.exposure, self.tonemap.as_deref(), scene)
    }
}

pub fn check_ext(p: &Path, ext: &str, flag: &str) -> Result<()> {
    match p.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case(ext) => Ok(()),
        _ => bail!("{flag} {}: the file name must end in .{ext}", p.display()),
    }
}

pub fn check_dir(p: &Path, flag: &str) -> Result<()> {
    let dir = p
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        bail!(
            "{flag} {}: folder {} does not exist",
            p.display(),
            dir.display()
        );
    }
    Ok(())
}

/// `--noise-threshold`: a number from 0 (off) to 10.
pub fn parse_threshold(s: &str) -> Result<f64, String> {
    let t: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if t.is_finite() && (0.0..=10.0).contains(&t) {
        Ok(t)
    } else {
        Err(format!("{s} is not between 0 (off) and 10"))
    }
}
