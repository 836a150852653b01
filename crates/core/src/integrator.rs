//! The unidirectional path tracer: next-event estimation with multiple importance sampling
//! (power heuristic), Russian roulette, and pbrt-v4's depth convention (`max_depth` N: at
//! most N scattering events after the camera ray).
//!
//! Each sample's dimensions are laid out at fixed offsets (film 0-1, lens 2-3, then
//! [`DIMS_PER_BOUNCE`] per bounce) so the value a bounce draws never depends on how many
//! values an earlier bounce happened to use. The spectral mode draws its wavelengths from
//! the first bounce's spare dimension, which the RGB path never reads.
//!
//! In a scene with participating media the same path tracer runs with [`InMedia`]
//! (compiled apart, so scenes without media run exactly the code they ran before): each
//! ray segment through a medium samples a collision ([`crate::medium`]) from dimensions
//! of their own, [`DIM_MEDIUM`] on, two per segment; a collision is a scattering event
//! like a surface's, with the bounce's dimensions for its light and phase samples; shadow
//! rays pass through medium boundaries (pbrt-v4's `interface`) and are attenuated by the
//! media they cross. This is pbrt-v4's `volpath` (see `medium` for where it differs).
//!
//! Where something moves (`Scene::shutter`), each sample draws its time over the shutter
//! interval from [`DIM_TIME`]; the camera ray, and every ray of its path, is traced at it.

use crate::film::SampleValue;
use crate::geometry::{Hit, Ray, SurfacePoint, INTERFACE_MATERIAL, NO_LIGHT};
use crate::light::Light;
use crate::math::{offset_ray_origin, Basis};
use crate::medium::{Medium, Travel, NO_MEDIUM, NO_TRANSITION};
use crate::sampling::{power_heuristic, PixelSampler};
use crate::scene::Scene;
use crate::spectrum::Wavelengths;
use glam::{Vec2, Vec3A};

const DIM_FILM: u32 = 0;
const DIM_LENS: u32 = 2;
const DIM_BOUNCE0: u32 = 4;
// Within a bounce: +0, +1 BSDF direction; +2 lobe choice; +3 light choice; +4, +5 light
// point; +6 Russian roulette; +7 spare (the first bounce's: the spectral mode's wavelengths).
pub const DIMS_PER_BOUNCE: u32 = 8;
const DIM_WAVELENGTHS: u32 = DIM_BOUNCE0 + 7;
/// The first dimension of the media's distance samples: far beyond any bounce's, so they
/// never share one (a path would need 2^28 bounces to reach it).
pub const DIM_MEDIUM: u32 = 1 << 31;
/// The dimension of a sample's motion time, drawn only where something moves: after every
/// bounce's and before the media's.
pub const DIM_TIME: u32 = 1 << 30;
/// The most medium boundaries a path may cross between two scatterings, or a shadow ray
/// along its way, before it is given up (a ray caught between coincident boundaries would
/// otherwise never end).
const MAX_CROSSINGS: u32 = 256;

/// Counters of one sample.
#[derive(Clone, Copy, Debug, Default)]
pub struct SampleStats {
    pub rays: u64,
}

/// Traces sample `index` of frame pixel `(x, y)` of frame `frame`.
#[inline]
pub fn trace_sample(
    scene: &Scene,
    frame: u32,
    x: u32,
    y: u32,
    index: u64,
) -> (SampleValue, SampleStats) {
    let set = &scene.settings;
    let pixel_seed = PixelSampler::pixel_seed(set.seed, set.sample_frame(frame), x, y);
    trace_pixel_sample(scene, scene.camera_for(frame), pixel_seed, x, y, index)
}

/// `trace_sample` with the frame's camera looked up and the pixel's seed already hashed
/// (see [`PixelSampler::pixel_seed`]).
#[inline]
pub fn trace_pixel_sample(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    x: u32,
    y: u32,
    index: u64,
) -> (SampleValue, SampleStats) {
    if scene.shutter.is_some() {
        pixel_sample::<true>(scene, camera, pixel_seed, (x, y), index)
    } else {
        pixel_sample::<false>(scene, camera, pixel_seed, (x, y), index)
    }
}

/// `trace_pixel_sample` with `MOVING` (as in `trace_pixel_samples_in`) decided.
#[inline]
fn pixel_sample<const MOVING: bool>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    xy: (u32, u32),
    index: u64,
) -> (SampleValue, SampleStats) {
    if !scene.media.is_empty() {
        let spectral = scene.settings.spectral();
        let [one] = if spectral {
            trace_media_samples_in::<true, 1, MOVING>(scene, camera, pixel_seed, xy, index)
        } else {
            trace_media_samples_in::<false, 1, MOVING>(scene, camera, pixel_seed, xy, index)
        };
        return one;
    }
    if scene.settings.spectral() {
        return spectral_sample::<MOVING>(scene, camera, pixel_seed, xy, index);
    }
    trace_pixel_sample_in::<false, MOVING, false>(scene, camera, pixel_seed, xy, index)
}

/// `trace_pixel_sample` in the spectral mode, out of line (see `spectral_samples`).
#[inline(never)]
fn spectral_sample<const MOVING: bool>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    xy: (u32, u32),
    index: u64,
) -> (SampleValue, SampleStats) {
    trace_pixel_sample_in::<true, MOVING, false>(scene, camera, pixel_seed, xy, index)
}

