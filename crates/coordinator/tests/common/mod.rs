//! Shared by the coordinator's test binaries: a coordinator on a loopback port (restartable
//! over the same folders), the test scene, hand-driven worker sessions that trace for real,
//! and a single-process reference render.

#![allow(dead_code)]

use rackfocus_bundle::SceneBundleExt;
use rackfocus_coordinator::Config;
use rackfocus_core::render::render_region;
use rackfocus_core::Region;
use rackfocus_proto::v1::render_farm_client::RenderFarmClient;
use rackfocus_proto::v1::{self, SceneBundle};
use rackfocus_proto::{chunks, encode_film, PROTOCOL_VERSION};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tonic::transport::Channel;

pub type Client = RenderFarmClient<Channel>;

pub const SCENE: &str = r#"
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

/// A coordinator serving on a loopback port. `dir` outlives it, so a second coordinator
/// can be started over the same output and state folders.
pub struct Farm {
    pub url: String,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<()>>,
    pub dir: std::sync::Arc<tempfile::TempDir>,
}

/// The configuration tests start from: frames under `DIR/frames`, small units, and no
/// result checks (the tests of the lease rules play workers by hand; `verify.rs` turns
/// checks on).
pub fn config(dir: &Path) -> Config {
    Config {
        output_dir: dir.join("frames"),
        tile: 16,
        samples_per_unit: 4,
        verify_fraction: 0.0,
        ..Config::default()
    }
}

impl Farm {
    pub async fn start(f: impl FnOnce(&mut Config)) -> Farm {
        let dir = std::sync::Arc::new(tempfile::tempdir().unwrap());
        Farm::start_in(dir, f).await
    }

    /// A coordinator over the folders of `dir` (a restart, when one ran there before).
    pub async fn start_in(
        dir: std::sync::Arc<tempfile::TempDir>,
        f: impl FnOnce(&mut Config),
    ) -> Farm {
        let mut config = config(dir.path());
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
            task: Some(task),
            dir,
        }
    }

    pub async fn client(&self) -> Client {
        for _ in 0..50 {
            if let Ok(c) = RenderFarmClient::connect(self.url.clone()).await {
                return c;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        panic!("coordinator did not come up");
    }

    pub fn frames(&self) -> PathBuf {
        self.dir.path().join("frames")
    }

    /// Stops it gracefully (streams closed, a last checkpoint written).
    pub async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        let _ = tokio::time::timeout(Duration::from_secs(10), self.task.take().unwrap()).await;
    }

    /// Stops it as a crash would: no last checkpoint (the task is aborted).
    pub async fn crash(mut self) {
        let t = self.task.take().unwrap();
        t.abort();
        let _ = t.await;
    }
}

pub fn bundle(dir: &Path, text: &str) -> SceneBundle {
    let p = dir.join("scene.toml");
    std::fs::write(&p, text).unwrap();
    SceneBundle::collect(&p, &Default::default(), &Default::default())
        .unwrap()
        .0
}

pub async fn upload(c: &mut Client, b: &SceneBundle) -> String {
    let bytes = b.encode();
    c.upload_scene(tokio_stream::iter(chunks(&bytes)))
        .await
        .unwrap()
        .into_inner()
        .scene_hash
}

pub async fn submit(c: &mut Client, hash: &str) -> v1::SubmitResponse {
    c.submit(v1::SubmitRequest {
        scene_hash: hash.into(),
        ..Default::default()
    })
    .await
    .unwrap()
    .into_inner()
}

pub fn register_req(build: &str) -> v1::RegisterRequest {
    v1::RegisterRequest {
        name: "fake".into(),
        threads: 2,
        protocol_version: PROTOCOL_VERSION,
        build_id: build.into(),
        capacity: 4,
    }
}

/// A registered worker session, driven by hand.
#[derive(Clone, Debug)]
pub struct Session {
    pub id: u64,
    pub token: String,
    pub run: u64,
}

pub async fn register(c: &mut Client) -> Session {
    register_with(c, register_req(rackfocus_core::build_id())).await
}

pub async fn register_with(c: &mut Client, req: v1::RegisterRequest) -> Session {
    let r = c.register(req).await.unwrap().into_inner();
    Session {
        id: r.worker_id,
        token: r.session_token,
        run: r.run_id,
    }
}

pub async fn work(c: &mut Client, s: &Session) -> tonic::Streaming<v1::WorkUnit> {
    c.work(v1::WorkRequest {
        worker_id: s.id,
        session_token: s.token.clone(),
    })
    .await
    .unwrap()
    .into_inner()
}

pub async fn heartbeat(c: &mut Client, s: &Session) -> Result<(), tonic::Status> {
    c.heartbeat(v1::HeartbeatRequest {
        worker_id: s.id,
        stats: None,
        session_token: s.token.clone(),
    })
    .await
    .map(|_| ())
}

pub async fn status(c: &mut Client) -> v1::StatusResponse {
    c.status(v1::StatusRequest::default())
        .await
        .unwrap()
        .into_inner()
}

/// Traces a unit for real, as a worker would, answering the session's lease.
pub fn trace(scene: &rackfocus_core::Scene, s: &Session, u: &v1::WorkUnit) -> v1::UnitResult {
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
        worker_id: s.id,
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
        session_token: s.token.clone(),
        run_id: u.run_id,
        scene_hash: u.scene_hash.clone(),
    }
}

pub async fn next_unit(s: &mut tonic::Streaming<v1::WorkUnit>) -> v1::WorkUnit {
    tokio::time::timeout(Duration::from_secs(10), s.message())
        .await
        .expect("a unit arrives")
        .unwrap()
        .expect("the stream stays open")
}

pub async fn wait_done(c: &mut Client, job: u64) -> v1::JobProgress {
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

/// A single-process render of `DIR/scene.toml`, as the EXR bytes a farm must match.
pub fn reference(dir: &Path) -> Vec<u8> {
    let scene = rackfocus_scene::load_scene(&dir.join("scene.toml"), &Default::default()).unwrap();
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

/// Real in-process workers; `stop` ends them and returns their summaries.
pub struct Workers {
    stop: tokio::sync::watch::Sender<bool>,
    tasks: Vec<
        tokio::task::JoinHandle<Result<rackfocus_worker::Summary, rackfocus_worker::WorkerError>>,
    >,
}

impl Workers {
    pub fn start(url: &str, n: usize) -> Workers {
        let (stop, stop_rx) = tokio::sync::watch::channel(false);
        let tasks = (0..n)
            .map(|i| {
                let mut cfg = rackfocus_worker::Config::new(url.to_string());
                cfg.threads = 1;
                cfg.name = format!("w{i}");
                let mut rx = stop_rx.clone();
                tokio::spawn(rackfocus_worker::run(cfg, async move {
                    let _ = rx.changed().await;
                }))
            })
            .collect();
        Workers { stop, tasks }
    }

    pub async fn stop(self) -> Vec<rackfocus_worker::Summary> {
        let _ = self.stop.send(true);
        let mut out = Vec::new();
        for t in self.tasks {
            out.push(t.await.unwrap().unwrap());
        }
        out
    }
}
