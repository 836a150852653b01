//! The coordinator's rules, exercised over real gRPC on loopback with hand-driven fake
//! workers: version and build checks, duplicate, out-of-order, unknown and malformed
//! results, failures, leases returned when a stream closes or heartbeats stop.

mod common;

use common::*;
use rackfocus_bundle::SceneBundleExt;
use rackfocus_proto::v1::{self, report_response::Outcome};
use rackfocus_proto::PROTOCOL_VERSION;
use std::time::Duration;
use tonic::Code;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refuses_other_protocol_versions_and_builds() {
    let farm = Farm::start(|_| {}).await;
    let mut c = farm.client().await;
    let mut req = register_req(rackfocus_core::build_id());
    req.protocol_version = PROTOCOL_VERSION + 1;
    let e = c.register(req).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(e.message().contains("protocol version"), "{}", e.message());
    let e = c.register(register_req("0.0.0+other")).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(
        e.message().contains("differs from the coordinator's build"),
        "{}",
        e.message()
    );
    farm.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mixed_builds_are_admitted_only_when_allowed_and_mark_the_job() {
    let farm = Farm::start(|c| c.allow_mixed_builds = true).await;
    let mut c = farm.client().await;
    let r = c
        .register(register_req("0.0.0+other"))
        .await
        .unwrap()
        .into_inner();
    assert!(!r.reproducible);
    let session = Session {
        id: r.worker_id,
        token: r.session_token,
        run: r.run_id,
    };
    let b = bundle(farm.dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    let mut work = work(&mut c, &session).await;
    let job = submit(&mut c, &hash).await;
    let _ = next_unit(&mut work).await;
    let st = status(&mut c).await;
    let p = st.jobs[0].progress.clone().unwrap();
    assert_eq!(p.job_id, job.job_id);
    assert!(!p.reproducible, "a job touched by another build is marked");
    farm.stop().await;
}

/// Sends forms of `first` that must not be merged: six malformed (rejected), five that fit
/// no lease of the session (refused). Each leaves the lease in place.
async fn rejected_and_refused_leave_the_lease(c: &mut Client, first: &v1::UnitResult, worker: u64) {
    // Malformed results are rejected and leave the lease in place.
    let mut unknown = first.clone();
    unknown.unit_id = 999;
    assert_eq!(c.report(unknown).await.unwrap_err().code(), Code::NotFound);
    let mut unknown = first.clone();
    unknown.job_id = 77;
    assert_eq!(c.report(unknown).await.unwrap_err().code(), Code::NotFound);
    let mut bad = first.clone();
    bad.tile.as_mut().unwrap().width += 1;
    assert_eq!(
        c.report(bad).await.unwrap_err().code(),
        Code::InvalidArgument
    );
    let mut bad = first.clone();
    bad.pixel_sums = bad.pixel_sums.slice(..96);
    assert_eq!(
        c.report(bad).await.unwrap_err().code(),
        Code::InvalidArgument
    );
    let mut bad = first.clone();
    let mut px = bad.pixel_sums.to_vec();
    px[72..80].copy_from_slice(&1000u64.to_le_bytes());
    bad.pixel_sums = px.into();
    let e = c.report(bad).await.unwrap_err();
    assert!(e.message().contains("samples"), "{}", e.message());
    let mut bad = first.clone();
    bad.trace_seconds = f64::NAN;
    assert_eq!(
        c.report(bad).await.unwrap_err().code(),
        Code::InvalidArgument
    );
    // Results that fit no lease of this session are refused: an attempt never given out,
    // another worker's id, no token, a token of another run, another scene.
    let mut bad = first.clone();
    bad.attempt = 9;
    assert_eq!(
        c.report(bad).await.unwrap_err().code(),
        Code::PermissionDenied
    );
    let mut bad = first.clone();
    bad.worker_id = worker + 1;
    assert_eq!(
        c.report(bad).await.unwrap_err().code(),
        Code::PermissionDenied
    );
    let mut bad = first.clone();
    bad.session_token.clear();
    assert_eq!(
        c.report(bad).await.unwrap_err().code(),
        Code::FailedPrecondition
    );
    let mut bad = first.clone();
    bad.run_id += 1;
    assert_eq!(
        c.report(bad).await.unwrap_err().code(),
        Code::FailedPrecondition
    );
    let mut bad = first.clone();
    bad.scene_hash = "f".repeat(64);
    assert_eq!(
        c.report(bad).await.unwrap_err().code(),
        Code::PermissionDenied
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn out_of_order_duplicate_and_bad_results_leave_the_image_exact() {
    let farm = Farm::start(|_| {}).await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let (scene, _) = b.load(&Default::default()).unwrap();
    let hash = upload(&mut c, &b).await;
    let a = register(&mut c).await;
    let mut wa = work(&mut c, &a).await;
    let job = submit(&mut c, &hash).await;
    // 40x24 in 16-pixel tiles = 6 tiles, 8 spp in 4-sample units = 2 ranges.
    assert_eq!(job.units, 12);
    // Two threads: four units at once.
    let mut held = Vec::new();
    for _ in 0..4 {
        held.push(trace(&scene, &a, &next_unit(&mut wa).await));
    }
    let first = held[0].clone();

    rejected_and_refused_leave_the_lease(&mut c, &first, a.id).await;

    // Released in reverse order: merged whatever the order.
    for r in held[2..].iter().rev() {
        let out = c.report(r.clone()).await.unwrap().into_inner().outcome();
        assert_eq!(out, Outcome::Accepted);
    }
    // The first session's stream closes with two units unreported: they go to a second
    // session, whose results are merged; the first session's late results are compared.
    drop(wa);
    let b2 = register(&mut c).await;
    let mut wb = work(&mut c, &b2).await;
    let mut later = Vec::new();
    let mut retraced = Vec::new();
    while retraced.len() < 2 {
        let u = next_unit(&mut wb).await;
        if u.unit_id == held[0].unit_id || u.unit_id == held[1].unit_id {
            assert_eq!(u.attempt, 2);
            retraced.push(trace(&scene, &b2, &u));
        } else {
            later.push(u);
        }
    }
    for r in &retraced {
        let out = c.report(r.clone()).await.unwrap().into_inner().outcome();
        assert_eq!(out, Outcome::Accepted);
    }
    let out = c
        .report(held[0].clone())
        .await
        .unwrap()
        .into_inner()
        .outcome();
    assert_eq!(out, Outcome::Duplicate, "same bits from the lapsed lease");
    let mut forged = held[1].clone();
    let mut px = forged.pixel_sums.to_vec();
    px[0] ^= 1;
    forged.pixel_sums = px.into();
    let out = c.report(forged).await.unwrap().into_inner().outcome();
    assert_eq!(
        out,
        Outcome::Conflict,
        "other bits: a determinism violation"
    );
    // The second session finishes the job (4 of 12 merged so far).
    let mut done = 4;
    while done < 12 {
        let u = match later.pop() {
            Some(u) => u,
            None => next_unit(&mut wb).await,
        };
        let out = c
            .report(trace(&scene, &b2, &u))
            .await
            .unwrap()
            .into_inner()
            .outcome();
        assert_eq!(out, Outcome::Accepted);
        done += 1;
    }

    let p = wait_done(&mut c, job.job_id).await;
    assert_eq!(p.state, v1::JobState::Done as i32, "{}", p.error);
    let st = status(&mut c).await;
    assert_eq!(st.results_accepted, 12);
    assert_eq!(st.results_duplicate, 1);
    assert_eq!(st.determinism_violations, 1);
    assert_eq!(st.results_rejected, 6);
    assert_eq!(st.results_refused, 5);

    let exr = farm.frames().join("job-1/frame_0001.exr");
    let got = std::fs::read(&exr).unwrap();
    assert!(
        got == reference(farm.dir.path()),
        "the frame differs from a single-process render"
    );
    farm.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_closed_stream_returns_its_leases_at_once() {
    // Leases would take a minute to lapse: only the closed connection can explain a quick
    // hand-over.
    let farm = Farm::start(|c| c.lease_timeout = Duration::from_secs(60)).await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    let a = register(&mut c).await;
    let mut wa = work(&mut c, &a).await;
    let job = submit(&mut c, &hash).await;
    let first = next_unit(&mut wa).await;
    drop(wa);
    let b_id = register(&mut c).await;
    let mut wb = work(&mut c, &b_id).await;
    let mut seen = Vec::new();
    for _ in 0..4 {
        seen.push(next_unit(&mut wb).await);
    }
    assert!(
        seen.iter()
            .any(|u| u.unit_id == first.unit_id && u.attempt == 2),
        "the unit of the closed stream is given out again as attempt 2"
    );
    let _ = job;
    farm.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_workers_lose_their_leases_and_late_results_still_count() {
    let farm = Farm::start(|c| c.lease_timeout = Duration::from_millis(300)).await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let (scene, _) = b.load(&Default::default()).unwrap();
    let hash = upload(&mut c, &b).await;
    let a = register(&mut c).await;
    let mut wa = work(&mut c, &a).await;
    submit(&mut c, &hash).await;
    let held = next_unit(&mut wa).await;
    // No heartbeat: after the timeout the session lapses.
    tokio::time::sleep(Duration::from_millis(900)).await;
    let e = heartbeat(&mut c, &a).await.unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let st = status(&mut c).await;
    assert!(st.leases_expired >= 1);
    assert!(st.workers.is_empty());
    // Its late result arrives while the unit is still open: merged.
    let out = c
        .report(trace(&scene, &a, &held))
        .await
        .unwrap()
        .into_inner()
        .outcome();
    assert_eq!(out, Outcome::Accepted);
    farm.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn repeated_failures_fail_the_job_with_the_reason() {
    let farm = Farm::start(|c| c.max_unit_failures = 3).await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    let id = register(&mut c).await;
    let mut work = work(&mut c, &id).await;
    let job = submit(&mut c, &hash).await;
    let mut target = None;
    let mut failures = 0;
    while failures < 3 {
        let u = next_unit(&mut work).await;
        if *target.get_or_insert(u.unit_id) != u.unit_id {
            continue;
        }
        c.report_failure(v1::UnitFailure {
            worker_id: id.id,
            job_id: u.job_id,
            unit_id: u.unit_id,
            attempt: u.attempt,
            message: "cannot load the scene: out of memory".into(),
            session_token: id.token.clone(),
            run_id: u.run_id,
        })
        .await
        .unwrap();
        failures += 1;
    }
    let p = wait_done(&mut c, job.job_id).await;
    assert_eq!(p.state, v1::JobState::Failed as i32);
    assert!(
        p.error.contains("failed 3 times") && p.error.contains("out of memory"),
        "{}",
        p.error
    );
    farm.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scene_that_does_not_load_is_refused_at_submit() {
    let farm = Farm::start(|_| {}).await;
    let mut c = farm.client().await;
    let mut b = bundle(farm.dir.path(), SCENE);
    // Break the scene inside the bundle: a material that does not exist.
    b.files[0].data = SCENE
        .replace("material = \"grey\"", "material = \"gray\"")
        .into_bytes();
    let hash = upload(&mut c, &b).await;
    let e = c
        .submit(v1::SubmitRequest {
            scene_hash: hash,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(
        e.message().contains("gray") && e.message().contains("scene.toml"),
        "{}",
        e.message()
    );
    let st = status(&mut c).await;
    assert!(st.jobs.is_empty(), "no job was queued");
    // A compression that is not one of the lossless five is refused, naming the field.
    let good = upload(&mut c, &bundle(farm.dir.path(), SCENE)).await;
    let e = c
        .submit(v1::SubmitRequest {
            scene_hash: good,
            exr_compression: "pxr24".into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("exr_compression"), "{}", e.message());
    let e = c
        .submit(v1::SubmitRequest {
            scene_hash: "00".into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "not a hash");
    let e = c
        .submit(v1::SubmitRequest {
            scene_hash: "0".repeat(64),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    farm.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_workers_in_process_match_a_single_process_render() {
    let farm = Farm::start(|c| {
        c.tile = 13;
        c.samples_per_unit = 3;
    })
    .await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    let workers = Workers::start(&farm.url, 3);
    let job = submit(&mut c, &hash).await;
    let p = wait_done(&mut c, job.job_id).await;
    assert_eq!(p.state, v1::JobState::Done as i32, "{}", p.error);
    let mut fetched = 0;
    for s in workers.stop().await {
        assert!(s.scenes_fetched <= 1 && s.scenes_built <= 1, "{s:?}");
        fetched += s.scenes_fetched;
    }
    assert!(fetched >= 1);
    let got = std::fs::read(farm.frames().join("job-1/frame_0001.exr")).unwrap();
    assert!(got == reference(farm.dir.path()));
    farm.stop().await;
}
