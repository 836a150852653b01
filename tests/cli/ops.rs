//! What an operator watches: Prometheus metrics on `--metrics-listen` (moving during a
//! job, every name documented in docs/metrics.md, token-guarded off loopback),
//! `rackfocus health` for probes, and `--log-format json`.

use crate::farm::{self, coordinator, finish, render_reference, same_file, spheres, Proc};
use crate::util::{bin, eventually, repo, run, stderr, stdout, wait_file};
use std::io::{Read, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A plain HTTP/1.1 GET: the status code and the body.
pub fn http_get(addr: &str, path: &str, bearer: Option<&str>) -> (u16, String) {
    let mut s = std::net::TcpStream::connect(addr).expect("connect to the metrics port");
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let auth = bearer.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Connection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let code = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (code, body)
}

/// The value of the first sample of `name` whose labels contain `labels` (`""`: any).
pub fn sample(text: &str, name: &str, labels: &str) -> Option<f64> {
    text.lines().find_map(|l| {
        let (series, value) = l.rsplit_once(' ')?;
        let (n, rest) = series.split_once('{').unwrap_or((series, ""));
        (n == name && rest.contains(labels)).then(|| value.parse().ok())?
    })
}

/// The metric names of a scrape as queried (from its `# TYPE` lines; counters end in
/// `_total`).
fn names(text: &str) -> Vec<String> {
    text.lines()
        .filter_map(|l| l.strip_prefix("# TYPE "))
        .filter_map(|l| l.split_once(' '))
        .map(|(n, t)| match t {
            "counter" => format!("{n}_total"),
            _ => n.to_string(),
        })
        .collect()
}

/// The metric names docs/metrics.md lists: the first `code` cell of each table row.
fn documented() -> Vec<String> {
    let doc = std::fs::read_to_string(repo().join("docs/metrics.md")).unwrap();
    doc.lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .filter_map(|l| l.split('`').next())
        .map(|n| n.split('{').next().unwrap_or(n).to_string())
        .collect()
}

fn worker_with_metrics(url: &str, addr_file: &Path) -> Proc {
    let child = Command::new(bin())
        .args([
            "worker",
            "--coordinator",
            url,
            "--log",
            "warn",
            "--threads",
            "1",
        ])
        .args(["--metrics-listen", "127.0.0.1:0", "--metrics-address-file"])
        .arg(addr_file)
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    Proc(child)
}

#[test]
fn metrics_move_during_a_job_and_every_name_is_documented() {
    let dir = tempfile::tempdir().unwrap();
    let size = ["--width", "320", "--height", "240", "--spp", "512"];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let (_c, url, coord) = coordinator_with_metrics(dir.path());
    let waddr = dir.path().join("worker-metrics.addr");
    let _w = worker_with_metrics(&url, &waddr);
    let worker = wait_file(&waddr);
    let out = dir.path().join("out.exr");
    let sub = farm::submit(dir.path(), &url, &spheres(), &out, &size);

    // Two scrapes a moment apart while the job runs: the merge counters move.
    let t = Instant::now();
    let first = loop {
        let (code, body) = http_get(&coord, "/metrics", None);
        assert_eq!(code, 200, "{body}");
        if sample(&body, "rackfocus_units_merged_total", "").unwrap_or(0.0) > 0.0 {
            break body;
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "no unit merged: {body}"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let merged = |b: &str| sample(b, "rackfocus_units_merged_total", "").unwrap();
    let second = eventually(Duration::from_secs(60), "merged did not move", || {
        let (_, b) = http_get(&coord, "/metrics", None);
        (merged(&b) > merged(&first)).then_some(b)
    });
    assert_eq!(
        sample(&first, "rackfocus_jobs", "state=\"running\""),
        Some(1.0),
        "{first}"
    );
    assert!(
        sample(
            &second,
            "rackfocus_rpc_duration_seconds_count",
            "method=\"Report\""
        )
        .unwrap()
            > 0.0
    );
    assert!(sample(&second, "rackfocus_received_bytes_total", "").unwrap() > 10_000.0);
    // The coordinator learns a worker's samples from its heartbeats (every second).
    let t = Instant::now();
    let heard = || {
        let (_, b) = http_get(&coord, "/metrics", None);
        sample(&b, "rackfocus_session_samples_total", "worker_id=\"1\"").unwrap_or(0.0)
    };
    while heard() == 0.0 {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "no heartbeat carried samples"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let (code, w1) = http_get(&worker, "/metrics", None);
    assert_eq!(code, 200);
    assert_eq!(
        sample(&w1, "rackfocus_worker_registered", ""),
        Some(1.0),
        "{w1}"
    );
    let traced = |b: &str| sample(b, "rackfocus_worker_samples_total", "").unwrap();
    let w2 = eventually(
        Duration::from_secs(60),
        "worker samples did not move",
        || {
            let (_, w2) = http_get(&worker, "/metrics", None);
            (traced(&w2) > traced(&w1)).then_some(w2)
        },
    );

    finish(sub, Duration::from_secs(300));
    assert!(
        same_file(&reference, &out),
        "the farm's frame differs from render's"
    );
    let (_, done) = http_get(&coord, "/metrics", None);
    assert_eq!(sample(&done, "rackfocus_jobs", "state=\"done\""), Some(1.0));
    assert!(sample(&done, "rackfocus_store_write_seconds_count", "").unwrap() > 0.0);

    // Every name served is documented, and every documented name is served.
    let doc = documented();
    let mut served = names(&done);
    served.extend(names(&w2));
    for n in &served {
        assert!(doc.contains(n), "{n} is served but not in docs/metrics.md");
    }
    for n in &doc {
        assert!(
            served.contains(n),
            "docs/metrics.md lists {n}, which is not served"
        );
    }
    let (code, _) = http_get(&coord, "/nothing-here", None);
    assert_eq!(code, 404);
}

#[test]
fn metrics_off_loopback_need_a_token_and_refuse_others() {
    let dir = tempfile::tempdir().unwrap();
    // Refused before anything is served: exit 2, naming the flag to give.
    let out = dir.path().join("frames");
    let o = run(
        &[
            "coordinator",
            "--listen",
            "127.0.0.1:0",
            "--metrics-listen",
            "0.0.0.0:0",
            "--output-dir",
            out.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("--metrics-token-file"),
        "{}",
        stderr(&o)
    );

    let token = "metrics-token-0123456789abcdef0123456789abcdef";
    let tf = dir.path().join("metrics.tokens");
    std::fs::write(&tf, format!("{token}\n")).unwrap();
    let maddr = dir.path().join("metrics.addr");
    let (_c, _url) = coordinator(
        dir.path(),
        &[
            "--metrics-listen",
            "0.0.0.0:0",
            "--metrics-address-file",
            maddr.to_str().unwrap(),
            "--metrics-token-file",
            tf.to_str().unwrap(),
        ],
    );
    let port = wait_file(&maddr).rsplit(':').next().unwrap().to_string();
    let addr = format!("127.0.0.1:{port}");
    let (code, body) = http_get(&addr, "/metrics", None);
    assert_eq!(code, 401, "{body}");
    assert!(body.contains("Bearer"), "{body}");
    let (code, _) = http_get(
        &addr,
        "/metrics",
        Some("wrong-token-0123456789abcdef0123456789abcdef"),
    );
    assert_eq!(code, 401);
    let (code, body) = http_get(&addr, "/metrics", Some(token));
    assert_eq!(code, 200);
    assert!(body.contains("rackfocus_units_merged_total 0"), "{body}");
}

#[test]
fn health_answers_for_probes() {
    let dir = tempfile::tempdir().unwrap();
    let (c, url) = coordinator(dir.path(), &[]);
    let o = run(&["health", "--coordinator", &url], dir.path());
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(stdout(&o).trim(), "SERVING");
    // The environment names the coordinator too (as in the container image).
    let o = Command::new(bin())
        .arg("health")
        .env("RACKFOCUS_COORDINATOR", &url)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let o = run(
        &[
            "health",
            "--coordinator",
            &url,
            "--service",
            "no.such.Service",
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let o = run(
        &["health", "--coordinator", &url, "--timeout=-1"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--timeout"), "{}", stderr(&o));
    drop(c);
    let t = Instant::now();
    let o = run(
        &["health", "--coordinator", &url, "--timeout", "2"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains(&url), "{}", stderr(&o));
    assert!(t.elapsed() < Duration::from_secs(10));
}

#[test]
fn json_logs_are_one_object_a_line() {
    let dir = tempfile::tempdir().unwrap();
    let addr = dir.path().join("addr");
    let mut c = Command::new(bin())
        .args([
            "coordinator",
            "--listen",
            "127.0.0.1:0",
            "--log-format",
            "json",
        ])
        .arg("--address-file")
        .arg(&addr)
        .arg("--output-dir")
        .arg(dir.path().join("frames"))
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_file(&addr);
    farm::signal(&c, libc::SIGTERM);
    let status = farm::wait_exit(&mut c, Duration::from_secs(20)).expect("stops on SIGTERM");
    assert!(status.success());
    let mut err = String::new();
    c.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    let lines: Vec<&str> = err.lines().collect();
    assert!(lines.len() >= 2, "{err}");
    for l in lines {
        let v: serde_json::Value = serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"));
        assert!(v["timestamp"].is_string() && v["level"].is_string(), "{l}");
        assert!(v["message"].is_string(), "{l}");
    }
}

/// Waits for a file with no pause between looks, so a test acts the moment it appears.
fn the_moment_it_appears(p: &Path) {
    let t = Instant::now();
    while std::fs::metadata(p).map_or(true, |m| m.len() == 0) {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "{} never appeared",
            p.display()
        );
        std::thread::yield_now();
    }
}

/// A service that has written its address has its signal handlers: SIGTERM sent the
/// moment the file appears ends it cleanly (exit 0), not by the default action. The
/// handlers used to be installed on the serving loop's first poll, after the file: 30
/// tries of the shell's equivalent of this test all died of the signal.
#[test]
fn a_sigterm_the_moment_the_address_is_written_stops_the_service_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let (_c, url) = coordinator(dir.path(), &[]);
    for i in 0..5 {
        let addr = dir.path().join(format!("addr{i}"));
        let mut c = Command::new(bin())
            .args(["coordinator", "--listen", "127.0.0.1:0", "--log", "warn"])
            .arg("--address-file")
            .arg(&addr)
            .arg("--output-dir")
            .arg(dir.path().join(format!("frames{i}")))
            .arg("--state-dir")
            .arg(dir.path().join(format!("state{i}")))
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        the_moment_it_appears(&addr);
        farm::signal(&c, libc::SIGTERM);
        let status = farm::wait_exit(&mut c, Duration::from_secs(20)).expect("stops");
        assert!(status.success(), "coordinator {i}: {status}");

        let maddr = dir.path().join(format!("worker{i}.addr"));
        let mut w = worker_with_metrics(&url, &maddr);
        the_moment_it_appears(&maddr);
        farm::signal(&w.0, libc::SIGTERM);
        let status = farm::wait_exit(&mut w.0, Duration::from_secs(20)).expect("stops");
        assert!(status.success(), "worker {i}: {status}");
    }
}

/// A coordinator with metrics on a loopback port: it, its URL and the metrics address.
fn coordinator_with_metrics(dir: &Path) -> (Proc, String, String) {
    let maddr = dir.join("metrics.addr");
    let m = maddr.to_str().unwrap();
    let args = [
        "--metrics-listen",
        "127.0.0.1:0",
        "--metrics-address-file",
        m,
    ];
    let (c, url) = coordinator(dir, &args);
    (c, url, wait_file(&maddr))
}

/// Descriptors the process holds now.
fn descriptors(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

/// Nobody can hold the metrics port: 200 connections that send nothing do not keep a
/// scrape out, the process holds no more than the cap of them, and they are closed after
/// the first-byte timeout.
#[test]
fn silent_connections_cannot_hold_the_metrics_port() {
    let dir = tempfile::tempdir().unwrap();
    let (c, _url, addr) = coordinator_with_metrics(dir.path());
    let before = descriptors(c.0.id());
    let mut held: Vec<std::net::TcpStream> = (0..200)
        .filter_map(|_| std::net::TcpStream::connect(&addr).ok())
        .collect();
    assert!(held.len() >= 100, "only {} connections opened", held.len());
    let t = Instant::now();
    let (code, body) = http_get(&addr, "/metrics", None);
    assert_eq!(code, 200, "{body}");
    assert!(
        t.elapsed() < Duration::from_secs(5),
        "the scrape took {:?}",
        t.elapsed()
    );
    // The excess is closed at once, not left to pile up.
    eventually(
        Duration::from_secs(2),
        "silent connections hold descriptors",
        || (descriptors(c.0.id()) <= before + 32 + 4).then_some(()),
    );
    // Those still open are closed once they have sent nothing for 5 s: each read returns
    // when its connection closes (the timeout only bounds a failure).
    for s in &mut held {
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let mut b = [0u8; 1];
        let r = s.read(&mut b);
        assert!(
            matches!(r, Ok(0) | Err(_)),
            "a silent connection is still open: {r:?}"
        );
        if let Err(e) = r {
            assert!(
                e.kind() != std::io::ErrorKind::WouldBlock
                    && e.kind() != std::io::ErrorKind::TimedOut,
                "a silent connection is still open: {e}"
            );
        }
    }
    assert!(descriptors(c.0.id()) <= before + 2);
}
