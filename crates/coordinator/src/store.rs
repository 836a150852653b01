//! The coordinator's durable state: one SQLite database in the state folder.
//!
//! Why SQLite (through rusqlite, with SQLite compiled from its bundled source): it is
//! embedded (no server to install or start), every state change that matters is one ACID
//! transaction, the file survives `kill -9` at any moment (write-ahead log, `synchronous =
//! FULL`), and the database can be opened with the `sqlite3` shell when a user needs to look
//! inside. Flamenco's manager keeps its jobs the same way. redb would do too; SQLite's
//! tooling and its record for surviving crashes decided it.
//!
//! What is kept: the job-id sequence (never reused), the run counter (each start is a new
//! run), every job's specification, state and finished frames, and for each frame being
//! merged its exact partial sums and the bitset of units they hold, as of the last
//! checkpoint, with the merged units whose result is in question (`suspects`: a
//! quarantined session answered for them and their check is open; written in the same
//! transaction as the row). What is not: leases and sessions (workers register again after a restart)
//! and units merged since the last checkpoint, which are traced again. The scene bundles
//! live beside the database, one file per content hash (see `scenes`).
//!
//! The state machine stays plain data: this module only reads rows into it and writes
//! snapshots of it.

use crate::job::{Bits, Job, JobSpec, JobState};
use crate::sums::Sums;
use rackfocus_core::adaptive::Mask;
use rusqlite::{params, Connection, OptionalExtension};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

const SCHEMA_VERSION: i64 = 1;

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs (
    id INTEGER PRIMARY KEY,
    spec TEXT NOT NULL,
    state TEXT NOT NULL,
    error TEXT,
    reproducible INTEGER NOT NULL,
    completed TEXT NOT NULL,
    finished_unix INTEGER
);
CREATE TABLE IF NOT EXISTS frames (
    job INTEGER NOT NULL,
    idx INTEGER NOT NULL,
    written INTEGER NOT NULL,
    bits BLOB,
    sums BLOB,
    aovs BLOB,
    stage INTEGER NOT NULL DEFAULT 0,
    active BLOB,
    PRIMARY KEY (job, idx)
);
CREATE TABLE IF NOT EXISTS suspects (
    job INTEGER NOT NULL,
    idx INTEGER NOT NULL,
    unit INTEGER NOT NULL,
    digest BLOB NOT NULL,
    PRIMARY KEY (job, idx, unit)
);
CREATE TABLE IF NOT EXISTS quarantines (
    run INTEGER NOT NULL,
    worker INTEGER NOT NULL,
    name TEXT NOT NULL,
    job INTEGER NOT NULL,
    unit INTEGER NOT NULL,
    digest BLOB NOT NULL,
    agreed BLOB NOT NULL,
    units_retraced INTEGER NOT NULL,
    frames_at_risk TEXT NOT NULL,
    unix INTEGER NOT NULL,
    PRIMARY KEY (run, worker)
);
";

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StoreError {
    #[error("--state-dir {path}: {message}")]
    Dir { path: PathBuf, message: String },
    #[error(
        "--state-dir {path} is in use by another coordinator (its lock is held); \
         stop it, or give this one another --state-dir"
    )]
    Locked { path: PathBuf },
    #[error(
        "--state-dir {path}: the state database is unreadable ({message}); it was left as it is"
    )]
    Corrupt { path: PathBuf, message: String },
    #[error(
        "--state-dir {path} holds the state of build {theirs}, and this is build {ours}: \
         partial sums of two builds must not be merged. Finish those jobs with that build, \
         or give this coordinator another --state-dir (the old one is left as it is)"
    )]
    OtherBuild {
        path: PathBuf,
        theirs: String,
        ours: String,
    },
    #[error(
        "--state-dir {path}: schema version {version} is newer than this build's {SCHEMA_VERSION}"
    )]
    NewerSchema { path: PathBuf, version: i64 },
    #[error("state database {path}: {message}")]
    Write { path: PathBuf, message: String },
    #[error(
        "--state-dir {path}: the state database is {what}, but the output folder {output} \
         holds job folders (up to job-{highest}): their state would be lost. Restore \
         state.sqlite3 (with its -wal file), give the --state-dir that holds it, or pass \
         --fresh-state to start a new state (the job folders and frames stay; new jobs get \
         higher ids)"
    )]
    Missing {
        path: PathBuf,
        what: &'static str,
        output: PathBuf,
        highest: u64,
    },
}

