//! The farm's integrity, one regression test per way it was found to lose or corrupt
//! work (issue 10): results of an earlier coordinator run, results from sessions that hold
//! no lease, job ids reused over old frames, jobs too large to plan, workers that hoard,
//! unbounded names and uploads. Over real gRPC on loopback, with restarts over the same
//! folders.

mod common;

use common::*;
use rackfocus_bundle::SceneBundleExt;
use rackfocus_proto::v1;
use std::sync::Arc;
use std::time::Duration;
use tonic::Code;

/// The test scene with another sphere colour: same size, other pixels.
fn other_scene() -> String {
    SCENE.replace("albedo = [0.5, 0.5, 0.5]", "albedo = [0.8, 0.2, 0.1]")
}

fn rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// Case 1: a coordinator restarted while workers held units of job 1. The old sessions'
/// results must not be merged into anything, must not count as determinism violations,
/// and job 1 must resume and finish bit-identical.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn results_of_an_earlier_run_are_refused_and_job_1_resumes_exactly() {
    let dir = Arc::new(tempfile::tempdir().unwrap());
    let a_dir = dir.path().join("a");
    let b_dir = dir.path().join("b");
    std::fs::create_dir_all(&a_dir).unwrap();
    std::fs::create_dir_all(&b_dir).unwrap();
    let bundle_a = bundle(&a_dir, SCENE);
    let bundle_b = bundle(&b_dir, &other_scene());
    let (scene_a, _) = bundle_a.load(&Default::default()).unwrap();

    let farm = Farm::start_in(dir.clone(), |_| {}).await;
    let mut c = farm.client().await;
    let hash_a = upload(&mut c, &bundle_a).await;
    let s1 = register(&mut c).await;
    let mut w1 = work(&mut c, &s1).await;
    let job1 = submit(&mut c, &hash_a).await;
    // Merge two units, hold two traced results back.
    let mut held = Vec::new();
    for _ in 0..4 {
        held.push(trace(&scene_a, &s1, &next_unit(&mut w1).await));
    }
    for r in &held[..2] {
        c.report(r.clone()).await.unwrap();
    }
    drop(w1);
    farm.stop().await;

    let farm = Farm::start_in(dir.clone(), |_| {}).await;
    let mut c = farm.client().await;
    let hash_b = upload(&mut c, &bundle_b).await;
    let job2 = submit(&mut c, &hash_b).await;
    assert_eq!(job2.job_id, job1.job_id + 1, "job ids continue");
    // The old session's results, to the new run: refused, whatever unit they name.
    for r in &held {
        let e = c.report(r.clone()).await.unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition, "{}", e.message());
        let mut r = r.clone();
        r.job_id = job2.job_id;
        assert!(c.report(r).await.is_err());
    }
    let workers = Workers::start(&farm.url, 2);
    for job in [job1.job_id, job2.job_id] {
        let p = wait_done(&mut c, job).await;
        assert_eq!(p.state, v1::JobState::Done as i32, "job {job}: {}", p.error);
    }
    let st = status(&mut c).await;
    workers.stop().await;
    assert_eq!(st.determinism_violations, 0);
    assert!(st.results_refused >= 8, "{}", st.results_refused);
    let frame =
        |j: u64| std::fs::read(farm.frames().join(format!("job-{j}/frame_0001.exr"))).unwrap();
    assert!(
        frame(job1.job_id) == reference(&a_dir),
        "job 1 resumed bit-identical"
    );
    assert!(
        frame(job2.job_id) == reference(&b_dir),
        "job 2 holds only its own scene"
    );
    farm.stop().await;
}

