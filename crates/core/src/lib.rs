//! # rackfocus-core
//!
//! The render core of rackfocus: a thin-lens path tracer whose every sample is a pure
//! function of `(seed, frame, pixel, sample index, dimension)` and whose film sums are
//! exact integers, so a frame split into any tiles and sample ranges, traced on any number
//! of threads or machines and merged in any order, is bit-identical to a single render.
//! This crate has no async runtime, no networking and no file formats of scenes: it
//! renders a [`Scene`], which `rackfocus-scene` reads from files; the coordinator and worker
//! crates build on both.
//!
//! ```ignore
//! let scene = rackfocus_scene::load_scene("scenes/spheres-dof.toml".as_ref(), &Default::default()).unwrap();
//! let opts = RenderOptions { threads: 0, tile: 16, frame: 1, s0: 0, s1: scene.settings.spp as u64 };
//! let (film, _stats) = render(&scene, &opts, None, None).unwrap();
//! println!("{} samples", film.total_samples());
//! ```
//!
//! # Layout
//! - `camera`: the thin lens (focal point, lens point, secondary ray), plane or sphere focus.
//! - `sampling`: the deterministic samplers (Owen-scrambled Sobol, independent) and warps.
//! - `geometry`: spheres, watertight triangles, the binned-SAH BVH.
//! - `material`: the BSDFs: diffuse (plain or textured), conductor, smooth, rough and thin
//!   dielectric, diffuse transmission, emissive, and pbrt-v4's mix.
//! - `dielectric`: pbrt-v4's `DielectricBxDF`, smooth or Trowbridge-Reitz rough: rough
//!   glass on its own and the coat of the layered materials.
//! - `hair`: pbrt-v4's `HairBxDF`, a fiber's scattering, for curves shaded as hair.
//! - `coated`: pbrt-v4's layered `coateddiffuse` and `coatedconductor` (a stochastic walk
//!   between coat and base; see docs/accuracy/layered.md).
//! - `adaptive`: deterministic adaptive sampling (stages, the per-pixel error estimate).
//! - `light`: area, point and environment lights with their sampling pdfs.
//! - `integrator`: the path tracer (NEE, MIS, Russian roulette), through media where the
//!   scene has them.
//! - `medium`: participating media (pbrt-v4's homogeneous medium, Henyey-Greenstein),
//!   shapes' medium interfaces and distance sampling.
//! - `motion`: motion blur's interpolated transforms (pbrt-v4's animated transforms).
//! - `filter`: reconstruction filters, applied by importance sampling.
//! - `film`: exact fixed-point accumulation and merging.
//! - `sensor`: the film's sensor (pbrt-v4's imaging ratio and per-sample clamp).
//! - `spectrum`: the spectral mode: sampled wavelengths, RGB lifted to spectra by a table
//!   fitted here (`spectrum::fit`), the CIE tables (`spectrum::cie`), XYZ on the film.
//! - `scene`: the scene the renderer traces, and its settings.
//! - `render`: tiles, threads, progress.
//! - `output`: EXR and PNG writing, atomically.
//! - `texture`: checkerboard and image textures for diffuse reflectance.
//! - `dof`: depth-of-field arithmetic (near/far limits, hyperfocal distance).
//! - `track`: keyframed values and their interpolations (focus pulls, camera tracks).
//! - `math`: portable transcendental functions and robust ray offsets.
//! - `limits`: what loading a scene may take (bounded reads, the scene memory budget).

pub mod adaptive;
pub mod camera;
pub mod coated;
pub mod dielectric;
pub mod dof;
pub mod film;
pub mod filter;
pub mod geometry;
pub mod hair;
pub mod integrator;
pub mod light;
pub mod limits;
pub mod material;
pub mod math;
pub mod medium;
pub mod motion;
pub mod output;
pub mod render;
pub mod sampling;
pub mod scene;
pub mod sensor;
pub mod spectrum;
pub mod texture;
pub mod track;

pub use film::{Film, FrameMeans, PixelSums};
pub use render::{render, render_bands, render_region, Region, RenderOptions, RenderStats};
pub use scene::{Scene, Settings};

/// The build identity recorded in images: the crate version and the git commit the build
/// came from (set by the build script when git is available).
pub fn build_id() -> &'static str {
    option_env!("RACKFOCUS_BUILD_ID").unwrap_or("unknown")
}
