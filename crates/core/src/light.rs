//! Lights: emissive shapes (area lights), point lights and the environment, with the
//! sampling routines next-event estimation uses and the pdfs that MIS needs.

use crate::geometry::{Geometry, Sphere, Triangle};
use crate::math::{self, luminance, PI};
use crate::sampling::{uniform_cone, uniform_triangle, Distribution1D};
use glam::{Vec2, Vec3A};

/// Fraction of a shadow ray's length left unchecked at the light end, relative to the
/// distance (pbrt-v4's `ShadowEpsilon`), so the light's own surface does not occlude it.
const SHADOW_EPSILON: f32 = 1e-4;

#[derive(Clone, Debug)]
pub enum Light {
    /// An emissive triangle (index into `Geometry::triangles`).
    Triangle {
        index: u32,
        radiance: Vec3A,
        two_sided: bool,
    },
    /// An emissive sphere; it emits outward.
    Sphere {
        index: u32,
        radiance: Vec3A,
    },
    Point {
        position: Vec3A,
        intensity: Vec3A,
    },
    /// A spot light (pbrt-v4's): `intensity` inside the cone of cosine `cos_falloff_start`,
    /// a smoothstep down to zero at `cos_total`.
    Spot {
        position: Vec3A,
        direction: Vec3A,
        intensity: Vec3A,
        cos_total: f32,
        cos_falloff_start: f32,
    },
    /// Parallel light travelling along `direction` with irradiance `irradiance`.
    Distant {
        direction: Vec3A,
        irradiance: Vec3A,
    },
    /// The scene's environment, when next-event estimation samples it.
    Environment,
}

/// The environment: what a ray that leaves the scene sees.
#[derive(Clone, Debug)]
pub enum Environment {
    Constant(Vec3A),
    Map(EnvMap),
}

impl Environment {
    #[inline]
    pub fn radiance(&self, d: Vec3A) -> Vec3A {
        match self {
            Environment::Constant(c) => *c,
            Environment::Map(m) => m.lookup(d),
        }
    }
}

/// How an environment image covers the sphere of directions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum EnvLayout {
    /// Latitude-longitude: the top row is +y (map space), the centre column looks along +z.
    #[default]
    Equirect,
    /// pbrt-v4's equal-area octahedral square (Clarberg's mapping), +z up in map space.
    Octahedral,
}

/// An environment map: an image over the sphere of directions, importance-sampled by
/// luminance. `from_world` turns world directions into map space.
#[derive(Clone, Debug)]
pub struct EnvMap {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<Vec3A>,
    pub scale: f32,
    pub layout: EnvLayout,
    pub from_world: glam::Mat3A,
    marginal: Distribution1D,
    conditional: Vec<Distribution1D>,
    average: Vec3A,
}

impl EnvMap {
    /// `from_world`: the rotation from world to map directions (orthonormal).
    pub fn new(
        width: usize,
        height: usize,
        pixels: Vec<Vec3A>,
        scale: f32,
        layout: EnvLayout,
        from_world: glam::Mat3A,
    ) -> Self {
        let mut conditional = Vec::with_capacity(height);
        let mut row_weight = Vec::with_capacity(height);
        let mut sum = Vec3A::ZERO;
        let mut norm = 0.0f32;
        for y in 0..height {
            // Equirect rows shrink towards the poles; octahedral texels are equal-area.
            let w = match layout {
                EnvLayout::Equirect => math::sin(PI * (y as f32 + 0.5) / height as f32),
                EnvLayout::Octahedral => 1.0,
            };
            let row: Vec<f32> = (0..width)
                .map(|x| {
                    let c = pixels[y * width + x];
                    sum += c * w;
                    norm += w;
                    luminance(c).max(0.0) * w
                })
                .collect();
            let d = Distribution1D::new(&row);
            row_weight.push(d.integral);
            conditional.push(d);
        }
        EnvMap {
            width,
            height,
            pixels,
            scale,
            layout,
            from_world,
            marginal: Distribution1D::new(&row_weight),
            conditional,
            average: sum / norm.max(1e-20) * scale,
        }
    }

    /// Map-space direction to image coordinates in [0, 1)^2 (v down).
    #[inline]
    fn dir_to_uv(&self, d: Vec3A) -> Vec2 {
        match self.layout {
            EnvLayout::Equirect => {
                let phi = math::atan2(d.x, d.z);
                let u = (phi / (2.0 * PI) + 0.5).rem_euclid(1.0);
                let v = math::acos(d.y) / PI;
                Vec2::new(u, v)
            }
            EnvLayout::Octahedral => equal_area_sphere_to_square(d),
        }
    }

