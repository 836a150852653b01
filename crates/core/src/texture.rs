//! Textures for diffuse reflectance: a checkerboard and image maps, looked up by surface
//! (u, v) through pbrt-v4's uv mapping `s = uscale u + udelta`, `t = vscale v + vdelta`.
//! Image maps repeat, are looked up at (s, 1 - t) as pbrt-v4 does (row 0 at the top), and
//! use the nearest texel.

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
        scale: f32,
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
                width,
                height,
                pixels,
                scale,
                mapping,
            } => {
                let st = mapping.map(uv);
                let s = st.x.rem_euclid(1.0);
                let t = (1.0 - st.y).rem_euclid(1.0);
                let x = ((s * *width as f32) as usize).min(width - 1);
                let y = ((t * *height as f32) as usize).min(height - 1);
                pixels[y * width + x] * *scale
            }
        }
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
            scale: 1.0,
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
}
