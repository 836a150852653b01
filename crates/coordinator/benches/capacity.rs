//! Coordinator capacity: 64 simulated workers on loopback, each on its own connection,
//! answer every unit at once with a precomputed result for a 32x32 tile. What is measured
//! is the coordinator's side alone: receiving, checking, digesting and merging results,
//! and handing out the next units. The simulated workers send no heartbeats: their steady
//! stream of reports keeps their leases alive, as a real worker's would. A 65th worker
//! only heartbeats, every 20 ms, and its slowest calls are what an RPC waits for behind
//! the merges and checkpoints. Each row runs in a process of its own. Run with
//! `cargo bench -p rackfocus-coordinator --bench capacity`; the target is 5,000 results
//! per second.
//!
//! Then a load test: 1,000 jobs submitted in a row to the same 64 workers, while a probe
//! asks for `status` every 20 ms. It reports the coordinator's memory as the jobs finish
//! (it must stay flat: finished jobs free their films, old ones are forgotten), the largest
//! `status` answer (it must stay under 1 MiB) and the slowest `status` and `submit` calls.
//! `docs/cluster/make-figures.sh` writes the report to `docs/cluster/capacity.txt`.

use rackfocus_bundle::SceneBundleExt;
use rackfocus_core::film::{Aovs, Film};
use rackfocus_proto::v1::render_farm_client::RenderFarmClient;
use rackfocus_proto::v1::{self, SceneBundle};
use rackfocus_proto::{chunks, encode_film, MAX_MESSAGE_BYTES, PROTOCOL_VERSION};
use std::time::{Duration, Instant};

const WORKERS: usize = 64;

