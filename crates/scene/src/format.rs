//! The native TOML scene format, as documented in `docs/scene-format.md`. Every table
//! denies unknown fields; values are read in f64.

use serde::{Deserialize, Serialize};

/// A `match` on `$value` binding the fields `$fields` (`{ a, b, .. }`) in each variant
/// `[$has, ..]` of `$enum` (every one has them) for `$then`, and giving `$else` for the
/// variants `[$lacks, ..]`, named as well so that the match stays exhaustive: a new variant
/// must be put in one list or the other. The scene file's enums keep each variant's fields
/// flat, as their serde form is; this is how a field several of them share is read.
macro_rules! shared_fields {
    ($value:expr, $enum:ident, [$($has:ident),+ $(,)?] $fields:tt => $then:expr
        $(, [$($lacks:ident),+ $(,)?] => $else:expr)? $(,)?) => {
        match $value {
            $($enum::$has $fields)|+ => $then,
            $($($enum::$lacks { .. })|+ => $else,)?
        }
    };
}

#[derive(Debug, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraDesc>,
    #[serde(default)]
    pub image: ImageDesc,
    #[serde(default)]
    pub render: RenderDesc,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub environment: Option<EnvironmentDesc>,
    #[serde(default)]
    pub materials: std::collections::BTreeMap<String, MaterialDesc>,
    #[serde(default)]
    pub shapes: Vec<ShapeDesc>,
    #[serde(default)]
    pub lights: Vec<LightDesc>,
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub textures: std::collections::BTreeMap<String, TextureDesc>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub animation: Option<AnimationDesc>,
    #[serde(default, skip_serializing_if = "SamplerDesc::is_default")]
    pub sampler: SamplerDesc,
    /// Named groups of shapes, each in its own space, that `instances` place: built once
    /// however many instances show them.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub objects: std::collections::BTreeMap<String, ObjectDesc>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub instances: Vec<InstanceDesc>,
    /// Named participating media, which shapes bound (`medium` of a shape) and the camera
    /// may be in (`camera.medium`).
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub media: std::collections::BTreeMap<String, MediumDesc>,
}

/// `[media.NAME]`: a participating medium, as pbrt-v4's `MakeNamedMedium`.
#[derive(Debug, Deserialize, Serialize, Clone)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum MediumDesc {
    /// The same everywhere: absorption and scattering coefficients per unit distance
    /// (times `scale`), a Henyey-Greenstein phase function of asymmetry `g` in (-1, 1), and
    /// `le`, radiance emitted per unit absorption.
    Homogeneous {
        #[serde(default = "ones")]
        sigma_a: V3,
        #[serde(default = "ones")]
        sigma_s: V3,
        #[serde(default = "one")]
        scale: f64,
        #[serde(default)]
        g: f64,
        #[serde(skip_serializing_if = "Option::is_none")]
        le: Option<V3>,
    },
}

fn ones() -> V3 {
    [1.0; 3]
}

/// A shape's `medium`: the media inside it (the side its normal points away from: a
/// sphere's inside, a triangle's back, whose vertices run clockwise seen from there) and
/// outside it; "" (the default) is vacuum. A shape whose material is `interface` only
/// bounds them; one of any other material also scatters as its material does.
#[derive(Debug, Deserialize, Serialize, Clone, Default, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct MediumSides {
    #[serde(default)]
    pub inside: String,
    #[serde(default)]
    pub outside: String,
}

/// `[objects.NAME]`: shapes as in `[[shapes]]`, in the object's space; none may emit.
#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectDesc {
    pub shapes: Vec<ShapeDesc>,
}

/// `[[instances]]`: an object placed by the affine `matrix` (three rows of four: world =
/// matrix * object), the identity by default. With `matrix_end` the instance moves: from
/// `matrix` at motion time 0 to `matrix_end` at time 1 (motion blur; `camera.shutter`).
#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InstanceDesc {
    pub object: String,
    #[serde(default = "identity_rows")]
    pub matrix: [[f64; 4]; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matrix_end: Option<[[f64; 4]; 3]>,
}

fn identity_rows() -> [[f64; 4]; 3] {
    [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
    ]
}

/// `[sampler]`: adaptive sampling. Without `noise_threshold` every pixel takes `image.spp`
/// samples; with it, `image.spp` is the most a pixel takes.
#[derive(Debug, Deserialize, Serialize, Clone, Default, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SamplerDesc {
    /// Relative standard error at which a pixel stops (0.01: about 1% noise).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise_threshold: Option<f64>,
    /// Samples every pixel takes before the first decision.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_spp: Option<u32>,
}

