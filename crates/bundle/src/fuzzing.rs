//! The entry points of the fuzz targets in `fuzz/` (one line each there), and of the test
//! that replays every kept input through them (`tests/fuzz_inputs.rs`). Each takes
//! arbitrary bytes and must return, without panicking, hanging or allocating without
//! bound, whatever they are: the readers of scenes, meshes and images that a client's
//! upload reaches on the coordinator and the workers, scene-bundle assembly, and the
//! decoding of a worker's result.

use crate::SceneBundleExt;
use rackfocus_core::film::Aovs;
use rackfocus_proto::v1::{Chunk, SceneBundle};
use rackfocus_proto::{decode_film, Assembler};
use rackfocus_scene::{build_imported, mesh, parse_scene, Overrides};
use std::path::Path;

/// A fuzz target's entry point.
pub type Entry = fn(&[u8]);

/// Every name a fuzz input may be given to, in `fuzz/corpus/NAME` and
/// `fuzz/regressions/NAME`.
pub const TARGETS: [(&str, Entry); 7] = [
    ("scene_toml", scene_toml),
    ("pbrt", pbrt),
    ("mesh", mesh),
    ("image", image),
    ("bundle", bundle),
    ("result", result),
    ("spectrum", spectrum),
];

/// A budget small enough that what it admits fits a fuzzer's memory limit (2 GiB).
fn budget() {
    rackfocus_core::limits::set_scene_memory(256 << 20);
}

/// Files a fuzzed scene refers to: the input itself, under any name (so an include, a mesh
/// or a texture reads fuzzed bytes too), at most a few times.
fn reader(data: &[u8]) -> impl Fn(&Path) -> std::io::Result<Vec<u8>> + '_ {
    let reads = std::cell::Cell::new(0);
    move |p: &Path| {
        reads.set(reads.get() + 1);
        if reads.get() > 4 {
            return Err(std::io::Error::other(format!(
                "{}: no more files",
                p.display()
            )));
        }
        Ok(data.to_vec())
    }
}

/// The native TOML scene format, built into a scene.
pub fn scene_toml(data: &[u8]) {
    budget();
    let read = reader(data);
    let _ = parse_scene(
        Path::new("fuzz.toml"),
        data,
        &Overrides::default(),
        &read,
        Path::new("."),
    );
}

/// The pbrt-v4 lexer, parser and importer, and the build of what it imported.
pub fn pbrt(data: &[u8]) {
    budget();
    let read = reader(data);
    let name = Path::new("fuzz.pbrt");
    if let Ok(imp) = rackfocus_scene::pbrt::import(name, data, &read, false) {
        let _ = build_imported(
            name,
            imp.file,
            &imp.files,
            &Overrides::default(),
            &read,
            Path::new("."),
        );
    }
}

/// PLY (ASCII and binary) and OBJ meshes, and gzip-compressed PLY.
pub fn mesh(data: &[u8]) {
    budget();
    let _ = mesh::load_mesh(Path::new("fuzz.ply"), data);
    let _ = mesh::load_mesh(Path::new("fuzz.obj"), data);
    let _ = mesh::load_mesh(Path::new("fuzz.ply.gz"), data);
}

/// Spectrum files (`.spd`), and the colours a sampled spectrum becomes.
pub fn spectrum(data: &[u8]) {
    use rackfocus_scene::pbrt::spectrum as s;
    let Ok(pairs) = std::str::from_utf8(data)
        .map_err(|_| String::new())
        .and_then(s::read_spd)
    else {
        return;
    };
    for c in [
        s::index_rgb(&pairs),
        s::reflectance_rgb(&pairs),
        s::emission_rgb(&pairs),
    ] {
        assert!(c.iter().all(|v| !v.is_nan()), "{c:?}");
    }
}

/// Texture and environment images: every format the scene reader takes (EXR, PFM, HDR,
/// TGA, PNG, GIF).
pub fn image(data: &[u8]) {
    budget();
    for name in [
        "fuzz.exr", "fuzz.pfm", "fuzz.hdr", "fuzz.tga", "fuzz.png", "fuzz.gif",
    ] {
        let _ = rackfocus_scene::images::decode(name, data);
    }
}

/// A scene bundle as the coordinator receives it: chunks (the first bytes say how the
/// input is cut), reassembled, decoded and loaded.
pub fn bundle(data: &[u8]) {
    budget();
    let Some((&cut, rest)) = data.split_first() else {
        return;
    };
    let step = (cut as usize).max(1) * 97;
    let mut asm = Assembler::new("fuzzed bundle", 1 << 24);
    let mut offset = 0u64;
    for piece in rest.chunks(step) {
        let c = Chunk {
            offset,
            total: rest.len() as u64,
            data: piece.to_vec().into(),
        };
        offset += piece.len() as u64;
        if asm.push(&c).is_err() {
            return;
        }
    }
    let Ok(bytes) = asm.finish() else {
        return;
    };
    if let Ok(b) = <SceneBundle as prost::Message>::decode(bytes.as_slice()) {
        let _ = b.load(&Overrides::default());
    }
}

/// A worker's result sums for a tile whose size and channels the first bytes choose.
pub fn result(data: &[u8]) {
    budget();
    let [w, h, a, rest @ ..] = data else {
        return;
    };
    let (w, h) = (u32::from(*w % 64) + 1, u32::from(*h % 64) + 1);
    let aovs = Aovs {
        depth: a & 1 != 0,
        normal: a & 2 != 0,
        albedo: a & 4 != 0,
        xyz: false,
    };
    let split = (rest.len() * usize::from(a >> 3)) / 32;
    let (sums, aux) = rest.split_at(split.min(rest.len()));
    let _ = decode_film(0, 0, w, h, aovs, sums, aux);
}