/// Case 2: a client that never registered (or uses a real worker's id) reports zero sums
/// for every unit: nothing is merged, nobody honest is blamed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn results_without_a_lease_are_refused_and_never_merged() {
    let farm = Farm::start(|_| {}).await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let (scene, _) = b.load(&Default::default()).unwrap();
    let hash = upload(&mut c, &b).await;
    let honest = register(&mut c).await;
    let mut wh = work(&mut c, &honest).await;
    let job = submit(&mut c, &hash).await;
    let sample = trace(&scene, &honest, &next_unit(&mut wh).await);
    drop(wh);
    // Zero sums for every unit, under no session, a forged one, and the honest worker's id.
    let forged_tokens = [
        String::new(),
        format!("{}.{}.{}", honest.run, honest.id, "0".repeat(64)),
        format!("{}.999.{}", honest.run, "0".repeat(64)),
        "garbage".to_string(),
    ];
    let mut sent = 0;
    for unit in 0..job.units {
        for token in &forged_tokens {
            let mut r = sample.clone();
            r.unit_id = unit;
            r.session_token = token.clone();
            let mut px = r.pixel_sums.to_vec();
            for p in px.chunks_exact_mut(96) {
                p[..72].fill(0);
            }
            r.pixel_sums = px.into();
            let e = c.report(r).await.unwrap_err();
            assert_eq!(e.code(), Code::FailedPrecondition, "{}", e.message());
            sent += 1;
        }
    }
    let workers = Workers::start(&farm.url, 2);
    let p = wait_done(&mut c, job.job_id).await;
    assert_eq!(p.state, v1::JobState::Done as i32, "{}", p.error);
    let st = status(&mut c).await;
    workers.stop().await;
    assert_eq!(st.determinism_violations, 0, "no honest worker is blamed");
    assert_eq!(st.results_refused, sent);
    let got = std::fs::read(farm.frames().join("job-1/frame_0001.exr")).unwrap();
    assert!(got == reference(farm.dir.path()));
    farm.stop().await;
}

/// Case 3: ids continue over a restart, and over an old output folder with a fresh state
/// folder; a finished frame file is never replaced.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn job_ids_are_never_reused_and_finished_frames_never_overwritten() {
    let dir = Arc::new(tempfile::tempdir().unwrap());
    let b = bundle(dir.path(), SCENE);
    let farm = Farm::start_in(dir.clone(), |_| {}).await;
    let mut c = farm.client().await;
    let hash = upload(&mut c, &b).await;
    let workers = Workers::start(&farm.url, 1);
    let job = submit(&mut c, &hash).await;
    assert_eq!(job.job_id, 1);
    wait_done(&mut c, 1).await;
    workers.stop().await;
    farm.stop().await;
    let first = farm_frame(dir.path(), 1);
    let modified = std::fs::metadata(dir.path().join("frames/job-1/frame_0001.exr"))
        .unwrap()
        .modified()
        .unwrap();

    // The same state folder: job 2, and job 1 still known as done.
    let farm = Farm::start_in(dir.clone(), |_| {}).await;
    let mut c = farm.client().await;
    let hash = upload(&mut c, &b).await;
    assert_eq!(submit(&mut c, &hash).await.job_id, 2);
    let st = status(&mut c).await;
    assert_eq!(
        st.jobs[0].progress.as_ref().unwrap().state,
        v1::JobState::Done as i32
    );
    farm.stop().await;

    // A fresh state folder over the same output folder is refused, untouched, unless
    // asked for (the jobs' state would be lost)...
    let fresh = dir.path().join("fresh-state");
    let mut cfg = config(dir.path());
    cfg.state_dir = Some(fresh.clone());
    let e = rackfocus_coordinator::Farm::open(cfg)
        .err()
        .expect("refused");
    assert!(e.to_string().contains("--fresh-state"), "{e}");
    assert!(!fresh.exists(), "nothing is created");
    // ... and when asked for, ids start above job-2's folder.
    let farm = Farm::start_in(dir.clone(), |c| {
        c.state_dir = Some(fresh.clone());
        c.fresh_state = true;
    })
    .await;
    let mut c = farm.client().await;
    let hash = upload(&mut c, &b).await;
    let workers = Workers::start(&farm.url, 1);
    let job = submit(&mut c, &hash).await;
    assert_eq!(job.job_id, 3, "no id of the old output folder is reused");
    wait_done(&mut c, 3).await;
    workers.stop().await;
    farm.stop().await;
    assert!(farm_frame(dir.path(), 1) == first);
    let again = std::fs::metadata(dir.path().join("frames/job-1/frame_0001.exr"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(modified, again, "job 1's frame was not touched");
}

fn farm_frame(dir: &std::path::Path, job: u64) -> Vec<u8> {
    std::fs::read(dir.join(format!("frames/job-{job}/frame_0001.exr"))).unwrap()
}

/// Case 4: a job of 4 x 10^9 sample ranges per tile is refused with the limit's name; a
/// 30-million-unit job is accepted without planning its units, and costs nothing once
/// cancelled.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn huge_jobs_are_refused_and_large_ones_are_planned_lazily() {
    let farm = Farm::start(|_| {}).await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    let huge = v1::SubmitRequest {
        scene_hash: hash.clone(),
        samples_per_unit: 1,
        overrides: Some(v1::Overrides {
            spp: Some(4_000_000_000),
            ..Default::default()
        }),
        ..Default::default()
    };
    let e = c.submit(huge).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    assert!(e.message().contains("--max-job-units"), "{}", e.message());
    assert!(status(&mut c).await.jobs.is_empty());

    let before = rss_bytes();
    // 6 tiles x 5,000,000 sample ranges = 30 million units.
    let big = v1::SubmitRequest {
        scene_hash: hash,
        samples_per_unit: 1,
        overrides: Some(v1::Overrides {
            spp: Some(5_000_000),
            ..Default::default()
        }),
        ..Default::default()
    };
    let job = c.submit(big).await.unwrap().into_inner();
    assert_eq!(job.units, 30_000_000);
    let st = status(&mut c).await;
    assert_eq!(
        st.jobs[0].progress.as_ref().unwrap().units_total,
        30_000_000
    );
    let grew = rss_bytes().saturating_sub(before);
    // Planning every unit (as before) took about 100 bytes each: 3 GB here.
    assert!(
        grew < 64 << 20,
        "submitting grew the process by {} MiB",
        grew >> 20
    );
    c.cancel(v1::CancelRequest { job_id: job.job_id })
        .await
        .unwrap();
    let st = status(&mut c).await;
    assert_eq!(
        st.jobs[0].progress.as_ref().unwrap().state,
        v1::JobState::Cancelled as i32
    );
    farm.stop().await;
}

