//! The crash-anywhere model (`rackfocus_coordinator::model`) over many seeds: the test
//! runs 2,000 in CI; this runs as many as asked and prints what they exercised and how
//! long they took.
//!
//! `cargo bench -p rackfocus-coordinator --bench model -- [SEEDS] [FIRST]` (default
//! 100,000 from 0; 20 under `cargo test`). The state store of each seed lives in /dev/shm where there is one.

use std::time::Instant;

fn main() {
    // cargo bench passes `--bench`; numbers are ours.
    let nums: Vec<u64> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    // `cargo test --all-targets` runs this too, without `--bench`: then 20 seeds check
    // that it works (the unit test runs 2,000).
    let full = std::env::args().any(|a| a == "--bench");
    let seeds = nums
        .first()
        .copied()
        .unwrap_or(if full { 100_000 } else { 20 });
    let first = nums.get(1).copied().unwrap_or(0);
    let base = if std::path::Path::new("/dev/shm").is_dir() {
        tempfile::tempdir_in("/dev/shm")
    } else {
        tempfile::tempdir()
    }
    .expect("a temporary folder");
    let t0 = Instant::now();
    let mut total = rackfocus_coordinator::model::Tally::default();
    for seed in first..first + seeds {
        let dir = base.path().join(seed.to_string());
        match rackfocus_coordinator::model::run(&dir, seed) {
            Ok(t) => total += t,
            Err(e) => {
                eprintln!("FAILED: {e}");
                std::process::exit(1);
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    let secs = t0.elapsed().as_secs_f64();
    let t = total;
    println!(
        "crash-anywhere model: seeds {first}..{}, all passed, {secs:.0} s",
        first + seeds
    );
    println!(
        "  {} events, {} crashes, {} checkpoints ({} failed), {} quarantines committed",
        t.events, t.crashes, t.checkpoints, t.failed_checkpoints, t.quarantines
    );
    println!(
        "  {} frames written, {} writes failed and retried, {} lies told ({} kept in frames \
         sealed before their liar was caught), {} merged units lost to crashes (each within \
         units_not_checkpointed)",
        t.frames_written, t.failed_writes, t.lies, t.lies_kept, t.units_lost
    );
    println!(
        "  {} merged units restored in question (a quarantine's check of them was open at the \
         crash) and checked again",
        t.restored_in_question
    );
    println!(
        "  {} adaptive stage decisions given back to the state (a crash or a checkpoint may \
         fall between taking and giving back)",
        t.decisions
    );
    println!(
        "  jobs: {} done, {} cancelled, {} failed (a unit failed three times or lost its worker ten)",
        t.jobs_done, t.jobs_cancelled, t.jobs_failed
    );
}