impl SamplerDesc {
    fn is_default(&self) -> bool {
        *self == SamplerDesc::default()
    }
}

/// `[animation]`: a frame count and keyframed camera tracks (see `docs/scene-format.md`).
#[derive(Debug, Deserialize, Serialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct AnimationDesc {
    pub frames: u32,
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// `per-frame` (default): each frame has its own sample pattern; `fixed`: every frame
    /// uses frame 1's.
    #[serde(default)]
    pub noise: NoiseMode,
    #[serde(default)]
    pub tracks: Vec<TrackDesc>,
    /// The part of each frame's interval (0 to 1; 0.5 is a 180-degree shutter) the shutter
    /// is open for: each frame's camera moves over it as its tracks go (motion blur).
    /// Without it every frame is a still.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shutter: Option<f64>,
}

#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseMode {
    #[default]
    PerFrame,
    Fixed,
}

fn default_fps() -> f64 {
    24.0
}

#[derive(Debug, Deserialize, Serialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct TrackDesc {
    pub param: AnimParam,
    #[serde(default)]
    pub interpolation: rackfocus_core::track::Interp,
    pub keys: Vec<KeyDesc>,
}

/// The camera values a track may drive.
#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum AnimParam {
    FocusDistance,
    FocusPoint,
    LensRadius,
    FNumber,
    LookFrom,
    LookAt,
    Vfov,
}

impl AnimParam {
    pub fn name(self) -> &'static str {
        match self {
            AnimParam::FocusDistance => "focus_distance",
            AnimParam::FocusPoint => "focus_point",
            AnimParam::LensRadius => "lens_radius",
            AnimParam::FNumber => "f_number",
            AnimParam::LookFrom => "look_from",
            AnimParam::LookAt => "look_at",
            AnimParam::Vfov => "vfov",
        }
    }
    pub fn is_vector(self) -> bool {
        matches!(
            self,
            AnimParam::FocusPoint | AnimParam::LookFrom | AnimParam::LookAt
        )
    }
}

/// A key at a frame (from 1, may be fractional) or a time in seconds (frame = time * fps + 1).
#[derive(Debug, Deserialize, Serialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct KeyDesc {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time: Option<f64>,
    pub value: KeyValue,
}

#[derive(Debug, Deserialize, Serialize, Clone, Copy)]
#[serde(untagged)]
pub enum KeyValue {
    Scalar(f64),
    Vector(V3),
}

/// A texture: a reflectance, or a number (a roughness, a mix amount, an alpha mask) where
/// a `*_texture` field names it (see `docs/scene-format.md`).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TextureDesc {
    Checkerboard {
        tex1: V3,
        tex2: V3,
        #[serde(default = "one")]
        uscale: f64,
        #[serde(default = "one")]
        vscale: f64,
        #[serde(default)]
        udelta: f64,
        #[serde(default)]
        vdelta: f64,
    },
    Image {
        file: String,
        #[serde(default = "one")]
        scale: f64,
        /// pbrt-v4's `invert`: 1 - scale v (clamped at zero) instead of scale v.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        invert: bool,
        /// How an 8-bit file's values are encoded: "sRGB" (the default), "linear" or
        /// "gamma G" (pbrt-v4's `encoding`); floating-point files are linear.
        #[serde(skip_serializing_if = "Option::is_none")]
        encoding: Option<String>,
        #[serde(default = "one")]
        uscale: f64,
        #[serde(default = "one")]
        vscale: f64,
        #[serde(default)]
        udelta: f64,
        #[serde(default)]
        vdelta: f64,
    },
    /// pbrt-v4's `mix`: (1 - amount) tex1 + amount tex2.
    Mix {
        #[serde(default = "mix_zero")]
        tex1: MixValue,
        #[serde(default = "mix_one")]
        tex2: MixValue,
        #[serde(default = "mix_half")]
        amount: MixValue,
    },
}

/// A mix texture's input: a number, a colour or another texture's name.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(untagged)]
pub enum MixValue {
    Number(f64),
    Colour(V3),
    Texture(String),
}

fn mix_zero() -> MixValue {
    MixValue::Number(0.0)
}

fn mix_one() -> MixValue {
    MixValue::Number(1.0)
}

fn mix_half() -> MixValue {
    MixValue::Number(0.5)
}

pub type V3 = [f64; 3];

