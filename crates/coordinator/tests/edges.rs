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

const PREFACE: &[u8] = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n";
/// An empty HTTP/2 SETTINGS frame: a client that greets, then asks for nothing.
const SETTINGS: [u8; 9] = [0, 0, 0, 4, 0, 0, 0, 0, 0];

/// Whether the coordinator closes `s` within `within` (end of stream, or a reset).
async fn closed_within(s: &mut tokio::net::TcpStream, within: Duration) -> bool {
    use tokio::io::AsyncReadExt;
    let mut buf = [0u8; 4096];
    let t0 = Instant::now();
    while t0.elapsed() < within {
        match tokio::time::timeout(within - t0.elapsed(), s.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return true,
            Ok(Ok(_)) => continue,
            Err(_) => return false,
        }
    }
    false
}

/// Case 3: connections that send nothing, and connections that greet and then ask for
/// nothing, cannot hold the coordinator's descriptors: past the cap the oldest silent ones
/// are closed to let new ones in, the rest after the greeting time, and an honest caller
/// is answered throughout.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_and_idle_connections_cannot_lock_callers_out() {
    use tokio::io::AsyncWriteExt;
    let farm = Farm::start(|c| c.max_connections = 40).await;
    let addr = farm.url.trim_start_matches("http://").to_string();
    let mut silent = Vec::new();
    for _ in 0..200 {
        silent.push(tokio::net::TcpStream::connect(&addr).await.unwrap());
    }
    let mut idle = Vec::new();
    for _ in 0..100 {
        let mut s = tokio::net::TcpStream::connect(&addr).await.unwrap();
        s.write_all(PREFACE).await.unwrap();
        s.write_all(&SETTINGS).await.unwrap();
        idle.push(s);
    }
    // An honest caller is answered at once, flood or not.
    let mut c = tokio::time::timeout(Duration::from_secs(5), farm.client())
        .await
        .expect("a new connection gets in");
    let st = tokio::time::timeout(
        Duration::from_secs(5),
        c.status(v1::StatusRequest::default()),
    )
    .await
    .expect("status answers during the flood");
    assert!(st.is_ok(), "{st:?}");
    // The idle ones beyond the cap were closed to make room.
    let mut closed = 0;
    for s in &mut idle {
        closed += usize::from(closed_within(s, Duration::from_millis(200)).await);
    }
    assert!(
        closed >= 100 - 40,
        "{closed} of 100 idle connections closed at a cap of 40"
    );
    // Every silent one is closed: to make room, or when its greeting time is up.
    for (i, s) in silent.iter_mut().enumerate() {
        assert!(
            closed_within(s, Duration::from_secs(8)).await,
            "silent connection {i} still open"
        );
    }
    // And a caller that came before the flood is still served.
    assert!(c.status(v1::StatusRequest::default()).await.is_ok());
    farm.stop().await;
}

/// Case 4: health watches (open to anyone, for probes) are capped, and a slot is free
/// again once its stream ends.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_watches_are_capped() {
    use tonic_health::pb::{health_client::HealthClient, HealthCheckRequest};
    let farm = Farm::start(|_| {}).await;
    let ch = tonic::transport::Endpoint::from_shared(farm.url.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut h = HealthClient::new(ch);
    let (mut streams, mut refused) = (Vec::new(), 0);
    for _ in 0..100 {
        match h.watch(HealthCheckRequest::default()).await {
            Ok(s) => streams.push(s.into_inner()),
            Err(s) => {
                assert_eq!(s.code(), tonic::Code::ResourceExhausted, "{s:?}");
                refused += 1;
            }
        }
    }
    assert_eq!((streams.len(), refused), (64, 36));
    assert!(
        h.check(HealthCheckRequest::default()).await.is_ok(),
        "checks stay open"
    );
    streams.truncate(10);
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(
        h.watch(HealthCheckRequest::default()).await.is_ok(),
        "a slot came free"
    );
    farm.stop().await;
}

/// Case 7: a flood of registrations that never open a work stream fills every session;
/// an honest worker still registers at once and its job finishes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_registration_flood_cannot_lock_an_honest_worker_out() {
    let farm = Farm::start(|_| {}).await;
    let mut c = farm.client().await;
    for _ in 0..rackfocus_coordinator::MAX_SESSIONS {
        register(&mut c).await;
    }
    let b = bundle(farm.dir.path(), SCENE);
    let hash = upload(&mut c, &b).await;
    let job = submit(&mut c, &hash).await.job_id;
    let t0 = Instant::now();
    let workers = Workers::start(&farm.url, 1);
    let p = tokio::time::timeout(Duration::from_secs(30), wait_done(&mut c, job))
        .await
        .expect("the honest worker's job finishes");
    assert_eq!(p.state, v1::JobState::Done as i32, "{}", p.error);
    eprintln!(
        "job done {:.1} s after the flood",
        t0.elapsed().as_secs_f64()
    );
    workers.stop().await;
    farm.stop().await;
}

