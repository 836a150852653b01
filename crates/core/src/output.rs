//! Writing images: OpenEXR (the exact means, as 32-bit floats) and PNG previews. Both
//! are written to a temporary file beside the target and renamed into place, so a reader
//! never sees half an image and a failed write leaves any earlier file untouched.

use crate::film::Film;
use crate::scene::Tonemap;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OutputError {
    #[error("{path}: cannot write image: {message}")]
    Write { path: PathBuf, message: String },
    #[error("{path}: cannot read image: {message}")]
    Read { path: PathBuf, message: String },
}

/// Key/value metadata stored in the EXR header (rackfocus version, scene hash, seed...).
pub type Metadata = Vec<(String, String)>;

/// The provenance every frame's EXR carries. `scene_name` is the scene's path as the user
/// wrote it. A single-process render and a cluster render of the same frame write the same
/// metadata, so their files are byte-identical.
pub fn render_metadata(scene_name: &str, scene: &crate::Scene, frame: u32) -> Metadata {
    let set = &scene.settings;
    let mut meta: Metadata = vec![
        ("version".into(), env!("CARGO_PKG_VERSION").into()),
        ("build".into(), crate::build_id().into()),
        ("scene".into(), scene_name.into()),
        ("scene_hash".into(), scene.hash_hex()),
        ("seed".into(), set.seed.to_string()),
        ("spp".into(), set.spp.to_string()),
        ("sampler".into(), set.sampler.name().into()),
        ("frame".into(), frame.to_string()),
        (
            "filter".into(),
            format!("{} {}", set.filter.name(), set.filter.radius()),
        ),
        ("max_depth".into(), set.max_depth.to_string()),
        ("settings_hash".into(), settings_hash(scene, frame)),
    ];
    if let Some(a) = set.adaptive {
        meta.push(("noise_threshold".into(), format!("{:?}", a.threshold)));
        meta.push(("min_spp".into(), a.min_spp.to_string()));
    }
    meta
}

/// SHA-256 (hex) of everything that decides a frame's pixels: the scene's bytes, the
/// resolved settings and the frame's camera. Equal hashes, equal frames: `animate` skips a
/// frame already on disk whose hash matches.
pub fn settings_hash(scene: &crate::Scene, frame: u32) -> String {
    use sha2::Digest;
    let set = &scene.settings;
    let mut h = sha2::Sha256::new();
    h.update(scene.hash);
    h.update(
        format!(
            "{}x{} spp {} seed {} {} {:?} depth {} rr {} {:?} {:?} frame {frame} samples {} {:?}",
            set.width,
            set.height,
            set.spp,
            set.seed,
            set.sampler.name(),
            set.filter,
            set.max_depth,
            set.rr_depth,
            set.aovs,
            set.crop,
            set.sample_frame(frame),
            scene.camera_for(frame),
        )
        .as_bytes(),
    );
    if let Some(a) = set.adaptive {
        h.update(format!(" adaptive {:?} {}", a.threshold, a.min_spp).as_bytes());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// A text attribute `rackfocus:KEY` of an EXR file's header, if the file reads as an EXR.
pub fn read_exr_attribute(path: &Path, key: &str) -> Option<String> {
    use exr::prelude::*;
    let meta = exr::meta::MetaData::read_from_file(path, false).ok()?;
    let name = format!("rackfocus:{key}");
    meta.headers
        .first()?
        .own_attributes
        .other
        .iter()
        .find_map(|(k, v)| match v {
            AttributeValue::Text(t) if k.to_string() == name => Some(t.to_string()),
            _ => None,
        })
}

/// Writes `bytes` produced by `write` to `path` atomically.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), String>,
) -> Result<(), OutputError> {
    let err = |message: String| OutputError::Write {
        path: path.to_path_buf(),
        message,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        return Err(err(format!("folder {} does not exist", dir.display())));
    }
    let file_name = path
        .file_name()
        .ok_or_else(|| err("not a file name".into()))?
        .to_string_lossy()
        .to_string();
    // Keep the extension last: some encoders choose the format by it.
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        file_name,
        std::process::id(),
        unique()
    ));
    let tmp = match path.extension() {
        Some(e) => tmp.with_extension(format!("tmp.{}", e.to_string_lossy())),
        None => tmp,
    };
    if let Err(m) = write(&tmp) {
        let _ = std::fs::remove_file(&tmp);
        return Err(err(m));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        err(e.to_string())
    })
}

fn unique() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    N.fetch_add(1, Ordering::Relaxed)
}

