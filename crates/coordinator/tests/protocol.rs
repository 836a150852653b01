//! The coordinator's rules, exercised over real gRPC on loopback with hand-driven fake
//! workers: version and build checks, duplicate, out-of-order, unknown and malformed
//! results, failures, leases returned when a stream closes or heartbeats stop.

use rackfocus_coordinator::Config;
use rackfocus_core::render::render_region;
use rackfocus_core::Region;
use rackfocus_proto::v1::render_farm_client::RenderFarmClient;
use rackfocus_proto::v1::{self, report_response::Outcome, SceneBundle};
use rackfocus_proto::{chunks, encode_film, SceneBundleExt, PROTOCOL_VERSION};
use std::path::Path;
use std::time::Duration;
use tonic::transport::Channel;
use tonic::Code;

const SCENE: &str = r#"
[camera]
look_from = [0, 1, 0]
look_at = [0, 1, 5]
vfov = 45
lens_radius = 0.1
focus_distance = 5
[image]
width = 40
height = 24
spp = 8
[environment]
radiance = [1, 1, 1]
[materials.grey]
type = "diffuse"
albedo = [0.5, 0.5, 0.5]
[[shapes]]
type = "sphere"
center = [0, 1, 5]
radius = 1
material = "grey"
"#;

struct Farm {
    url: String,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<()>,
    dir: tempfile::TempDir,
}

impl Farm {
    async fn start(f: impl FnOnce(&mut Config)) -> Farm {
        let dir = tempfile::tempdir().unwrap();
        let mut config = Config {
            output_dir: dir.path().join("frames"),
            tile: 16,
            samples_per_unit: 4,
            ..Config::default()
        };
        f(&mut config);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}", listener.local_addr().unwrap());
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            rackfocus_coordinator::run(listener, config, async {
                let _ = rx.await;
            })
            .await
            .unwrap();
        });
        Farm {
            url,
            stop: Some(tx),
            task,
            dir,
        }
    }

    async fn client(&self) -> RenderFarmClient<Channel> {
        for _ in 0..50 {
            if let Ok(c) = RenderFarmClient::connect(self.url.clone()).await {
                return c;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        panic!("coordinator did not come up");
    }

    async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        let _ = tokio::time::timeout(Duration::from_secs(10), self.task).await;
    }
}

fn bundle(dir: &Path, text: &str) -> SceneBundle {
    let p = dir.join("scene.toml");
    std::fs::write(&p, text).unwrap();
    SceneBundle::collect(&p, &Default::default(), &Default::default())
        .unwrap()
        .0
}

async fn upload(c: &mut RenderFarmClient<Channel>, b: &SceneBundle) -> String {
    let bytes = b.encode();
    c.upload_scene(tokio_stream::iter(chunks(&bytes)))
        .await
        .unwrap()
        .into_inner()
        .scene_hash
}

async fn submit(c: &mut RenderFarmClient<Channel>, hash: &str) -> v1::SubmitResponse {
    c.submit(v1::SubmitRequest {
        scene_hash: hash.into(),
        ..Default::default()
    })
    .await
    .unwrap()
    .into_inner()
}

fn register_req(build: &str) -> v1::RegisterRequest {
    v1::RegisterRequest {
        name: "fake".into(),
        threads: 1,
        protocol_version: PROTOCOL_VERSION,
        build_id: build.into(),
        capacity: 4,
    }
}

async fn register(c: &mut RenderFarmClient<Channel>) -> u64 {
    c.register(register_req(rackfocus_core::build_id()))
        .await
        .unwrap()
        .into_inner()
        .worker_id
}

/// Traces a unit for real, as a worker would.
fn trace(scene: &rackfocus_core::Scene, worker: u64, u: &v1::WorkUnit) -> v1::UnitResult {
    let t = u.tile.unwrap();
    let r = Region {
        x0: t.x0,
        y0: t.y0,
        width: t.width,
        height: t.height,
        s0: u.s0,
        s1: u.s1,
    };
    let (film, stats) = render_region(scene, u.frame, &r, None);
    let (px, aov) = encode_film(&film);
    v1::UnitResult {
        worker_id: worker,
        job_id: u.job_id,
        unit_id: u.unit_id,
        attempt: u.attempt,
        frame: u.frame,
        tile: u.tile,
        s0: u.s0,
        s1: u.s1,
        pixel_sums: px.into(),
        aov_sums: aov.into(),
        invalid_samples: film.invalid_samples(),
        rays: stats.rays,
        trace_seconds: 0.01,
    }
}