/// `trace_pixel_sample` in the mode `SPECTRAL` says the scene is in, chosen when compiled:
/// for a loop over many samples that decides once (the render loop), in a scene without
/// media (`trace_media_samples_in` traces those); `LAYERED` as in `trace_pixel_samples_in`.
#[inline]
pub fn trace_pixel_sample_in<const SPECTRAL: bool, const MOVING: bool, const LAYERED: bool>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    (x, y): (u32, u32),
    index: u64,
) -> (SampleValue, SampleStats) {
    debug_assert!(SPECTRAL == scene.settings.spectral() && scene.media.is_empty());
    debug_assert_eq!(MOVING, scene.shutter.is_some());
    let (ray, mut sampler) = camera_sample::<MOVING>(scene, camera, pixel_seed, x, y, index);
    match (SPECTRAL, LAYERED) {
        (true, false) => li_as::<Wavelengths, NoMedia>(scene, ray, &mut sampler),
        (true, true) => li_as::<Wavelengths, NoMedia<true>>(scene, ray, &mut sampler),
        (false, false) => li_as::<Rgb, NoMedia>(scene, ray, &mut sampler),
        (false, true) => li_as::<Rgb, NoMedia<true>>(scene, ray, &mut sampler),
    }
}

/// `trace_pixel_sample` of samples `index` to `index + N - 1`, their paths traced in turn
/// (see `li_many`): the same values as `N` calls.
#[inline]
pub fn trace_pixel_samples<const N: usize>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    x: u32,
    y: u32,
    index: u64,
) -> [(SampleValue, SampleStats); N] {
    if scene.shutter.is_some() {
        pixel_samples::<N, true>(scene, camera, pixel_seed, (x, y), index)
    } else {
        pixel_samples::<N, false>(scene, camera, pixel_seed, (x, y), index)
    }
}

/// `trace_pixel_samples` with `MOVING` (as in `trace_pixel_samples_in`) decided.
#[inline]
fn pixel_samples<const N: usize, const MOVING: bool>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    xy: (u32, u32),
    index: u64,
) -> [(SampleValue, SampleStats); N] {
    if !scene.media.is_empty() {
        return if scene.settings.spectral() {
            trace_media_samples_in::<true, N, MOVING>(scene, camera, pixel_seed, xy, index)
        } else {
            trace_media_samples_in::<false, N, MOVING>(scene, camera, pixel_seed, xy, index)
        };
    }
    if scene.settings.spectral() {
        return spectral_samples::<N, MOVING>(scene, camera, pixel_seed, xy, index);
    }
    trace_pixel_samples_in::<false, N, MOVING, false>(scene, camera, pixel_seed, xy, index)
}

/// `trace_pixel_samples` in the spectral mode, kept out of line: inlined beside the RGB
/// path it makes the render loop too big for the compiler to keep the RGB path's calls
/// inlined (spheres-dof: 22 instructions a sample more, 1.4%, by callgrind).
#[inline(never)]
fn spectral_samples<const N: usize, const MOVING: bool>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    xy: (u32, u32),
    index: u64,
) -> [(SampleValue, SampleStats); N] {
    trace_pixel_samples_in::<true, N, MOVING, false>(scene, camera, pixel_seed, xy, index)
}

/// `trace_pixel_samples` in the mode `SPECTRAL` says, chosen when compiled, in a scene
/// without media (see `trace_pixel_sample_in`); `MOVING` whether anything moves
/// (`Scene::shutter`), chosen when compiled too, as the render loop decides it once a region;
/// `LAYERED` whether layered materials trace their shadow rays first (`Volume::DEFER_LAYERED`:
/// the same values either way, and `Scene::has_layered` says where it pays).
#[inline]
pub fn trace_pixel_samples_in<
    const SPECTRAL: bool,
    const N: usize,
    const MOVING: bool,
    const LAYERED: bool,
>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    xy: (u32, u32),
    index: u64,
) -> [(SampleValue, SampleStats); N] {
    debug_assert!(SPECTRAL == scene.settings.spectral() && scene.media.is_empty());
    debug_assert_eq!(MOVING, scene.shutter.is_some());
    if SPECTRAL {
        samples_as::<Wavelengths, N, MOVING, LAYERED>(scene, camera, pixel_seed, xy, index)
    } else {
        samples_as::<Rgb, N, MOVING, LAYERED>(scene, camera, pixel_seed, xy, index)
    }
}

/// Samples `index` to `index + N - 1` with light carried as `C`; `MOVING` as in
/// `camera_sample`, `LAYERED` as in `trace_pixel_samples_in`.
#[inline(always)]
fn samples_as<C: Carrier, const N: usize, const MOVING: bool, const LAYERED: bool>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    (x, y): (u32, u32),
    index: u64,
) -> [(SampleValue, SampleStats); N] {
    let starts: [(Ray, PixelSampler); N] =
        array_of(|k| camera_sample::<MOVING>(scene, camera, pixel_seed, x, y, index + k as u64));
    let rays = std::array::from_fn(|k| starts[k].0);
    let samplers = &mut starts.map(|(_, sampler)| sampler);
    if LAYERED {
        li_many::<C, NoMedia<true>, N>(scene, rays, samplers)
    } else {
        li_many::<C, NoMedia, N>(scene, rays, samplers)
    }
}

/// `std::array::from_fn`, its calls to `f` inlined wherever this is: the standard one calls
/// `f` through a wrapper the compiler may leave out of line, and did for the camera samples
/// once the render loop had a copy for layered materials (spheres-dof: 1735 instructions a
/// sample against 1534, by callgrind).
#[inline(always)]
fn array_of<T, const N: usize>(mut f: impl FnMut(usize) -> T) -> [T; N] {
    let mut out = [const { std::mem::MaybeUninit::<T>::uninit() }; N];
    for (k, slot) in out.iter_mut().enumerate() {
        slot.write(f(k));
    }
    // SAFETY: every element is written above, and an array of `MaybeUninit<T>` has the
    // layout of an array of `T`; `out` is not dropped (`MaybeUninit` drops nothing).
    unsafe { std::mem::transmute_copy(&out) }
}