/// Writes the film as EXR: `R`, `G`, `B`, `A` (alpha 1) as f32, then `spp.Y` (samples per
/// pixel) and the requested auxiliary layers (`depth.Z`, `normal.X/Y/Z`, `albedo.R/G/B`).
/// An adaptive render's (its metadata names a `noise_threshold`) also gets `error.Y`, each
/// pixel's estimated relative standard error ([`crate::adaptive::error2`], square-rooted).
/// How an EXR's pixels are compressed: OpenEXR's lossless schemes (the lossy ones, PXR24
/// and B44, would round the exact means). `docs/perf/exr-compression.txt` measures them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ExrCompression {
    None,
    Rle,
    /// ZIP over single scan lines.
    Zips,
    /// ZIP over blocks of 16 scan lines (OpenEXR's usual default).
    #[default]
    Zip,
    Piz,
}

impl ExrCompression {
    pub const ALL: [ExrCompression; 5] = [
        ExrCompression::None,
        ExrCompression::Rle,
        ExrCompression::Zips,
        ExrCompression::Zip,
        ExrCompression::Piz,
    ];

    /// The OpenEXR name: `none`, `rle`, `zips`, `zip`, `piz`.
    pub fn name(self) -> &'static str {
        match self {
            ExrCompression::None => "none",
            ExrCompression::Rle => "rle",
            ExrCompression::Zips => "zips",
            ExrCompression::Zip => "zip",
            ExrCompression::Piz => "piz",
        }
    }

    pub fn from_name(s: &str) -> Option<ExrCompression> {
        Self::ALL.into_iter().find(|c| c.name() == s)
    }

    fn encoding(self) -> exr::prelude::Encoding {
        use exr::prelude::{Blocks, Compression, Encoding, LineOrder};
        let compression = match self {
            ExrCompression::None => Compression::Uncompressed,
            ExrCompression::Rle => Compression::RLE,
            ExrCompression::Zips => Compression::ZIP1,
            ExrCompression::Zip => Compression::ZIP16,
            ExrCompression::Piz => Compression::PIZ,
        };
        Encoding {
            compression,
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        }
    }
}

pub fn write_exr(path: &Path, film: &Film, meta: &Metadata) -> Result<(), OutputError> {
    write_exr_as(path, film, meta, ExrCompression::default())
}

/// [`write_exr`] with a chosen compression.
pub fn write_exr_as(
    path: &Path,
    film: &Film,
    meta: &Metadata,
    compression: ExrCompression,
) -> Result<(), OutputError> {
    let rgb = film.rgb();
    let chan = |c: usize| -> Vec<f32> { rgb.iter().skip(c).step_by(3).copied().collect() };
    let mut channels = vec![
        ("R", chan(0)),
        ("G", chan(1)),
        ("B", chan(2)),
        (
            "spp.Y",
            film.pixels.iter().map(|p| p.count as f32).collect(),
        ),
    ];
    drop(rgb);
    if meta.iter().any(|(k, _)| k == "noise_threshold") {
        let e = film
            .pixels
            .iter()
            .map(|p| crate::adaptive::error2(p).sqrt() as f32);
        channels.push(("error.Y", e.collect()));
    }
    let mut names = Vec::new();
    if film.aovs.depth {
        names.push("depth.Z");
    }
    if film.aovs.normal {
        names.extend(["normal.X", "normal.Y", "normal.Z"]);
    }
    if film.aovs.albedo {
        names.extend(["albedo.R", "albedo.G", "albedo.B"]);
    }
    for (k, n) in names.into_iter().enumerate() {
        channels.push((n, film.aov_channel(k)));
    }
    write_exr_channels(path, (film.width, film.height), channels, meta, compression)
}

/// [`write_exr_as`] of a frame kept as its means: the same file as of the film whose means
/// they are (a frame without auxiliary outputs or adaptive sampling's error channel). The
/// planes move into the encoder rather than being copied.
pub fn write_exr_means(
    path: &Path,
    frame: crate::film::FrameMeans,
    meta: &Metadata,
    compression: ExrCompression,
) -> Result<(), OutputError> {
    assert!(
        !meta.iter().any(|(k, _)| k == "noise_threshold"),
        "an adaptive frame's error channel needs its sums"
    );
    let size = (frame.width, frame.height);
    let [r, g, b] = frame.rgb;
    let channels = vec![("R", r), ("G", g), ("B", b), ("spp.Y", frame.spp)];
    write_exr_channels(path, size, channels, meta, compression)
}