/// Refuses to start over a state database that is missing or empty (with an empty or no
/// write-ahead log) when the output folder holds job folders: that state was lost or is
/// elsewhere, and an empty one would start as if no job had ever run.
pub fn expect_state(dir: &Path, output: &Path, highest: u64) -> Result<(), StoreError> {
    let size = |name: &str| std::fs::metadata(dir.join(name)).map(|m| m.len()).ok();
    let what = match (size("state.sqlite3"), size("state.sqlite3-wal")) {
        (None, None | Some(0)) => "missing",
        (Some(0), None | Some(0)) => "empty (0 bytes)",
        _ => return Ok(()),
    };
    Err(StoreError::Missing {
        path: dir.to_path_buf(),
        what,
        output: output.to_path_buf(),
        highest,
    })
}

/// What changed since the last checkpoint, copied out under the state lock.
#[derive(Debug, Default)]
pub struct Snapshot {
    pub jobs: Vec<JobRow>,
    pub frames: Vec<FrameRow>,
    /// Jobs forgotten (`--keep-finished`): their rows go.
    pub evicted: Vec<u64>,
    /// Quarantines decided since the last checkpoint: recorded with the frame resets they
    /// caused, in the same transaction.
    pub quarantines: Vec<QuarantineRow>,
}

impl Snapshot {
    pub fn is_empty(&self) -> bool {
        self.jobs.is_empty()
            && self.frames.is_empty()
            && self.evicted.is_empty()
            && self.quarantines.is_empty()
    }
}

/// A quarantined session, as the `quarantines` table keeps it (for the record: sessions
/// end with their run, so a restart does not read it back).
#[derive(Debug, Clone)]
pub struct QuarantineRow {
    pub run: u64,
    pub worker: u64,
    pub name: String,
    pub evidence: crate::state::Evidence,
}

impl QuarantineRow {
    pub fn new(run: u64, q: &crate::state::Quarantined) -> Self {
        QuarantineRow {
            run,
            worker: q.worker,
            name: q.name.clone(),
            evidence: q.evidence.clone(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct JobRow {
    pub id: u64,
    pub state: JobState,
    pub error: Option<String>,
    pub reproducible: bool,
    pub completed: Vec<u32>,
    pub finished_unix: Option<u64>,
}

#[derive(Debug)]
pub struct FrameRow {
    pub job: u64,
    pub idx: u32,
    pub written: bool,
    pub merge: Option<(Sums, Bits)>,
    /// Adaptive sampling's stage and pixels (`Frame::stage`, `Frame::active`).
    pub stage: u32,
    pub active: Option<Mask>,
    /// Merged units whose result is in question (a check was open on them, against the
    /// digest merged): a restore checks them again. Kept only with a film.
    pub suspects: Vec<(u64, [u8; 16])>,
}

/// A job as the database held it.
pub struct StoredJob {
    pub spec: JobSpec,
    pub row: JobRow,
    pub frames: Vec<FrameRow>,
}

pub struct Store {
    /// The database and the folder's lock; `None` once closed (a coordinator that stopped
    /// lets the next one in at once, whatever tasks of it are still winding down).
    conn: Mutex<Option<(Connection, std::fs::File)>>,
    path: PathBuf,
}

fn state_name(s: JobState) -> &'static str {
    match s {
        JobState::Queued => "queued",
        JobState::Running => "running",
        JobState::Done => "done",
        JobState::Failed => "failed",
        JobState::Cancelled => "cancelled",
    }
}

fn parse_state(s: &str) -> Option<JobState> {
    Some(match s {
        "queued" => JobState::Queued,
        "running" => JobState::Running,
        "done" => JobState::Done,
        "failed" => JobState::Failed,
        "cancelled" => JobState::Cancelled,
        _ => return None,
    })
}

fn lock_dir(dir: &Path) -> Result<std::fs::File, StoreError> {
    let path = dir.join("lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| StoreError::Dir {
            path: dir.to_path_buf(),
            message: format!("cannot open {}: {e}", path.display()),
        })?;
    use std::os::unix::io::AsRawFd;
    // SAFETY: flock on a descriptor we own; released when the file closes.
    let r = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if r != 0 {
        return Err(StoreError::Locked {
            path: dir.to_path_buf(),
        });
    }
    Ok(f)
}

/// The open database, under the store's mutex.
struct ConnGuard<'a>(std::sync::MutexGuard<'a, Option<(Connection, std::fs::File)>>);

impl std::ops::Deref for ConnGuard<'_> {
    type Target = Connection;
    fn deref(&self) -> &Connection {
        &self.0.as_ref().expect("checked when taken").0
    }
}

