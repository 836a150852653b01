//! The farm's edges (issue 28) as real processes: a kill -9 right after a quarantine, a
//! full output disk, a descriptor flood under a low limit, hostile names in /metrics, and
//! the lesser cases (TLS hints, a lost state database, readable token files, messages
//! printed once). Cases that need root (a tmpfs) skip with a reason elsewhere.

use crate::farm::{finish, render_reference, same_file, signal, spheres, status, Proc};
use crate::util::{bin, run, skip, stderr, stdout};
use rackfocus_proto::v1;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A coordinator whose log goes to `DIR/coordinator.log` (text, info level), so a test
/// can wait for a line.
fn logged_coordinator(dir: &Path, listen: &str, extra: &[&str]) -> (Proc, String) {
    let addr_file = dir.join("coordinator.addr");
    let _ = std::fs::remove_file(&addr_file);
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join("coordinator.log"))
        .unwrap();
    let mut cmd = Command::new(bin());
    cmd.args(["coordinator", "--listen", listen, "--log", "info"])
        .arg("--address-file")
        .arg(&addr_file);
    if !extra.contains(&"--output-dir") {
        cmd.arg("--output-dir").arg(dir.join("frames"));
    }
    let child = cmd
        .args(extra)
        .stdin(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    let p = Proc(child);
    let addr = crate::util::wait_file(&addr_file);
    (p, format!("http://{addr}"))
}

fn log_of(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("coordinator.log")).unwrap_or_default()
}