async fn next_unit(s: &mut tonic::Streaming<v1::WorkUnit>) -> v1::WorkUnit {
    tokio::time::timeout(Duration::from_secs(10), s.message())
        .await
        .expect("a unit arrives")
        .unwrap()
        .expect("the stream stays open")
}

async fn wait_done(c: &mut RenderFarmClient<Channel>, job: u64) -> v1::JobProgress {
    let mut w = c
        .watch(v1::WatchRequest { job_id: job })
        .await
        .unwrap()
        .into_inner();
    let mut last = None;
    while let Some(p) = w.message().await.unwrap() {
        last = Some(p);
    }
    last.unwrap()
}

fn reference(dir: &Path) -> Vec<u8> {
    let scene = rackfocus_core::load_scene(&dir.join("scene.toml"), &Default::default()).unwrap();
    let opts = rackfocus_core::RenderOptions {
        threads: 1,
        tile: 7,
        frame: 1,
        s0: 0,
        s1: scene.settings.spp as u64,
    };
    let (film, _) = rackfocus_core::render(&scene, &opts, None, None).unwrap();
    let out = dir.join("reference.exr");
    let name = dir.join("scene.toml").to_string_lossy().to_string();
    rackfocus_core::output::write_exr(
        &out,
        &film,
        &rackfocus_core::output::render_metadata(&name, &scene, 1),
    )
    .unwrap();
    std::fs::read(out).unwrap()
}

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
    let b = bundle(farm.dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    let mut work = c
        .work(v1::WorkRequest {
            worker_id: r.worker_id,
        })
        .await
        .unwrap()
        .into_inner();
    let job = submit(&mut c, &hash).await;
    let _ = next_unit(&mut work).await;
    let st = c.status(v1::StatusRequest {}).await.unwrap().into_inner();
    let p = st.jobs[0].progress.clone().unwrap();
    assert_eq!(p.job_id, job.job_id);
    assert!(!p.reproducible, "a job touched by another build is marked");
    farm.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn out_of_order_duplicate_and_bad_results_leave_the_image_exact() {
    let farm = Farm::start(|_| {}).await;
    let mut c = farm.client().await;
    let b = bundle(farm.dir.path(), SCENE);
    let (scene, _) = b.load(&Default::default()).unwrap();
    let hash = upload(&mut c, &b).await;
    let id = register(&mut c).await;
    let mut work = c
        .work(v1::WorkRequest { worker_id: id })
        .await
        .unwrap()
        .into_inner();
    let job = submit(&mut c, &hash).await;
    // 40x24 in 16-pixel tiles = 6 tiles, 8 spp in 4-sample units = 2 ranges.
    assert_eq!(job.units, 12);

    let mut results = Vec::new();
    let mut accepted_once = None;
    while results.len() < 12 {
        // Capacity 4: take what is given, hold the results back, release them in reverse.
        let mut batch = Vec::new();
        for _ in 0..4.min(12 - results.len()) {
            batch.push(trace(&scene, id, &next_unit(&mut work).await));
        }
        for r in batch.iter().rev() {
            let out = c.report(r.clone()).await.unwrap().into_inner().outcome();
            assert_eq!(out, Outcome::Accepted);
            accepted_once.get_or_insert_with(|| r.clone());
        }
        results.extend(batch);
    }
    let first = accepted_once.unwrap();

    // A faithful duplicate is recognised.
    let out = c
        .report(first.clone())
        .await
        .unwrap()
        .into_inner()
        .outcome();
    assert_eq!(out, Outcome::Duplicate);
    // A duplicate with other bits is a determinism violation, counted; the image keeps the
    // first.
    let mut forged = first.clone();
    let mut px = forged.pixel_sums.to_vec();
    px[0] ^= 1;
    forged.pixel_sums = px.into();
    let out = c.report(forged).await.unwrap().into_inner().outcome();
    assert_eq!(out, Outcome::Conflict);
    // Unknown units and jobs.
    let mut unknown = first.clone();
    unknown.unit_id = 999;
    assert_eq!(c.report(unknown).await.unwrap_err().code(), Code::NotFound);
    let mut unknown = first.clone();
    unknown.job_id = 77;
    assert_eq!(c.report(unknown).await.unwrap_err().code(), Code::NotFound);
    // Wrong dimensions, truncated sums, an impossible sample count, a NaN timing, an
    // attempt never given out.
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
    let mut bad = first.clone();
    bad.attempt = 9;
    assert_eq!(
        c.report(bad).await.unwrap_err().code(),
        Code::InvalidArgument
    );

    let p = wait_done(&mut c, job.job_id).await;
    assert_eq!(p.state, v1::JobState::Done as i32, "{}", p.error);
    let st = c.status(v1::StatusRequest {}).await.unwrap().into_inner();
    assert_eq!(st.results_accepted, 12);
    assert_eq!(st.results_duplicate, 1);
    assert_eq!(st.determinism_violations, 1);
    assert_eq!(st.results_rejected, 7);

    let exr = farm.dir.path().join("frames/job-1/frame_0001.exr");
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
    let mut wa = c
        .work(v1::WorkRequest { worker_id: a })
        .await
        .unwrap()
        .into_inner();
    let job = submit(&mut c, &hash).await;
    let first = next_unit(&mut wa).await;
    drop(wa);
    let b_id = register(&mut c).await;
    let mut wb = c
        .work(v1::WorkRequest { worker_id: b_id })
        .await
        .unwrap()
        .into_inner();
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
    let mut wa = c
        .work(v1::WorkRequest { worker_id: a })
        .await
        .unwrap()
        .into_inner();
    submit(&mut c, &hash).await;
    let held = next_unit(&mut wa).await;
    // No heartbeat: after the timeout the worker is forgotten.
    tokio::time::sleep(Duration::from_millis(900)).await;
    let e = c
        .heartbeat(v1::HeartbeatRequest {
            worker_id: a,
            stats: None,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let st = c.status(v1::StatusRequest {}).await.unwrap().into_inner();
    assert!(st.leases_expired >= 1);
    assert!(st.workers.is_empty());
    // Its late result arrives while the unit is still open: merged.
    let out = c
        .report(trace(&scene, a, &held))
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
    let mut work = c
        .work(v1::WorkRequest { worker_id: id })
        .await
        .unwrap()
        .into_inner();
    let job = submit(&mut c, &hash).await;
    let mut target = None;
    let mut failures = 0;
    while failures < 3 {
        let u = next_unit(&mut work).await;
        if *target.get_or_insert(u.unit_id) != u.unit_id {
            continue;
        }
        c.report_failure(v1::UnitFailure {
            worker_id: id,
            job_id: u.job_id,
            unit_id: u.unit_id,
            attempt: u.attempt,
            message: "cannot load the scene: out of memory".into(),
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
    let st = c.status(v1::StatusRequest {}).await.unwrap().into_inner();
    assert!(st.jobs.is_empty(), "no job was queued");
    let e = c
        .submit(v1::SubmitRequest {
            scene_hash: "00".into(),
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
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut workers = Vec::new();
    for i in 0..3 {
        let mut cfg = rackfocus_worker::Config::new(farm.url.clone());
        cfg.threads = 1;
        cfg.name = format!("w{i}");
        let mut rx = stop_rx.clone();
        workers.push(tokio::spawn(rackfocus_worker::run(cfg, async move {
            let _ = rx.changed().await;
        })));
    }
    let job = submit(&mut c, &hash).await;
    let p = wait_done(&mut c, job.job_id).await;
    assert_eq!(p.state, v1::JobState::Done as i32, "{}", p.error);
    let _ = stop_tx.send(true);
    let mut fetched = 0;
    for w in workers {
        let s = w.await.unwrap().unwrap();
        assert!(s.scenes_fetched <= 1 && s.scenes_built <= 1, "{s:?}");
        fetched += s.scenes_fetched;
    }
    assert!(fetched >= 1);
    let got = std::fs::read(farm.dir.path().join("frames/job-1/frame_0001.exr")).unwrap();
    assert!(got == reference(farm.dir.path()));
    farm.stop().await;
}
