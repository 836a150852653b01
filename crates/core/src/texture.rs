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

/// Decodes an image for a texture: EXR as linear RGB, 8-bit formats (PNG) through the sRGB
/// curve to linear.
pub fn decode_image(name: &str, bytes: &[u8]) -> Result<(usize, usize, Vec<Vec3A>), String> {
    if name.to_ascii_lowercase().ends_with(".exr") {
        return crate::output::read_exr_rgb(bytes);
    }
    let img = image::load_from_memory(bytes)
        .map_err(|e| e.to_string())?
        .to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let lin = |c: u8| {
        let v = c as f32 / 255.0;
        if v <= 0.04045 {
            v / 12.92
        } else {
            crate::math::powf((v + 0.055) / 1.055, 2.4)
        }
    };
    let px = img
        .pixels()
        .map(|p| Vec3A::new(lin(p[0]), lin(p[1]), lin(p[2])))
        .collect();
    Ok((w, h, px))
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
