//! Images as scenes give them, for textures and environment maps: OpenEXR, PFM and Radiance
//! HDR (linear floating point), TGA, PNG and GIF (8 bits, sRGB-encoded as pbrt-v4 assumes).
//!
//! Every reader checks the size a header claims against the scene memory budget
//! (`--max-scene-memory`) before it allocates a pixel, and refuses NaN or infinite values.
//! Decoding is exact arithmetic or the portable functions of `rackfocus_core::math`, so a
//! worker that rebuilds the scene gets the same pixels on any machine.

use glam::Vec3A;

/// An image's pixels in linear RGB, row 0 at the top, and its alpha channel (empty when it
/// has none, or only ones, or is not a PNG file: pbrt-v4 reads alpha from PNG files only).
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<Vec3A>,
    pub alpha: Vec<f32>,
}

/// The formats read, by file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Exr,
    Pfm,
    Hdr,
    Tga,
    Png,
    Gif,
}

/// What `decode` says of a file whose extension it does not know.
pub const KNOWN: &str = "exr, pfm, hdr, tga, png, gif";

impl Format {
    /// The format a file name's extension names, if it is one of those read.
    pub fn of(name: &str) -> Option<Format> {
        let ext = name.rsplit_once('.')?.1.to_ascii_lowercase();
        Some(match ext.as_str() {
            "exr" => Format::Exr,
            "pfm" => Format::Pfm,
            "hdr" | "pic" => Format::Hdr,
            "tga" => Format::Tga,
            "png" => Format::Png,
            "gif" => Format::Gif,
            _ => return None,
        })
    }
}

impl Format {
    /// The format a file's first bytes announce (every format read but TGA has a signature).
    pub fn sniff(bytes: &[u8]) -> Option<Format> {
        Some(match bytes {
            [0x76, 0x2f, 0x31, 0x01, ..] => Format::Exr,
            [0x89, b'P', b'N', b'G', ..] => Format::Png,
            [b'G', b'I', b'F', b'8', ..] => Format::Gif,
            [b'P', b'F' | b'f', c, ..] if c.is_ascii_whitespace() => Format::Pfm,
            [b'#', b'?', ..] => Format::Hdr,
            _ => return None,
        })
    }
}

/// How an 8-bit file's values map to linear ones (pbrt-v4's `ColorEncoding`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Encoding {
    Srgb,
    Linear,
    Gamma(f32),
}

impl Encoding {
    /// pbrt-v4's names: "sRGB", "linear", "gamma G" (G finite and > 0).
    pub fn parse(s: &str) -> Option<Encoding> {
        match s {
            "sRGB" | "srgb" => Some(Encoding::Srgb),
            "linear" => Some(Encoding::Linear),
            _ => {
                let g: f32 = s.strip_prefix("gamma ")?.trim().parse().ok()?;
                (g.is_finite() && g > 0.0).then_some(Encoding::Gamma(g))
            }
        }
    }

    /// An 8-bit value as linear.
    fn to_linear(self, c: u8) -> f32 {
        match self {
            Encoding::Srgb => srgb_to_linear(c),
            _ => self.unit_to_linear(c as f32 / 255.0),
        }
    }

    /// An encoded value in [0, 1] (a 16-bit one over 65535) as linear.
    fn unit_to_linear(self, v: f32) -> f32 {
        match self {
            Encoding::Srgb => srgb_unit_to_linear(v),
            Encoding::Linear => v,
            Encoding::Gamma(g) => rackfocus_core::math::powf(v, g),
        }
    }
}

/// Decodes an image by its file name's extension (TGA has no signature to go by), or for
/// another extension by its first bytes; 8-bit files as sRGB.
pub fn decode(name: &str, bytes: &[u8]) -> Result<Image, String> {
    decode_encoded(name, bytes, Encoding::Srgb)
}

/// `decode` with 8-bit files in `encoding` (floating-point files are linear).
pub fn decode_encoded(name: &str, bytes: &[u8], encoding: Encoding) -> Result<Image, String> {
    let format = Format::of(name)
        .or_else(|| Format::sniff(bytes))
        .ok_or_else(|| {
            let ext = name.rsplit_once('.').map_or("", |e| e.1);
            format!("unknown image type `.{ext}` (read: {KNOWN})")
        })?;
    let image = match format {
        Format::Exr => {
            let (width, height, pixels) = rackfocus_core::output::read_exr_rgb(bytes)?;
            Image {
                width,
                height,
                pixels,
                alpha: Vec::new(),
            }
        }
        Format::Pfm => read_pfm(bytes)?,
        Format::Hdr => decode_with(bytes, image::ImageFormat::Hdr, Encoding::Linear)?,
        Format::Tga => decode_with(bytes, image::ImageFormat::Tga, encoding)?,
        Format::Png => decode_with(bytes, image::ImageFormat::Png, encoding)?,
        Format::Gif => decode_with(bytes, image::ImageFormat::Gif, encoding)?,
    };
    if image.width == 0 || image.height == 0 {
        return Err("the image is empty".into());
    }
    if image.pixels.iter().any(|p| !p.is_finite()) {
        return Err("the image contains NaN or infinite values".into());
    }
    Ok(image)
}