    /// Image coordinates to a map-space direction and the Jacobian factor of the layout
    /// (sin(theta) for equirect, 1 for octahedral).
    #[inline]
    fn uv_to_dir(&self, uv: Vec2) -> (Vec3A, f32) {
        match self.layout {
            EnvLayout::Equirect => {
                let phi = (uv.x - 0.5) * 2.0 * PI;
                let theta = uv.y * PI;
                let (st, ct) = math::sin_cos(theta);
                let (sp, cp) = math::sin_cos(phi);
                (Vec3A::new(st * sp, ct, st * cp), st)
            }
            EnvLayout::Octahedral => (equal_area_square_to_sphere(uv), 1.0),
        }
    }

    /// Solid-angle pdf from an image-space pdf.
    #[inline]
    fn pdf_factor(&self, jac: f32) -> f32 {
        match self.layout {
            EnvLayout::Equirect => {
                if jac <= 0.0 {
                    0.0
                } else {
                    1.0 / (2.0 * PI * PI * jac)
                }
            }
            EnvLayout::Octahedral => 1.0 / (4.0 * PI),
        }
    }

    #[inline]
    fn texel(&self, uv: Vec2) -> (usize, usize) {
        let x = ((uv.x * self.width as f32) as usize).min(self.width - 1);
        let y = ((uv.y * self.height as f32) as usize).min(self.height - 1);
        (x, y)
    }

    #[inline]
    pub fn lookup(&self, d: Vec3A) -> Vec3A {
        let (x, y) = self.texel(self.dir_to_uv(self.from_world * d));
        self.pixels[y * self.width + x] * self.scale
    }

    /// Samples a world direction proportional to luminance (times the layout's area
    /// element); returns (dir, pdf in solid angle).
    #[inline]
    pub fn sample(&self, u: Vec2) -> Option<(Vec3A, f32)> {
        let (v, pdf_v, row) = self.marginal.sample_continuous(u.y);
        let (uu, pdf_u, _) = self.conditional[row].sample_continuous(u.x);
        let (d, jac) = self.uv_to_dir(Vec2::new(uu, v));
        let pdf = pdf_u * pdf_v * self.pdf_factor(jac);
        (pdf > 0.0).then(|| (self.from_world.transpose() * d, pdf))
    }

    #[inline]
    pub fn pdf(&self, d: Vec3A) -> f32 {
        let local = self.from_world * d;
        let uv = self.dir_to_uv(local);
        let jac = match self.layout {
            EnvLayout::Equirect => math::sin(uv.y * PI),
            EnvLayout::Octahedral => 1.0,
        };
        let (x, y) = self.texel(uv);
        let c = &self.conditional[y];
        let pdf_u = if c.integral > 0.0 {
            c.func[x] / c.integral
        } else {
            1.0
        };
        let pdf_v = if self.marginal.integral > 0.0 {
            self.marginal.func[y] / self.marginal.integral
        } else {
            1.0
        };
        pdf_u * pdf_v * self.pdf_factor(jac)
    }
}

/// pbrt-v4's `EqualAreaSquareToSphere` (Clarberg 2008).
#[inline]
pub fn equal_area_square_to_sphere(p: Vec2) -> Vec3A {
    let u = 2.0 * p.x - 1.0;
    let v = 2.0 * p.y - 1.0;
    let up = u.abs();
    let vp = v.abs();
    let signed_distance = 1.0 - (up + vp);
    let d = signed_distance.abs();
    let r = 1.0 - d;
    let phi = if r == 0.0 { 1.0 } else { (vp - up) / r + 1.0 } * PI / 4.0;
    let z = (1.0 - r * r).copysign(signed_distance);
    let (sp, cp) = math::sin_cos(phi);
    let k = r * math::safe_sqrt(2.0 - r * r);
    Vec3A::new(cp.copysign(u) * k, sp.copysign(v) * k, z)
}

/// pbrt-v4's `EqualAreaSphereToSquare`, its inverse.
#[inline]
pub fn equal_area_sphere_to_square(d: Vec3A) -> Vec2 {
    let (x, y, z) = (d.x.abs(), d.y.abs(), d.z.abs());
    let r = math::safe_sqrt(1.0 - z);
    let a = x.max(y);
    let b = if a == 0.0 { 0.0 } else { x.min(y) / a };
    let mut phi = libm::atanf(b) * 2.0 / PI;
    if x < y {
        phi = 1.0 - phi;
    }
    let mut v = phi * r;
    let mut u = r - v;
    if d.z < 0.0 {
        std::mem::swap(&mut u, &mut v);
        u = 1.0 - u;
        v = 1.0 - v;
    }
    u = u.copysign(d.x);
    v = v.copysign(d.y);
    Vec2::new((u + 1.0) * 0.5, (v + 1.0) * 0.5)
}

