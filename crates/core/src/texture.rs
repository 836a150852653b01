//! Textures: a checkerboard and image maps, looked up by surface (u, v) through pbrt-v4's
//! uv mapping `s = uscale u + udelta`, `t = vscale v + vdelta`. Image maps repeat, are
//! looked up at (s, 1 - t) as pbrt-v4 does (row 0 at the top), interpolated bilinearly
//! between texel centres (wrapping around) as pbrt-v4's default filter does.
//!
//! A `mix` blends two inputs (constants or textures) by an amount (a constant or a
//! texture read as a number), as pbrt-v4's mix texture does.
//!
//! A texture gives a colour (`eval`, for reflectances) or a number (`eval_float`, for
//! roughness, mix amounts, alpha cut-outs and bump maps). As a number, an image is its alpha
//! channel when it has one that is not all ones, else the mean of its red, green and blue;
//! a checkerboard is the mean of its colour.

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

/// One input of a mix texture: a constant (a colour; as a number, its mean) or a texture.
#[derive(Clone, Debug)]
pub enum MixInput {
    Constant(Vec3A),
    Texture(std::sync::Arc<Texture>),
}

impl MixInput {
    fn eval(&self, uv: Vec2) -> Vec3A {
        match self {
            MixInput::Constant(c) => *c,
            MixInput::Texture(t) => t.eval(uv),
        }
    }