/// Writes named channels of `size` pixels each (an alpha channel of 1 is added).
fn write_exr_channels(
    path: &Path,
    (w, h): (u32, u32),
    channels: Vec<(&str, Vec<f32>)>,
    meta: &Metadata,
    compression: ExrCompression,
) -> Result<(), OutputError> {
    use exr::prelude::*;
    let (w, h) = (w as usize, h as usize);
    let mut list: Vec<AnyChannel<FlatSamples>> =
        vec![AnyChannel::new("A", FlatSamples::F32(vec![1.0; w * h]))];
    for (name, values) in channels {
        list.push(AnyChannel::new(name, FlatSamples::F32(values)));
    }
    let mut attrs = LayerAttributes::default();
    for (k, v) in meta {
        attrs.other.insert(
            Text::from(format!("rackfocus:{k}").as_str()),
            AttributeValue::Text(Text::from(v.as_str())),
        );
    }
    let layer = Layer::new(
        (w, h),
        attrs,
        compression.encoding(),
        AnyChannels::sort(list.into()),
    );
    let image = Image::from_layer(layer);
    // Written straight to the file (the compressed image is never held whole), then the
    // header sorted in place.
    write_atomic(path, |tmp| {
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(tmp)
            .map_err(|e| e.to_string())?;
        let mut out = std::io::BufWriter::new(file);
        // Blocks are compressed on the calling rayon pool's threads; on one thread,
        // without a pool at all (the same bytes either way).
        let write = image.write();
        let write = if rayon::current_num_threads() == 1 {
            write.non_parallel()
        } else {
            write
        };
        write.to_buffered(&mut out).map_err(|e| e.to_string())?;
        let mut file = out.into_inner().map_err(|e| e.to_string())?;
        sort_header_in_file(&mut file).map_err(|e| e.to_string())
    })
}

/// [`sort_header_attributes`] on the header at the start of `file`.
fn sort_header_in_file(file: &mut std::fs::File) -> std::io::Result<()> {
    use std::io::{Read, Seek, SeekFrom};
    let len = file.seek(SeekFrom::End(0))?;
    // A header is a few hundred bytes; read more only if it is not complete in the first
    // 64 KiB.
    for want in [len.min(64 << 10), len] {
        file.seek(SeekFrom::Start(0))?;
        let mut head = vec![0; want as usize];
        file.read_exact(&mut head)?;
        if let Some(end) = sort_header_attributes(&mut head) {
            file.seek(SeekFrom::Start(0))?;
            return file.write_all(&head[..end]);
        }
    }
    Ok(())
}

/// Puts a single-part EXR's header attributes in name order. The exr crate keeps custom
/// attributes in a hash map, so their order (and the file's bytes) would otherwise change
/// from run to run; sorting keeps the header's length, so the offset table stays valid, and
/// the same frame is the same file whoever renders it. Anything unexpected is left as is.
/// Returns how many leading bytes were rewritten (0 when the file is left as is), or `None`
/// when `bytes` end before the header does.
fn sort_header_attributes(bytes: &mut [u8]) -> Option<usize> {
    const MULTIPART: u32 = 0x1000;
    if bytes.len() < 8 || bytes[..4] != [0x76, 0x2f, 0x31, 0x01] {
        return Some(0);
    }
    let flags = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]);
    if flags & MULTIPART != 0 {
        return Some(0);
    }
    let cstr_end = |from: usize| bytes[from..].iter().position(|&b| b == 0).map(|p| from + p);
    let mut spans = Vec::new();
    let mut at = 8;
    loop {
        let name_end = cstr_end(at)?;
        if name_end == at {
            break; // the header's terminating null byte
        }
        let type_end = cstr_end(name_end + 1)?;
        if type_end + 5 > bytes.len() {
            return None;
        }
        let size = i32::from_le_bytes([
            bytes[type_end + 1],
            bytes[type_end + 2],
            bytes[type_end + 3],
            bytes[type_end + 4],
        ]);
        let Ok(size) = usize::try_from(size) else {
            return Some(0);
        };
        let end = type_end + 5 + size;
        if end > bytes.len() {
            return None;
        }
        spans.push((at, name_end, end));
        at = end;
    }
    let region = bytes[8..at].to_vec();
    let mut sorted: Vec<&(usize, usize, usize)> = spans.iter().collect();
    sorted.sort_by(|a, b| bytes[a.0..a.1].cmp(&bytes[b.0..b.1]));
    let mut out = Vec::with_capacity(region.len());
    for &&(s, _, e) in &sorted {
        out.extend_from_slice(&region[s - 8..e - 8]);
    }
    bytes[8..at].copy_from_slice(&out);
    Some(at)
}