/// A sampled light contribution at a shading point.
pub struct LightSample {
    pub li: Vec3A,
    pub wi: Vec3A,
    /// Length of the shadow ray (infinite for the environment).
    pub t_max: f32,
    /// Solid-angle pdf including the light selection probability.
    pub pdf: f32,
    pub delta: bool,
}

/// The lights of a scene and the distribution that chooses among them (by power).
#[derive(Clone, Debug, Default)]
pub struct Lights {
    pub lights: Vec<Light>,
    select: Option<Distribution1D>,
    /// Each light's emission spectrum as an index into `spectra` (`NO_SPECTRUM`: none);
    /// empty when no light has one. See [`Lights::with_spectra`].
    spectrum_of: Vec<u32>,
    spectra: Vec<crate::spectrum::Dense>,
    /// A constant environment's emission spectrum, alike.
    environment_spectrum: Option<crate::spectrum::Dense>,
}

/// No emission spectrum: the light's RGB is all there is.
pub const NO_SPECTRUM: u32 = u32::MAX;

/// The light index that stands for the environment, whether or not next-event
/// estimation samples it (see [`Lights::spectrum`]).
pub const ENVIRONMENT: usize = usize::MAX;

impl Lights {
    /// The lights with emission spectra, which the spectral mode uses whole instead of
    /// lifting their RGB: light `i`'s is `spectra[spectrum_of[i]]` (none for
    /// `NO_SPECTRUM` or past the end), scaled per unit luminance of the light's RGB, so
    /// that a light's radiance `rgb` in a direction is `spectrum * luminance(rgb)` there.
    pub fn with_spectra(
        mut self,
        spectrum_of: Vec<u32>,
        spectra: Vec<crate::spectrum::Dense>,
    ) -> Lights {
        self.spectrum_of = spectrum_of;
        self.spectra = spectra;
        self
    }

    /// The constant environment's emission spectrum (see `with_spectra`).
    pub fn with_environment_spectrum(mut self, s: Option<crate::spectrum::Dense>) -> Lights {
        self.environment_spectrum = s;
        self
    }

    /// Light `i`'s emission spectrum, if it has one (see `with_spectra`); the
    /// environment's for `ENVIRONMENT` or the environment's entry.
    #[inline]
    pub fn spectrum(&self, i: usize) -> Option<&crate::spectrum::Dense> {
        if i == ENVIRONMENT || matches!(self.lights.get(i), Some(Light::Environment)) {
            return self.environment_spectrum.as_ref();
        }
        let s = *self.spectrum_of.get(i)?;
        self.spectra.get(s as usize)
    }

    pub fn new(lights: Vec<Light>, geom: &Geometry, env: Option<&Environment>) -> Lights {
        let radius = {
            let b = geom.bounds();
            if b.is_empty() {
                1.0
            } else {
                ((b.max - b.min).length() * 0.5).max(1e-3)
            }
        };
        let power: Vec<f32> = lights
            .iter()
            .map(|l| match l {
                Light::Triangle {
                    index,
                    radiance,
                    two_sided,
                } => {
                    let a = geom.triangles[*index as usize].area();
                    luminance(*radiance) * a * PI * if *two_sided { 2.0 } else { 1.0 }
                }
                Light::Sphere { index, radiance } => {
                    luminance(*radiance) * geom.spheres[*index as usize].area() * PI
                }
                Light::Point { intensity, .. } => 4.0 * PI * luminance(*intensity),
                Light::Spot {
                    intensity,
                    cos_total,
                    cos_falloff_start,
                    ..
                } => {
                    2.0 * PI * luminance(*intensity) * (1.0 - 0.5 * (cos_total + cos_falloff_start))
                }
                Light::Distant { irradiance, .. } => PI * radius * radius * luminance(*irradiance),
                Light::Environment => {
                    let avg = match env {
                        Some(Environment::Constant(c)) => *c,
                        Some(Environment::Map(m)) => m.average,
                        None => Vec3A::ZERO,
                    };
                    PI * radius * radius * luminance(avg)
                }
            })
            .map(|p| if p.is_finite() { p.max(0.0) } else { 0.0 })
            .collect();
        let select = if power.iter().any(|&p| p > 0.0) {
            Some(Distribution1D::new(&power))
        } else {
            None
        };
        Lights {
            lights,
            select,
            ..Lights::default()
        }
    }