#[derive(Debug, Deserialize, Serialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct CameraDesc {
    pub look_from: V3,
    pub look_at: V3,
    #[serde(default = "default_up")]
    pub up: V3,
    #[serde(default = "default_vfov")]
    pub vfov: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lens_radius: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub f_number: Option<f64>,
    #[serde(default = "default_sensor")]
    pub sensor_width: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub focus_distance: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub focus_point: Option<V3>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub autofocus: Option<[f64; 2]>,
    #[serde(default)]
    pub focus_surface: rackfocus_core::camera::FocusSurface,
    #[serde(default)]
    pub lens_sampling: rackfocus_core::camera::LensSampling,
    #[serde(default)]
    pub blades: u32,
    #[serde(default)]
    pub blade_rotation: f64,
    #[serde(default = "one")]
    pub aperture_ratio: f64,
    /// Mirror the image left to right: what a camera transform with a negative
    /// determinant does in pbrt-v4 (pbrt files that flip handedness import with this).
    #[serde(default)]
    pub flip_x: bool,
    /// pbrt-v4's `screenwindow`: [xmin, xmax, ymin, ymax] of the image on the film plane,
    /// in units of tan(fov / 2) of the shorter image axis (default: [-a, a, -1, 1] for a
    /// landscape image of aspect a).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub screen_window: Option<[f64; 4]>,
    /// The medium the camera is in (one of `[media]`; vacuum without).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub medium: Option<String>,
    /// Where the camera is at motion time 1: it moves there from `look_from`, `look_at`
    /// and `up` (at time 0) while the shutter is open (motion blur).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub motion_end: Option<CameraEndDesc>,
    /// The motion times `[open, close]` the shutter is open over, where anything moves:
    /// [0, 1] by default; times outside [0, 1] hold what moves at its end.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shutter: Option<[f64; 2]>,
}

/// `camera.motion_end`: the camera's frame at motion time 1.
#[derive(Debug, Deserialize, Serialize, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraEndDesc {
    pub look_from: V3,
    pub look_at: V3,
    #[serde(default = "default_up")]
    pub up: V3,
}

fn default_up() -> V3 {
    [0.0, 1.0, 0.0]
}
fn default_vfov() -> f64 {
    45.0
}
fn default_sensor() -> f64 {
    36.0
}
fn one() -> f64 {
    1.0
}
fn is_one(v: &f64) -> bool {
    *v == 1.0
}

#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum FilterKind {
    #[default]
    Box,
    Tent,
    Gaussian,
}

pub use rackfocus_core::scene::Tonemap;

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ImageDesc {
    #[serde(default = "default_width")]
    pub width: u32,
    #[serde(default = "default_height")]
    pub height: u32,
    #[serde(default = "default_spp")]
    pub spp: u32,
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub sampler: rackfocus_core::sampling::SamplerKind,
    #[serde(default)]
    pub filter: FilterKind,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub filter_radius: Option<f64>,
    #[serde(default = "default_sigma")]
    pub gaussian_sigma: f64,
    #[serde(default)]
    pub exposure: f64,
    #[serde(default)]
    pub tonemap: Tonemap,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub output: Option<String>,
    /// Render only [x0, x1, y0, y1] of the frame, in fractions of the image (pbrt-v4's
    /// `cropwindow`); pixels keep their full-frame sample addresses.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub crop_window: Option<[f64; 4]>,
    /// The film's sensitivity, as pbrt-v4's `iso` (100 by default): each sample's radiance
    /// is scaled by `exposure_time * iso / 100` before the film.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iso: Option<f64>,
    /// Seconds the shutter is open (1 by default; pbrt-v4's `shutterclose - shutteropen`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exposure_time: Option<f64>,
    /// A sample whose largest XYZ component (after the exposure) exceeds this is scaled
    /// down to it, as pbrt-v4's `maxcomponentvalue`; none by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_component_value: Option<f64>,
    /// White-balance from a daylight (below 4000 K, a black-body) illuminant of this many
    /// kelvin to D65, as pbrt-v4's `whitebalance`; none by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub white_balance: Option<f64>,
}

fn default_width() -> u32 {
    320
}
fn default_height() -> u32 {
    240
}
fn default_spp() -> u32 {
    16
}
fn default_sigma() -> f64 {
    0.5
}

impl Default for ImageDesc {
    fn default() -> Self {
        ImageDesc {
            width: default_width(),
            height: default_height(),
            spp: default_spp(),
            seed: 0,
            sampler: Default::default(),
            filter: FilterKind::Box,
            filter_radius: None,
            gaussian_sigma: default_sigma(),
            exposure: 0.0,
            tonemap: Tonemap::Clamp,
            output: None,
            crop_window: None,
            iso: None,
            exposure_time: None,
            max_component_value: None,
            white_balance: None,
        }
    }
}

#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum EnvNee {
    /// Sample an environment map by next-event estimation; leave a constant environment
    /// to cosine-weighted BSDF sampling, which already matches it well.
    #[default]
    Auto,
    On,
    Off,
}