fn scene_of(dir: &std::path::Path, width: u32, height: u32, spp: u32) -> SceneBundle {
    let p = dir.join("capacity.toml");
    std::fs::write(
        &p,
        format!(
            "[camera]\nlook_from = [0, 0, 0]\nlook_at = [0, 0, 1]\nvfov = 40\n\
             [image]\nwidth = {width}\nheight = {height}\nspp = {spp}\n\
             [environment]\nradiance = [1, 1, 1]\n"
        ),
    )
    .unwrap();
    SceneBundle::collect(&p, &Default::default(), &Default::default())
        .unwrap()
        .0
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

/// Registers a simulated worker of this build.
async fn register(
    c: &mut RenderFarmClient<tonic::transport::Channel>,
    name: &str,
    threads: u32,
    capacity: u32,
) -> v1::RegisterResponse {
    c.register(v1::RegisterRequest {
        name: name.into(),
        threads,
        protocol_version: PROTOCOL_VERSION,
        build_id: rackfocus_core::build_id().into(),
        capacity,
    })
    .await
    .unwrap()
    .into_inner()
}

async fn simulated_worker(url: String, spu: u64) {
    let ch = tonic::transport::Endpoint::from_shared(url)
        .unwrap()
        .tcp_nodelay(true)
        .connect()
        .await
        .unwrap();
    let mut c = RenderFarmClient::new(ch)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let reg = register(&mut c, "sim", 2, 4).await;
    let (id, token) = (reg.worker_id, reg.session_token);
    // A valid 32x32 result of `spu` samples a pixel (all black): the coordinator checks it
    // as it checks any other.
    let mut film = Film::new(0, 0, 32, 32, Aovs::default());
    for p in &mut film.pixels {
        p.count = spu;
    }
    let (px, aov) = encode_film(&film);
    let (px, aov): (prost::bytes::Bytes, prost::bytes::Bytes) = (px.into(), aov.into());
    let mut units = c
        .work(v1::WorkRequest {
            worker_id: id,
            session_token: token.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    while let Ok(Some(u)) = units.message().await {
        let r = v1::UnitResult {
            worker_id: id,
            job_id: u.job_id,
            unit_id: u.unit_id,
            attempt: u.attempt,
            frame: u.frame,
            tile: u.tile,
            s0: u.s0,
            s1: u.s1,
            pixel_sums: px.clone(),
            aov_sums: aov.clone(),
            invalid_samples: 0,
            rays: 0,
            trace_seconds: 0.0,
            session_token: token.clone(),
            run_id: u.run_id,
            scene_hash: u.scene_hash,
        };
        let mut c = c.clone();
        tokio::spawn(async move {
            let _ = c.report(r).await;
        });
    }
}

/// A worker that only heartbeats, every 20 ms, and times each call: what a real worker's
/// heartbeat waits for while the coordinator merges and checkpoints. Returns the times in ms
/// once `stop` is set.
fn heartbeat_probe(
    url: String,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> tokio::task::JoinHandle<Vec<f64>> {
    tokio::spawn(async move {
        let mut c = client(&url).await;
        let reg = register(&mut c, "probe", 1, 1).await;
        let mut times = Vec::new();
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            let t = Instant::now();
            let _ = c
                .heartbeat(v1::HeartbeatRequest {
                    worker_id: reg.worker_id,
                    stats: None,
                    session_token: reg.session_token.clone(),
                })
                .await;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        times
    })
}

async fn run_once(row: Row) -> (u64, f64, u64, Vec<f64>) {
    let Row {
        size: (width, height),
        spp,
        spu,
        checkpoint,
        adaptive,
    } = row;
    let dir = tempfile::tempdir().unwrap();
    let config = rackfocus_coordinator::Config {
        output_dir: dir.path().join("frames"),
        tile: 32,
        samples_per_unit: spu,
        checkpoint_interval: Duration::from_secs(checkpoint),
        // The merge capacity itself: the simulated workers' sums are not a render's, and
        // what checks cost is measured with real workers by `bench cluster`.
        verify_fraction: 0.0,
        ..Default::default()
    };
    let (url, stop_tx, server) = start(config).await;
    let mut c = client(&url).await;
    let workers: Vec<_> = (0..WORKERS)
        .map(|_| tokio::spawn(simulated_worker(url.clone(), spu as u64)))
        .collect();
    while c
        .status(v1::StatusRequest::default())
        .await
        .unwrap()
        .into_inner()
        .workers
        .len()
        < WORKERS
    {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let b = scene_of(dir.path(), width, height, spp);
    let bytes = b.encode();
    let hash = c
        .upload_scene(tokio_stream::iter(chunks(&bytes)))
        .await
        .unwrap()
        .into_inner()
        .scene_hash;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let probe = heartbeat_probe(url.clone(), stop.clone());
    let t0 = Instant::now();
    let job = c
        .submit(v1::SubmitRequest {
            scene_hash: hash,
            // Adaptive: every pixel stops after the first stage (the simulated sums are
            // black), and the boundary is decided over the whole frame once.
            overrides: adaptive.then(|| v1::Overrides {
                noise_threshold: Some(0.05),
                min_spp: Some(4),
                ..Default::default()
            }),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let mut w = c
        .watch(v1::WatchRequest { job_id: job.job_id })
        .await
        .unwrap()
        .into_inner();
    let mut peak = 0;
    // The frame's EXR is written after the last merge; the clock stops at the last merge.
    let secs = loop {
        let p = w.message().await.unwrap().unwrap();
        peak = peak.max(rss_bytes());
        if p.units_done == p.units_total {
            break t0.elapsed().as_secs_f64();
        }
    };
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let beats = probe.await.unwrap();
    let _ = stop_tx.send(());
    let _ = server.await;
    for h in workers {
        h.abort();
    }
    (job.units, secs, peak, beats)
}

type Server = tokio::task::JoinHandle<Result<(), rackfocus_coordinator::CoordinatorError>>;

/// A coordinator on a loopback port: its URL, the sender that stops it, its task.
async fn start(
    config: rackfocus_coordinator::Config,
) -> (String, tokio::sync::oneshot::Sender<()>, Server) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(rackfocus_coordinator::run(listener, config, async {
        let _ = stop_rx.await;
    }));
    (url, stop_tx, server)
}

/// A client with Nagle's algorithm off, as the CLI's are.
async fn client(url: &str) -> RenderFarmClient<tonic::transport::Channel> {
    loop {
        let ep = tonic::transport::Endpoint::from_shared(url.to_string())
            .unwrap()
            .tcp_nodelay(true);
        if let Ok(ch) = ep.connect().await {
            return RenderFarmClient::new(ch);
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Slowest and 99th-percentile of a set of durations, in ms.
fn worst(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let p99 = v.get(v.len() * 99 / 100).copied().unwrap_or(0.0);
    (v.last().copied().unwrap_or(0.0), p99)
}

/// 1,000 jobs in a row (a 64x32 frame, 2 units each) on 64 simulated workers.
async fn load(jobs: u64) {
    let dir = tempfile::tempdir().unwrap();
    let config = rackfocus_coordinator::Config {
        output_dir: dir.path().join("frames"),
        tile: 32,
        samples_per_unit: 4,
        verify_fraction: 0.0,
        ..Default::default()
    };
    let keep = config.keep_finished;
    let (url, stop_tx, server) = start(config).await;
    let mut c = client(&url).await;
    let workers: Vec<_> = (0..WORKERS)
        .map(|_| tokio::spawn(simulated_worker(url.clone(), 4)))
        .collect();
    let b = scene_of(dir.path(), 64, 32, 4);
    let bytes = b.encode();
    let hash = c
        .upload_scene(tokio_stream::iter(chunks(&bytes)))
        .await
        .unwrap()
        .into_inner()
        .scene_hash;
    // The probe: `status` every 20 ms, timed, its size kept.
    let probe = {
        let mut c = c.clone();
        tokio::spawn(async move {
            let (mut times, mut largest) = (Vec::new(), 0usize);
            loop {
                let t = Instant::now();
                let Ok(r) = c.status(v1::StatusRequest::default()).await else {
                    return (times, largest);
                };
                times.push(t.elapsed().as_secs_f64() * 1e3);
                largest = largest.max(prost::Message::encoded_len(r.get_ref()));
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
    };
    println!("\nload: {jobs} jobs submitted in a row (64x32, 2 units each), {WORKERS} simulated workers, keep-finished {keep}");
    println!("{:>10} {:>14} {:>16}", "submitted", "RSS MiB", "seconds");
    let t0 = Instant::now();
    let mut submits = Vec::new();
    let mut last = 0;
    for i in 1..=jobs {
        let t = Instant::now();
        let j = c
            .submit(v1::SubmitRequest {
                scene_hash: hash.clone(),
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        submits.push(t.elapsed().as_secs_f64() * 1e3);
        last = j.job_id;
        if i % 100 == 0 {
            println!(
                "{i:>10} {:>14.1} {:>16.2}",
                rss_bytes() as f64 / (1 << 20) as f64,
                t0.elapsed().as_secs_f64()
            );
        }
    }
    let mut w = c
        .watch(v1::WatchRequest { job_id: last })
        .await
        .unwrap()
        .into_inner();
    while let Ok(Some(p)) = w.message().await {
        if p.state == v1::JobState::Done as i32 {
            break;
        }
    }
    // Past a checkpoint, old finished jobs are forgotten.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let st = c
        .status(v1::StatusRequest::default())
        .await
        .unwrap()
        .into_inner();
    println!(
        "{:>10} {:>14.1} {:>16.2}  (all done; {} jobs kept)",
        "end",
        rss_bytes() as f64 / (1 << 20) as f64,
        t0.elapsed().as_secs_f64(),
        st.jobs_total
    );
    let _ = stop_tx.send(());
    let _ = server.await;
    for h in workers {
        h.abort();
    }
    let (times, largest) = probe.await.unwrap();
    let (status_max, status_p99) = worst(times.clone());
    let (submit_max, submit_p99) = worst(submits);
    println!(
        "status: {} calls, largest answer {:.1} KiB, slowest {status_max:.1} ms (p99 {status_p99:.1} ms); \
         submit: slowest {submit_max:.1} ms (p99 {submit_p99:.1} ms)",
        times.len(),
        largest as f64 / 1024.0
    );
}

/// One row of the capacity table: a frame of `size` at `spp`, `spu` samples a unit,
/// checkpoints every `checkpoint` seconds (3600: none within the run).
#[derive(Clone, Copy)]
struct Row {
    size: (u32, u32),
    spp: u32,
    spu: u32,
    checkpoint: u64,
    /// Adaptive sampling, every pixel stopping after 4 samples.
    adaptive: bool,
}

const ROWS: &[Row] = &[
    // The first two rows differ only in checkpointing: every 2 s (the default), or never
    // within the run; side by side, they show what durability costs.
    Row {
        size: (1024, 1024),
        spp: 256,
        spu: 4,
        checkpoint: 2,
        adaptive: false,
    },
    Row {
        size: (1024, 1024),
        spp: 256,
        spu: 4,
        checkpoint: 3600,
        adaptive: false,
    },
    Row {
        size: (1024, 1024),
        spp: 4096,
        spu: 64,
        checkpoint: 2,
        adaptive: false,
    },
    Row {
        size: (1024, 1024),
        spp: 1024,
        spu: 4,
        checkpoint: 2,
        adaptive: false,
    },
    // A 4K frame (whole tiles, as the simulated workers answer 32x32): what a checkpoint
    // of a large frame costs the RPCs.
    Row {
        size: (4096, 2048),
        spp: 16,
        spu: 4,
        checkpoint: 2,
        adaptive: false,
    },
    // The same frame adaptive: one stage boundary, decided over the whole frame.
    Row {
        size: (4096, 2048),
        spp: 16,
        spu: 4,
        checkpoint: 2,
        adaptive: true,
    },
];

const SMOKE: Row = Row {
    size: (256, 256),
    spp: 16,
    spu: 4,
    checkpoint: 2,
    adaptive: false,
};

/// Runs one row and prints its line. Each row runs in a process of its own (the bench
/// starts itself again with `CAPACITY_ROW`), so the peak RSS is that row's alone: memory a
/// row freed can stay with the allocator, and would be counted in the next one.
fn row_line(rt: &tokio::runtime::Runtime, row: Row) {
    let (units, secs, peak, beats) = rt.block_on(run_once(row));
    let label = if row.checkpoint == 2 {
        "every 2 s"
    } else {
        "none"
    };
    let (beat_max, beat_p99) = worst(beats);
    let Row {
        size: (w, h), spu, ..
    } = row;
    let spp = if row.adaptive {
        format!("4-{}", row.spp)
    } else {
        row.spp.to_string()
    };
    println!(
        "{:>10} {spp:>6} {spu:>4} {units:>8} {label:>11} {secs:>8.2} {:>10.0} {:>13.1} {:>20}",
        format!("{w}x{h}"),
        units as f64 / secs,
        peak as f64 / (1 << 20) as f64,
        format!("{beat_max:.1}/{beat_p99:.1}")
    );
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --all-targets` runs this too, without it:
    // then a short smoke run checks the bench works, and its figures mean nothing.
    let full = std::env::args().any(|a| a == "--bench");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    if let Some(k) = std::env::var("CAPACITY_ROW")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        row_line(&rt, if full { ROWS[k] } else { SMOKE });
        return;
    }
    if !full {
        println!("smoke run (`cargo bench -p rackfocus-coordinator --bench capacity` measures)");
    }
    println!(
        "coordinator capacity, {WORKERS} simulated workers and one that only heartbeats \
         (every 20 ms), 32x32 tiles"
    );
    println!(
        "{:>10} {:>6} {:>4} {:>8} {:>11} {:>8} {:>10} {:>13} {:>20}",
        "frame",
        "spp",
        "spu",
        "units",
        "checkpoints",
        "seconds",
        "results/s",
        "peak RSS MiB",
        "heartbeat ms max/p99"
    );
    let rows = if full { ROWS.len() } else { 1 };
    for k in 0..rows {
        let me = std::env::current_exe().expect("the bench's own path");
        let out = std::process::Command::new(me)
            .args(std::env::args().skip(1))
            .env("CAPACITY_ROW", k.to_string())
            .output()
            .expect("the bench starts itself");
        assert!(
            out.status.success(),
            "row {k}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        print!("{}", String::from_utf8_lossy(&out.stdout));
    }
    // Memory: a frame in flight holds its exact sums and one bit per unit; units are never
    // listed, only those leased have a record. Nothing depends on the samples per pixel.
    let per_pixel = std::mem::size_of::<rackfocus_core::PixelSums>();
    let mib = |(w, h): (u32, u32)| {
        format!(
            "{} MiB for {w}x{h}",
            (w as usize * h as usize * per_pixel) >> 20
        )
    };
    println!(
        "per frame in flight: {per_pixel} bytes a pixel ({}, {}); no state per unit that is \
         not leased",
        mib((1024, 1024)),
        mib((4096, 2048))
    );
    rt.block_on(load(if full { 1000 } else { 50 }));
}