/// `trace_pixel_samples` in a scene with media, in the mode `SPECTRAL` says: each path
/// through them in turn. The render loop decides once a region whether it calls this, as
/// it decides the spectral mode and `MOVING` (as in `trace_pixel_samples_in`).
#[inline]
pub fn trace_media_samples_in<const SPECTRAL: bool, const N: usize, const MOVING: bool>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    xy: (u32, u32),
    index: u64,
) -> [(SampleValue, SampleStats); N] {
    debug_assert_eq!(SPECTRAL, scene.settings.spectral());
    debug_assert_eq!(MOVING, scene.shutter.is_some());
    if SPECTRAL {
        media_samples::<Wavelengths, N, MOVING>(scene, camera, pixel_seed, xy, index)
    } else {
        media_samples::<Rgb, N, MOVING>(scene, camera, pixel_seed, xy, index)
    }
}

/// `trace_media_samples_in` with light carried as `C`.
#[inline(always)]
fn media_samples<C: Carrier, const N: usize, const MOVING: bool>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    (x, y): (u32, u32),
    index: u64,
) -> [(SampleValue, SampleStats); N] {
    std::array::from_fn(|k| {
        let (ray, mut sampler) =
            camera_sample::<MOVING>(scene, camera, pixel_seed, x, y, index + k as u64);
        li_as::<C, InMedia>(scene, ray, &mut sampler)
    })
}

/// Sample `index`'s camera ray through frame pixel `(x, y)`, and its sampler. `MOVING`
/// where something moves (`Scene::shutter`): the ray then has a time drawn over the shutter,
/// from the camera where it is then. A const, so a still scene's loop has no trace of it.
#[inline(always)]
fn camera_sample<const MOVING: bool>(
    scene: &Scene,
    camera: &crate::camera::Camera,
    pixel_seed: u64,
    x: u32,
    y: u32,
    index: u64,
) -> (Ray, PixelSampler) {
    let set = &scene.settings;
    let mut sampler = PixelSampler::with_pixel_seed(set.sampler, pixel_seed, index);
    sampler.set_dimension(DIM_FILM);
    let offset = set.filter.sample(sampler.get_2d());
    let film = Vec2::new(x as f32 + 0.5, y as f32 + 0.5) + offset;
    // Where something moves, the sample's time over the shutter, and the camera then.
    let (mut time, mut moved) = (0.0, None);
    if MOVING {
        let [open, close] = scene.shutter.unwrap_or([0.0, 0.0]);
        sampler.set_dimension(DIM_TIME);
        time = open + (close - open) * sampler.get_1d();
        moved = camera.motion.as_ref().map(|_| camera.at(time));
    }
    let camera = moved.as_ref().unwrap_or(camera);
    let mut ray = if camera.is_pinhole() {
        camera.primary_ray(film)
    } else {
        sampler.set_dimension(DIM_LENS);
        camera.generate_ray(film, sampler.get_2d())
    };
    ray.time = time;
    (ray, sampler)
}

/// Radiance along a camera ray through the film's sensor (and the auxiliary values of its
/// first hit), with light carried as `C`: the RGB path is compiled apart from the spectral
/// one, so it pays nothing for it.
#[inline(always)]
fn li_as<C: Carrier, V: Volume>(
    scene: &Scene,
    ray: Ray,
    sampler: &mut PixelSampler,
) -> (SampleValue, SampleStats) {
    let mut path = Path::<C, V>::new(ray, C::start(sampler), scene.camera_medium);
    while path.bounce(scene, sampler) {}
    path.finish(&scene.settings.sensor)
}

/// `li_as` of `N` camera rays, each with its own sampler, traced a bounce of each in turn:
/// the paths' dependency chains are independent, so the processor overlaps one path's
/// bounce with the next one's (one path alone leaves it waiting on each result in turn).
/// Each path's arithmetic is exactly `li_as`'s.
#[inline(always)]
fn li_many<C: Carrier, V: Volume, const N: usize>(
    scene: &Scene,
    rays: [Ray; N],
    samplers: &mut [PixelSampler; N],
) -> [(SampleValue, SampleStats); N] {
    let mut paths: [Path<C, V>; N] =
        std::array::from_fn(|k| Path::new(rays[k], C::start(&mut samplers[k]), NO_MEDIUM));
    let mut on = [true; N];
    let mut left = N;
    while left > 0 {
        for k in 0..N {
            if on[k] && !paths[k].bounce(scene, &mut samplers[k]) {
                on[k] = false;
                left -= 1;
            }
        }
    }
    // Indexed, not `paths.map`: once media were added, the compiler left `map`'s closure
    // out of line and copied the results through `memcpy` (spheres-dof: 1593 instructions
    // a sample against 1524 indexed, by callgrind).
    let sensor = &scene.settings.sensor;
    let mut out = [(SampleValue::default(), SampleStats::default()); N];
    for k in 0..N {
        out[k] = paths[k].finish(sensor);
    }
    out
}

/// How a path carries light: as RGB ([`Rgb`], nothing to carry) or at three sampled
/// wavelengths ([`Wavelengths`], the spectral mode): what goes in (lights, materials) and
/// what comes out (the sensor's value).
trait Carrier: Copy {
    /// The carrier of a new path, drawn from `sampler` if it needs to be.
    fn start(sampler: &mut PixelSampler) -> Self;
    /// Light `i`'s RGB radiance `rgb` as the path carries it (`i` is
    /// `light::ENVIRONMENT` for the environment).
    fn light(&self, rgb: Vec3A, lights: &crate::light::Lights, i: usize) -> Vec3A;
    /// The material as the path sees it: `m` itself, or its version written to `slot`
    /// (which may narrow what the path carries: see `Wavelengths::terminate_secondary`).
    fn material<'a>(
        &mut self,
        m: &'a crate::material::Material,
        slot: &'a mut crate::material::Material,
        scene: &Scene,
    ) -> &'a crate::material::Material;
    /// The radiance gathered as the film receives it.
    fn expose(&self, l: Vec3A, sensor: &crate::sensor::Sensor) -> Vec3A;
    /// The medium as the path sees it (its coefficients at the path's wavelengths).
    fn medium(&self, m: &Medium) -> Medium;
}

