//! Scenes as content-addressed bytes. The submitter loads its scene once with a reader
//! that records every file the loader asks for; the bundle holds those bytes under the
//! paths the scene wrote, so the coordinator and the workers rebuild the same scene (and
//! the same scene hash) without touching the submitter's disk.

use crate::v1::{Chunk, SceneBundle, SceneFile};
use rackfocus_core::Scene;
use rackfocus_scene::SceneError;
use rackfocus_scene::{Format, LoadOptions, Overrides};
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Payload bytes per [`Chunk`].
pub const CHUNK_BYTES: usize = 1 << 20;

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BundleError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("scene bundle: {0}")]
    Malformed(String),
    #[error("{what} is {got} bytes, more than the limit of {limit}")]
    TooLarge { what: String, got: u64, limit: u64 },
    #[error("chunk at offset {got}, expected {want}")]
    OutOfOrder { got: u64, want: u64 },
}

/// Loading scenes to and from bundles.
pub trait SceneBundleExt: Sized {
    /// Loads the scene at `path` from disk and returns it with the bundle of every file it
    /// read and the import's warnings.
    fn collect(
        path: &Path,
        ov: &Overrides,
        opts: &LoadOptions,
    ) -> Result<(Self, Scene, Vec<String>), SceneError>;
    /// Builds the scene from the bundle's bytes alone.
    fn load(&self, ov: &Overrides) -> Result<(Scene, Vec<String>), BundleError>;
    /// The bundle's canonical encoding (files sorted by path).
    fn encode(&self) -> Vec<u8>;
    /// SHA-256 of [`SceneBundleExt::encode`], in hex: the scene's address in the farm.
    fn hash_hex(&self) -> String;
}

fn format_name(f: Format) -> &'static str {
    match f {
        Format::Toml => "toml",
        Format::Pbrt => "pbrt",
    }
}

impl SceneBundleExt for SceneBundle {
    fn collect(
        path: &Path,
        ov: &Overrides,
        opts: &LoadOptions,
    ) -> Result<(Self, Scene, Vec<String>), SceneError> {
        let format = opts.format.unwrap_or_else(|| Format::of_path(path));
        let seen: RefCell<BTreeMap<PathBuf, Vec<u8>>> = RefCell::new(BTreeMap::new());
        let read = |p: &Path| -> std::io::Result<Vec<u8>> {
            let b = rackfocus_core::limits::read_file(p)?;
            seen.borrow_mut().insert(p.to_path_buf(), b.clone());
            Ok(b)
        };
        let opts = LoadOptions {
            format: Some(format),
            strict: opts.strict,
        };
        let (scene, warnings) = rackfocus_scene::load_from(path, &opts, ov, &read)?;
        let files = seen
            .into_inner()
            .into_iter()
            .map(|(p, data)| SceneFile {
                path: p.to_string_lossy().into_owned(),
                data,
            })
            .collect();
        let bundle = SceneBundle {
            name: path.to_string_lossy().into_owned(),
            format: format_name(format).into(),
            strict: opts.strict,
            files,
        };
        Ok((bundle, scene, warnings))
    }

    fn load(&self, ov: &Overrides) -> Result<(Scene, Vec<String>), BundleError> {
        let format = match self.format.as_str() {
            "toml" => Format::Toml,
            "pbrt" => Format::Pbrt,
            f => return Err(BundleError::Malformed(format!("unknown format {f:?}"))),
        };
        let files: BTreeMap<&str, &[u8]> = self
            .files
            .iter()
            .map(|f| (f.path.as_str(), f.data.as_slice()))
            .collect();
        let read = |p: &Path| -> std::io::Result<Vec<u8>> {
            let key = p.to_string_lossy();
            files.get(key.as_ref()).map(|b| b.to_vec()).ok_or_else(|| {
                std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "not in the scene bundle the submitter sent",
                )
            })
        };
        let opts = LoadOptions {
            format: Some(format),
            strict: self.strict,
        };
        Ok(rackfocus_scene::load_from(
            Path::new(&self.name),
            &opts,
            ov,
            &read,
        )?)
    }

    fn encode(&self) -> Vec<u8> {
        let mut b = self.clone();
        b.files.sort_by(|x, y| x.path.cmp(&y.path));
        prost::Message::encode_to_vec(&b)
    }

    fn hash_hex(&self) -> String {
        hash_hex(&self.encode())
    }
}

