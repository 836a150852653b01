//! Textures: a checkerboard and image maps, looked up by surface (u, v) through pbrt-v4's
//! uv mapping `s = uscale u + udelta`, `t = vscale v + vdelta`. Image maps repeat, are
//! looked up at (s, 1 - t) as pbrt-v4 does (row 0 at the top), and use the nearest texel.
//!
//! A texture gives a colour (`eval`, for reflectances) or a number (`eval_float`, for
//! roughness, mix amounts and alpha cut-outs). As a number, an image is its alpha channel
//! when it has one that is not all ones, else the mean of its red, green and blue, as
//! pbrt-v4's bilinear float lookup reads it; a checkerboard is the mean of its colour.

use glam::{Vec2, Vec3A};

#[derive(Clone, Debug)]
pub struct UvMapping {
    pub su: f32,
    pub sv: f32,
    pub du: f32,
    pub dv: f32,
}

impl UvMapping {
    #[inline]
    fn map(&self, uv: Vec2) -> Vec2 {
        Vec2::new(self.su * uv.x + self.du, self.sv * uv.y + self.dv)
    }
}

#[derive(Clone, Debug)]
pub enum Texture {
    Checkerboard {
        even: Vec3A,
        odd: Vec3A,
        mapping: UvMapping,
    },
    Image {
        width: usize,
        height: usize,
        pixels: Vec<Vec3A>,
        /// Per-texel alpha, or empty when the image has none (or it is all ones).
        alpha: Vec<f32>,
        scale: f32,
        /// pbrt-v4's `invert`: 1 - scale v, clamped at zero.
        invert: bool,
        mapping: UvMapping,
    },
}

impl Texture {
    #[inline]
    pub fn eval(&self, uv: Vec2) -> Vec3A {
        match self {
            Texture::Checkerboard { even, odd, mapping } => {
                let st = mapping.map(uv);
                let k = st.x.floor() as i64 + st.y.floor() as i64;
                if k.rem_euclid(2) == 0 {
                    *even
                } else {
                    *odd
                }
            }
            Texture::Image {
                pixels,
                scale,
                invert,
                ..
            } => {
                let v = pixels[self.texel(uv)] * *scale;
                if *invert {
                    (Vec3A::ONE - v).max(Vec3A::ZERO)
                } else {
                    v
                }
            }
        }
    }

    /// The texture as a number at `uv` (see the module's notes).
    pub fn eval_float(&self, uv: Vec2) -> f32 {
        let mean = |c: Vec3A| (c.x + c.y + c.z) * (1.0 / 3.0);
        match self {
            Texture::Checkerboard { .. } => mean(self.eval(uv)),
            Texture::Image {
                pixels,
                alpha,
                scale,
                invert,
                ..
            } => {
                let i = self.texel(uv);
                let v = *scale * alpha.get(i).copied().unwrap_or_else(|| mean(pixels[i]));
                if *invert {
                    (1.0 - v).max(0.0)
                } else {
                    v
                }
            }
        }
    }

    /// The index of an image's texel at `uv` (0 for a checkerboard).
    #[inline]
    fn texel(&self, uv: Vec2) -> usize {
        let Texture::Image {
            width,
            height,
            mapping,
            ..
        } = self
        else {
            return 0;
        };
        let st = mapping.map(uv);
        let s = st.x.rem_euclid(1.0);
        let t = (1.0 - st.y).rem_euclid(1.0);
        let x = ((s * *width as f32) as usize).min(width - 1);
        let y = ((t * *height as f32) as usize).min(height - 1);
        y * width + x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkerboard_alternates() {
        let t = Texture::Checkerboard {
            even: Vec3A::ONE,
            odd: Vec3A::ZERO,
            mapping: UvMapping {
                su: 4.0,
                sv: 4.0,
                du: 0.0,
                dv: 0.0,
            },
        };
        assert_eq!(t.eval(Vec2::new(0.1, 0.1)), Vec3A::ONE);
        assert_eq!(t.eval(Vec2::new(0.3, 0.1)), Vec3A::ZERO);
        assert_eq!(t.eval(Vec2::new(0.3, 0.3)), Vec3A::ONE);
    }

    #[test]
    fn image_rows_start_at_the_top() {
        let t = Texture::Image {
            width: 1,
            height: 2,
            pixels: vec![Vec3A::X, Vec3A::Y],
            alpha: Vec::new(),
            scale: 1.0,
            invert: false,
            mapping: UvMapping {
                su: 1.0,
                sv: 1.0,
                du: 0.0,
                dv: 0.0,
            },
        };
        // v near 1 is the top row.
        assert_eq!(t.eval(Vec2::new(0.5, 0.9)), Vec3A::X);
        assert_eq!(t.eval(Vec2::new(0.5, 0.1)), Vec3A::Y);
    }

    fn two_texels(alpha: Vec<f32>, invert: bool) -> Texture {
        Texture::Image {
            width: 2,
            height: 1,
            pixels: vec![Vec3A::new(0.3, 0.6, 0.9), Vec3A::splat(0.25)],
            alpha,
            scale: 2.0,
            invert,
            mapping: UvMapping {
                su: 1.0,
                sv: 1.0,
                du: 0.0,
                dv: 0.0,
            },
        }
    }

    #[test]
    fn as_a_number_an_image_is_its_alpha_or_its_mean_scaled_and_maybe_inverted() {
        let (left, right) = (Vec2::new(0.25, 0.5), Vec2::new(0.75, 0.5));
        let plain = two_texels(Vec::new(), false);
        assert!((plain.eval_float(left) - 1.2).abs() < 1e-6);
        assert!((plain.eval_float(right) - 0.5).abs() < 1e-6);
        let cut = two_texels(vec![0.0, 0.4], false);
        assert_eq!(cut.eval_float(left), 0.0);
        assert!((cut.eval_float(right) - 0.8).abs() < 1e-6);
        let inverted = two_texels(Vec::new(), true);
        assert_eq!(inverted.eval_float(left), 0.0);
        assert!((inverted.eval_float(right) - 0.5).abs() < 1e-6);
        let c = inverted.eval(left);
        assert!(
            (c - Vec3A::new(0.4, 0.0, 0.0)).abs().max_element() < 1e-6,
            "{c}"
        );
        let board = Texture::Checkerboard {
            even: Vec3A::new(0.0, 0.3, 0.6),
            odd: Vec3A::ZERO,
            mapping: UvMapping {
                su: 1.0,
                sv: 1.0,
                du: 0.0,
                dv: 0.0,
            },
        };
        assert!((board.eval_float(left) - 0.3).abs() < 1e-6);
    }
}