/// Light as RGB: what the scene says, unchanged.
#[derive(Clone, Copy)]
struct Rgb;

impl Carrier for Rgb {
    #[inline(always)]
    fn start(_: &mut PixelSampler) -> Self {
        Rgb
    }
    #[inline(always)]
    fn light(&self, rgb: Vec3A, _: &crate::light::Lights, _: usize) -> Vec3A {
        rgb
    }
    #[inline(always)]
    fn material<'a>(
        &mut self,
        m: &'a crate::material::Material,
        _: &'a mut crate::material::Material,
        _: &Scene,
    ) -> &'a crate::material::Material {
        m
    }
    #[inline(always)]
    fn expose(&self, l: Vec3A, sensor: &crate::sensor::Sensor) -> Vec3A {
        if sensor.is_identity() {
            l
        } else {
            sensor.expose(l)
        }
    }
    #[inline(always)]
    fn medium(&self, m: &Medium) -> Medium {
        *m
    }
}

impl Carrier for Wavelengths {
    #[inline(always)]
    fn start(sampler: &mut PixelSampler) -> Self {
        sampler.set_dimension(DIM_WAVELENGTHS);
        Wavelengths::sample(sampler.get_1d())
    }
    /// Its emission spectrum if it has one (scaled per unit luminance of its RGB), else
    /// its RGB lifted.
    #[inline(always)]
    fn light(&self, rgb: Vec3A, lights: &crate::light::Lights, i: usize) -> Vec3A {
        match lights.spectrum(i) {
            Some(s) => s.at(self) * crate::math::luminance(rgb),
            None => self.illuminant(rgb),
        }
    }
    #[inline(always)]
    fn material<'a>(
        &mut self,
        m: &'a crate::material::Material,
        slot: &'a mut crate::material::Material,
        scene: &Scene,
    ) -> &'a crate::material::Material {
        *slot = m.at_wavelengths(self, &scene.spectra);
        if slot.disperses() {
            self.terminate_secondary();
        }
        slot
    }
    /// XYZ: the film sums XYZ in the spectral mode (see `Aovs::xyz`).
    #[inline(always)]
    fn expose(&self, l: Vec3A, sensor: &crate::sensor::Sensor) -> Vec3A {
        let xyz = self.to_xyz(l);
        if sensor.is_identity() {
            xyz
        } else {
            sensor.expose_xyz(xyz)
        }
    }
    /// Its coefficients lifted as pbrt-v4 lifts an RGB `sigma_a` and `sigma_s`
    /// (unbounded) and `Le` (an illuminant).
    #[inline(always)]
    fn medium(&self, m: &Medium) -> Medium {
        Medium {
            sigma_a: self.unbounded(m.sigma_a),
            sigma_s: self.unbounded(m.sigma_s),
            le: self.illuminant(m.le),
            g: m.g,
        }
    }
}

/// What a path knows of media: nothing, in a scene without them ([`NoMedia`], which takes
/// no room, so such a path is what it was before media), or where its ray is
/// ([`InMedia`]). Code under `if V::ON` is compiled for paths through media only.
trait Volume: Copy {
    const ON: bool;
    /// Whether a layered material's next-event estimate traces its shadow ray before it
    /// evaluates the material (`direct_layered`): compiled only into the loops of scenes
    /// that have such materials, so that every other scene's loop is what it was.
    const DEFER_LAYERED: bool = false;
    fn new(medium: u32) -> Self;
    fn get(&self) -> InMedia;
    fn set(&mut self, v: InMedia);
}

/// A path in a scene without media; with `LAYERED`, in one that has layered materials
/// (`Volume::DEFER_LAYERED`).
#[derive(Clone, Copy)]
struct NoMedia<const LAYERED: bool = false>;

impl<const LAYERED: bool> Volume for NoMedia<LAYERED> {
    const ON: bool = false;
    const DEFER_LAYERED: bool = LAYERED;
    #[inline(always)]
    fn new(_: u32) -> Self {
        Self
    }
    #[inline(always)]
    fn get(&self) -> InMedia {
        InMedia::new(NO_MEDIUM)
    }
    #[inline(always)]
    fn set(&mut self, _: InMedia) {}
}

/// A path through media: the medium its ray is in, the ray segments sampled through media
/// so far (each has its own dimensions), and how far and through how many medium
/// boundaries the ray has come since the last scattering (the distance for the light's
/// density at what it hits, the count to give up a ray caught between boundaries).
#[derive(Clone, Copy)]
struct InMedia {
    medium: u32,
    segments: u32,
    skipped: f32,
    crossings: u32,
}

impl Volume for InMedia {
    const ON: bool = true;
    #[inline(always)]
    fn new(medium: u32) -> Self {
        InMedia {
            medium,
            segments: 0,
            skipped: 0.0,
            crossings: 0,
        }
    }
    #[inline(always)]
    fn get(&self) -> InMedia {
        *self
    }
    #[inline(always)]
    fn set(&mut self, v: InMedia) {
        *self = v;
    }
}

