//! Frame files and job folders in the output folder, and files streamed as chunks.

use crate::state::FrameReady;
use rackfocus_core::film::Film;
use rackfocus_proto::v1;
use rackfocus_proto::CHUNK_BYTES;
use std::path::{Path, PathBuf};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::Status;

/// The highest `N` of the `job-N` folders in the output folder.
pub(super) fn highest_job_dir(dir: &Path) -> std::io::Result<u64> {
    let mut max = 0;
    for e in std::fs::read_dir(dir)? {
        let name = e?.file_name();
        if let Some(n) = name
            .to_str()
            .and_then(|s| s.strip_prefix("job-"))
            .and_then(|n| n.parse::<u64>().ok())
        {
            max = max.max(n);
        }
    }
    Ok(max)
}

pub(super) fn frame_path(dir: &Path, job: u64, frame: u32, ext: &str) -> PathBuf {
    dir.join(format!("job-{job}"))
        .join(format!("frame_{frame:04}.{ext}"))
}

/// Writes the PNG (if asked for), then the EXR of `r`'s `film`: an EXR on disk means the
/// frame is complete. An EXR already there is never replaced.
pub(super) fn write_frame_files(
    dir: &Path,
    r: &FrameReady,
    film: &Film,
) -> Result<PathBuf, String> {
    let exr = frame_path(dir, r.job, r.number, "exr");
    if let Some(d) = exr.parent() {
        std::fs::create_dir_all(d).map_err(|e| format!("{}: {e}", d.display()))?;
    }
    if exr.exists() {
        return Err(format!(
            "{} already exists; a finished frame is never overwritten",
            exr.display()
        ));
    }
    if let Some(p) = r.preview {
        let png = frame_path(dir, r.job, r.number, "png");
        rackfocus_core::output::write_png(&png, film, p.exposure, p.tonemap)
            .map_err(|e| e.to_string())?;
    }
    rackfocus_core::output::write_exr_as(&exr, film, &r.meta, r.compression)
        .map_err(|e| e.to_string())?;
    Ok(exr)
}

/// A file as a stream of chunks, read a chunk at a time (a scene bundle or a frame may be
/// large; neither is held whole in memory).
pub(super) fn file_chunks(path: PathBuf) -> impl Stream<Item = Result<v1::Chunk, Status>> + Send {
    let (tx, rx) = mpsc::channel(2);
    tokio::task::spawn_blocking(move || {
        use std::io::Read;
        let fail = |e: std::io::Error| Status::internal(format!("{}: {e}", path.display()));
        let mut f = match std::fs::File::open(&path) {
            Ok(f) => f,
            Err(e) => {
                let _ = tx.blocking_send(Err(fail(e)));
                return;
            }
        };
        let total = f.metadata().map(|m| m.len()).unwrap_or(0);
        let mut offset = 0u64;
        loop {
            let mut buf = vec![0u8; CHUNK_BYTES.min((total - offset) as usize)];
            if let Err(e) = f.read_exact(&mut buf) {
                let _ = tx.blocking_send(Err(fail(e)));
                return;
            }
            let n = buf.len() as u64;
            let c = v1::Chunk {
                offset,
                total,
                data: buf.into(),
            };
            if tx.blocking_send(Ok(c)).is_err() {
                return;
            }
            offset += n;
            if offset >= total {
                return;
            }
        }
    });
    ReceiverStream::new(rx)
}