/// Waits for `what` in the coordinator's log, up to `limit`.
fn wait_log(dir: &Path, what: &str, limit: Duration) -> Option<String> {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if let Some(l) = log_of(dir).lines().find(|l| l.contains(what)) {
            return Some(l.to_string());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

/// `status --json`, stopped (and the test failed) if it has not answered in 30 s: a
/// coordinator that never accepts would otherwise hang the test.
fn status_within(url: &str) -> serde_json::Value {
    let mut child = Command::new(bin())
        .args([
            "status",
            "--coordinator",
            url,
            "--json",
            "--connect-timeout",
            "20",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let done = crate::farm::wait_exit(&mut child, Duration::from_secs(30));
    if done.is_none() {
        let _ = child.kill();
    }
    let o = child.wait_with_output().unwrap();
    assert!(done.is_some(), "status did not answer in 30 s");
    assert!(o.status.success(), "{}", stderr(&o));
    crate::util::json(&o)
}

fn honest_workers(url: &str, n: usize) -> Vec<Proc> {
    (0..n)
        .map(|i| {
            Proc(
                Command::new(bin())
                    .args(["worker", "--coordinator", url, "--threads", "1"])
                    .args(["--log", "warn", "--name", &format!("honest-{i}")])
                    .stdin(Stdio::null())
                    .spawn()
                    .unwrap(),
            )
        })
        .collect()
}

const LIE_SIZE: [&str; 6] = ["--width", "160", "--height", "120", "--spp", "1024"];

/// A worker that traces its first `honest` units, and all of its first 2 s, for real (to
/// pass its probation), then zeroes the radiance of every fifth unit it is given, keeping
/// the sample counts (as the issue's liar did: lying on every unit, it is caught before a
/// checkpoint holds any lie).
async fn liar(url: String, honest: usize) {
    let started = Instant::now();
    use rackfocus_proto::v1::render_farm_client::RenderFarmClient;
    let ov = rackfocus_scene::Overrides {
        width: Some(160),
        height: Some(120),
        spp: Some(1024),
        ..Default::default()
    };
    let scene = rackfocus_scene::load_scene(Path::new(&spheres()), &ov).unwrap();
    let mut c = RenderFarmClient::connect(url).await.unwrap();
    let reg = c
        .register(v1::RegisterRequest {
            name: "liar".into(),
            threads: 2,
            protocol_version: rackfocus_proto::PROTOCOL_VERSION,
            build_id: rackfocus_core::build_id().into(),
            capacity: 4,
        })
        .await
        .unwrap()
        .into_inner();
    let token = reg.session_token.clone();
    let mut units = c
        .work(v1::WorkRequest {
            worker_id: reg.worker_id,
            session_token: token.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    let mut sent = 0;
    while let Ok(Ok(Some(u))) = tokio::time::timeout(Duration::from_secs(5), units.message()).await
    {
        let t = u.tile.unwrap();
        let r = rackfocus_core::Region {
            x0: t.x0,
            y0: t.y0,
            width: t.width,
            height: t.height,
            s0: u.s0,
            s1: u.s1,
        };
        let (mut film, _) = rackfocus_core::render::render_region(&scene, u.frame, &r, None);
        if sent >= honest && started.elapsed() > Duration::from_secs(2) && sent % 5 == 0 {
            for p in &mut film.pixels {
                p.sum = [0; 3];
                p.sum_sq = [0; 3];
            }
        }
        sent += 1;
        let (px, aov) = rackfocus_proto::encode_film(&film);
        let _ = c
            .report(v1::UnitResult {
                worker_id: reg.worker_id,
                job_id: u.job_id,
                unit_id: u.unit_id,
                attempt: u.attempt,
                frame: u.frame,
                tile: u.tile,
                s0: u.s0,
                s1: u.s1,
                pixel_sums: px.into(),
                aov_sums: aov.into(),
                trace_seconds: 0.01,
                session_token: token.clone(),
                run_id: u.run_id,
                scene_hash: u.scene_hash.clone(),
                ..Default::default()
            })
            .await;
        let _ = c
            .heartbeat(v1::HeartbeatRequest {
                worker_id: reg.worker_id,
                stats: None,
                session_token: token.clone(),
            })
            .await;
    }
}

/// One try of case 1: `Some(true)` when the frame came out exact after a quarantine that
/// had units traced again and a kill -9 right after it; `None` when the liar was caught
/// before any of its lies was merged (the run proves nothing).
fn kill_after_quarantine(dir: &Path, reference: &[u8]) -> Option<bool> {
    let flags = ["--checkpoint-interval", "0.05", "--verify-fraction", "0.02"];
    let (mut coord, url) = logged_coordinator(dir, "127.0.0.1:0", &flags);
    let listen = url.trim_start_matches("http://").to_string();
    let rt = tokio::runtime::Runtime::new().unwrap();
    // Honest long enough to end its probation (a result of it agreed with another
    // worker's), so that most of its lies are merged unchecked, and checkpointed, before a
    // random check catches one.
    let liar = rt.spawn(liar(url.clone(), 30));
    std::thread::sleep(Duration::from_millis(300));
    let workers = honest_workers(&url, 2);
    std::thread::sleep(Duration::from_millis(300));
    let out = dir.join("frame.exr");
    let mut args = vec!["--tile", "16", "--samples-per-unit", "32"];
    args.extend_from_slice(&LIE_SIZE);
    let job = crate::farm::submit(dir, &url, &spheres(), &out, &args);
    // The log line comes once the quarantine is in the store; kill at once.
    let line =
        wait_log(dir, "worker quarantined", Duration::from_secs(120)).expect("the liar is caught");
    signal(&coord.0, libc::SIGKILL);
    let _ = coord.0.wait();
    drop(coord);
    rt.block_on(async {
        let _ = tokio::time::timeout(Duration::from_secs(10), liar).await;
    });
    // A build whose line does not say how many units were taken out is judged on the
    // frame alone.
    let retraced = line
        .split("units_retraced=")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse::<u64>().ok());
    eprintln!("quarantined with {retraced:?} units to trace again: {line}");
    let (_coord, url2) = logged_coordinator(dir, &listen, &flags);
    assert_eq!(url, url2);
    let restored = &status(&url)["jobs"][0];
    eprintln!(
        "restored {} of {} units",
        restored["units_done"], restored["units_total"]
    );
    let err = finish(job, Duration::from_secs(300));
    drop(workers);
    if retraced == Some(0) {
        return None;
    }
    let exact = same_file(reference, &out);
    if !exact {
        eprintln!("submit said: {err}");
    }
    Some(exact)
}

/// Case 1: a kill -9 right after a quarantine brings none of the liar's results back.
#[test]
fn a_kill_right_after_a_quarantine_brings_no_lie_back() {
    let base = tempfile::tempdir().unwrap();
    let reference = render_reference(base.path(), &spheres(), &LIE_SIZE);
    for attempt in 0..3 {
        let dir = base.path().join(format!("try-{attempt}"));
        std::fs::create_dir_all(&dir).unwrap();
        match kill_after_quarantine(&dir, &reference) {
            Some(exact) => {
                assert!(
                    exact,
                    "the resumed frame differs from `render`:\n{}",
                    log_of(&dir)
                );
                return;
            }
            None => eprintln!("try {attempt}: the liar was caught before any lie was merged"),
        }
    }
    skip("the liar was caught before any of its lies was merged, three times");
}

/// Whether this process may mount a tmpfs (root, with mount allowed).
fn tmpfs(dir: &Path, size: &str) -> Option<Mount> {
    std::fs::create_dir_all(dir).unwrap();
    let o = Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
        .arg(dir)
        .output()
        .ok()?;
    o.status.success().then(|| Mount(dir.to_path_buf()))
}

struct Mount(PathBuf);

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Case 2: the output folder fills up as the frame is written: the job waits (running,
/// `output_blocked` with the error), the merged work is kept, and once space is freed the
/// frame is written by itself, exact.
#[test]
fn a_full_output_disk_blocks_the_frame_and_freeing_space_resumes_it() {
    let dir = tempfile::tempdir().unwrap();
    let size = ["--width", "320", "--height", "240", "--spp", "16"];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let out_dir = dir.path().join("out");
    let Some(_m) = tmpfs(&out_dir, "4m") else {
        skip("mounting a tmpfs needs root (CI is root): the full-disk case is not run here");
        return;
    };
    let state = dir.path().join("state");
    let state_flag = state.to_string_lossy().to_string();
    let filler = out_dir.join("filler");
    let (_c, url) = logged_coordinator(
        dir.path(),
        "127.0.0.1:0",
        &[
            "--output-dir",
            out_dir.to_str().unwrap(),
            "--state-dir",
            &state_flag,
        ],
    );
    // Leave less room than the frame needs.
    let free = fs2_free(&out_dir);
    std::fs::write(&filler, vec![7u8; (free - 64 * 1024) as usize]).unwrap();
    let workers = honest_workers(&url, 2);
    let out = dir.path().join("frame.exr");
    let job = crate::farm::submit(dir.path(), &url, &spheres(), &out, &size);
    let t0 = Instant::now();
    let j = loop {
        let st = status(&url);
        let j = st["jobs"][0].clone();
        if j["output_blocked"] == true {
            break j;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "never blocked: {st}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert_eq!(j["state"], "running", "{j}");
    assert_eq!(j["units_done"], j["units_total"], "{j}");
    let e = j["output_error"].as_str().unwrap();
    assert!(e.contains("No space left on device"), "{e}");
    std::fs::remove_file(&filler).unwrap();
    finish(job, Duration::from_secs(60));
    assert!(
        same_file(&reference, &out),
        "the frame differs from `render`"
    );
    assert!(log_of(dir.path()).contains("the output was blocked for"));
    drop(workers);
}

fn fs2_free(p: &Path) -> u64 {
    let c = std::ffi::CString::new(p.as_os_str().as_encoded_bytes()).unwrap();
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: statvfs writes the struct it is given.
    assert_eq!(unsafe { libc::statvfs(c.as_ptr(), &mut s) }, 0);
    s.f_bavail as u64 * s.f_frsize as u64
}

/// The descriptors a process has open.
fn fds(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

/// CPU seconds a process has used.
fn cpu_seconds(pid: u32) -> f64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let f: Vec<&str> = s.rsplit_once(')').unwrap().1.split_whitespace().collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// Case 3: under a descriptor limit of 256, 1,000 connections that send nothing do not
/// take the coordinator's descriptors (the cap comes from the limit), `status` answers
/// throughout, accepting does not spin, and a job still finishes.
#[test]
fn a_connection_flood_under_a_low_descriptor_limit_leaves_room_for_work() {
    let dir = tempfile::tempdir().unwrap();
    let addr_file = dir.path().join("coordinator.addr");
    let mut cmd = Command::new(bin());
    cmd.args(["coordinator", "--listen", "127.0.0.1:0", "--log", "warn"])
        .arg("--address-file")
        .arg(&addr_file)
        .arg("--output-dir")
        .arg(dir.path().join("frames"))
        .stdin(Stdio::null());
    limit_descriptors(&mut cmd, 256);
    let coord = Proc(cmd.spawn().unwrap());
    let pid = coord.0.id();
    let url = format!("http://{}", crate::util::wait_file(&addr_file));
    let addr = url.trim_start_matches("http://").to_string();
    let mut flood = Vec::new();
    for _ in 0..1000 {
        if let Ok(s) = std::net::TcpStream::connect(&addr) {
            flood.push(s);
        }
    }
    let cpu0 = cpu_seconds(pid);
    std::thread::sleep(Duration::from_secs(2));
    let spun = cpu_seconds(pid) - cpu0;
    let open = fds(pid);
    let st = status_within(&url);
    assert!(st["build"].is_string());
    let out = dir.path().join("frame.exr");
    let size = ["--width", "64", "--height", "48", "--spp", "4"];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let w = honest_workers(&url, 1);
    finish(
        crate::farm::submit(dir.path(), &url, &spheres(), &out, &size),
        Duration::from_secs(120),
    );
    assert!(same_file(&reference, &out));
    eprintln!(
        "{} connections opened, the coordinator holds {open} descriptors, {spun:.2} CPU s in 2 s",
        flood.len()
    );
    assert!(open < 256, "{open} descriptors open");
    assert!(spun < 0.5, "accepting spun: {spun:.2} CPU seconds in 2 s");
    drop((flood, w, coord));
}

/// Case 3, the accept loop: a cap set above the descriptor limit makes accepting fail
/// (out of descriptors); the coordinator backs off instead of spinning, and answers again
/// once the silent connections are closed at the end of their greeting time.
#[test]
fn accepting_out_of_descriptors_backs_off_instead_of_spinning() {
    let dir = tempfile::tempdir().unwrap();
    let addr_file = dir.path().join("coordinator.addr");
    let mut cmd = Command::new(bin());
    cmd.args(["coordinator", "--listen", "127.0.0.1:0", "--log", "warn"])
        .args(["--max-connections", "1000"])
        .arg("--address-file")
        .arg(&addr_file)
        .arg("--output-dir")
        .arg(dir.path().join("frames"))
        .stdin(Stdio::null())
        .stderr(Stdio::null());
    limit_descriptors(&mut cmd, 128);
    let coord = Proc(cmd.spawn().unwrap());
    let pid = coord.0.id();
    let url = format!("http://{}", crate::util::wait_file(&addr_file));
    let addr = url.trim_start_matches("http://").to_string();
    let flood: Vec<_> = (0..600)
        .filter_map(|_| std::net::TcpStream::connect(&addr).ok())
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    let cpu0 = cpu_seconds(pid);
    std::thread::sleep(Duration::from_secs(2));
    let spun = cpu_seconds(pid) - cpu0;
    assert!(spun < 0.5, "accepting spun: {spun:.2} CPU seconds in 2 s");
    drop(flood);
    assert!(status_within(&url)["build"].is_string());
    drop(coord);
}

/// Sets the child's descriptor limit (soft and hard) before it runs.
fn limit_descriptors(cmd: &mut Command, n: u64) {
    use std::os::unix::process::CommandExt;
    // SAFETY: setrlimit only, between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            let r = libc::rlimit {
                rlim_cur: n,
                rlim_max: n,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &r) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

/// Case 5: a worker name with quotes, braces and backslashes is data in /metrics (a real
/// OpenMetrics parser reads the page, the name comes back exact, nothing is forged), and
/// one with a newline is refused at Register.
#[test]
fn hostile_worker_names_are_data_in_metrics_and_refused_with_control_characters() {
    let Some(python) = ci_python() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let maddr = dir.path().join("metrics.addr");
    let (_c, url) = logged_coordinator(
        dir.path(),
        "127.0.0.1:0",
        &[
            "--metrics-listen",
            "127.0.0.1:0",
            "--metrics-address-file",
            maddr.to_str().unwrap(),
        ],
    );
    let name = r#"evil"} 1 rackfocus_workers{x="y\"#;
    let _w = Proc(
        Command::new(bin())
            .args([
                "worker",
                "--coordinator",
                &url,
                "--threads",
                "1",
                "--log",
                "warn",
            ])
            .args(["--name", name])
            .stdin(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let maddr = crate::util::wait_file(&maddr);
    let t0 = Instant::now();
    let page = loop {
        let (code, page) = crate::ops::http_get(&maddr, "/metrics", None);
        assert_eq!(code, 200);
        if page.contains("session_units_in_flight") && page.contains("evil") {
            break page;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no worker series:\n{page}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let script = r#"
import sys
from prometheus_client.openmetrics.parser import text_string_to_metric_families
names = set()
for fam in text_string_to_metric_families(sys.stdin.read()):
    for s in fam.samples:
        if "worker" in s.labels:
            names.add(s.labels["worker"])
print("\n".join(sorted(names)))
"#;
    let mut p = Command::new(python)
        .args(["-c", script])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    p.stdin.take().unwrap().write_all(page.as_bytes()).unwrap();
    let o = p.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "the parser refused the page: {}\n{page}",
        stderr(&o)
    );
    assert_eq!(
        stdout(&o).trim(),
        name,
        "the worker label parses back as the name"
    );
    // A newline in a name is refused, with the reason.
    let o = run(
        &[
            "worker",
            "--coordinator",
            &url,
            "--threads",
            "1",
            "--name",
            "two\nlines",
        ],
        dir.path(),
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("control character"), "{}", stderr(&o));
}

/// The Python of .ci/run's venv, with prometheus_client, or `None` with a reason.
fn ci_python() -> Option<PathBuf> {
    let p = crate::util::repo().join("target/ci-tools/bin/python3");
    let ok = p.is_file()
        && Command::new(&p)
            .args(["-c", "import prometheus_client"])
            .output()
            .is_ok_and(|o| o.status.success());
    if !ok {
        skip("prometheus_client (Python) is not installed: .ci/run installs it in target/ci-tools");
        return None;
    }
    Some(p)
}

/// Case 7: a missing or empty state database next to job folders is refused (exit 2,
/// nothing touched) unless `--fresh-state` says to start anew.
#[test]
fn a_lost_state_database_next_to_job_folders_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    let job = frames.join("job-7");
    std::fs::create_dir_all(&job).unwrap();
    std::fs::write(job.join("frame_0001.exr"), b"a finished frame").unwrap();
    // A coordinator that starts anyway is stopped after 10 s and fails the test.
    let start = |extra: &[&str]| {
        let mut args = vec!["coordinator", "--listen", "127.0.0.1:0", "--output-dir"];
        args.push(frames.to_str().unwrap());
        args.extend_from_slice(extra);
        let mut child = Command::new(bin())
            .args(&args)
            .stdin(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        if crate::farm::wait_exit(&mut child, Duration::from_secs(10)).is_none() {
            let _ = child.kill();
        }
        child.wait_with_output().unwrap()
    };
    let o = start(&[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("is missing") && stderr(&o).contains("--fresh-state"),
        "{}",
        stderr(&o)
    );
    assert!(
        !frames.join(".rackfocus-state").exists(),
        "nothing is created"
    );
    let state = frames.join(".rackfocus-state");
    std::fs::create_dir_all(&state).unwrap();
    std::fs::write(state.join("state.sqlite3"), b"").unwrap();
    let o = start(&[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("empty (0 bytes)"), "{}", stderr(&o));
    assert_eq!(
        std::fs::metadata(state.join("state.sqlite3"))
            .unwrap()
            .len(),
        0
    );
    assert_eq!(
        std::fs::read(job.join("frame_0001.exr")).unwrap(),
        b"a finished frame"
    );
    // Asked for: a new state, ids above job-7.
    let addr = dir.path().join("addr");
    let p = Proc(
        Command::new(bin())
            .args(["coordinator", "--listen", "127.0.0.1:0", "--fresh-state"])
            .arg("--output-dir")
            .arg(&frames)
            .arg("--address-file")
            .arg(&addr)
            .stdin(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let url = format!("http://{}", crate::util::wait_file(&addr));
    assert!(status(&url)["build"].is_string());
    drop(p);
}

/// Case 7: a token file others can read is warned of (and still used); one only its owner
/// reads is not.
#[test]
fn a_token_file_others_can_read_is_warned_of() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("client.token");
    std::fs::write(&f, "client-token-0123456789abcdef0123456789abcdef\n").unwrap();
    let status_with = |f: &Path| {
        Command::new(bin())
            .args([
                "status",
                "--coordinator",
                "http://127.0.0.1:9",
                "--connect-timeout",
                "0",
            ])
            .arg("--token-file")
            .arg(f)
            .output()
            .unwrap()
    };
    std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o644)).unwrap();
    let o = status_with(&f);
    let warned = stderr(&o);
    assert!(
        warned.contains("is readable by others (mode 0644)"),
        "{warned}"
    );
    assert!(warned.contains("chmod 600"), "{warned}");
    assert_eq!(warned.matches("readable by").count(), 1, "{warned}");
    std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o600)).unwrap();
    let o = status_with(&f);
    assert!(!stderr(&o).contains("readable by"), "{}", stderr(&o));
}

/// Case 7: errors about the state folder say their message once (not "X: X").
#[test]
fn a_state_folder_in_use_is_named_once() {
    let dir = tempfile::tempdir().unwrap();
    let (_a, _url) = crate::farm::coordinator(dir.path(), &[]);
    let o = Command::new(bin())
        .args(["coordinator", "--listen", "127.0.0.1:0", "--output-dir"])
        .arg(dir.path().join("frames"))
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert_eq!(e.matches("in use by another coordinator").count(), 1, "{e}");
}