/// Refuses a claimed size whose pixels would not fit the scene memory budget.
fn check_size(width: u64, height: u64) -> Result<(), String> {
    // The decoded image (16 bytes a pixel) and, for 8-bit formats, the decoder's own copy.
    let need = width.saturating_mul(height).saturating_mul(16);
    let budget = rackfocus_core::limits::scene_memory();
    if need > budget {
        return Err(format!(
            "a {width}x{height} image would take {}, more than the scene memory budget of {} \
             (--max-scene-memory)",
            rackfocus_core::limits::human(need),
            rackfocus_core::limits::human(budget)
        ));
    }
    Ok(())
}

/// An 8-bit sRGB value as linear.
fn srgb_to_linear(c: u8) -> f32 {
    srgb_unit_to_linear(c as f32 / 255.0)
}

/// An sRGB-encoded value in [0, 1] as linear.
fn srgb_unit_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        rackfocus_core::math::powf((v + 0.055) / 1.055, 2.4)
    }
}

/// The image crate's decoder for one format, within the budget; 8-bit values decoded
/// from `encoding`.
fn decode_with(
    bytes: &[u8],
    format: image::ImageFormat,
    encoding: Encoding,
) -> Result<Image, String> {
    use image::ImageDecoder;
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), format);
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(rackfocus_core::limits::scene_memory());
    reader.limits(limits);
    // The header is read once: its size is checked before the pixels are decoded.
    let decoder = reader.into_decoder().map_err(|e| e.to_string())?;
    let (w, h) = decoder.dimensions();
    check_size(w as u64, h as u64)?;
    let img = image::DynamicImage::from_decoder(decoder).map_err(|e| e.to_string())?;
    let (width, height) = (img.width() as usize, img.height() as usize);
    let pixels = if format == image::ImageFormat::Hdr {
        img.to_rgb32f()
            .pixels()
            .map(|p| Vec3A::new(p[0], p[1], p[2]))
            .collect()
    } else if img.color().bytes_per_pixel() / img.color().channel_count() >= 2 {
        // 16 bits a channel (PNG height and roughness maps): all of them kept, as pbrt-v4
        // keeps them, each of the 65536 values decoded once.
        let lut: Vec<f32> = (0..=u16::MAX)
            .map(|c| encoding.unit_to_linear(c as f32 / 65535.0))
            .collect();
        img.to_rgb16()
            .pixels()
            .map(|p| Vec3A::new(lut[p[0] as usize], lut[p[1] as usize], lut[p[2] as usize]))
            .collect()
    } else {
        // Only 256 values: decode each once.
        let lut: Vec<f32> = (0..=255u8).map(|c| encoding.to_linear(c)).collect();
        img.to_rgb8()
            .pixels()
            .map(|p| Vec3A::new(lut[p[0] as usize], lut[p[1] as usize], lut[p[2] as usize]))
            .collect()
    };
    // Alpha is linear coverage, not sRGB-encoded. pbrt-v4 keeps it from PNG files only (it
    // drops it from TGA and GIF) and drops it where it is all ones; so does this.
    let mut alpha = Vec::new();
    if img.color().has_alpha() && format == image::ImageFormat::Png {
        alpha = img
            .to_rgba16()
            .pixels()
            .map(|p| p[3] as f32 / 65535.0)
            .collect();
        if alpha.iter().all(|&a| a == 1.0) {
            alpha = Vec::new();
        }
    }
    Ok(Image {
        width,
        height,
        pixels,
        alpha,
    })
}

/// One whitespace-separated word of a PFM header, from `at`.
fn pfm_word<'a>(bytes: &'a [u8], at: &mut usize, what: &str) -> Result<&'a str, String> {
    while bytes.get(*at).is_some_and(|b| b.is_ascii_whitespace()) {
        *at += 1;
    }
    let start = *at;
    while bytes.get(*at).is_some_and(|b| !b.is_ascii_whitespace()) && *at - start < 64 {
        *at += 1;
    }
    if start == *at {
        return Err(format!("malformed PFM: the header ends before its {what}"));
    }
    std::str::from_utf8(&bytes[start..*at])
        .map_err(|_| format!("malformed PFM: the {what} is not text"))
}