/// Case 5a: a worker that heartbeats but never reports gets at most twice its threads in
/// units, whatever capacity it claims, and its units are backed up elsewhere.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_that_never_reports_cannot_stall_a_job() {
    let farm = Farm::start(|c| {
        c.lease_timeout = Duration::from_millis(800);
        c.backup_factor = 2.0;
    })
    .await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    let mut req = register_req(rackfocus_core::build_id());
    req.threads = 1;
    req.capacity = 1024;
    let reg = c.register(req).await.unwrap().into_inner();
    assert_eq!(reg.max_units, 2, "capped from its threads");
    let hoarder = Session {
        id: reg.worker_id,
        token: reg.session_token,
        run: reg.run_id,
    };
    let mut wh = work(&mut c, &hoarder).await;
    let job = submit(&mut c, &hash).await;
    let hoarded = [next_unit(&mut wh).await, next_unit(&mut wh).await];
    assert_eq!(hoarded.len(), 2);
    // It stays alive, and never reports.
    let beat = {
        let mut c = c.clone();
        let s = hoarder.clone();
        tokio::spawn(async move {
            loop {
                let _ = heartbeat(&mut c, &s).await;
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
    };
    let workers = Workers::start(&farm.url, 1);
    let p = tokio::time::timeout(Duration::from_secs(60), wait_done(&mut c, job.job_id))
        .await
        .expect("the job finishes without the hoarder");
    assert_eq!(p.state, v1::JobState::Done as i32, "{}", p.error);
    let st = status(&mut c).await;
    beat.abort();
    workers.stop().await;
    assert!(st.backup_leases >= 2, "{}", st.backup_leases);
    let w = st
        .workers
        .iter()
        .find(|w| w.worker_id == hoarder.id)
        .unwrap();
    assert!(w.units_in_flight <= 2);
    // It never got more than its two.
    assert!(
        tokio::time::timeout(Duration::from_millis(200), wh.message())
            .await
            .is_err(),
        "no third unit"
    );
    let got = std::fs::read(farm.frames().join("job-1/frame_0001.exr")).unwrap();
    assert!(got == reference(farm.dir.path()));
    farm.stop().await;
}

/// Case 5b: client strings are bounded, so `status` always fits in a message; uploads that
/// no job uses expire.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn names_are_bounded_and_unused_uploads_expire() {
    let farm = Farm::start(|c| {
        c.upload_ttl = Duration::from_millis(300);
        c.checkpoint_interval = Duration::from_millis(100);
    })
    .await;
    let mut c = farm.client().await;
    let mut req = register_req(rackfocus_core::build_id());
    req.name = "x".repeat(9 << 20);
    let e = c.register(req).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(status(&mut c).await.workers.is_empty());

    let b = bundle(farm.dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    let bundles = farm.frames().join(".rackfocus-state/scenes");
    assert_eq!(
        std::fs::read_dir(&bundles).unwrap().count(),
        1,
        "kept on disk"
    );
    // Gone within a few checkpoints of its time to live (each looks at the uploads).
    let t = std::time::Instant::now();
    while std::fs::read_dir(&bundles).unwrap().count() > 0 {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "the upload never expired"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let e = c
        .submit(v1::SubmitRequest {
            scene_hash: hash,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    assert!(e.message().contains("upload it again"), "{}", e.message());
    farm.stop().await;
}

/// Finished jobs beyond `keep_finished` are forgotten; `status` pages through the rest.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn old_finished_jobs_are_forgotten_and_status_pages() {
    let farm = Farm::start(|c| {
        c.keep_finished = 3;
        c.checkpoint_interval = Duration::from_millis(100);
    })
    .await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    for _ in 0..5 {
        let j = submit(&mut c, &hash).await;
        c.cancel(v1::CancelRequest { job_id: j.job_id })
            .await
            .unwrap();
    }
    let page = |max_jobs, jobs_before| v1::StatusRequest {
        max_jobs,
        jobs_before,
    };
    // The next checkpoints forget the two oldest.
    let t = std::time::Instant::now();
    while c.status(page(0, 0)).await.unwrap().into_inner().jobs_total > 3 {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "old jobs never forgotten"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let st = c.status(page(2, 0)).await.unwrap().into_inner();
    assert_eq!(st.jobs_total, 3);
    let ids: Vec<u64> = st
        .jobs
        .iter()
        .map(|j| j.progress.as_ref().unwrap().job_id)
        .collect();
    assert_eq!(ids, [4, 5]);
    assert_eq!(st.jobs_next_before, 4);
    let st = c.status(page(2, 4)).await.unwrap().into_inner();
    let ids: Vec<u64> = st
        .jobs
        .iter()
        .map(|j| j.progress.as_ref().unwrap().job_id)
        .collect();
    assert_eq!(ids, [3]);
    assert_eq!(st.jobs_next_before, 0);
    let e = c
        .fetch_frame(v1::FetchFrameRequest {
            job_id: 1,
            frame: 1,
            kind: 1,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    assert!(e.message().contains("--keep-finished"), "{}", e.message());
    farm.stop().await;
}

/// A state folder of another build, or an unreadable one, is refused and left as it is.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_state_folders_are_refused_and_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = config(dir.path());
    config.build_id = "0.0.0+another".into();
    let farm = rackfocus_coordinator::Farm::open(config.clone()).unwrap();
    drop(farm);
    let db = config.state_dir().join("state.sqlite3");
    let before = std::fs::read(&db).unwrap();
    let e = rackfocus_coordinator::Farm::open(common::config(dir.path()))
        .err()
        .expect("refused");
    assert!(e.to_string().contains("0.0.0+another"), "{e}");
    assert_eq!(std::fs::read(&db).unwrap(), before, "left as it was");

    let dir = tempfile::tempdir().unwrap();
    let config = common::config(dir.path());
    std::fs::create_dir_all(config.state_dir()).unwrap();
    let db = config.state_dir().join("state.sqlite3");
    std::fs::write(&db, b"this is not a database, but a user's file").unwrap();
    let e = rackfocus_coordinator::Farm::open(config)
        .err()
        .expect("refused");
    assert!(e.to_string().contains("unreadable"), "{e}");
    assert_eq!(
        std::fs::read(&db).unwrap(),
        b"this is not a database, but a user's file"
    );
}

/// A worker whose report's answer was lost sends it again: that is a duplicate (or, with
/// other bits, a violation), not a result without a lease.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_report_sent_again_is_a_duplicate_not_a_refusal() {
    use rackfocus_proto::v1::report_response::Outcome;
    let farm = Farm::start(|_| {}).await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let (scene, _) = b.load(&Default::default()).unwrap();
    let hash = upload(&mut c, &b).await;
    let s = register(&mut c).await;
    let mut w = work(&mut c, &s).await;
    submit(&mut c, &hash).await;
    let r = trace(&scene, &s, &next_unit(&mut w).await);
    let outcome = |r: v1::ReportResponse| r.outcome();
    assert_eq!(
        outcome(c.report(r.clone()).await.unwrap().into_inner()),
        Outcome::Accepted
    );
    assert_eq!(
        outcome(c.report(r.clone()).await.unwrap().into_inner()),
        Outcome::Duplicate
    );
    let mut other = r.clone();
    let mut px = other.pixel_sums.to_vec();
    px[0] ^= 1;
    other.pixel_sums = px.into();
    assert_eq!(
        outcome(c.report(other).await.unwrap().into_inner()),
        Outcome::Conflict
    );
    let st = status(&mut c).await;
    assert_eq!(
        (
            st.results_duplicate,
            st.determinism_violations,
            st.results_refused
        ),
        (1, 1, 0)
    );
    farm.stop().await;
}