/// A path between bounces: its next ray, radiance gathered, throughput and what MIS and
/// Russian roulette remember of the last scattering, and of media what `V` keeps.
struct Path<C, V> {
    ray: Ray,
    out: SampleValue,
    stats: SampleStats,
    l: Vec3A,
    beta: Vec3A,
    eta_scale: f32,
    depth: u32,
    specular_bounce: bool,
    /// The last scattering's density for MIS; NaN where it is `deferred`'s to work out.
    prev_pdf: f32,
    prev_p: Vec3A,
    /// A layered material's MIS density, left until the path meets a light (`pdf_mis`).
    deferred: Option<Deferred>,
    /// How `l` and `beta` carry light (for a spectral path, their lanes' wavelengths).
    carrier: C,
    vol: V,
}

impl<C: Carrier, V: Volume> Path<C, V> {
    #[inline(always)]
    fn new(ray: Ray, carrier: C, medium: u32) -> Path<C, V> {
        Path {
            vol: V::new(medium),
            carrier,
            ray,
            out: SampleValue::default(),
            stats: SampleStats::default(),
            l: Vec3A::ZERO,
            beta: Vec3A::ONE,
            eta_scale: 1.0,
            depth: 0,
            specular_bounce: false,
            prev_pdf: 0.0,
            prev_p: ray.o,
            deferred: None,
        }
    }

    /// The last scattering's density for MIS, worked out now if it was left (NaN).
    #[inline(always)]
    fn prev_pdf(&self) -> f32 {
        if self.prev_pdf.is_nan() {
            deferred_pdf(&self.deferred)
        } else {
            self.prev_pdf
        }
    }

    #[inline(always)]
    /// The sample as the film receives it: its radiance through the film's sensor
    /// (unchanged by default).
    fn finish(&self, sensor: &crate::sensor::Sensor) -> (SampleValue, SampleStats) {
        let mut out = self.out;
        out.radiance = self.carrier.expose(self.l, sensor);
        (out, self.stats)
    }

    /// Traces the path's ray and scatters once: whether the path goes on.
    #[inline(always)]
    fn bounce(&mut self, scene: &Scene, sampler: &mut PixelSampler) -> bool {
        let geom = &scene.geometry;
        let lights = &scene.lights;
        let env = scene.environment.as_ref();
        let rr_depth = scene.settings.rr_depth;
        let env_light = scene.env_light_index;
        let max_depth = scene.settings.max_depth;
        let want_aovs = scene.settings.aovs.any();
        self.stats.rays += 1;
        // The BSDF's sample for a scattering here depends on nothing the ray finds: drawn
        // before the intersection, it is not redone after a mispredicted branch in it.
        let base = DIM_BOUNCE0 + self.depth * DIMS_PER_BOUNCE;
        sampler.set_dimension(base);
        let u_bsdf = sampler.get_2d();
        let hit = geom.intersect(&self.ray, f32::INFINITY);
        if V::ON && self.vol.get().medium != NO_MEDIUM {
            let t_max = hit.as_ref().map_or(f32::INFINITY, |h| h.t);
            if let Some(go_on) = self.travel(scene, sampler, t_max, (base, u_bsdf)) {
                return go_on;
            }
        }
        let Some(hit) = hit else {
            if let Some(env) = env {
                self.escape(scene, env, env_light);
            }
            return false;
        };
        let mut sp = geom.surface(&self.ray, &hit);
        if V::ON && sp.info.material == INTERFACE_MATERIAL {
            return self.cross(geom, &hit, &sp);
        }
        if !scene.displacement.is_empty() {
            scene.bump(&self.ray, &hit, &mut sp);
        }
        if self.depth == 0 && want_aovs {
            first_hit_aovs(scene, &self.ray, &hit, &sp, &mut self.out);
        }
        // Light emitted by the surface hit.
        if sp.info.light != NO_LIGHT {
            let li = sp.info.light as usize;
            let le = self
                .carrier
                .light(emitted(&lights.lights[li], sp.ng, self.ray.d), lights, li);
            if le != Vec3A::ZERO {
                if self.depth == 0 || self.specular_bounce {
                    self.l += self.beta * le;
                } else {
                    let t = if V::ON {
                        hit.t + self.vol.get().skipped
                    } else {
                        hit.t
                    };
                    let lp = lights.pdf(geom, env, li, self.prev_p, self.ray.d, t, sp.ng);
                    self.l += self.beta * le * power_heuristic(self.prev_pdf(), lp);
                }
            }
        }
        if self.depth == max_depth {
            return false;
        }
        let mut slot = crate::material::Material::Emissive;
        let material = scene.shading_material(
            sp.info.material,
            (sp.p, -self.ray.d),
            &|| geom.uv(&self.ray, &hit),
            &mut slot,
        );
        let mut lifted = crate::material::Material::Emissive;
        let material = self.carrier.material(material, &mut lifted, scene);
        if !material.scatters() {
            return false;
        }
        self.depth += 1;
        let basis = if let crate::material::Material::Hair(_) = material {
            hair_basis(geom, &self.ray, &hit, sp.ns)
        } else {
            Basis::from_normal(sp.ns)
        };
        let wo = basis.to_local(-self.ray.d);

        let iface = if V::ON {
            geom.medium_interface(&hit)
        } else {
            NO_TRANSITION
        };

        // Next-event estimation.
        if !material.is_specular() && !lights.is_empty() {
            let path = (iface, self.vol.get().medium, self.ray.time);
            let at = (material, &basis, wo);
            let beta = (self.beta, &self.carrier);
            self.l += if V::DEFER_LAYERED
                && matches!(material, crate::material::Material::Coated(_))
            {
                direct_layered::<C>(scene, sampler, at, &sp, base, beta, path.2, &mut self.stats)
            } else {
                direct::<C, V>(scene, sampler, at, &sp, base, beta, path, &mut self.stats)
            };
        }

        // Sample the BSDF for the next direction.
        // Only glass and coats choose between lobes; the others leave that dimension unread.
        let u_lobe = if material.chooses_lobes() {
            sampler.set_dimension(base + 2);
            sampler.get_1d()
        } else {
            0.0
        };
        let Some(bs) = material.sample(wo, u_lobe, u_bsdf) else {
            return false;
        };
        let wi = basis.to_world(bs.wi);
        self.beta *= bs.f * (bs.wi.z.abs() / bs.pdf);
        if bs.wi.z * wo.z < 0.0 {
            if let crate::material::Material::Dielectric { ior, .. }
            | crate::material::Material::RoughDielectric { ior, .. } = material
            {
                let eta = if wo.z > 0.0 { *ior } else { 1.0 / *ior };
                self.eta_scale *= eta * eta;
            }
        }
        self.specular_bounce = bs.specular;
        self.prev_pdf = bs.pdf_mis;
        if bs.pdf_mis.is_nan() {
            self.deferred = deferral(material, wo, bs.wi);
        }
        self.prev_p = sp.p;
        if !self.beta.is_finite() || self.beta == Vec3A::ZERO {
            return false;
        }
        self.ray = Ray {
            o: offset_ray_origin(sp.p, sp.p_error, sp.ng, wi),
            d: wi,
            time: self.ray.time,
        };
        if V::ON {
            let mut v = self.vol.get();
            v.medium = crate::medium::entered(iface, sp.ng, wi, v.medium);
            (v.skipped, v.crossings) = (0.0, 0);
            self.vol.set(v);
        }
        self.roulette(sampler, base, rr_depth)
    }