    /// No light can be sampled: next-event estimation is skipped entirely.
    pub fn is_empty(&self) -> bool {
        self.select.is_none()
    }

    #[inline]
    pub fn selection_pdf(&self, i: usize) -> f32 {
        self.select.as_ref().map_or(0.0, |d| d.discrete_pdf(i))
    }

    /// Samples one light at point `p`: the sample and which light it is.
    #[inline]
    pub fn sample(
        &self,
        geom: &Geometry,
        env: Option<&Environment>,
        p: Vec3A,
        u_select: f32,
        u: Vec2,
    ) -> Option<(LightSample, usize)> {
        let select = self.select.as_ref()?;
        let (i, p_sel) = select.sample_discrete(u_select);
        if p_sel == 0.0 {
            return None;
        }
        let mut s = match &self.lights[i] {
            Light::Triangle {
                index,
                radiance,
                two_sided,
            } => sample_triangle(
                &geom.triangles[*index as usize],
                *radiance,
                *two_sided,
                p,
                u,
            )?,
            Light::Sphere { index, radiance } => {
                sample_sphere(&geom.spheres[*index as usize], *radiance, p, u)?
            }
            Light::Point {
                position,
                intensity,
            } => sample_point(*position, *intensity, p)?,
            Light::Spot {
                position,
                direction,
                intensity,
                cos_total,
                cos_falloff_start,
            } => {
                let mut s = sample_point(*position, *intensity, p)?;
                let falloff = smoothstep(*cos_total, *cos_falloff_start, (-s.wi).dot(*direction));
                if falloff == 0.0 {
                    return None;
                }
                s.li *= falloff;
                s
            }
            Light::Distant {
                direction,
                irradiance,
            } => LightSample {
                li: *irradiance,
                wi: -*direction,
                t_max: f32::INFINITY,
                pdf: 1.0,
                delta: true,
            },
            Light::Environment => match env? {
                Environment::Constant(c) => {
                    let wi = crate::sampling::uniform_sphere(u);
                    LightSample {
                        li: *c,
                        wi,
                        t_max: f32::INFINITY,
                        pdf: 1.0 / (4.0 * PI),
                        delta: false,
                    }
                }
                Environment::Map(m) => {
                    let (wi, pdf) = m.sample(u)?;
                    LightSample {
                        li: m.lookup(wi),
                        wi,
                        t_max: f32::INFINITY,
                        pdf,
                        delta: false,
                    }
                }
            },
        };
        s.pdf *= p_sel;
        Some((s, i))
    }

    /// Solid-angle pdf that `sample` would produce direction `wi` from `p` towards light
    /// `i`, hit at distance `t` on a surface with normal `n` (for MIS of BSDF samples).
    // Plain arguments rather than a packed struct: this runs once per bounce in the hot loop.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn pdf(
        &self,
        geom: &Geometry,
        env: Option<&Environment>,
        i: usize,
        p: Vec3A,
        wi: Vec3A,
        t: f32,
        n: Vec3A,
    ) -> f32 {
        let p_sel = self.selection_pdf(i);
        if p_sel == 0.0 {
            return 0.0;
        }
        let pdf = match &self.lights[i] {
            Light::Triangle { index, .. } => {
                let a = geom.triangles[*index as usize].area();
                let cos = n.dot(wi).abs();
                if cos == 0.0 || a == 0.0 {
                    0.0
                } else {
                    t * t / (cos * a)
                }
            }
            Light::Sphere { index, .. } => {
                let s = &geom.spheres[*index as usize];
                sphere_pdf(s, p, wi, t, n)
            }
            Light::Point { .. } | Light::Spot { .. } | Light::Distant { .. } => 0.0,
            Light::Environment => match env {
                Some(Environment::Constant(_)) => 1.0 / (4.0 * PI),
                Some(Environment::Map(m)) => m.pdf(wi),
                None => 0.0,
            },
        };
        pdf * p_sel
    }

    /// Index of the environment in the light list, if NEE samples it.
    pub fn environment_index(&self) -> Option<usize> {
        self.lights
            .iter()
            .position(|l| matches!(l, Light::Environment))
    }
}

/// A point source of `intensity` at `position` seen from `p`: radiance over distance squared.
#[inline]
fn sample_point(position: Vec3A, intensity: Vec3A, p: Vec3A) -> Option<LightSample> {
    let d = position - p;
    let d2 = d.length_squared();
    if d2 == 0.0 {
        return None;
    }
    let dist = d2.sqrt();
    Some(LightSample {
        li: intensity / d2,
        wi: d / dist,
        t_max: dist * (1.0 - SHADOW_EPSILON),
        pdf: 1.0,
        delta: true,
    })
}