impl std::ops::DerefMut for ConnGuard<'_> {
    fn deref_mut(&mut self) -> &mut Connection {
        &mut self.0.as_mut().expect("checked when taken").0
    }
}

impl Store {
    /// Opens (or creates) the state in `dir` and starts a new run; returns the store and
    /// the run's id. Never deletes or rewrites what it cannot read.
    pub fn open(dir: &Path, build_id: &str) -> Result<(Store, u64), StoreError> {
        std::fs::create_dir_all(dir).map_err(|e| StoreError::Dir {
            path: dir.to_path_buf(),
            message: e.to_string(),
        })?;
        let probe = dir.join(".write-probe");
        std::fs::write(&probe, b"").map_err(|e| StoreError::Dir {
            path: dir.to_path_buf(),
            message: format!("not writable: {e}"),
        })?;
        let _ = std::fs::remove_file(&probe);
        let lock = lock_dir(dir)?;
        let path = dir.join("state.sqlite3");
        let corrupt = |e: rusqlite::Error| StoreError::Corrupt {
            path: dir.to_path_buf(),
            message: e.to_string(),
        };
        let conn = Connection::open(&path).map_err(corrupt)?;
        let check: String = conn
            .query_row("PRAGMA quick_check", [], |r| r.get(0))
            .map_err(corrupt)?;
        if check != "ok" {
            return Err(StoreError::Corrupt {
                path: dir.to_path_buf(),
                message: check,
            });
        }
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(corrupt)?;
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(corrupt)?;
        conn.execute_batch(SCHEMA).map_err(corrupt)?;
        let store = Store {
            conn: Mutex::new(Some((conn, lock))),
            path,
        };
        let run = store.start_run(dir, build_id)?;
        Ok((store, run))
    }

