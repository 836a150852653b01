//! Scene bundles on disk, one file per content hash (`STATE/scenes/<sha256>.bundle`), so
//! a coordinator's memory does not grow with the scenes it was sent and a restart finds
//! them again. A bundle that no kept job uses is deleted once it has gone unused for the
//! upload time-to-live (an upload that is never submitted expires).
//!
//! Bundles no kept job uses are *pending*: their bytes are capped in all and per client
//! (`--max-pending-uploads`, `--max-pending-uploads-per-client`), so uploads that are never
//! submitted cannot fill the disk the frames are written to.

use std::collections::{BTreeSet, HashMap};
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, Instant};

pub struct Scenes {
    dir: PathBuf,
    /// Every bundle here: when it was last uploaded or used (guards the expiry of unused
    /// ones), its size and who uploaded it (for the caps on pending ones).
    touched: Mutex<HashMap<String, Kept>>,
    ttl: Duration,
}

struct Kept {
    at: Instant,
    bytes: u64,
    /// The client that uploaded it ("" for a bundle found at start).
    owner: String,
}

/// Pending bytes (bundles no kept job uses): in all, and of one client.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Pending {
    pub total: u64,
    pub client: u64,
}

/// A scene hash as the coordinator writes them: 64 lowercase hex digits. Checked before a
/// hash becomes part of a path.
pub fn valid_hash(h: &str) -> bool {
    h.len() == 64
        && h.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

impl Scenes {
    /// Opens the folder, creating it; bundles already there count as just touched.
    pub fn open(dir: PathBuf, ttl: Duration) -> std::io::Result<Scenes> {
        std::fs::create_dir_all(&dir)?;
        let now = Instant::now();
        let mut touched = HashMap::new();
        for e in std::fs::read_dir(&dir)? {
            let e = e?;
            let name = e.file_name().to_string_lossy().to_string();
            if let Some(h) = name.strip_suffix(".bundle") {
                if valid_hash(h) {
                    let bytes = e.metadata().map_or(0, |m| m.len());
                    let owner = String::new();
                    touched.insert(
                        h.to_string(),
                        Kept {
                            at: now,
                            bytes,
                            owner,
                        },
                    );
                }
            } else if name.starts_with('.') {
                // A bundle whose write was interrupted.
                let _ = std::fs::remove_file(e.path());
            }
        }
        Ok(Scenes {
            dir,
            touched: Mutex::new(touched),
            ttl,
        })
    }

    fn path(&self, hash: &str) -> PathBuf {
        self.dir.join(format!("{hash}.bundle"))
    }

    fn touched(&self) -> std::sync::MutexGuard<'_, HashMap<String, Kept>> {
        self.touched.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Whether a bundle of these bytes is here already (an upload of it stores nothing).
    pub fn has(&self, hash: &str) -> bool {
        self.touched().contains_key(hash)
    }

    /// Bytes of bundles that no job in `in_use` needs: in all, and uploaded by `client`.
    pub fn pending(&self, in_use: &BTreeSet<String>, client: &str) -> Pending {
        let mut p = Pending::default();
        for (_, k) in self.touched().iter().filter(|(h, _)| !in_use.contains(*h)) {
            p.total += k.bytes;
            if k.owner == client {
                p.client += k.bytes;
            }
        }
        p
    }

    /// Stores canonical bundle bytes under their hash (atomically; a bundle already there is
    /// the same bytes), as uploaded by `client`.
    pub fn put(&self, hash: &str, bytes: &[u8], client: &str) -> Result<(), String> {
        let path = self.path(hash);
        if !path.exists() {
            rackfocus_core::output::write_atomic(&path, |tmp| {
                std::fs::write(tmp, bytes).map_err(|e| e.to_string())
            })
            .map_err(|e| e.to_string())?;
        }
        let mut t = self.touched();
        let k = t.entry(hash.to_string()).or_insert(Kept {
            at: Instant::now(),
            bytes: bytes.len() as u64,
            owner: client.to_string(),
        });
        k.at = Instant::now();
        Ok(())
    }

    /// The bundle's bytes, if it is here (and not expired).
    pub fn get(&self, hash: &str) -> Option<Vec<u8>> {
        if !valid_hash(hash) {
            return None;
        }
        let bytes = std::fs::read(self.path(hash)).ok()?;
        if let Some(k) = self.touched().get_mut(hash) {
            k.at = Instant::now();
        }
        Some(bytes)
    }

    pub fn file(&self, hash: &str) -> Option<PathBuf> {
        let p = self.path(hash);
        (valid_hash(hash) && p.is_file()).then_some(p)
    }

    /// Deletes bundles that no job in `in_use` needs and nobody touched for the TTL.
    /// Returns how many went.
    pub fn expire(&self, in_use: &BTreeSet<String>) -> usize {
        let now = Instant::now();
        let mut gone = Vec::new();
        {
            let mut t = self.touched();
            for h in in_use {
                if let Some(x) = t.get_mut(h) {
                    x.at = now;
                }
            }
            t.retain(|h, k| {
                let keep = in_use.contains(h) || now.duration_since(k.at) < self.ttl;
                if !keep {
                    gone.push(h.clone());
                }
                keep
            });
        }
        for h in &gone {
            let _ = std::fs::remove_file(self.path(h));
            tracing::info!(scene = %h, "unused scene bundle expired");
        }
        gone.len()
    }
}