/// SHA-256 of `bytes` in lowercase hex.
pub fn hash_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    crate::hex(&sha2::Sha256::digest(bytes))
}

/// Splits a payload into chunks of at most [`CHUNK_BYTES`] (one empty chunk if empty).
pub fn chunks(bytes: &[u8]) -> Vec<Chunk> {
    let total = bytes.len() as u64;
    if bytes.is_empty() {
        return vec![Chunk {
            offset: 0,
            total: 0,
            data: Default::default(),
        }];
    }
    bytes
        .chunks(CHUNK_BYTES)
        .enumerate()
        .map(|(i, c)| Chunk {
            offset: (i * CHUNK_BYTES) as u64,
            total,
            data: prost::bytes::Bytes::copy_from_slice(c),
        })
        .collect()
}

/// Reassembles a chunked payload, checking order, the stated total and a size limit.
#[derive(Debug)]
pub struct Assembler {
    what: String,
    limit: u64,
    total: Option<u64>,
    buf: Vec<u8>,
}

impl Assembler {
    pub fn new(what: impl Into<String>, limit: u64) -> Self {
        Assembler {
            what: what.into(),
            limit,
            total: None,
            buf: Vec::new(),
        }
    }

    pub fn push(&mut self, c: &Chunk) -> Result<(), BundleError> {
        if c.total > self.limit {
            return Err(BundleError::TooLarge {
                what: self.what.clone(),
                got: c.total,
                limit: self.limit,
            });
        }
        match self.total {
            None => {
                // Grows as bytes arrive: a stated total is not a promise to send them.
                self.buf.reserve(c.total.min(16 << 20) as usize);
                self.total = Some(c.total);
            }
            Some(t) if t != c.total => {
                return Err(BundleError::Malformed(format!(
                    "{}: chunks disagree on the total ({t} and {})",
                    self.what, c.total
                )))
            }
            Some(_) => {}
        }
        if c.offset != self.buf.len() as u64 {
            return Err(BundleError::OutOfOrder {
                got: c.offset,
                want: self.buf.len() as u64,
            });
        }
        if self.buf.len() as u64 + c.data.len() as u64 > c.total {
            return Err(BundleError::Malformed(format!(
                "{}: more bytes than the stated total of {}",
                self.what, c.total
            )));
        }
        self.buf.extend_from_slice(&c.data);
        Ok(())
    }

    /// The payload, once every byte has arrived.
    pub fn finish(self) -> Result<Vec<u8>, BundleError> {
        let total = self.total.unwrap_or(0);
        if self.buf.len() as u64 != total {
            return Err(BundleError::Malformed(format!(
                "{}: stream ended after {} of {total} bytes",
                self.what,
                self.buf.len()
            )));
        }
        Ok(self.buf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_reassemble_and_check_order() {
        let data: Vec<u8> = (0..(2 * CHUNK_BYTES + 17)).map(|i| i as u8).collect();
        let cs = chunks(&data);
        assert_eq!(cs.len(), 3);
        let mut a = Assembler::new("payload", 1 << 30);
        for c in &cs {
            a.push(c).unwrap();
        }
        assert_eq!(a.finish().unwrap(), data);

        let mut a = Assembler::new("payload", 1 << 30);
        a.push(&cs[0]).unwrap();
        assert!(matches!(
            a.push(&cs[2]),
            Err(BundleError::OutOfOrder { .. })
        ));
        let mut a = Assembler::new("payload", 1 << 30);
        a.push(&cs[0]).unwrap();
        assert!(a.finish().is_err(), "a truncated stream is an error");
        let mut a = Assembler::new("payload", 1000);
        assert!(matches!(a.push(&cs[0]), Err(BundleError::TooLarge { .. })));
    }
}