/// Case 5: a worker name that would be markup where it is printed is refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn names_with_control_characters_are_refused() {
    let farm = Farm::start(|_| {}).await;
    let mut c = farm.client().await;
    for name in [
        "a\"} 1\nforged{x=\"y\"} 2",
        "evil\u{1b}[2J",
        "bidi\u{202e}txt",
    ] {
        let mut req = register_req(rackfocus_core::build_id());
        req.name = name.into();
        let e = c.register(req).await.expect_err(name);
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{name:?}");
        assert!(e.message().contains("control character"), "{}", e.message());
    }
    // Quotes, braces and backslashes are data: accepted (and escaped where printed).
    let mut req = register_req(rackfocus_core::build_id());
    req.name = r#"quote" brace} back\slash"#.into();
    assert!(c.register(req).await.is_ok());
    farm.stop().await;
}

/// Adds a token to each request.
type Auth = Box<dyn FnMut(tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> + Send>;

/// A client holding one of the farm's tokens.
type TokenClient = rackfocus_proto::v1::render_farm_client::RenderFarmClient<
    tonic::service::interceptor::InterceptedService<tonic::transport::Channel, Auth>,
>;

async fn token_client(url: &str, token: &'static str) -> TokenClient {
    let ch = tonic::transport::Endpoint::from_shared(url.to_string())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let auth: Auth = Box::new(move |mut r| {
        let v = format!("Bearer {token}").parse().unwrap();
        r.metadata_mut().insert("authorization", v);
        Ok(r)
    });
    rackfocus_proto::v1::render_farm_client::RenderFarmClient::with_interceptor(ch, auth)
}

/// The test scene padded with `pad` bytes of an unreferenced file (every pad different).
fn padded(dir: &std::path::Path, pad: usize, seed: u8) -> v1::SceneBundle {
    let mut b = bundle(dir, SCENE);
    let data: Vec<u8> = (0..pad)
        .map(|i| (i as u8).wrapping_mul(31) ^ seed)
        .collect();
    b.files.push(v1::SceneFile {
        path: "padding.bin".into(),
        data,
    });
    b
}

async fn upload_as(c: &mut TokenClient, b: &v1::SceneBundle) -> Result<String, tonic::Status> {
    use rackfocus_bundle::SceneBundleExt;
    let bytes = b.encode();
    c.upload_scene(tokio_stream::iter(rackfocus_proto::chunks(&bytes)))
        .await
        .map(|r| r.into_inner().scene_hash)
}

/// Case 6: uploads no job uses are capped, per client and in all; a scene a job uses
/// stops counting, and the same bytes again store nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn uploads_no_job_uses_are_capped_per_client_and_in_all() {
    const W: &str = "worker-token-worker-token-worker-token-0001";
    const A: &str = "client-token-a-client-token-a-client-token-a";
    const B: &str = "client-token-b-client-token-b-client-token-b";
    let farm = Farm::start(|c| {
        c.tokens = Some(rackfocus_coordinator::Tokens::new(
            &[W.to_string()],
            &[A.to_string(), B.to_string()],
        ));
        c.max_pending_uploads = 9 << 19;
        c.max_pending_uploads_per_client = 3 << 20;
    })
    .await;
    let dir = farm.dir.path();
    let mut a = token_client(&farm.url, A).await;
    let mut b = token_client(&farm.url, B).await;
    let mb = 1 << 20;
    let first = upload_as(&mut a, &padded(dir, mb, 1)).await.unwrap();
    upload_as(&mut a, &padded(dir, mb, 2)).await.unwrap();
    let e = upload_as(&mut a, &padded(dir, 3 * mb / 2, 3))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted);
    assert!(
        e.message().contains("--max-pending-uploads-per-client"),
        "{}",
        e.message()
    );
    // The same bytes again: nothing more is stored.
    assert_eq!(upload_as(&mut a, &padded(dir, mb, 1)).await.unwrap(), first);
    // Another client has its own share, until the total is reached.
    upload_as(&mut b, &padded(dir, mb, 4)).await.unwrap();
    let e = upload_as(&mut b, &padded(dir, 8 * mb / 5, 5))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted);
    assert!(
        e.message().contains("--max-pending-uploads "),
        "{}",
        e.message()
    );
    // A job using the first upload: it no longer counts.
    a.submit(v1::SubmitRequest {
        scene_hash: first,
        ..Default::default()
    })
    .await
    .unwrap();
    upload_as(&mut b, &padded(dir, mb / 2, 6)).await.unwrap();
    farm.stop().await;
}

/// Case 7: half-sent request heads at the live view's cap do not make real requests wait
/// (accepting never waits for a slot: the silent ones are closed to make room).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn half_sent_requests_cannot_hold_the_live_view() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let dir = tempfile::tempdir().unwrap();
    let farm = rackfocus_coordinator::Farm::open(config(dir.path())).unwrap();
    let web = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = web.local_addr().unwrap();
    let view = farm.clone();
    tokio::spawn(async move { view.serve_web(web).await });
    let mut heads = Vec::new();
    for _ in 0..200 {
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        s.write_all(b"GET /api/farm HTTP/1.1\r\nHost: x\r\n")
            .await
            .unwrap();
        heads.push(s);
    }
    let t0 = Instant::now();
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(b"GET /api/farm HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await
        .unwrap();
    let mut answer = String::new();
    tokio::time::timeout(Duration::from_secs(5), s.read_to_string(&mut answer))
        .await
        .expect("answered while 200 heads hang")
        .unwrap();
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    eprintln!("answered in {:.3} s", t0.elapsed().as_secs_f64());
    drop(heads);
}