#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum OutputKind {
    Depth,
    Normal,
    Albedo,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RenderDesc {
    #[serde(default = "default_depth")]
    pub max_depth: u32,
    #[serde(default)]
    pub outputs: Vec<OutputKind>,
    #[serde(default)]
    pub environment_nee: EnvNee,
    #[serde(default = "default_rr")]
    pub rr_depth: u32,
    /// Trace light at sampled wavelengths instead of as RGB (see core's `spectrum`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub spectral: bool,
}

fn default_rr() -> u32 {
    3
}

fn default_depth() -> u32 {
    5
}

impl Default for RenderDesc {
    fn default() -> Self {
        RenderDesc {
            max_depth: default_depth(),
            outputs: Vec::new(),
            environment_nee: EnvNee::Auto,
            rr_depth: default_rr(),
            spectral: false,
        }
    }
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentDesc {
    /// A constant sky: an RGB colour or a spectrum (see [`Emission`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub radiance: Option<Emission>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub map: Option<String>,
    #[serde(default = "one")]
    pub scale: f64,
    #[serde(default)]
    pub rotation: f64,
    /// How the map covers the sphere (see `docs/scene-format.md`).
    #[serde(default)]
    pub layout: rackfocus_core::light::EnvLayout,
    /// World-to-map rotation as three rows, replacing `rotation` (what the pbrt-v4 importer
    /// writes for an infinite light's transform).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub matrix: Option<[V3; 3]>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum MaterialDesc {
    Diffuse {
        #[serde(skip_serializing_if = "Option::is_none")]
        albedo: Option<V3>,
        /// A texture name instead of `albedo`.
        #[serde(skip_serializing_if = "Option::is_none")]
        texture: Option<String>,
        /// A texture that bump-maps the surface (pbrt-v4's `displacement`).
        #[serde(skip_serializing_if = "Option::is_none")]
        displacement_texture: Option<String>,
    },
    Conductor {
        #[serde(skip_serializing_if = "Option::is_none")]
        albedo: Option<V3>,
        #[serde(skip_serializing_if = "Option::is_none")]
        eta: Option<V3>,
        #[serde(skip_serializing_if = "Option::is_none")]
        k: Option<V3>,
        /// `eta` and `k` as sampled spectra, `[[nm, value], ...]` (a pbrt-v4 spectrum
        /// file's), which the spectral mode uses whole; RGB renders use `eta` and `k`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        eta_spectrum: Option<Vec<[f64; 2]>>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        k_spectrum: Option<Vec<[f64; 2]>>,
        #[serde(default)]
        roughness: f64,
        /// A texture giving the roughness at each hit instead (read through
        /// `roughness_map`).
        #[serde(skip_serializing_if = "Option::is_none")]
        roughness_texture: Option<String>,
        #[serde(default, skip_serializing_if = "is_square")]
        roughness_map: RoughnessMap,
        /// A texture that bump-maps the surface (pbrt-v4's `displacement`).
        #[serde(skip_serializing_if = "Option::is_none")]
        displacement_texture: Option<String>,
    },
    Dielectric {
        #[serde(default = "default_ior")]
        ior: f64,
        /// The index as a sampled spectrum, `[[nm, value], ...]`, which the spectral mode
        /// uses whole: each wavelength bends its own way (dispersion). RGB renders use `ior`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        ior_spectrum: Option<Vec<[f64; 2]>>,
        #[serde(skip_serializing_if = "Option::is_none")]
        tint: Option<V3>,
        /// A thin pane (pbrt-v4's `thindielectric`): smooth, reflecting or passing light
        /// straight through.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        thin: bool,
        /// Surface roughness (alpha = roughness^2); 0, smooth glass, by default.
        #[serde(default, skip_serializing_if = "is_zero")]
        roughness: f64,
        /// A texture giving the roughness at each hit instead (read through
        /// `roughness_map`).
        #[serde(skip_serializing_if = "Option::is_none")]
        roughness_texture: Option<String>,
        #[serde(default, skip_serializing_if = "is_square")]
        roughness_map: RoughnessMap,
        /// A texture that bump-maps the surface (pbrt-v4's `displacement`).
        #[serde(skip_serializing_if = "Option::is_none")]
        displacement_texture: Option<String>,
    },
    Emissive {
        radiance: V3,
        #[serde(default)]
        two_sided: bool,
    },
    /// No surface: a shape of this material only bounds media (pbrt-v4's `interface`);
    /// without media it is left out.
    Interface {},
    /// pbrt-v4's `coateddiffuse`: a dielectric coat over a diffuse base.
    CoatedDiffuse {
        #[serde(skip_serializing_if = "Option::is_none")]
        albedo: Option<V3>,
        /// A texture name instead of `albedo`.
        #[serde(skip_serializing_if = "Option::is_none")]
        texture: Option<String>,
        /// The coat's roughness (alpha = roughness^2, as for conductors).
        #[serde(default)]
        roughness: f64,
        #[serde(default = "default_ior")]
        ior: f64,
        #[serde(default = "default_thickness")]
        thickness: f64,
        #[serde(default = "default_layer_depth")]
        max_depth: u32,
        #[serde(default = "default_layer_samples")]
        samples: u32,
        /// The walk's exit weight: "balanced" (the default) or "pbrt-v4" (pbrt-v4's
        /// images; what the pbrt-v4 reader sets).
        #[serde(default, skip_serializing_if = "is_balanced")]
        mis: LayeredMis,
        /// A texture giving the roughness at each hit instead (read through
        /// `roughness_map`).
        #[serde(skip_serializing_if = "Option::is_none")]
        roughness_texture: Option<String>,
        #[serde(default, skip_serializing_if = "is_square")]
        roughness_map: RoughnessMap,
        /// A texture that bump-maps the surface (pbrt-v4's `displacement`).
        #[serde(skip_serializing_if = "Option::is_none")]
        displacement_texture: Option<String>,
    },
    /// pbrt-v4's `coatedconductor`: a dielectric coat over a metal.
    CoatedConductor {
        /// The coat's roughness (alpha = roughness^2).
        #[serde(default)]
        roughness: f64,
        #[serde(default = "default_ior")]
        ior: f64,
        #[serde(default = "default_thickness")]
        thickness: f64,
        #[serde(default = "default_layer_depth")]
        max_depth: u32,
        #[serde(default = "default_layer_samples")]
        samples: u32,
        /// The walk's exit weight, as for `CoatedDiffuse`.
        #[serde(default, skip_serializing_if = "is_balanced")]
        mis: LayeredMis,
        /// The metal's reflectance at normal incidence in air, or its `eta` and `k`.
        #[serde(skip_serializing_if = "Option::is_none")]
        albedo: Option<V3>,
        #[serde(skip_serializing_if = "Option::is_none")]
        eta: Option<V3>,
        #[serde(skip_serializing_if = "Option::is_none")]
        k: Option<V3>,
        /// The metal's roughness (alpha = roughness^2).
        #[serde(default)]
        metal_roughness: f64,
        /// A texture giving the roughness at each hit instead (read through
        /// `roughness_map`).
        #[serde(skip_serializing_if = "Option::is_none")]
        roughness_texture: Option<String>,
        #[serde(default, skip_serializing_if = "is_square")]
        roughness_map: RoughnessMap,
        /// A texture giving the metal's roughness instead (through `roughness_map`).
        #[serde(skip_serializing_if = "Option::is_none")]
        metal_roughness_texture: Option<String>,
        /// A texture that bump-maps the surface (pbrt-v4's `displacement`).
        #[serde(skip_serializing_if = "Option::is_none")]
        displacement_texture: Option<String>,
    },
    /// pbrt-v4's `diffusetransmission`: Lambertian reflection and transmission.
    DiffuseTransmission {
        #[serde(default = "quarter")]
        reflectance: V3,
        #[serde(default = "quarter")]
        transmittance: V3,
        /// Textures giving each colour at the hit's (u, v) instead.
        #[serde(skip_serializing_if = "Option::is_none")]
        reflectance_texture: Option<String>,
        #[serde(skip_serializing_if = "Option::is_none")]
        transmittance_texture: Option<String>,
        /// Multiplies both colours (clamped to [0, 1] after).
        #[serde(default = "one", skip_serializing_if = "is_one")]
        scale: f64,
        /// A texture that bump-maps the surface (pbrt-v4's `displacement`).
        #[serde(skip_serializing_if = "Option::is_none")]
        displacement_texture: Option<String>,
    },
    /// pbrt-v4's `hair`: a fiber's scattering, for curves. The fiber absorbs `sigma_a`
    /// (per unit of its diameter), or what gives `reflectance` after many scatterings, or
    /// what melanin of concentrations `eumelanin` and `pheomelanin` absorbs: one of the
    /// three, eumelanin 1.3 when none is given (pbrt-v4's brown).
    Hair {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        sigma_a: Option<V3>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reflectance: Option<V3>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        eumelanin: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pheomelanin: Option<f64>,
        /// The fiber's index of refraction.
        #[serde(default = "hair_eta")]
        eta: f64,
        /// Longitudinal and azimuthal roughness, in [0, 1] (below 0.01 read as 0.01).
        #[serde(default = "hair_beta")]
        beta_m: f64,
        #[serde(default = "hair_beta")]
        beta_n: f64,
        /// The tilt of the cuticle's scales, degrees.
        #[serde(default = "hair_alpha")]
        alpha: f64,
    },
    /// pbrt-v4's `mix`: the second material with probability `amount`, else the first,
    /// chosen at each hit.
    Mix {
        materials: [String; 2],
        #[serde(default = "half")]
        amount: f64,
        /// A texture giving the amount at each hit instead.
        #[serde(skip_serializing_if = "Option::is_none")]
        amount_texture: Option<String>,
    },
}

impl MaterialDesc {
    /// The material's `displacement_texture`, if it has one.
    pub fn displacement(&self) -> Option<&str> {
        shared_fields!(self, MaterialDesc,
            [Diffuse, Conductor, Dielectric, CoatedDiffuse, CoatedConductor, DiffuseTransmission]
            { displacement_texture, .. } => displacement_texture.as_deref(),
            [Emissive, Interface, Hair, Mix] => None)
    }