    fn conn(&self) -> Result<ConnGuard<'_>, StoreError> {
        let g = self.conn.lock().unwrap_or_else(|e| e.into_inner());
        if g.is_none() {
            return Err(self.write_err("the coordinator has stopped"));
        }
        Ok(ConnGuard(g))
    }

    /// Closes the database and releases the folder's lock.
    pub fn close(&self) {
        self.conn.lock().unwrap_or_else(|e| e.into_inner()).take();
    }

    fn write_err(&self, e: impl std::fmt::Display) -> StoreError {
        StoreError::Write {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    fn start_run(&self, dir: &Path, build_id: &str) -> Result<u64, StoreError> {
        let mut c = self.conn()?;
        let tx = c.transaction().map_err(|e| self.write_err(e))?;
        let get = |k: &str| -> Result<Option<String>, rusqlite::Error> {
            tx.query_row("SELECT value FROM meta WHERE key = ?1", [k], |r| r.get(0))
                .optional()
        };
        let corrupt = |m: String| StoreError::Corrupt {
            path: dir.to_path_buf(),
            message: m,
        };
        match get("schema_version").map_err(|e| corrupt(e.to_string()))? {
            None => {
                for (k, v) in [
                    ("schema_version", SCHEMA_VERSION.to_string()),
                    ("build_id", build_id.to_string()),
                    ("next_job", "1".to_string()),
                    ("run", "0".to_string()),
                ] {
                    tx.execute(
                        "INSERT INTO meta (key, value) VALUES (?1, ?2)",
                        params![k, v],
                    )
                    .map_err(|e| self.write_err(e))?;
                }
            }
            Some(v) => {
                let version: i64 = v
                    .parse()
                    .map_err(|_| corrupt(format!("schema_version {v:?}")))?;
                if version > SCHEMA_VERSION {
                    return Err(StoreError::NewerSchema {
                        path: dir.to_path_buf(),
                        version,
                    });
                }
                let theirs = get("build_id")
                    .map_err(|e| corrupt(e.to_string()))?
                    .unwrap_or_default();
                if theirs != build_id {
                    return Err(StoreError::OtherBuild {
                        path: dir.to_path_buf(),
                        theirs,
                        ours: build_id.to_string(),
                    });
                }
            }
        }
        let run: u64 = get("run")
            .map_err(|e| corrupt(e.to_string()))?
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| corrupt("no run counter".into()))?;
        tx.execute(
            "UPDATE meta SET value = ?1 WHERE key = 'run'",
            [(run + 1).to_string()],
        )
        .map_err(|e| self.write_err(e))?;
        tx.commit().map_err(|e| self.write_err(e))?;
        Ok(run + 1)
    }

    /// Takes the next job id, at least `floor`; the sequence is durable before the id is
    /// used, so no id is ever given twice.
    pub fn next_job_id(&self, floor: u64) -> Result<u64, StoreError> {
        let mut c = self.conn()?;
        let tx = c.transaction().map_err(|e| self.write_err(e))?;
        let next: u64 = tx
            .query_row("SELECT value FROM meta WHERE key = 'next_job'", [], |r| {
                r.get::<_, String>(0)
            })
            .map_err(|e| self.write_err(e))?
            .parse()
            .map_err(|e| self.write_err(e))?;
        let id = next.max(floor).max(1);
        tx.execute(
            "UPDATE meta SET value = ?1 WHERE key = 'next_job'",
            [(id + 1).to_string()],
        )
        .map_err(|e| self.write_err(e))?;
        tx.commit().map_err(|e| self.write_err(e))?;
        Ok(id)
    }

    /// Records a new job (before its id is answered to the submitter).
    pub fn insert_job(&self, spec: &JobSpec) -> Result<(), StoreError> {
        let text = serde_json::to_string(spec).map_err(|e| self.write_err(e))?;
        self.conn()?
            .execute(
                "INSERT INTO jobs (id, spec, state, error, reproducible, completed) \
                 VALUES (?1, ?2, 'queued', NULL, 1, '[]')",
                params![spec.id as i64, text],
            )
            .map_err(|e| self.write_err(e))?;
        Ok(())
    }

    /// Writes a snapshot in one transaction.
    pub fn write(&self, snap: &Snapshot) -> Result<(), StoreError> {
        let mut c = self.conn()?;
        let tx = c.transaction().map_err(|e| self.write_err(e))?;
        for j in &snap.jobs {
            let completed = serde_json::to_string(&j.completed).map_err(|e| self.write_err(e))?;
            tx.execute(
                "UPDATE jobs SET state = ?2, error = ?3, reproducible = ?4, completed = ?5, \
                 finished_unix = ?6 WHERE id = ?1",
                params![
                    j.id as i64,
                    state_name(j.state),
                    j.error,
                    j.reproducible,
                    completed,
                    j.finished_unix.map(|t| t as i64)
                ],
            )
            .map_err(|e| self.write_err(e))?;
        }
        for f in &snap.frames {
            write_suspects(&tx, f).map_err(|e| self.write_err(e))?;
            match (&f.merge, f.written) {
                (Some((film, bits)), false) => {
                    write_film(&tx, f, film, bits).map_err(|e| self.write_err(e))?;
                    Ok(1)
                }
                (_, true) => tx.execute(
                    "INSERT OR REPLACE INTO frames (job, idx, written, bits, sums, aovs) \
                     VALUES (?1, ?2, 1, NULL, NULL, NULL)",
                    params![f.job as i64, f.idx],
                ),
                (None, false) => tx.execute(
                    "DELETE FROM frames WHERE job = ?1 AND idx = ?2",
                    params![f.job as i64, f.idx],
                ),
            }
            .map_err(|e| self.write_err(e))?;
        }
        for q in &snap.quarantines {
            let ev = &q.evidence;
            let at_risk =
                serde_json::to_string(&ev.frames_at_risk).map_err(|e| self.write_err(e))?;
            tx.execute(
                "INSERT OR REPLACE INTO quarantines (run, worker, name, job, unit, digest, \
                 agreed, units_retraced, frames_at_risk, unix) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
                params![
                    q.run as i64,
                    q.worker as i64,
                    q.name,
                    ev.job as i64,
                    ev.unit as i64,
                    ev.digest.as_slice(),
                    ev.agreed.as_slice(),
                    ev.units_retraced as i64,
                    at_risk,
                    crate::job::unix_now() as i64
                ],
            )
            .map_err(|e| self.write_err(e))?;
        }
        for id in &snap.evicted {
            tx.execute("DELETE FROM suspects WHERE job = ?1", [*id as i64])
                .map_err(|e| self.write_err(e))?;
            tx.execute("DELETE FROM frames WHERE job = ?1", [*id as i64])
                .map_err(|e| self.write_err(e))?;
            tx.execute("DELETE FROM jobs WHERE id = ?1", [*id as i64])
                .map_err(|e| self.write_err(e))?;
        }
        tx.commit().map_err(|e| self.write_err(e))
    }

    /// Every job kept, with its frames' progress as of the last checkpoint.
    pub fn load(&self) -> Result<Vec<StoredJob>, StoreError> {
        let c = self.conn()?;
        let bad = |m: String| StoreError::Corrupt {
            path: self.path.clone(),
            message: m,
        };
        let mut stmt = c
            .prepare(
                "SELECT id, spec, state, error, reproducible, completed, finished_unix \
                 FROM jobs ORDER BY id",
            )
            .map_err(|e| bad(e.to_string()))?;
        type Raw = (
            i64,
            String,
            String,
            Option<String>,
            bool,
            String,
            Option<i64>,
        );
        let rows: Vec<Raw> = stmt
            .query_map([], |r| {
                Ok((
                    r.get(0)?,
                    r.get(1)?,
                    r.get(2)?,
                    r.get(3)?,
                    r.get(4)?,
                    r.get(5)?,
                    r.get(6)?,
                ))
            })
            .and_then(|it| it.collect())
            .map_err(|e| bad(e.to_string()))?;
        let mut jobs = Vec::with_capacity(rows.len());
        for (id, spec, state, error, reproducible, completed, finished) in rows {
            let spec: JobSpec =
                serde_json::from_str(&spec).map_err(|e| bad(format!("job {id}: {e}")))?;
            let state =
                parse_state(&state).ok_or_else(|| bad(format!("job {id}: state {state:?}")))?;
            let completed: Vec<u32> = serde_json::from_str(&completed)
                .map_err(|e| bad(format!("job {id}: completed frames: {e}")))?;
            if spec.id != id as u64 || spec.frames.is_empty() || spec.layout.tile == 0 {
                return Err(bad(format!(
                    "job {id}: its specification does not fit its row"
                )));
            }
            let frames = self.load_frames(&c, &spec)?;
            jobs.push(StoredJob {
                row: JobRow {
                    id: id as u64,
                    state,
                    error,
                    reproducible,
                    completed,
                    finished_unix: finished.map(|t| t as u64),
                },
                spec,
                frames,
            });
        }
        Ok(jobs)
    }

    fn load_frames(&self, c: &Connection, spec: &JobSpec) -> Result<Vec<FrameRow>, StoreError> {
        let bad = |m: String| StoreError::Corrupt {
            path: self.path.clone(),
            message: format!("job {}: {m}", spec.id),
        };
        let mut stmt = c
            .prepare(
                "SELECT idx, written, bits, sums, aovs, stage, active FROM frames \
                 WHERE job = ?1 ORDER BY idx",
            )
            .map_err(|e| bad(e.to_string()))?;
        type Blob = Option<Vec<u8>>;
        type Raw = (u32, bool, Blob, Blob, Blob, u32, Blob);
        let rows: Vec<Raw> = stmt
            .query_map([spec.id as i64], |r| {
                Ok((
                    r.get(0)?,
                    r.get(1)?,
                    r.get(2)?,
                    r.get(3)?,
                    r.get(4)?,
                    r.get(5)?,
                    r.get(6)?,
                ))
            })
            .and_then(|it| it.collect())
            .map_err(|e| bad(e.to_string()))?;
        let l = spec.layout;
        let mut out = Vec::new();
        for (idx, written, bits, sums, aovs, stage, active) in rows {
            if idx as usize >= spec.frames.len() {
                return Err(bad(format!("frame index {idx} out of range")));
            }
            let (_, _, w, h) = l.rect;
            if stage >= l.stages() {
                return Err(bad(format!(
                    "frame {idx}: adaptive stage {stage} out of range"
                )));
            }
            let active = match active {
                None => None,
                Some(a) => Some(Mask::from_tile_bytes(&a, w, h).ok_or_else(|| {
                    bad(format!(
                        "frame {idx}: adaptive pixel mask of the wrong size"
                    ))
                })?),
            };
            let merge = match (written, bits, sums, aovs) {
                (false, Some(b), Some(s), Some(a)) => {
                    let bits = Bits::from_bytes(&b, l.units_per_frame())
                        .ok_or_else(|| bad(format!("frame {idx}: bitset of the wrong size")))?;
                    let (x, y, w, h) = l.rect;
                    let film = rackfocus_proto::decode_film(x, y, w, h, spec.aovs, &s, &a)
                        .map_err(|e| bad(format!("frame {idx}: {e}")))?;
                    Some((Sums::from_film(&film, l.tile), bits))
                }
                _ => None,
            };
            let suspects = if merge.is_some() {
                self.load_suspects(c, spec, idx)?
            } else {
                Vec::new()
            };
            out.push(FrameRow {
                job: spec.id,
                idx,
                written,
                merge,
                stage,
                active,
                suspects,
            });
        }
        Ok(out)
    }

    fn load_suspects(
        &self,
        c: &Connection,
        spec: &JobSpec,
        idx: u32,
    ) -> Result<Vec<(u64, [u8; 16])>, StoreError> {
        let bad = |m: String| StoreError::Corrupt {
            path: self.path.clone(),
            message: format!("job {}, frame {idx}: {m}", spec.id),
        };
        let mut stmt = c
            .prepare("SELECT unit, digest FROM suspects WHERE job = ?1 AND idx = ?2 ORDER BY unit")
            .map_err(|e| bad(e.to_string()))?;
        let rows: Vec<(i64, Vec<u8>)> = stmt
            .query_map(params![spec.id as i64, idx], |r| Ok((r.get(0)?, r.get(1)?)))
            .and_then(|it| it.collect())
            .map_err(|e| bad(e.to_string()))?;
        let upf = spec.layout.units_per_frame();
        let frame = idx as u64 * upf..(idx as u64 + 1) * upf;
        rows.into_iter()
            .map(|(unit, d)| {
                let unit = u64::try_from(unit).ok().filter(|u| frame.contains(u));
                let unit =
                    unit.ok_or_else(|| bad("a unit in question outside the frame".into()))?;
                let digest: [u8; 16] = d
                    .try_into()
                    .map_err(|_| bad(format!("unit {unit}: a digest of the wrong size")))?;
                Ok((unit, digest))
            })
            .collect()
    }
}