    /// The environment's light where the ray escapes, weighted by MIS against the light
    /// sampling at the last scattering when the environment is sampled there.
    #[inline(always)]
    fn escape(&mut self, scene: &Scene, env: &crate::light::Environment, env_light: Option<usize>) {
        let lights = &scene.lights;
        let le = self
            .carrier
            .light(env.radiance(self.ray.d), lights, crate::light::ENVIRONMENT);
        match env_light {
            Some(i) if self.depth > 0 && !self.specular_bounce => {
                let lp = lights.pdf(
                    &scene.geometry,
                    Some(env),
                    i,
                    self.prev_p,
                    self.ray.d,
                    0.0,
                    Vec3A::ZERO,
                );
                self.l += self.beta * le * power_heuristic(self.prev_pdf(), lp);
            }
            _ => self.l += self.beta * le,
        }
    }

    /// Russian roulette after a scattering: whether the path goes on.
    #[inline(always)]
    fn roulette(&mut self, sampler: &mut PixelSampler, base: u32, rr_depth: u32) -> bool {
        // Russian roulette: after `rr_depth` scattering events, once the throughput is
        // below 1, continue with probability equal to it. pbrt-v4 starts after the first
        // event; at the shallow depths of most scenes that adds much more variance than it
        // saves time (spheres-dof at 64 spp: RMSE 0.0162 starting after 1, 0.0085 after 3,
        // for 11% more rays), so the default here is 3.
        let rr_beta = (self.beta * self.eta_scale).max_element();
        if rr_beta < 1.0 && self.depth > rr_depth {
            let q = (1.0 - rr_beta).max(0.0);
            sampler.set_dimension(base + 6);
            if sampler.get_1d() < q {
                return false;
            }
            self.beta /= 1.0 - q;
        }
        true
    }

    /// The ray's travel through its medium up to `t_max` (its hit, or infinity): `None`
    /// if it gets through (its throughput attenuated), else whether the path goes on
    /// after scattering at the collision found, with the bounce's dimensions (`base`) and
    /// its direction sample `u_dir`.
    #[inline(never)]
    fn travel(
        &mut self,
        scene: &Scene,
        sampler: &mut PixelSampler,
        t_max: f32,
        (base, u_dir): (u32, Vec2),
    ) -> Option<bool> {
        let mut v = self.vol.get();
        let medium = self.carrier.medium(&scene.media[v.medium as usize]);
        sampler.set_dimension(DIM_MEDIUM + 2 * v.segments);
        v.segments += 1;
        self.vol.set(v);
        let (t, scatter, emit) = match medium.sample(t_max, sampler.get_2d(), self.beta) {
            Travel::Through { weight } => {
                self.beta *= weight;
                return (self.beta == Vec3A::ZERO).then_some(false);
            }
            Travel::Collision { t, scatter, emit } => (t, scatter, emit),
        };
        let max_depth = scene.settings.max_depth;
        if self.depth < max_depth && medium.le != Vec3A::ZERO {
            self.l += self.beta * emit;
        }
        if self.depth == max_depth {
            return Some(false);
        }
        self.depth += 1;
        self.beta *= scatter;
        if !self.beta.is_finite() || self.beta == Vec3A::ZERO {
            return Some(false);
        }
        let p = self.ray.o + self.ray.d * t;
        let wo = -self.ray.d;
        if !scene.lights.is_empty() {
            self.l += direct_medium(
                scene,
                sampler,
                (p, wo, medium.g),
                base,
                (self.beta, &self.carrier),
                (v.medium, self.ray.time),
                &mut self.stats,
            );
        }
        // The phase function is sampled exactly: its value over its density is 1.
        let (wi, pdf) = crate::medium::sample_henyey_greenstein(wo, medium.g, u_dir);
        self.specular_bounce = false;
        self.prev_pdf = pdf;
        self.prev_p = p;
        (v.skipped, v.crossings) = (0.0, 0);
        self.vol.set(v);
        self.ray = Ray {
            o: p,
            d: wi,
            time: self.ray.time,
        };
        Some(self.roulette(sampler, base, scene.settings.rr_depth))
    }