    /// The material's `displacement_texture`, for the importer to set.
    pub fn displacement_mut(&mut self) -> Option<&mut Option<String>> {
        shared_fields!(self, MaterialDesc,
            [Diffuse, Conductor, Dielectric, CoatedDiffuse, CoatedConductor, DiffuseTransmission]
            { displacement_texture, .. } => Some(displacement_texture),
            [Emissive, Interface, Hair, Mix] => None)
    }
}

fn quarter() -> V3 {
    [0.25; 3]
}

fn hair_eta() -> f64 {
    1.55
}

fn hair_beta() -> f64 {
    0.3
}

fn hair_alpha() -> f64 {
    2.0
}

fn half() -> f64 {
    0.5
}

fn is_square(m: &RoughnessMap) -> bool {
    *m == RoughnessMap::Square
}

fn is_balanced(m: &LayeredMis) -> bool {
    *m == LayeredMis::Balanced
}

pub use rackfocus_core::coated::LayeredMis;

pub use rackfocus_core::material::RoughnessMap;

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn default_ior() -> f64 {
    1.5
}

fn default_thickness() -> f64 {
    0.01
}

fn default_layer_depth() -> u32 {
    10
}

fn default_layer_samples() -> u32 {
    1
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ShapeDesc {
    Sphere {
        center: V3,
        radius: f64,
        material: String,
        /// Makes the shape an area light that also keeps its material (pbrt-v4's
        /// `AreaLightSource` on a shape): radiance leaving the front side.
        #[serde(skip_serializing_if = "Option::is_none")]
        emission: Option<Emission>,
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        emission_two_sided: bool,
        /// pbrt-v4's `alpha`: the shape is there with this probability (0: cut away).
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha: Option<f64>,
        /// A texture giving the alpha at each hit instead.
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha_texture: Option<String>,
        /// The media it bounds (see `MediumSides`).
        #[serde(skip_serializing_if = "Option::is_none")]
        medium: Option<MediumSides>,
    },
    /// A parallelogram `origin + s edge_u + t edge_v`, s, t in [0, 1].
    Quad {
        origin: V3,
        edge_u: V3,
        edge_v: V3,
        material: String,
        /// Makes the shape an area light that also keeps its material (pbrt-v4's
        /// `AreaLightSource` on a shape): radiance leaving the front side.
        #[serde(skip_serializing_if = "Option::is_none")]
        emission: Option<Emission>,
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        emission_two_sided: bool,
        /// pbrt-v4's `alpha`: the shape is there with this probability (0: cut away).
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha: Option<f64>,
        /// A texture giving the alpha at each hit instead.
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha_texture: Option<String>,
        /// The media it bounds (see `MediumSides`).
        #[serde(skip_serializing_if = "Option::is_none")]
        medium: Option<MediumSides>,
        #[serde(skip_serializing_if = "Option::is_none")]
        scale: Option<Scale>,
        #[serde(skip_serializing_if = "Option::is_none")]
        rotate: Option<V3>,
        #[serde(skip_serializing_if = "Option::is_none")]
        translate: Option<V3>,
    },
    Triangle {
        vertices: [V3; 3],
        material: String,
        /// Makes the shape an area light that also keeps its material (pbrt-v4's
        /// `AreaLightSource` on a shape): radiance leaving the front side.
        #[serde(skip_serializing_if = "Option::is_none")]
        emission: Option<Emission>,
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        emission_two_sided: bool,
        /// pbrt-v4's `alpha`: the shape is there with this probability (0: cut away).
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha: Option<f64>,
        /// A texture giving the alpha at each hit instead.
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha_texture: Option<String>,
        /// The media it bounds (see `MediumSides`).
        #[serde(skip_serializing_if = "Option::is_none")]
        medium: Option<MediumSides>,
        #[serde(skip_serializing_if = "Option::is_none")]
        scale: Option<Scale>,
        #[serde(skip_serializing_if = "Option::is_none")]
        rotate: Option<V3>,
        #[serde(skip_serializing_if = "Option::is_none")]
        translate: Option<V3>,
    },
    Mesh {
        file: String,
        material: String,
        /// Makes the shape an area light that also keeps its material (pbrt-v4's
        /// `AreaLightSource` on a shape): radiance leaving the front side.
        #[serde(skip_serializing_if = "Option::is_none")]
        emission: Option<Emission>,
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        emission_two_sided: bool,
        /// pbrt-v4's `alpha`: the shape is there with this probability (0: cut away).
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha: Option<f64>,
        /// A texture giving the alpha at each hit instead.
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha_texture: Option<String>,
        /// The media it bounds (see `MediumSides`).
        #[serde(skip_serializing_if = "Option::is_none")]
        medium: Option<MediumSides>,
        #[serde(default = "yes")]
        smooth: bool,
        #[serde(skip_serializing_if = "Option::is_none")]
        scale: Option<Scale>,
        #[serde(skip_serializing_if = "Option::is_none")]
        rotate: Option<V3>,
        #[serde(skip_serializing_if = "Option::is_none")]
        translate: Option<V3>,
    },
    /// pbrt-v4's `curve`: cubic Bezier segments given by 3n + 1 control points (each
    /// segment shares its first point with the one before), for hair, fur and grass.
    Curve {
        points: Vec<V3>,
        /// The width all along (default 1), or `width0` at the start and `width1` at the
        /// end, linear between.
        #[serde(skip_serializing_if = "Option::is_none")]
        width: Option<f64>,
        #[serde(skip_serializing_if = "Option::is_none")]
        width0: Option<f64>,
        #[serde(skip_serializing_if = "Option::is_none")]
        width1: Option<f64>,
        #[serde(default)]
        curve_type: CurveType,
        /// A ribbon's normals, one per segment end (n + 1).
        #[serde(skip_serializing_if = "Option::is_none")]
        normals: Option<Vec<V3>>,
        /// Each segment is cut into 2^split_depth pieces for the BVH (pbrt-v4's
        /// `splitdepth`).
        #[serde(default = "default_split_depth")]
        split_depth: u32,
        material: String,
        /// pbrt-v4's `alpha`: the shape is there with this probability (0: cut away).
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha: Option<f64>,
        /// A texture giving the alpha at each hit instead.
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha_texture: Option<String>,
        #[serde(skip_serializing_if = "Option::is_none")]
        scale: Option<Scale>,
        #[serde(skip_serializing_if = "Option::is_none")]
        rotate: Option<V3>,
        #[serde(skip_serializing_if = "Option::is_none")]
        translate: Option<V3>,
    },
    /// A mesh given inline (what pbrt-v4's `trianglemesh` becomes).
    TriangleMesh {
        positions: Vec<V3>,
        indices: Vec<[u32; 3]>,
        #[serde(skip_serializing_if = "Option::is_none")]
        uvs: Option<Vec<[f64; 2]>>,
        #[serde(skip_serializing_if = "Option::is_none")]
        normals: Option<Vec<V3>>,
        material: String,
        /// Makes the shape an area light that also keeps its material (pbrt-v4's
        /// `AreaLightSource` on a shape): radiance leaving the front side.
        #[serde(skip_serializing_if = "Option::is_none")]
        emission: Option<Emission>,
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        emission_two_sided: bool,
        /// pbrt-v4's `alpha`: the shape is there with this probability (0: cut away).
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha: Option<f64>,
        /// A texture giving the alpha at each hit instead.
        #[serde(skip_serializing_if = "Option::is_none")]
        alpha_texture: Option<String>,
        /// The media it bounds (see `MediumSides`).
        #[serde(skip_serializing_if = "Option::is_none")]
        medium: Option<MediumSides>,
        #[serde(skip_serializing_if = "Option::is_none")]
        scale: Option<Scale>,
        #[serde(skip_serializing_if = "Option::is_none")]
        rotate: Option<V3>,
        #[serde(skip_serializing_if = "Option::is_none")]
        translate: Option<V3>,
    },
}

impl ShapeDesc {
    /// The name of the shape's material.
    pub fn material(&self) -> &str {
        shared_fields!(self, ShapeDesc,
            [Sphere, Quad, Triangle, Mesh, Curve, TriangleMesh] { material, .. } => material)
    }

    /// The media the shape bounds (never for a curve).
    pub fn medium_mut(&mut self) -> Option<&mut Option<MediumSides>> {
        shared_fields!(self, ShapeDesc,
            [Sphere, Quad, Triangle, Mesh, TriangleMesh] { medium, .. } => Some(medium),
            [Curve] => None)
    }

    /// The media the shape bounds.
    pub fn medium(&self) -> Option<&MediumSides> {
        shared_fields!(self, ShapeDesc,
            [Sphere, Quad, Triangle, Mesh, TriangleMesh] { medium, .. } => medium.as_ref(),
            [Curve] => None)
    }

    /// The shape's `alpha` and `alpha_texture`.
    pub fn alpha_mut(&mut self) -> (&mut Option<f64>, &mut Option<String>) {
        shared_fields!(self, ShapeDesc,
            [Sphere, Quad, Triangle, Mesh, Curve, TriangleMesh]
            { alpha, alpha_texture, .. } => (alpha, alpha_texture))
    }

    /// The shape's `alpha` and `alpha_texture`.
    pub fn alpha(&self) -> (Option<f64>, Option<&str>) {
        shared_fields!(self, ShapeDesc,
            [Sphere, Quad, Triangle, Mesh, Curve, TriangleMesh]
            { alpha, alpha_texture, .. } => (*alpha, alpha_texture.as_deref()))
    }
}

fn yes() -> bool {
    true
}

fn default_split_depth() -> u32 {
    3
}

/// pbrt-v4's curve types: `flat` and `cylinder` face the ray (a cylinder shades as a
/// tube), a `ribbon` turns as its normals do.
#[derive(Debug, Deserialize, Serialize, Clone, Copy, Default, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum CurveType {
    #[default]
    Flat,
    Cylinder,
    Ribbon,
}

/// `scale`: one factor or one per axis. Shape transforms apply scale, then `rotate`
/// (degrees about x, then y, then z), then `translate`.
#[derive(Debug, Deserialize, Serialize, Clone, Copy)]
#[serde(untagged)]
pub enum Scale {
    Uniform(f64),
    PerAxis(V3),
}

/// Light given off (a shape's `emission`, a light's `intensity` or `irradiance`): an RGB
/// colour `[r, g, b]`, or a table `{ blackbody = K }` or `{ spectrum = [[nm, value], ...] }`
/// with an optional `luminance` (1 by default): the spectrum scaled to that luminance, as
/// pbrt-v4 normalises light spectra. The spectral mode uses a spectrum whole; RGB renders
/// its colour through the CIE 1931 observer.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Emission {
    Rgb(V3),
    Spectrum(EmissionSpectrum),
}

