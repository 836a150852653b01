//! Every input kept for the fuzz targets (`fuzz/corpus/TARGET`, the seeds and what the
//! fuzzer kept; `fuzz/regressions/TARGET`, every input that once crashed, hung or ran out of
//! memory) runs through the same entry point as `cargo fuzz run TARGET`: none may panic or
//! take longer than a few seconds.

use std::path::PathBuf;
use std::time::{Duration, Instant};

fn fuzz_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz")
}

#[test]
fn every_kept_fuzz_input_returns_quickly_without_panicking() {
    let mut ran = 0;
    for (name, entry) in rackfocus_bundle::fuzzing::TARGETS {
        for kind in ["corpus", "regressions"] {
            let dir = fuzz_dir().join(kind).join(name);
            let Ok(files) = std::fs::read_dir(&dir) else {
                continue;
            };
            let mut files: Vec<PathBuf> = files.filter_map(|e| e.ok().map(|e| e.path())).collect();
            files.sort();
            for f in files.iter().filter(|f| f.is_file()) {
                let data = std::fs::read(f).unwrap();
                let t = Instant::now();
                let r = std::panic::catch_unwind(|| entry(&data));
                assert!(r.is_ok(), "{name}: {} panicked", f.display());
                assert!(
                    t.elapsed() < Duration::from_secs(10),
                    "{name}: {} took {:.1} s",
                    f.display(),
                    t.elapsed().as_secs_f64()
                );
                ran += 1;
            }
        }
    }
    assert!(
        ran >= 10,
        "only {ran} fuzz inputs found under {}",
        fuzz_dir().display()
    );
}