    fn eval_float(&self, uv: Vec2) -> f32 {
        match self {
            MixInput::Constant(c) => (c.x + c.y + c.z) * (1.0 / 3.0),
            MixInput::Texture(t) => t.eval_float(uv),
        }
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
    /// pbrt-v4's `mix`: (1 - amount) tex1 + amount tex2, `amount` read as a number (not
    /// clamped, as pbrt-v4 does not clamp it); each input is looked up through its own
    /// mapping.
    Mix {
        inputs: Box<[MixInput; 2]>,
        amount: MixInput,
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
                let v = self.bilinear(uv, |i| pixels[i]) * *scale;
                if *invert {
                    (Vec3A::ONE - v).max(Vec3A::ZERO)
                } else {
                    v
                }
            }
            Texture::Mix { inputs, amount } => {
                let a = amount.eval_float(uv);
                // pbrt-v4 skips the input whose weight is zero.
                let t1 = if a != 1.0 {
                    inputs[0].eval(uv)
                } else {
                    Vec3A::ZERO
                };
                let t2 = if a != 0.0 {
                    inputs[1].eval(uv)
                } else {
                    Vec3A::ZERO
                };
                t1 * (1.0 - a) + t2 * a
            }
        }
    }

    /// The texture as a number at `uv` (see the module's notes).
    pub fn eval_float(&self, uv: Vec2) -> f32 {
        let mean = |c: Vec3A| (c.x + c.y + c.z) * (1.0 / 3.0);
        match self {
            Texture::Checkerboard { .. } => mean(self.eval(uv)),
            Texture::Mix { inputs, amount } => {
                let a = amount.eval_float(uv);
                let t1 = if a != 1.0 {
                    inputs[0].eval_float(uv)
                } else {
                    0.0
                };
                let t2 = if a != 0.0 {
                    inputs[1].eval_float(uv)
                } else {
                    0.0
                };
                (1.0 - a) * t1 + a * t2
            }
            Texture::Image {
                pixels,
                alpha,
                scale,
                invert,
                ..
            } => {
                let at = |i: usize| alpha.get(i).copied().unwrap_or_else(|| mean(pixels[i]));
                let v = *scale * self.bilinear(uv, at);
                if *invert {
                    (1.0 - v).max(0.0)
                } else {
                    v
                }
            }
        }
    }

    /// pbrt-v4's bump mapping: the shading normal `ns` (on the side of the geometric normal
    /// `ng`) of a surface with derivatives `t`, displaced along `ns` by this texture read
    /// as a number; the texture's derivatives are differences over 0.0005 in u and in v.
    pub fn bump(&self, uv: Vec2, t: &crate::geometry::Tangents, ns: Vec3A, ng: Vec3A) -> Vec3A {
        const D: f32 = 0.0005;
        let d = self.eval_float(uv);
        let du = (self.eval_float(uv + Vec2::new(D, 0.0)) - d) / D;
        let dv = (self.eval_float(uv + Vec2::new(0.0, D)) - d) / D;
        let dpdu = t.dpdu + ns * du + t.dndu * d;
        let dpdv = t.dpdv + ns * dv + t.dndv * d;
        let n = dpdu.cross(dpdv);
        let len = n.length();
        if !(len > 0.0 && len.is_finite()) {
            return ns;
        }
        let n = n / len;
        if n.dot(ng) < 0.0 {
            -n
        } else {
            n
        }
    }

    /// An image's value at `uv` from its texels' values `at(index)`, interpolated
    /// bilinearly between texel centres (at (i + 0.5) / width) and wrapping around, as
    /// pbrt-v4's default filter does; t = 1 - st.y puts row 0 at the top.
    #[inline]
    fn bilinear<T>(&self, uv: Vec2, at: impl Fn(usize) -> T) -> T
    where
        T: Copy + std::ops::Mul<f32, Output = T> + std::ops::Add<Output = T>,
    {
        let Texture::Image {
            width,
            height,
            mapping,
            ..
        } = self
        else {
            return at(0);
        };
        let st = mapping.map(uv);
        let x = st.x * *width as f32 - 0.5;
        let y = (1.0 - st.y) * *height as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (dx, dy) = (x - x0, y - y0);
        // Far outside, or NaN, the texel is still one of the image's.
        let wrap = |k: f32, n: usize| {
            let k = if k.is_finite() { k % n as f32 } else { 0.0 };
            (k as i64).rem_euclid(n as i64) as usize
        };
        let (xa, xb) = (wrap(x0, *width), wrap(x0 + 1.0, *width));
        let (ya, yb) = (wrap(y0, *height), wrap(y0 + 1.0, *height));
        let row = |y: usize| at(y * width + xa) * (1.0 - dx) + at(y * width + xb) * dx;
        row(ya) * (1.0 - dy) + row(yb) * dy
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
        // v = 0.75, the top row's centre, is the top row; v = 0.25 the bottom one's.
        assert_eq!(t.eval(Vec2::new(0.5, 0.75)), Vec3A::X);
        assert_eq!(t.eval(Vec2::new(0.5, 0.25)), Vec3A::Y);
        // Colours are bilinear between texel centres, as numbers are: halfway at v = 0.5,
        // and wrapping around at v = 0 (between the bottom row and the top one).
        for v in [0.5, 0.0] {
            let c = t.eval(Vec2::new(0.5, v));
            assert!(
                (c - Vec3A::new(0.5, 0.5, 0.0)).abs().max_element() < 1e-6,
                "{c}"
            );
        }
        let c = t.eval(Vec2::new(0.5, 0.625));
        assert!(
            (c - Vec3A::new(0.75, 0.25, 0.0)).abs().max_element() < 1e-6,
            "{c}"
        );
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
        // At texel centres the bilinear lookup is the texel.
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
        // Halfway between the centres, the mean of the two; past the last, wrapping to the
        // first.
        let mid = plain.eval_float(Vec2::new(0.5, 0.5));
        assert!((mid - 0.85).abs() < 1e-6, "{mid}");
        let edge = plain.eval_float(Vec2::new(0.0, 0.5));
        assert!((edge - 0.85).abs() < 1e-6, "{edge}");
    }

    #[test]
    fn a_bump_tilts_the_normal_by_the_displacements_slope() {
        // A ramp d = 0.4 u (8 texels, linear between their centres) on the plane z = 0
        // with dp/du = 2 x, dp/dv = 2 y: the bumped dp/du is 2 x + 0.4 z, so the normal is
        // (-0.4, 0, 2), normalized.
        let n = 8;
        let ramp = Texture::Image {
            width: n,
            height: 1,
            pixels: (0..n)
                .map(|i| Vec3A::splat(0.4 * (i as f32 + 0.5) / n as f32))
                .collect(),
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
        let t = crate::geometry::Tangents {
            dpdu: Vec3A::X * 2.0,
            dpdv: Vec3A::Y * 2.0,
            dndu: Vec3A::ZERO,
            dndv: Vec3A::ZERO,
        };
        let got = ramp.bump(Vec2::new(0.4, 0.5), &t, Vec3A::Z, Vec3A::Z);
        let want = Vec3A::new(-0.4, 0.0, 2.0).normalize();
        assert!((got - want).abs().max_element() < 1e-3, "{got} vs {want}");
        // Facing the geometric normal's side whichever way the tangents turn.
        let flipped = crate::geometry::Tangents { dpdv: -t.dpdv, ..t };
        let got = ramp.bump(Vec2::new(0.4, 0.5), &flipped, Vec3A::Z, Vec3A::Z);
        assert!(
            got.z > 0.0 && (got - want).abs().max_element() < 1e-3,
            "{got}"
        );
    }

    #[test]
    fn a_mix_blends_its_inputs_by_the_amount_as_pbrt_v4s_mix_texture() {
        let board = std::sync::Arc::new(Texture::Checkerboard {
            even: Vec3A::new(1.0, 0.0, 0.0),
            odd: Vec3A::new(0.0, 0.0, 1.0),
            mapping: UvMapping {
                su: 2.0,
                sv: 2.0,
                du: 0.0,
                dv: 0.0,
            },
        });
        let mix = |amount: MixInput| Texture::Mix {
            inputs: Box::new([
                MixInput::Constant(Vec3A::splat(0.2)),
                MixInput::Texture(board.clone()),
            ]),
            amount,
        };
        let quarter = mix(MixInput::Constant(Vec3A::splat(0.25)));
        let (even, odd) = (Vec2::new(0.1, 0.1), Vec2::new(0.6, 0.1));
        let want = Vec3A::splat(0.2) * 0.75 + Vec3A::new(1.0, 0.0, 0.0) * 0.25;
        assert!((quarter.eval(even) - want).abs().max_element() < 1e-6);
        // As a number: the same blend of the inputs' numbers.
        let n = 0.75 * 0.2 + 0.25 * (1.0 / 3.0);
        assert!((quarter.eval_float(odd) - n).abs() < 1e-6);
        // The amount from a texture: the board's mean, 1/3, everywhere.
        let by_board = mix(MixInput::Texture(board.clone()));
        let a = 1.0 / 3.0;
        let want = Vec3A::splat(0.2) * (1.0 - a) + Vec3A::new(0.0, 0.0, 1.0) * a;
        assert!((by_board.eval(odd) - want).abs().max_element() < 1e-6);
        // At amounts 0 and 1, only one input is seen.
        assert_eq!(
            mix(MixInput::Constant(Vec3A::ZERO)).eval(even),
            Vec3A::splat(0.2)
        );
        assert_eq!(
            mix(MixInput::Constant(Vec3A::ONE)).eval(odd),
            Vec3A::new(0.0, 0.0, 1.0)
        );
    }
}