/// A Portable Float Map: `PF` (RGB) or `Pf` (grey), width, height and a scale whose sign
/// gives the byte order (negative: little-endian), then 32-bit floats, bottom row first.
/// pbrt-v4 multiplies the values by the scale's magnitude; so does this.
fn read_pfm(bytes: &[u8]) -> Result<Image, String> {
    let mut at = 0;
    let channels = match pfm_word(bytes, &mut at, "signature")? {
        "PF" => 3,
        "Pf" => 1,
        other => {
            return Err(format!(
                "not a PFM file: it starts with `{other}`, not `PF` or `Pf`"
            ))
        }
    };
    let dim = |at: &mut usize, what: &str| -> Result<u64, String> {
        let w = pfm_word(bytes, at, what)?;
        match w.parse::<u64>() {
            Ok(v) if v > 0 => Ok(v),
            _ => Err(format!(
                "malformed PFM: the {what} `{w}` is not a positive integer"
            )),
        }
    };
    let width = dim(&mut at, "width")?;
    let height = dim(&mut at, "height")?;
    let scale_word = pfm_word(bytes, &mut at, "scale")?;
    let scale: f32 = scale_word
        .parse()
        .ok()
        .filter(|s: &f32| s.is_finite() && *s != 0.0)
        .ok_or_else(|| {
            format!("malformed PFM: the scale `{scale_word}` is not a non-zero number")
        })?;
    // Exactly one whitespace byte ends the header.
    at += 1;
    check_size(width, height)?;
    let (w, h) = (width as usize, height as usize);
    let need = w * h * channels * 4;
    let data = bytes.get(at..).unwrap_or(&[]);
    if data.len() < need {
        return Err(format!(
            "truncated PFM: a {w}x{h} image needs {need} bytes of pixels, the file has {}",
            data.len()
        ));
    }
    let little = scale < 0.0;
    let magnitude = scale.abs();
    let value = |k: usize| {
        let b: [u8; 4] = [
            data[4 * k],
            data[4 * k + 1],
            data[4 * k + 2],
            data[4 * k + 3],
        ];
        let v = if little {
            f32::from_le_bytes(b)
        } else {
            f32::from_be_bytes(b)
        };
        v * magnitude
    };
    let mut pixels = Vec::with_capacity(w * h);
    for row in 0..h {
        // The file's first row is the bottom one.
        let src = h - 1 - row;
        for x in 0..w {
            let k = (src * w + x) * channels;
            pixels.push(if channels == 3 {
                Vec3A::new(value(k), value(k + 1), value(k + 2))
            } else {
                Vec3A::splat(value(k))
            });
        }
    }
    Ok(Image {
        width: w,
        height: h,
        pixels,
        alpha: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pfm(sig: &str, w: usize, h: usize, scale: &str, values: &[f32]) -> Vec<u8> {
        let mut b = format!("{sig}\n{w} {h}\n{scale}\n").into_bytes();
        let little = scale.starts_with('-');
        for v in values {
            b.extend(if little {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            });
        }
        b
    }

    #[test]
    fn pfm_rows_run_bottom_up_in_either_byte_order_and_scale() {
        // Two rows of one pixel: the file's first is the image's bottom.
        let vals = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        for scale in ["-1.0", "1.0"] {
            let img = decode("sky.pfm", &pfm("PF", 1, 2, scale, &vals)).unwrap();
            assert_eq!((img.width, img.height), (1, 2));
            assert_eq!(img.pixels[0], Vec3A::new(4.0, 5.0, 6.0));
            assert_eq!(img.pixels[1], Vec3A::new(1.0, 2.0, 3.0));
        }
        let img = decode("g.PFM", &pfm("Pf", 2, 1, "-2.0", &[0.5, 0.25])).unwrap();
        assert_eq!(img.pixels, vec![Vec3A::splat(1.0), Vec3A::splat(0.5)]);
    }

    #[test]
    fn bad_pfm_files_say_what_is_wrong() {
        let cases: [(Vec<u8>, &str); 6] = [
            (b"P6\n1 1\n255\n".to_vec(), "not a PFM file"),
            (b"PF\n0 1\n-1\n".to_vec(), "the width `0`"),
            (b"PF\n1\n".to_vec(), "before its height"),
            (b"PF\n1 1\nnan\n".to_vec(), "the scale `nan`"),
            (pfm("PF", 2, 2, "-1", &[1.0; 5]), "truncated PFM"),
            (pfm("PF", 1, 1, "-1", &[f32::NAN, 0.0, 0.0]), "NaN"),
        ];
        for (bytes, want) in cases {
            let e = decode("x.pfm", &bytes).err().unwrap();
            assert!(e.contains(want), "{want:?} not in {e:?}");
        }
        let e = decode("x.pfm", b"PF\n4000000000 4000000000\n-1\n")
            .err()
            .unwrap();
        assert!(e.contains("--max-scene-memory"), "{e}");
    }

    #[test]
    fn tga_is_read_by_its_extension_and_decoded_from_srgb() {
        // An uncompressed 24-bit TGA, 2x1, stored bottom-up (the default): BGR order.
        let mut b = vec![0u8, 0, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 1, 0, 24, 0];
        b.extend([0, 0, 255, 255, 255, 255]);
        let img = decode("wood.tga", &b).unwrap();
        assert_eq!((img.width, img.height), (2, 1));
        assert_eq!(img.pixels[0], Vec3A::new(1.0, 0.0, 0.0));
        assert_eq!(img.pixels[1], Vec3A::ONE);
        let mid = decode("m.tga", &{
            let mut m = b[..18].to_vec();
            m[12] = 1;
            m.extend([128, 128, 128]);
            m
        })
        .unwrap();
        assert!((mid.pixels[0].x - 0.2158605).abs() < 1e-6);
    }

    #[test]
    fn a_16_bit_png_keeps_its_16_bits_in_every_encoding() {
        // 30000 and 30100 are one 8-bit value (117) apart by less than a step.
        let img = image::ImageBuffer::<image::Rgb<u16>, _>::from_fn(2, 1, |x, _| {
            image::Rgb([30000 + 100 * x as u16, 0, 65535])
        });
        let mut bytes = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .unwrap();
        for encoding in [Encoding::Srgb, Encoding::Linear, Encoding::Gamma(2.2)] {
            let d = decode_encoded("height.png", &bytes, encoding).unwrap();
            for (x, v) in [(0, 30000.0f32), (1, 30100.0)] {
                let want = encoding.unit_to_linear(v / 65535.0);
                assert_eq!(d.pixels[x].x, want, "{encoding:?}");
                assert_eq!(d.pixels[x].z, 1.0);
            }
            assert!(d.pixels[1].x > d.pixels[0].x);
        }
        // Linear is the value over 65535.
        let d = decode_encoded("height.png", &bytes, Encoding::Linear).unwrap();
        assert!((d.pixels[0].x - 30000.0 / 65535.0).abs() < 1e-7);
    }

    #[test]
    fn an_alpha_channel_is_kept_linear_unless_it_is_all_ones() {
        let png = |a: [u8; 2]| {
            let img =
                image::RgbaImage::from_fn(2, 1, |x, _| image::Rgba([255, 0, 0, a[x as usize]]));
            let mut bytes = Vec::new();
            img.write_to(
                &mut std::io::Cursor::new(&mut bytes),
                image::ImageFormat::Png,
            )
            .unwrap();
            decode("leaf.png", &bytes).unwrap()
        };
        let leaf = png([0, 51]);
        assert_eq!(leaf.alpha, vec![0.0, 0.2]);
        // The colour is decoded from sRGB as ever; alpha is not.
        assert_eq!(leaf.pixels[1], Vec3A::new(1.0, 0.0, 0.0));
        assert!(png([255, 255]).alpha.is_empty());
        // pbrt-v4 drops a TGA file's alpha.
        let img = image::RgbaImage::from_fn(2, 1, |x, _| image::Rgba([255, 0, 0, x as u8]));
        let mut bytes = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Tga,
        )
        .unwrap();
        assert!(decode("leaf.tga", &bytes).unwrap().alpha.is_empty());
    }

    #[test]
    fn radiance_hdr_is_linear() {
        // RGBE (128, 64, 32, 129): mantissas over 256 times 2^(129-128).
        let mut b = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 1 +X 1\n".to_vec();
        b.extend([128, 64, 32, 129]);
        let img = decode("sky.hdr", &b).unwrap();
        assert_eq!(img.pixels[0], Vec3A::new(1.0, 0.5, 0.25));
    }

    #[test]
    fn unknown_extensions_go_by_the_contents_or_name_what_is_read() {
        let e = decode("x.jpg", b"\xff\xd8\xff").err().unwrap();
        assert!(e.contains("`.jpg`") && e.contains("tga"), "{e}");
        let img = decode("sky.bin", &pfm("PF", 1, 1, "-1", &[1.0, 2.0, 3.0])).unwrap();
        assert_eq!(img.pixels[0], Vec3A::new(1.0, 2.0, 3.0));
    }
}
