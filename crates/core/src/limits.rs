//! What loading a scene may take. Files are read only when they are regular files (a FIFO
//! would hang the reader, `/dev/zero` would never end) and no further than the size they
//! had when opened; the bytes read and the triangles a scene makes stay within a budget
//! (`--max-scene-memory`, by default half the machine's memory), checked before the large
//! allocations, so a hostile file fails fast and small while a real scene of a gigabyte or
//! more still loads.

use std::io::Read;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

/// Bytes a triangle may cost once built, an upper estimate from the layout (not a
/// measurement): its three vertices (48), normals (52, as an option), texture coordinates
/// (24), material and index entries, and its share of the BVH and the build's temporaries.
pub const BYTES_PER_TRIANGLE: u64 = 256;

/// 0: not set, the default applies.
static SCENE_MEMORY: AtomicU64 = AtomicU64::new(0);

/// Sets the budget of scene loading for this process, in bytes.
pub fn set_scene_memory(bytes: u64) {
    SCENE_MEMORY.store(bytes.max(1), Ordering::Relaxed);
}

/// The budget of scene loading, in bytes: as set, or half the machine's memory (8 GiB
/// where that cannot be read).
pub fn scene_memory() -> u64 {
    match SCENE_MEMORY.load(Ordering::Relaxed) {
        0 => machine_memory().map_or(8 << 30, |m| m / 2),
        n => n,
    }
}

fn machine_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Most triangles a scene may make within the budget.
pub fn max_triangles() -> u64 {
    // A geometry indexes its triangles and curve pieces below `CURVE_BIT` (2^30).
    (scene_memory() / BYTES_PER_TRIANGLE).min(u64::from(crate::geometry::CURVE_BIT) - 1)
}

/// A human size: "3.2 GiB".
pub fn human(bytes: u64) -> String {
    let b = bytes as f64;
    match bytes {
        0..1024 => format!("{bytes} bytes"),
        1024..1_048_576 => format!("{:.1} KiB", b / 1024.0),
        1_048_576..1_073_741_824 => format!("{:.1} MiB", b / 1_048_576.0),
        _ => format!("{:.1} GiB", b / 1_073_741_824.0),
    }
}

/// Reads a file the scene refers to: a regular file only, at most the budget, and no
/// further than the size it had when opened.
pub fn read_file(path: &Path) -> std::io::Result<Vec<u8>> {
    use std::io::{Error, ErrorKind};
    // Looked at before opening: opening a FIFO for reading blocks until a writer comes.
    // Then again on the open file, in case it was replaced in between.
    let kind = |meta: &std::fs::Metadata| {
        if meta.is_dir() {
            "a directory"
        } else {
            "not a regular file (a device, FIFO or socket)"
        }
    };
    let before = std::fs::metadata(path)?;
    if !before.is_file() {
        return Err(Error::new(ErrorKind::InvalidInput, kind(&before)));
    }
    let f = open_nonblocking(path)?;
    let meta = f.metadata()?;
    if !meta.is_file() {
        return Err(Error::new(ErrorKind::InvalidInput, kind(&meta)));
    }
    let budget = scene_memory();
    if meta.len() > budget {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!(
                "{} is more than the scene memory budget of {} (--max-scene-memory)",
                human(meta.len()),
                human(budget)
            ),
        ));
    }
    let mut out = Vec::with_capacity(meta.len() as usize);
    f.take(meta.len()).read_to_end(&mut out)?;
    Ok(out)
}

/// Opens for reading without waiting for a writer (a FIFO swapped in after the check).
#[cfg(target_os = "linux")]
fn open_nonblocking(path: &Path) -> std::io::Result<std::fs::File> {
    use std::os::unix::fs::OpenOptionsExt;
    // O_NONBLOCK is 0o4000 on Linux; a regular file ignores it.
    std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(0o4000)
        .open(path)
}

#[cfg(not(target_os = "linux"))]
fn open_nonblocking(path: &Path) -> std::io::Result<std::fs::File> {
    std::fs::File::open(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_regular_files_are_read_and_no_further_than_their_size() {
        assert!(read_file(Path::new("/dev/zero")).is_err());
        assert!(read_file(Path::new("/")).is_err());
        let dir = std::env::temp_dir().join(format!("rf-limits-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("x");
        std::fs::write(&f, b"hello").unwrap();
        assert_eq!(read_file(&f).unwrap(), b"hello");
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(human(3 << 30).contains("GiB"));
    }
}
