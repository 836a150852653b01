//! Partial sums on the wire: fixed little-endian records, so a result is exactly the
//! integers the worker summed and its size says whether it fits its tile.

use rackfocus_core::film::{Aovs, Film, PixelSums, FIXED_ONE, MAX_RADIANCE};

/// Bytes per pixel in `UnitResult.pixel_sums`.
pub const PIXEL_BYTES: usize = 3 * 8 + 3 * 16 + 3 * 8;
/// Bytes per auxiliary channel per pixel in `UnitResult.aov_sums`.
pub const AOV_BYTES: usize = 16;

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[non_exhaustive]
pub enum SumsError {
    #[error("pixel sums are {got} bytes, a {width}x{height} tile needs {want}")]
    PixelLength {
        width: u32,
        height: u32,
        got: usize,
        want: usize,
    },
    #[error(
        "auxiliary sums are {got} bytes, a {width}x{height} tile with these layers needs {want}"
    )]
    AovLength {
        width: u32,
        height: u32,
        got: usize,
        want: usize,
    },
    #[error("pixel ({x}, {y}): {what}")]
    Impossible { x: u32, y: u32, what: String },
}

/// The byte fields of a `UnitResult` for `film`.
pub fn encode_film(film: &Film) -> (Vec<u8>, Vec<u8>) {
    let mut px = Vec::with_capacity(film.pixels.len() * PIXEL_BYTES);
    encode_pixels(&film.pixels, &mut px);
    let mut aov = Vec::with_capacity(film.aov_sums.len() * AOV_BYTES);
    encode_aovs(&film.aov_sums, &mut aov);
    (px, aov)
}

/// Appends pixels' sums in the `pixel_sums` encoding (a large film can be encoded a slice
/// at a time, as the coordinator's checkpoints do).
pub fn encode_pixels(pixels: &[PixelSums], px: &mut Vec<u8>) {
    for p in pixels {
        for s in p.sum {
            px.extend_from_slice(&s.to_le_bytes());
        }
        for s in p.sum_sq {
            px.extend_from_slice(&s.to_le_bytes());
        }
        px.extend_from_slice(&p.count.to_le_bytes());
        px.extend_from_slice(&p.invalid.to_le_bytes());
        px.extend_from_slice(&p.saturated.to_le_bytes());
    }
}

/// Appends auxiliary sums in the `aov_sums` encoding.
pub fn encode_aovs(sums: &[i128], aov: &mut Vec<u8>) {
    for a in sums {
        aov.extend_from_slice(&a.to_le_bytes());
    }
}

fn u64_at(b: &[u8], o: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[o..o + 8]);
    u64::from_le_bytes(a)
}

fn u128_at(b: &[u8], o: usize) -> u128 {
    let mut a = [0u8; 16];
    a.copy_from_slice(&b[o..o + 16]);
    u128::from_le_bytes(a)
}

/// Decodes and checks the sums of a tile. A pixel whose sums no set of samples could
/// produce (more invalid samples than samples, a radiance sum above `count` clamped
/// samples) is an error: integer sums cannot carry a NaN, so this is where a corrupt or
/// forged result is caught.
pub fn decode_film(
    x0: u32,
    y0: u32,
    width: u32,
    height: u32,
    aovs: Aovs,
    pixel_sums: &[u8],
    aov_sums: &[u8],
) -> Result<Film, SumsError> {
    let n = width as usize * height as usize;
    if pixel_sums.len() != n * PIXEL_BYTES {
        return Err(SumsError::PixelLength {
            width,
            height,
            got: pixel_sums.len(),
            want: n * PIXEL_BYTES,
        });
    }
    let want = n * aovs.channels() * AOV_BYTES;
    if aov_sums.len() != want {
        return Err(SumsError::AovLength {
            width,
            height,
            got: aov_sums.len(),
            want,
        });
    }
    let max_q = (MAX_RADIANCE as f64 * FIXED_ONE) as u128;
    let mut film = Film::new(x0, y0, width, height, aovs);
    for (i, (p, b)) in film
        .pixels
        .iter_mut()
        .zip(pixel_sums.chunks_exact(PIXEL_BYTES))
        .enumerate()
    {
        *p = PixelSums {
            sum: [u64_at(b, 0), u64_at(b, 8), u64_at(b, 16)],
            sum_sq: [u128_at(b, 24), u128_at(b, 40), u128_at(b, 56)],
            count: u64_at(b, 72),
            invalid: u64_at(b, 80),
            saturated: u64_at(b, 88),
        };
        let bad = |what: String| SumsError::Impossible {
            x: x0 + (i as u32 % width.max(1)),
            y: y0 + (i as u32 / width.max(1)),
            what,
        };
        if p.invalid > p.count || p.saturated > p.count {
            return Err(bad(format!(
                "{} invalid and {} saturated of {} samples",
                p.invalid, p.saturated, p.count
            )));
        }
        // A saturated u64 sum (u64::MAX) is legitimate and counted in `saturated`.
        for c in 0..3 {
            let s = p.sum[c] as u128;
            if s != u64::MAX as u128 && s > max_q * p.count as u128 {
                return Err(bad(format!(
                    "radiance sum {} exceeds {} samples at the clamp value",
                    p.sum[c], p.count
                )));
            }
        }
    }
    for (a, b) in film
        .aov_sums
        .iter_mut()
        .zip(aov_sums.chunks_exact(AOV_BYTES))
    {
        *a = u128_at(b, 0) as i128;
    }
    Ok(film)
}