#[inline]
fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    if a == b {
        return if x < a { 0.0 } else { 1.0 };
    }
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[inline]
fn sample_triangle(
    tri: &Triangle,
    radiance: Vec3A,
    two_sided: bool,
    p: Vec3A,
    u: Vec2,
) -> Option<LightSample> {
    let (b0, b1, b2) = uniform_triangle(u);
    let q = tri.p[0] * b0 + tri.p[1] * b1 + tri.p[2] * b2;
    let n = (tri.p[1] - tri.p[0]).cross(tri.p[2] - tri.p[0]);
    let area2 = n.length();
    if area2 == 0.0 {
        return None;
    }
    let n = n / area2;
    let d = q - p;
    let d2 = d.length_squared();
    if d2 == 0.0 {
        return None;
    }
    let dist = d2.sqrt();
    let wi = d / dist;
    let cos_l = -n.dot(wi);
    if cos_l <= 0.0 && !two_sided || cos_l == 0.0 {
        return None;
    }
    let pdf = d2 / (cos_l.abs() * 0.5 * area2);
    Some(LightSample {
        li: radiance,
        wi,
        t_max: dist * (1.0 - SHADOW_EPSILON),
        pdf,
        delta: false,
    })
}

/// 1 - cos(theta_max) of the cone a sphere subtends, accurate for tiny angles.
#[inline]
fn one_minus_cos_max(sin2: f32) -> f32 {
    if sin2 < 1e-4 {
        // 1 - sqrt(1 - x) = x/2 + x^2/8 + ...
        sin2 * 0.5 + sin2 * sin2 * 0.125
    } else {
        1.0 - math::safe_sqrt(1.0 - sin2)
    }
}

#[inline]
fn sample_sphere(s: &Sphere, radiance: Vec3A, p: Vec3A, u: Vec2) -> Option<LightSample> {
    let to_c = s.center - p;
    let dc2 = to_c.length_squared();
    let r2 = s.radius * s.radius;
    if dc2 <= r2 * 1.0001 {
        // Inside (or on) the sphere: sample its area uniformly.
        let n = crate::sampling::uniform_sphere(u);
        let q = s.center + n * s.radius;
        let d = q - p;
        let d2 = d.length_squared();
        if d2 == 0.0 {
            return None;
        }
        let dist = d2.sqrt();
        let wi = d / dist;
        let cos = n.dot(wi).abs();
        if cos == 0.0 {
            return None;
        }
        return Some(LightSample {
            li: radiance,
            wi,
            t_max: dist * (1.0 - SHADOW_EPSILON),
            pdf: d2 / (cos * s.area()),
            delta: false,
        });
    }
    let dc = dc2.sqrt();
    let axis = to_c / dc;
    let sin2 = r2 / dc2;
    let omc = one_minus_cos_max(sin2);
    let wi = uniform_cone(u, 1.0 - omc, axis);
    let ray = crate::geometry::Ray {
        o: p,
        d: wi,
        time: 0.0,
    };
    let t = s.intersect(&ray, f32::INFINITY).unwrap_or(dc - s.radius);
    Some(LightSample {
        li: radiance,
        wi,
        t_max: t * (1.0 - SHADOW_EPSILON),
        pdf: 1.0 / (2.0 * PI * omc),
        delta: false,
    })
}

#[inline]
fn sphere_pdf(s: &Sphere, p: Vec3A, wi: Vec3A, t: f32, n: Vec3A) -> f32 {
    let dc2 = (s.center - p).length_squared();
    let r2 = s.radius * s.radius;
    if dc2 <= r2 * 1.0001 {
        let cos = n.dot(wi).abs();
        if cos == 0.0 {
            return 0.0;
        }
        return t * t / (cos * s.area());
    }
    1.0 / (2.0 * PI * one_minus_cos_max(r2 / dc2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_area_mapping_round_trips() {
        for i in 0..200 {
            let u = Vec2::new(
                (i % 20) as f32 / 20.0 + 0.025,
                (i / 20) as f32 / 10.0 + 0.05,
            );
            let d = equal_area_square_to_sphere(u);
            assert!((d.length() - 1.0).abs() < 1e-5);
            let back = equal_area_sphere_to_square(d);
            assert!((back - u).length() < 1e-4, "{u} -> {d} -> {back}");
        }
    }
}