/// An emission spectrum (see [`Emission`]): `blackbody` or `spectrum`, one of them.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct EmissionSpectrum {
    /// A black body's temperature in kelvin (Planck's law).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blackbody: Option<f64>,
    /// A sampled spectrum's (wavelength nm, value) pairs, wavelengths increasing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spectrum: Option<Vec<[f64; 2]>>,
    #[serde(default = "one")]
    pub luminance: f64,
}

impl From<V3> for Emission {
    fn from(c: V3) -> Emission {
        Emission::Rgb(c)
    }
}

/// By hand rather than `untagged`, so a malformed value says what it should be.
impl<'de> Deserialize<'de> for Emission {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Emission, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = Emission;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an RGB colour [r, g, b] or a table { blackbody = K } or { spectrum = [[nm, value], ...] }")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, seq: A) -> Result<Emission, A::Error> {
                let c = V3::deserialize(serde::de::value::SeqAccessDeserializer::new(seq))?;
                Ok(Emission::Rgb(c))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Emission, A::Error> {
                let s = EmissionSpectrum::deserialize(
                    serde::de::value::MapAccessDeserializer::new(map),
                )?;
                Ok(Emission::Spectrum(s))
            }
        }
        d.deserialize_any(Visit)
    }
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum LightDesc {
    Point {
        position: V3,
        intensity: Emission,
    },
    /// A spot light at `position` pointing at `target`: full intensity inside
    /// `cone_angle - cone_delta`, falling smoothly to zero at `cone_angle` (degrees).
    Spot {
        position: V3,
        target: V3,
        intensity: Emission,
        #[serde(default = "default_cone")]
        cone_angle: f64,
        #[serde(default = "default_cone_delta")]
        cone_delta: f64,
    },
    /// A distant (directional) light: light travelling along `direction`, with irradiance
    /// `irradiance` on a surface facing it.
    Distant {
        direction: V3,
        irradiance: Emission,
    },
}

fn default_cone() -> f64 {
    30.0
}
fn default_cone_delta() -> f64 {
    5.0
}