    /// Goes on through a surface that only bounds media, into the medium beyond it:
    /// whether the path goes on (not past `MAX_CROSSINGS` boundaries between scatterings:
    /// each crossing moves the ray on, but coincident boundaries could hold it in place).
    #[inline(never)]
    fn cross(&mut self, geom: &crate::geometry::Geometry, hit: &Hit, sp: &SurfacePoint) -> bool {
        let d = self.ray.d;
        let mut v = self.vol.get();
        v.medium = crate::medium::entered(geom.medium_interface(hit), sp.ng, d, v.medium);
        v.skipped += hit.t;
        v.crossings += 1;
        self.vol.set(v);
        self.ray.o = offset_ray_origin(sp.p, sp.p_error, sp.ng, d);
        v.crossings <= MAX_CROSSINGS
    }
}

/// The shading frame of a hit shaded as hair: x along the curve (its dp/du made
/// perpendicular to the shading normal `ns`), z the normal (pbrt-v4's `Frame::FromXZ`).
#[cold]
#[inline(never)]
fn hair_basis(geom: &crate::geometry::Geometry, ray: &Ray, hit: &Hit, ns: Vec3A) -> Basis {
    let dpdu = geom.tangents(ray, hit, ns).dpdu;
    let s = (dpdu - ns * ns.dot(dpdu)).normalize_or_zero();
    if s == Vec3A::ZERO {
        return Basis::from_normal(ns);
    }
    Basis {
        s,
        t: ns.cross(s),
        n: ns,
    }
}

/// What a layered material's MIS density needs when it is worked out later: the material
/// as it was resolved at the hit (textures read, lifted to the path's wavelengths) and the
/// pair in its frame.
struct Deferred {
    coated: crate::material::Coated,
    wo: Vec3A,
    wi: Vec3A,
}

/// The deferral of `material`'s density for (`wo`, `wi`); only a layered material defers.
/// Cold for the render loop's sake: scenes without layered materials never call it.
#[cold]
#[inline(never)]
fn deferral(material: &crate::material::Material, wo: Vec3A, wi: Vec3A) -> Option<Deferred> {
    match material {
        crate::material::Material::Coated(coated) => Some(Deferred {
            coated: *coated,
            wo,
            wi,
        }),
        _ => None,
    }
}

/// A deferred density, worked out (0 if there is none, which no material leaves).
#[cold]
#[inline(never)]
fn deferred_pdf(deferred: &Option<Deferred>) -> f32 {
    deferred
        .as_ref()
        .map_or(0.0, |d| d.coated.pdf_mis(d.wo, d.wi))
}

/// Light sampled directly from the lights at a non-specular hit, weighted by multiple
/// importance sampling against the BSDF, times the path's throughput `beta` (in the order the
/// golden hashes were taken with: floating-point products do not reassociate).
///
/// Through media (`V`) the shadow ray goes through medium boundaries and is attenuated by the
/// media it crosses, starting in the one on the light's side of the surface
/// (`iface` the surface's interface, `medium` the path's); `time` is the path's.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn direct<C: Carrier, V: Volume>(
    scene: &Scene,
    sampler: &mut PixelSampler,
    (material, basis, wo): (&crate::material::Material, &Basis, Vec3A),
    sp: &SurfacePoint,
    base: u32,
    (beta, carrier): (Vec3A, &C),
    (iface, medium, time): (u32, u32, f32),
    stats: &mut SampleStats,
) -> Vec3A {
    let geom = &scene.geometry;
    let Some((ls, light)) = sample_light(scene, sampler, sp.p, base) else {
        return Vec3A::ZERO;
    };
    let wi_local = basis.to_local(ls.wi);
    let (f, bsdf_pdf) = material.eval(wo, wi_local);
    let f = f * wi_local.z.abs();
    if f == Vec3A::ZERO || ls.li == Vec3A::ZERO || ls.pdf <= 0.0 {
        return Vec3A::ZERO;
    }
    let o = offset_ray_origin(sp.p, sp.p_error, sp.ng, ls.wi);
    stats.rays += 1;
    let shadow = Ray { o, d: ls.wi, time };
    if V::ON {
        let medium = crate::medium::entered(iface, sp.ng, ls.wi, medium);
        let tr = shadow_transmittance(scene, shadow, ls.t_max, medium, carrier);
        if tr == Vec3A::ZERO {
            return Vec3A::ZERO;
        }
        return lit(beta * f * tr, carrier, scene, &ls, light, bsdf_pdf);
    }
    if geom.occluded(&shadow, ls.t_max) {
        return Vec3A::ZERO;
    }
    lit(beta * f, carrier, scene, &ls, light, bsdf_pdf)
}

/// A light sample's contribution through an unblocked shadow ray, `beta_f` the path's
/// throughput times the BSDF's value and cosine there (or a medium's phase function) and
/// any transmittance, weighed by MIS against the density `bsdf_pdf` of sampling the BSDF
/// (or the phase function) there; a delta light, which that cannot sample, by 1.
#[inline(always)]
fn lit<C: Carrier>(
    beta_f: Vec3A,
    carrier: &C,
    scene: &Scene,
    ls: &crate::light::LightSample,
    light: usize,
    bsdf_pdf: f32,
) -> Vec3A {
    let w = if ls.delta {
        1.0
    } else {
        power_heuristic(ls.pdf, bsdf_pdf)
    };
    beta_f * carrier.light(ls.li, &scene.lights, light) * (w / ls.pdf)
}

