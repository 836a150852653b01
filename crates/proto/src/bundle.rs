//! Scene bundles as bytes: their canonical encoding and content hash, and the chunking of
//! large payloads (bundles and frames) into bounded messages and back. What a bundle holds
//! and how a scene is loaded from one is `rackfocus-bundle`'s.

use crate::v1::{Chunk, SceneBundle};

/// Payload bytes per [`Chunk`].
pub const CHUNK_BYTES: usize = 1 << 20;

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BundleError {
    #[error("scene bundle: {0}")]
    Malformed(String),
    #[error("{what} is {got} bytes, more than the limit of {limit}")]
    TooLarge { what: String, got: u64, limit: u64 },
    #[error("chunk at offset {got}, expected {want}")]
    OutOfOrder { got: u64, want: u64 },
}

/// A bundle's canonical encoding (files sorted by path): what its hash is taken of.
pub fn encode_bundle(b: &SceneBundle) -> Vec<u8> {
    let mut b = b.clone();
    b.files.sort_by(|x, y| x.path.cmp(&y.path));
    prost::Message::encode_to_vec(&b)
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