/// A 128-bit digest of a result's sums: the coordinator keeps one per accepted unit to
/// tell an identical duplicate from a determinism violation.
pub fn unit_digest(pixel_sums: &[u8], aov_sums: &[u8]) -> [u8; 16] {
    use xxhash_rust::xxh3::Xxh3;
    let mut h = Xxh3::new();
    h.update(&(pixel_sums.len() as u64).to_le_bytes());
    h.update(pixel_sums);
    h.update(aov_sums);
    h.digest128().to_le_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rackfocus_core::film::SampleValue;

    fn film() -> Film {
        let aovs = Aovs {
            depth: true,
            normal: false,
            albedo: true,
            ..Aovs::default()
        };
        let mut f = Film::new(3, 5, 4, 2, aovs);
        for (k, (x, y)) in [(3, 5), (6, 6), (4, 5), (3, 5)].into_iter().enumerate() {
            f.add(
                x,
                y,
                &SampleValue {
                    radiance: glam::Vec3A::new(0.25 * k as f32, 70000.0, f32::NAN),
                    depth: -2.5,
                    normal: glam::Vec3A::ZERO,
                    albedo: glam::Vec3A::splat(0.5),
                },
            );
        }
        f
    }

    #[test]
    fn round_trips_every_field() {
        let f = film();
        let (px, aov) = encode_film(&f);
        assert_eq!(px.len(), 8 * PIXEL_BYTES);
        let g = decode_film(3, 5, 4, 2, f.aovs, &px, &aov).unwrap();
        assert_eq!(f, g);
    }

    #[test]
    fn rejects_wrong_lengths_and_impossible_sums() {
        let f = film();
        let (px, aov) = encode_film(&f);
        assert!(matches!(
            decode_film(3, 5, 4, 1, f.aovs, &px, &aov),
            Err(SumsError::PixelLength { .. })
        ));
        assert!(matches!(
            decode_film(3, 5, 4, 2, Aovs::default(), &px, &aov),
            Err(SumsError::AovLength { .. })
        ));
        let mut bad = px.clone();
        // Pixel 0's invalid count (offset 80) above its sample count.
        bad[80..88].copy_from_slice(&100u64.to_le_bytes());
        let e = decode_film(3, 5, 4, 2, f.aovs, &bad, &aov).unwrap_err();
        assert!(e.to_string().contains("pixel (3, 5)"), "{e}");
        let mut bad = px;
        // Pixel 1 (one sample) with a red sum of 2^60.
        bad[PIXEL_BYTES..PIXEL_BYTES + 8].copy_from_slice(&(1u64 << 60).to_le_bytes());
        assert!(decode_film(3, 5, 4, 2, f.aovs, &bad, &aov).is_err());
    }

    #[test]
    fn digest_tells_results_apart() {
        let (px, aov) = encode_film(&film());
        let mut other = px.clone();
        other[0] ^= 1;
        assert_eq!(unit_digest(&px, &aov), unit_digest(&px, &aov));
        assert_ne!(unit_digest(&px, &aov), unit_digest(&other, &aov));
    }
}
