//! Results verified, not trusted: a registered worker with a valid session that returns
//! wrong sums is caught by a unit traced again elsewhere, quarantined, and the frame is
//! still bit-identical to a single-process render. Over real gRPC on loopback, with real
//! in-process workers beside a lying one driven by hand.

mod common;

use common::*;
use rackfocus_bundle::SceneBundleExt;
use rackfocus_proto::v1;
use std::time::Duration;

/// A worker that traces its units for real and then, after `honest` results, zeroes the
/// radiance sums (keeping the sample counts, so every check of shape and range passes).
async fn liar(url: String, scene: rackfocus_core::Scene, honest: usize) -> u64 {
    let mut c = connect(&url).await;
    let s = register(&mut c).await;
    let mut w = work(&mut c, &s).await;
    let mut sent = 0;
    loop {
        let u = match tokio::time::timeout(Duration::from_secs(3), w.message()).await {
            Ok(Ok(Some(u))) => u,
            _ => return s.id,
        };
        let mut r = trace(&scene, &s, &u);
        if sent >= honest {
            let mut px = r.pixel_sums.to_vec();
            for p in px.chunks_exact_mut(96) {
                p[..72].fill(0);
            }
            r.pixel_sums = px.into();
        }
        sent += 1;
        let _ = c.report(r).await;
        let _ = heartbeat(&mut c, &s).await;
    }
}

async fn connect(url: &str) -> Client {
    let ch = tonic::transport::Endpoint::from_shared(url.to_string())
        .unwrap()
        .connect()
        .await
        .unwrap();
    Client::new(ch)
}

/// Runs a job with a liar (registered first, so it holds units from the start) and
/// `honest` real workers; returns the status after the job and whether the frame matched.
async fn run_with_liar(
    fraction: f64,
    lies_after: usize,
    honest: usize,
) -> (v1::StatusResponse, u64) {
    let farm = Farm::start(|c| c.verify_fraction = fraction).await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let (scene, _) = b.load(&Default::default()).unwrap();
    let hash = upload(&mut c, &b).await;
    let liar = tokio::spawn(liar(farm.url.clone(), scene, lies_after));
    // The liar registers first (it is offered units first), then the honest workers; a
    // lone worker could only be checked against itself.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let workers = Workers::start(&farm.url, honest);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let job = submit(&mut c, &hash).await;
    let p = tokio::time::timeout(Duration::from_secs(120), wait_done(&mut c, job.job_id))
        .await
        .expect("the job finishes with the liar quarantined");
    assert_eq!(p.state, v1::JobState::Done as i32, "{}", p.error);
    let st = status(&mut c).await;
    let got = std::fs::read(farm.frames().join("job-1/frame_0001.exr")).unwrap();
    assert!(
        got == reference(farm.dir.path()),
        "the frame differs from a single-process render"
    );
    workers.stop().await;
    let liar_id = liar.await.unwrap();
    farm.stop().await;
    (st, liar_id)
}

fn assert_quarantined(st: &v1::StatusResponse, liar: u64) {
    let w = st
        .workers
        .iter()
        .find(|w| w.worker_id == liar)
        .expect("the quarantined worker stays in status");
    assert!(w.quarantined, "the liar is quarantined");
    let q = w.quarantine.as_ref().expect("with its evidence");
    assert_eq!(q.job_id, 1);
    assert_ne!(q.digest, q.agreed_digest);
    assert_eq!(q.digest.len(), 16);
    assert!(st.checks_failed >= 1);
    for w in st.workers.iter().filter(|w| w.worker_id != liar) {
        assert!(!w.quarantined, "honest worker {} quarantined", w.name);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_returning_wrong_sums_is_quarantined_and_the_frame_is_exact() {
    // The default fraction: the liar's first results (always checked) give it away, and
    // the frames it had merged unchecked results into are traced again.
    let (st, liar) = run_with_liar(rackfocus_coordinator::defaults::VERIFY_FRACTION, 0, 2).await;
    assert_quarantined(&st, liar);
    assert!(st.checks_passed >= 1, "honest workers' first units pass");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_that_lies_only_after_its_first_units_is_caught_by_random_checks() {
    let (st, liar) = run_with_liar(0.7, 2, 2).await;
    assert_quarantined(&st, liar);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_unit_checked_and_a_lone_worker_checks_itself() {
    for workers in [1, 2] {
        let farm = Farm::start(|c| c.verify_fraction = 1.0).await;
        let mut c = farm.client().await;
        let b = bundle(farm.dir.path(), SCENE);
        let hash = upload(&mut c, &b).await;
        let job = submit(&mut c, &hash).await;
        let w = Workers::start(&farm.url, workers);
        let p = tokio::time::timeout(Duration::from_secs(120), wait_done(&mut c, job.job_id))
            .await
            .expect("the job finishes");
        assert_eq!(p.state, v1::JobState::Done as i32, "{}", p.error);
        let st = status(&mut c).await;
        let traced: u64 = w.stop().await.iter().map(|s| s.units_done).sum();
        assert_eq!(
            st.checks_passed, job.units,
            "{workers} workers: every unit checked"
        );
        assert_eq!(st.checks_failed, 0);
        assert_eq!(traced, 2 * job.units, "each unit traced twice");
        let got = std::fs::read(farm.frames().join("job-1/frame_0001.exr")).unwrap();
        assert!(got == reference(farm.dir.path()));
        farm.stop().await;
    }
}