/// Replaces a frame's suspects with the row's (none unless it keeps a film).
fn write_suspects(tx: &rusqlite::Transaction<'_>, f: &FrameRow) -> rusqlite::Result<()> {
    tx.execute(
        "DELETE FROM suspects WHERE job = ?1 AND idx = ?2",
        params![f.job as i64, f.idx],
    )?;
    if f.merge.is_none() || f.written {
        return Ok(());
    }
    for (unit, digest) in &f.suspects {
        tx.execute(
            "INSERT INTO suspects (job, idx, unit, digest) VALUES (?1, ?2, ?3, ?4)",
            params![f.job as i64, f.idx, *unit as i64, digest.as_slice()],
        )?;
    }
    Ok(())
}

/// Pixels encoded at a time into a frame's blob: the film is never encoded whole.
const PIXELS_PER_WRITE: usize = 4096;

/// A frame's partial sums, streamed into zero-filled blobs a slice at a time (incremental
/// blob I/O) in row-major order, read from the tiles the checkpoint shares with the state:
/// a checkpoint of a large frame holds no copy of its film, only a small buffer.
fn write_film(
    tx: &rusqlite::Transaction<'_>,
    f: &FrameRow,
    film: &Sums,
    bits: &Bits,
) -> Result<(), Box<dyn std::error::Error>> {
    let (job, idx) = (f.job, f.idx);
    let pixels = film.width() as usize * film.height() as usize;
    let sums_len = pixels * rackfocus_proto::PIXEL_BYTES;
    let aovs_len = pixels * film.aovs().channels() * rackfocus_proto::AOV_BYTES;
    tx.execute(
        "INSERT OR REPLACE INTO frames (job, idx, written, bits, sums, aovs, stage, active) \
         VALUES (?1, ?2, 0, ?3, zeroblob(?4), zeroblob(?5), ?6, ?7)",
        params![
            job as i64,
            idx,
            bits.to_bytes(),
            sums_len as i64,
            aovs_len as i64,
            f.stage,
            f.active
                .as_ref()
                .map(|m| m.to_tile_bytes(0, 0, m.width, m.height))
        ],
    )?;
    let row = tx.last_insert_rowid();
    let pixels = film.rows().map(|(p, _)| p);
    stream_blob(tx, row, "sums", pixels, rackfocus_proto::encode_pixels)?;
    let aovs = film.rows().map(|(_, a)| a);
    stream_blob(tx, row, "aovs", aovs, rackfocus_proto::encode_aovs)?;
    Ok(())
}