/// Reads the RGB of an EXR's first layer (for environment maps and comparisons).
pub fn read_exr_rgb(bytes: &[u8]) -> Result<(usize, usize, Vec<glam::Vec3A>), String> {
    use exr::prelude::*;
    // The header's size is checked against the budget before any pixel is allocated: a
    // few hundred bytes can claim a 50,000 x 50,000 image.
    let meta = exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false)
        .map_err(|e| e.to_string())?;
    for h in &meta.headers {
        let (w, ht) = (h.layer_size.width() as u64, h.layer_size.height() as u64);
        let need = w.saturating_mul(ht).saturating_mul(16);
        let budget = crate::limits::scene_memory();
        if need > budget {
            return Err(format!(
                "a {w}x{ht} image would take {}, more than the scene memory budget of {} \
                 (--max-scene-memory)",
                crate::limits::human(need),
                crate::limits::human(budget)
            ));
        }
    }
    let img = read()
        .no_deep_data()
        .largest_resolution_level()
        .rgba_channels(
            |res, _| {
                (
                    res.width(),
                    vec![glam::Vec3A::ZERO; res.width() * res.height()],
                )
            },
            |px: &mut (usize, Vec<glam::Vec3A>), pos, (r, g, b, _a): (f32, f32, f32, f32)| {
                px.1[pos.y() * px.0 + pos.x()] = glam::Vec3A::new(r, g, b);
            },
        )
        .first_valid_layer()
        .all_attributes()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(|e| e.to_string())?;
    let size = img.layer_data.size;
    let (_, px) = img.layer_data.channel_data.pixels;
    if px.iter().any(|p| !p.is_finite()) {
        return Err("the image contains NaN or infinite values".into());
    }
    Ok((size.width(), size.height(), px))
}

