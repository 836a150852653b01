//! The farm's edges (issue 28), one regression test per way it was found to lose work or
//! let a stranger exhaust it: a frame that cannot be written, a flood of registrations,
//! hostile names, uploads without end, idle connections and health streams. Over real
//! gRPC on loopback, with restarts over the same folders.

mod common;

use common::*;
use rackfocus_proto::v1;
use std::time::{Duration, Instant};

/// The job's progress as `Status` shows it.
async fn progress(c: &mut Client, job: u64) -> v1::JobProgress {
    status(c)
        .await
        .jobs
        .into_iter()
        .find_map(|j| j.progress.filter(|p| p.job_id == job))
        .expect("the job is listed")
}

async fn wait_for(
    c: &mut Client,
    job: u64,
    what: &str,
    f: impl Fn(&v1::JobProgress) -> bool,
) -> v1::JobProgress {
    let t0 = Instant::now();
    loop {
        let p = progress(c, job).await;
        if f(&p) {
            return p;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "{what}: {p:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Case 2: the frame's file cannot be written (here its job folder is a file). The job
/// waits, shows why, never fails; its complete film survives a restart without a worker
/// (stored whole), and the frame is written by itself once the folder can take it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_that_cannot_be_written_waits_survives_a_restart_and_is_written_later() {
    let farm = Farm::start(|_| {}).await;
    let dir = farm.dir.clone();
    let mut c = farm.client().await;
    let b = bundle(dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    let job = submit(&mut c, &hash).await.job_id;
    let folder = farm.frames().join(format!("job-{job}"));
    std::fs::remove_dir(&folder).unwrap();
    std::fs::write(&folder, b"in the way").unwrap();
    let workers = Workers::start(&farm.url, 2);
    let p = wait_for(&mut c, job, "blocked", |p| p.output_blocked).await;
    assert_eq!(
        p.state,
        v1::JobState::Running as i32,
        "a blocked job is not failed"
    );
    assert!(p.error.is_empty(), "{}", p.error);
    assert!(
        p.output_error.starts_with("frame 1: "),
        "{}",
        p.output_error
    );
    assert_eq!(p.units_done, p.units_total);
    workers.stop().await;
    // Tried again while it waits: still blocked, still running.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let p = progress(&mut c, job).await;
    assert!(p.output_blocked && p.state == v1::JobState::Running as i32);
    farm.stop().await;

    // No worker from here on: the frame comes from the store.
    let farm = Farm::start_in(dir.clone(), |_| {}).await;
    let mut c = farm.client().await;
    let p = wait_for(&mut c, job, "still blocked", |p| p.output_blocked).await;
    assert_eq!(p.units_done, p.units_total, "restored whole");
    std::fs::remove_file(&folder).unwrap();
    let p = wait_for(&mut c, job, "written", |p| {
        p.state != v1::JobState::Running as i32
    })
    .await;
    assert_eq!(p.state, v1::JobState::Done as i32, "{}", p.error);
    assert!(!p.output_blocked);
    let got = std::fs::read(folder.join("frame_0001.exr")).unwrap();
    assert!(
        got == reference(dir.path()),
        "the frame differs from a single-process render"
    );
    farm.stop().await;
}