/// Writes `runs`, encoded, into column `column` of frame row `row` (a zero-filled blob of
/// their encoded size), about [`PIXELS_PER_WRITE`] pixels' bytes at a time.
fn stream_blob<'a, T: 'a>(
    tx: &rusqlite::Transaction<'_>,
    row: i64,
    column: &str,
    runs: impl Iterator<Item = &'a [T]>,
    encode: fn(&[T], &mut Vec<u8>),
) -> Result<(), Box<dyn std::error::Error>> {
    use std::io::Write;
    const FULL: usize = PIXELS_PER_WRITE * rackfocus_proto::PIXEL_BYTES;
    let mut blob = tx.blob_open(rusqlite::MAIN_DB, "frames", column, row, false)?;
    let mut buf = Vec::with_capacity(FULL);
    for run in runs {
        encode(run, &mut buf);
        if buf.len() >= FULL {
            blob.write_all(&buf)?;
            buf.clear();
        }
    }
    blob.write_all(&buf)?;
    Ok(())
}

/// Rebuilds a job from its stored rows. Frames whose EXR exists (`on_disk`) are written:
/// the frame was finished after the last checkpoint, and a finished frame is never redone.
pub fn restore_job(stored: StoredJob, on_disk: impl Fn(u32) -> bool) -> Job {
    let StoredJob { spec, row, frames } = stored;
    let mut job = Job::new(spec);
    job.state = row.state;
    job.error = row.error;
    job.reproducible = row.reproducible;
    job.completed_frames = row.completed;
    job.finished_unix = row.finished_unix;
    job.dirty = false;
    let mut rows: Vec<Option<FrameRow>> = (0..job.frames.len()).map(|_| None).collect();
    for f in frames {
        let i = f.idx as usize;
        rows[i] = Some(f);
    }
    let upf = job.spec.layout.units_per_frame();
    let pixels_spp = job.spec.layout.pixels() * job.spec.layout.spp;
    let mut completed: std::collections::HashSet<u32> =
        job.completed_frames.iter().copied().collect();
    for (i, row) in rows.into_iter().enumerate() {
        let number = job.spec.frames[i];
        let recorded = row.as_ref().is_some_and(|r| r.written);
        let fr = &mut job.frames[i];
        if recorded || on_disk(number) {
            fr.written = true;
            // Finished after the last checkpoint: recorded at the next one.
            fr.dirty = !recorded;
            job.dirty |= !recorded;
            job.units_done += upf;
            job.samples_done += pixels_spp;
            if completed.insert(number) {
                job.completed_frames.push(number);
            }
        } else if let Some(FrameRow {
            merge: Some((film, bits)),
            stage,
            active,
            suspects,
            ..
        }) = row
        {
            if !job.state.is_terminal() {
                fr.stage = stage;
                fr.active = active;
                fr.merged = bits.count();
                fr.stored = fr.merged;
                job.units_done += fr.merged;
                job.samples_done += film.samples();
                fr.merge = Some((film, bits));
                job.reopen_suspects(i, &suspects);
            }
        }
    }
    if !job.state.is_terminal() && job.frames.iter().all(|f| f.written) {
        job.finish(JobState::Done, None, 0);
    }
    job
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::fixture::{job, report, session, state, UNITS};

    #[test]
    fn each_start_is_a_new_run_and_no_job_id_is_given_twice() {
        let dir = tempfile::tempdir().unwrap();
        let (s, run) = Store::open(dir.path(), "b1").unwrap();
        assert_eq!(run, 1);
        assert_eq!(s.next_job_id(0).unwrap(), 1);
        assert_eq!(s.next_job_id(0).unwrap(), 2);
        assert_eq!(
            s.next_job_id(10).unwrap(),
            10,
            "a floor from job folders on disk"
        );
        s.close();
        let (s, run) = Store::open(dir.path(), "b1").unwrap();
        assert_eq!(run, 2);
        assert_eq!(s.next_job_id(3).unwrap(), 11);
    }

    #[test]
    fn one_coordinator_holds_a_state_folder_and_another_build_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (s, _) = Store::open(dir.path(), "b1").unwrap();
        assert!(matches!(
            Store::open(dir.path(), "b1"),
            Err(StoreError::Locked { .. })
        ));
        s.close();
        let e = Store::open(dir.path(), "b2").err().expect("another build");
        assert!(matches!(&e, StoreError::OtherBuild { theirs, ours, .. }
            if theirs == "b1" && ours == "b2"));
        // Refused and left as it is: the first build still opens it, at its next run.
        assert_eq!(Store::open(dir.path(), "b1").unwrap().1, 2);
    }

    #[test]
    fn a_lost_database_beside_job_folders_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("frames");
        let e = expect_state(dir.path(), &out, 4).unwrap_err();
        assert!(matches!(
            e,
            StoreError::Missing {
                what: "missing",
                highest: 4,
                ..
            }
        ));
        std::fs::write(dir.path().join("state.sqlite3"), b"").unwrap();
        let e = expect_state(dir.path(), &out, 4).unwrap_err();
        assert!(e.to_string().contains("empty (0 bytes)"), "{e}");
        Store::open(dir.path(), "b").unwrap().0.close();
        assert!(expect_state(dir.path(), &out, 4).is_ok());
    }

    #[test]
    fn a_database_that_is_not_one_is_named_and_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let garbage = b"not a database, whatever its name".repeat(200);
        std::fs::write(dir.path().join("state.sqlite3"), &garbage).unwrap();
        let e = Store::open(dir.path(), "b").err().expect("refused");
        assert!(matches!(e, StoreError::Corrupt { .. }), "{e}");
        let kept = std::fs::read(dir.path().join("state.sqlite3")).unwrap();
        assert_eq!(kept, garbage);
    }

    /// A checkpoint of a frame half merged reads back as the same sums and bitset, and a
    /// job restored from it resumes with exactly those units merged.
    #[test]
    fn a_checkpoint_restores_a_frames_exact_sums_and_the_units_they_hold() {
        let dir = tempfile::tempdir().unwrap();
        let (s, _) = Store::open(dir.path(), "b").unwrap();
        let mut st = state();
        let j = job(1, 2);
        s.insert_job(&j.spec).unwrap();
        st.add_job(j);
        let mut a = session(&mut st, UNITS as u32, 32, 0);
        let units = a.sent();
        for &u in units.iter().filter(|u| u.0 % 3 == 0) {
            report(&mut st, a.id, u, 1).unwrap();
        }
        let snap = crate::checkpoint::take(&mut st, 10);
        s.write(&snap).unwrap();
        let (film, bits) = st.jobs[&1].frames[0].merge.clone().unwrap();
        s.close();

        let (s, _) = Store::open(dir.path(), "b").unwrap();
        let mut stored = s.load().unwrap();
        assert_eq!(stored.len(), 1);
        let row = &stored[0];
        assert_eq!((row.spec.id, row.row.state), (1, JobState::Running));
        let f = row.frames.iter().find(|f| f.idx == 0).unwrap();
        let (got, got_bits) = f.merge.as_ref().unwrap();
        assert_eq!(got.to_film(), film.to_film());
        assert_eq!(got_bits, &bits);
        let restored = restore_job(stored.remove(0), |_| false);
        assert_eq!(restored.frames[0].merged, bits.count());
        assert!((0..UNITS).all(|u| restored.is_merged(u) == (u % 3 == 0)));
        assert!(!restored.frames[1].written);
    }

    #[test]
    fn an_evicted_job_leaves_no_rows_and_a_written_frame_is_never_redone() {
        let dir = tempfile::tempdir().unwrap();
        let (s, _) = Store::open(dir.path(), "b").unwrap();
        let mut st = state();
        for id in [1, 2] {
            let j = job(id, 2);
            s.insert_job(&j.spec).unwrap();
            st.add_job(j);
        }
        st.cancel(1, 0);
        s.write(&crate::checkpoint::take(&mut st, 0)).unwrap();
        let stored = s.load().unwrap();
        assert_eq!(stored.iter().map(|j| j.spec.id).collect::<Vec<_>>(), [2]);
        // Frame 2's file is on disk although no checkpoint recorded it.
        let job2 = restore_job(stored.into_iter().next().unwrap(), |n| n == 2);
        assert!(job2.frames[1].written && !job2.frames[0].written);
        assert_eq!(job2.completed_frames, [2]);
        assert!(job2.dirty, "recorded at the next checkpoint");
    }
}