/// Reads an EXR file's RGB and size.
pub fn read_exr_file(path: &Path) -> Result<(usize, usize, Vec<glam::Vec3A>), OutputError> {
    let bytes = std::fs::read(path).map_err(|e| OutputError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    read_exr_rgb(&bytes).map_err(|message| OutputError::Read {
        path: path.to_path_buf(),
        message,
    })
}

/// The sRGB transfer curve (IEC 61966-2-1).
fn srgb(x: f32) -> f32 {
    if x <= 0.0031308 {
        12.92 * x
    } else {
        1.055 * crate::math::powf(x, 1.0 / 2.4) - 0.055
    }
}

/// ACES filmic approximation (Krzysztof Narkowicz, 2015).
fn aces(x: f32) -> f32 {
    let (a, b, c, d, e) = (2.51, 0.03, 2.43, 0.59, 0.14);
    (x * (a * x + b)) / (x * (c * x + d) + e)
}

/// 8-bit sRGB preview: multiply by 2^exposure, tone-map, encode.
pub fn to_srgb8(rgb: &[f32], exposure: f32, tonemap: Tonemap) -> Vec<u8> {
    let gain = crate::math::powf(2.0, exposure);
    rgb.iter()
        .map(|&v| {
            let v = if v.is_finite() { v * gain } else { 0.0 };
            let t = match tonemap {
                Tonemap::Clamp => v,
                Tonemap::Filmic => aces(v.max(0.0)),
            };
            (srgb(t.clamp(0.0, 1.0)) * 255.0 + 0.5) as u8
        })
        .collect()
}

pub fn write_png(
    path: &Path,
    film: &Film,
    exposure: f32,
    tonemap: Tonemap,
) -> Result<(), OutputError> {
    let bytes = to_srgb8(&film.rgb(), exposure, tonemap);
    write_png_rgb8(path, film.width, film.height, &bytes)
}

/// The 8-bit sRGB preview [`write_png`] writes, of a frame kept as its means.
pub fn preview_rgb8(frame: &crate::film::FrameMeans, exposure: f32, tonemap: Tonemap) -> Vec<u8> {
    to_srgb8(&frame.rgb_interleaved(), exposure, tonemap)
}

/// The samples each pixel took as a heat map, for adaptive renders: black for none, then
/// dark blue through red and yellow to white at `max_spp`, one step per doubling from
/// `min_spp` (the stages where pixels stop).
pub fn sample_map_rgb8(film: &Film, min_spp: u64, max_spp: u64) -> Vec<u8> {
    const STOPS: [[f32; 3]; 5] = [
        [0.05, 0.03, 0.25],
        [0.45, 0.05, 0.55],
        [0.90, 0.20, 0.15],
        [1.00, 0.80, 0.10],
        [1.00, 1.00, 0.95],
    ];
    let st = crate::adaptive::stages(min_spp, max_spp);
    let last = (st.len() - 2).max(1) as f32;
    let mut out = Vec::with_capacity(film.pixels.len() * 3);
    for p in &film.pixels {
        // The stage the pixel stopped after: 0 at min_spp, `last` at max_spp.
        let k = st[1..].iter().filter(|&&b| b < p.count).count() as f32;
        let t = if p.count == 0 { -1.0 } else { k / last };
        let rgb = if t < 0.0 {
            [0.0; 3]
        } else {
            let x = t * (STOPS.len() - 1) as f32;
            let i = (x as usize).min(STOPS.len() - 2);
            let f = x - i as f32;
            std::array::from_fn(|c| STOPS[i][c] + (STOPS[i + 1][c] - STOPS[i][c]) * f)
        };
        out.extend(rgb.map(|v| (v * 255.0 + 0.5) as u8));
    }
    out
}

pub fn write_png_rgb8(path: &Path, w: u32, h: u32, bytes: &[u8]) -> Result<(), OutputError> {
    write_atomic(path, |tmp| {
        let buf = png_rgb8(w, h, bytes)?;
        let mut f = std::fs::File::create(tmp).map_err(|e| e.to_string())?;
        f.write_all(&buf).map_err(|e| e.to_string())?;
        f.sync_all().map_err(|e| e.to_string())
    })
}

/// An 8-bit RGB image (`w * h * 3` bytes, row by row) as PNG file bytes.
pub fn png_rgb8(w: u32, h: u32, bytes: &[u8]) -> Result<Vec<u8>, String> {
    let img = image::RgbImage::from_raw(w, h, bytes.to_vec())
        .ok_or_else(|| "image buffer size mismatch".to_string())?;
    let mut buf = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
        .map_err(|e| e.to_string())?;
    Ok(buf)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::film::{Aovs, Film, SampleValue};

    #[test]
    fn exr_round_trip_keeps_float_bits() {
        let dir = tempfile::tempdir().unwrap();
        let mut film = Film::new(0, 0, 3, 2, Aovs::default());
        for y in 0..2 {
            for x in 0..3 {
                film.add(
                    x,
                    y,
                    &SampleValue {
                        radiance: glam::Vec3A::new(x as f32 * 0.3, y as f32 * 7.0, 0.125),
                        ..Default::default()
                    },
                );
            }
        }
        let p = dir.path().join("a.exr");
        write_exr(&p, &film, &vec![("seed".into(), "1".into())]).unwrap();
        let (w, h, px) = read_exr_file(&p).unwrap();
        assert_eq!((w, h), (3, 2));
        let rgb = film.rgb();
        for (i, p) in px.iter().enumerate() {
            assert_eq!(p.x.to_bits(), rgb[3 * i].to_bits());
            assert_eq!(p.y.to_bits(), rgb[3 * i + 1].to_bits());
        }
        // No temporary file is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn the_header_is_sorted_so_the_same_frame_is_the_same_file() {
        let dir = tempfile::tempdir().unwrap();
        let film = Film::new(0, 0, 40, 30, Aovs::default());
        let meta: Metadata = (0..40)
            .map(|i| (format!("key{:02}", (i * 7) % 40), "v".repeat(i)))
            .collect();
        let (a, b) = (dir.path().join("a.exr"), dir.path().join("b.exr"));
        write_exr(&a, &film, &meta).unwrap();
        write_exr(&b, &film, &meta).unwrap();
        let bytes = std::fs::read(&a).unwrap();
        assert_eq!(bytes, std::fs::read(&b).unwrap());
        // The custom attributes come in name order.
        let text = String::from_utf8_lossy(&bytes);
        let at: Vec<usize> = (0..40)
            .map(|k| {
                text.find(&format!("rackfocus:key{k:02}\0"))
                    .expect("attribute")
            })
            .collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{at:?}");
        assert_eq!(
            read_exr_attribute(&a, "key39").as_deref(),
            Some("v".repeat(17).as_str())
        );
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }

    #[test]
    fn write_into_missing_folder_fails_cleanly() {
        let film = Film::new(0, 0, 1, 1, Aovs::default());
        let e = write_exr(Path::new("/nonexistent-dir/x.exr"), &film, &vec![]).unwrap_err();
        assert!(e.to_string().contains("does not exist"));
    }

    #[test]
    fn srgb_endpoints() {
        assert_eq!(
            to_srgb8(&[0.0, 1.0, 0.5], 0.0, Tonemap::Clamp),
            vec![0, 255, 188]
        );
    }
}