/// `direct` at a layered material's hit in a scene without media, out of line: the
/// material is evaluated only once the shadow ray is known to reach the light (its value and
/// density are each a random walk, worth skipping where the light is hidden). The same
/// value as `direct`'s, as the evaluation is a function of its arguments; the shadow ray is
/// traced, and counted, also where the material's value is zero for another reason than
/// the two sides (which `direct` finds without a ray).
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn direct_layered<C: Carrier>(
    scene: &Scene,
    sampler: &mut PixelSampler,
    (material, basis, wo): (&crate::material::Material, &Basis, Vec3A),
    sp: &SurfacePoint,
    base: u32,
    (beta, carrier): (Vec3A, &C),
    time: f32,
    stats: &mut SampleStats,
) -> Vec3A {
    let Some((ls, light)) = sample_light(scene, sampler, sp.p, base) else {
        return Vec3A::ZERO;
    };
    let wi_local = basis.to_local(ls.wi);
    // What `Coated::eval` gives zero for without a walk: the two sides.
    if wo.z * wi_local.z <= 0.0 || ls.li == Vec3A::ZERO || ls.pdf <= 0.0 {
        return Vec3A::ZERO;
    }
    let o = offset_ray_origin(sp.p, sp.p_error, sp.ng, ls.wi);
    stats.rays += 1;
    if scene
        .geometry
        .occluded(&Ray { o, d: ls.wi, time }, ls.t_max)
    {
        return Vec3A::ZERO;
    }
    let (f, bsdf_pdf) = material.eval(wo, wi_local);
    let f = f * wi_local.z.abs();
    if f == Vec3A::ZERO {
        return Vec3A::ZERO;
    }
    lit(beta * f, carrier, scene, &ls, light, bsdf_pdf)
}

/// The light sample of a next-event estimate at `p` and the sampled light's index, drawn
/// from the dimensions after the bounce's `base` that the estimate keeps.
#[inline(always)]
fn sample_light(
    scene: &Scene,
    sampler: &mut PixelSampler,
    p: Vec3A,
    base: u32,
) -> Option<(crate::light::LightSample, usize)> {
    sampler.set_dimension(base + 3);
    let u_sel = sampler.get_1d();
    let u_light = sampler.get_2d();
    let env = scene.environment.as_ref();
    scene.lights.sample(&scene.geometry, env, p, u_sel, u_light)
}

/// `direct` at a collision in a medium at `p`, the path arriving from `wo`, with the
/// medium's phase function of asymmetry `g` in place of a BSDF, at the path's `time`.
#[inline(never)]
fn direct_medium<C: Carrier>(
    scene: &Scene,
    sampler: &mut PixelSampler,
    (p, wo, g): (Vec3A, Vec3A, f32),
    base: u32,
    (beta, carrier): (Vec3A, &C),
    (medium, time): (u32, f32),
    stats: &mut SampleStats,
) -> Vec3A {
    let Some((ls, light)) = sample_light(scene, sampler, p, base) else {
        return Vec3A::ZERO;
    };
    if ls.li == Vec3A::ZERO || ls.pdf <= 0.0 {
        return Vec3A::ZERO;
    }
    let phase = crate::medium::henyey_greenstein(wo.dot(ls.wi), g);
    stats.rays += 1;
    let shadow = Ray {
        o: p,
        d: ls.wi,
        time,
    };
    let tr = shadow_transmittance(scene, shadow, ls.t_max, medium, carrier);
    if tr == Vec3A::ZERO {
        return Vec3A::ZERO;
    }
    lit(beta * phase * tr, carrier, scene, &ls, light, phase)
}

/// The transmittance along a shadow ray that starts in `medium` and ends at `t_max`:
/// zero if a surface blocks it, else the product of the media's transmittances over the
/// segments between the medium boundaries it crosses.
#[inline(never)]
fn shadow_transmittance<C: Carrier>(
    scene: &Scene,
    mut ray: Ray,
    mut t_max: f32,
    mut medium: u32,
    carrier: &C,
) -> Vec3A {
    let geom = &scene.geometry;
    let mut tr = Vec3A::ONE;
    for _ in 0..MAX_CROSSINGS {
        let hit = geom.intersect(&ray, t_max);
        if medium != NO_MEDIUM {
            let m = carrier.medium(&scene.media[medium as usize]);
            tr *= m.transmittance(hit.as_ref().map_or(t_max, |h| h.t));
            if tr == Vec3A::ZERO {
                return tr;
            }
        }
        let Some(hit) = hit else {
            return tr;
        };
        let sp = geom.surface(&ray, &hit);
        if sp.info.material != INTERFACE_MATERIAL {
            return Vec3A::ZERO;
        }
        medium = crate::medium::entered(geom.medium_interface(&hit), sp.ng, ray.d, medium);
        ray.o = offset_ray_origin(sp.p, sp.p_error, sp.ng, ray.d);
        t_max -= hit.t;
    }
    Vec3A::ZERO
}

/// Depth, shading normal and albedo of a camera ray's first hit.
#[inline]
fn first_hit_aovs(scene: &Scene, ray: &Ray, hit: &Hit, sp: &SurfacePoint, out: &mut SampleValue) {
    out.depth = hit.t;
    out.normal = sp.ns;
    let mut slot = crate::material::Material::Emissive;
    let uv = || scene.geometry.uv(ray, hit);
    out.albedo = scene
        .shading_material(sp.info.material, (sp.p, -ray.d), &uv, &mut slot)
        .albedo();
}

#[inline]
fn emitted(light: &Light, ng: Vec3A, d: Vec3A) -> Vec3A {
    match light {
        Light::Triangle {
            radiance,
            two_sided,
            ..
        } => {
            if *two_sided || ng.dot(d) < 0.0 {
                *radiance
            } else {
                Vec3A::ZERO
            }
        }
        Light::Sphere { radiance, .. } => {
            if ng.dot(d) < 0.0 {
                *radiance
            } else {
                Vec3A::ZERO
            }
        }
        _ => Vec3A::ZERO,
    }
}
