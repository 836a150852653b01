//! Real network faults: the coordinator and each worker run in a network namespace of their
//! own (veth pairs to the root namespace, as separate hosts would be). This kernel has no
//! `netem` qdisc, so delay, jitter and loss come from a small userspace relay in the root
//! namespace that every worker's connection goes through: each chunk of bytes is held for
//! 20 ms +- 10 ms, and one chunk in a hundred for 200 ms more (what a lost segment costs
//! TCP: a retransmission). Then one worker's link is cut (`ip link set down`) for longer
//! than the lease timeout and restored. The frame must be bit-identical to `render`, no
//! unit may be lost, and the worker must rejoin.
//!
//! Needs root and iproute2; prints why it skips otherwise (CI runs it as root).

use crate::farm::*;
use crate::util::{bin, skip};
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Namespaces made for the test; deleting one deletes its end of the veth pair.
struct Hosts(Vec<String>);

impl Drop for Hosts {
    fn drop(&mut self) {
        for ns in &self.0 {
            ip(&["netns", "del", ns]);
        }
    }
}

/// A namespace `ns` joined to the root namespace by a veth pair: `host` on its side,
/// `gateway` (the root's side) on the other.
fn add_host(hosts: &mut Hosts, ns: &str, gateway: &str, host: &str) -> bool {
    let (outer, inner) = (format!("{ns}o"), format!("{ns}i"));
    if !ip(&["netns", "add", ns]) {
        return false;
    }
    hosts.0.push(ns.to_string());
    let x = |args: &[&str]| {
        let mut v = vec!["netns", "exec", ns, "ip"];
        v.extend_from_slice(args);
        ip(&v)
    };
    ip(&[
        "link", "add", &outer, "type", "veth", "peer", "name", &inner,
    ]) && ip(&["link", "set", &inner, "netns", ns])
        && ip(&["addr", "add", &format!("{gateway}/24"), "dev", &outer])
        && ip(&["link", "set", &outer, "up"])
        && x(&["addr", "add", &format!("{host}/24"), "dev", &inner])
        && x(&["link", "set", &inner, "up"])
        && x(&["link", "set", "lo", "up"])
}

/// A tiny xorshift for the relay's jitter (its seed is printed).
struct Jitter(u64);

impl Jitter {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    /// How long to hold a chunk.
    fn hold(&mut self) -> Duration {
        let r = self.next();
        let mut ms = 10 + r % 21;
        if (r >> 32).is_multiple_of(100) {
            ms += 200;
        }
        Duration::from_millis(ms)
    }
}

/// Copies `from` to `to`, holding each chunk for the jitter's time, in order.
fn pump(mut from: TcpStream, mut to: TcpStream, seed: u64, stop: Arc<AtomicBool>) {
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    let writer = std::thread::spawn(move || {
        for (at, bytes) in rx {
            let now = Instant::now();
            if at > now {
                std::thread::sleep(at - now);
            }
            if to.write_all(&bytes).is_err() {
                break;
            }
        }
        let _ = to.shutdown(std::net::Shutdown::Write);
    });
    let mut jitter = Jitter(seed | 1);
    let mut last = Instant::now();
    let mut buf = vec![0u8; 64 << 10];
    while !stop.load(Ordering::Relaxed) {
        match from.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => {
                // Never before the previous chunk: a stream stays in order.
                last = last.max(Instant::now() + jitter.hold());
                if tx.send((last, buf[..n].to_vec())).is_err() {
                    break;
                }
            }
        }
    }
    drop(tx);
    let _ = writer.join();
}

/// Relays every connection to `listen` on to `target`, both ways, with delay and loss.
fn relay(listen: &str, target: String, seed: u64, stop: Arc<AtomicBool>) -> std::io::Result<()> {
    let l = TcpListener::bind(listen)?;
    std::thread::spawn(move || {
        for (i, c) in l.incoming().enumerate() {
            let Ok(client) = c else { continue };
            let Ok(server) = TcpStream::connect(&target) else {
                continue;
            };
            let _ = (client.set_nodelay(true), server.set_nodelay(true));
            let pair = (client.try_clone(), server.try_clone());
            let (Ok(c2), Ok(s2)) = pair else { continue };
            let s = seed.wrapping_add(i as u64 * 7919);
            let (st1, st2) = (stop.clone(), stop.clone());
            std::thread::spawn(move || pump(client, server, s, st1));
            std::thread::spawn(move || pump(s2, c2, s ^ 0x9e37, st2));
        }
    });
    Ok(())
}

fn in_ns(ns: &str, args: &[&str]) -> Command {
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns]).arg(bin()).args(args);
    c
}

#[test]
fn a_worker_cut_off_past_its_lease_rejoins_and_the_frame_is_exact() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return skip("network namespaces need root (CI runs as root)");
    }
    let tag = format!("rf{}", std::process::id() % 100_000);
    let net = 200 + std::process::id() % 50;
    let addr = |host: u32, side: u32| format!("10.{net}.{host}.{side}");
    let mut hosts = Hosts(Vec::new());
    let names = [format!("{tag}c"), format!("{tag}a"), format!("{tag}b")];
    for (i, ns) in names.iter().enumerate() {
        let h = i as u32 + 1;
        if !add_host(&mut hosts, ns, &addr(h, 1), &addr(h, 2)) {
            return skip(
                "`ip netns add` or veth set-up failed (iproute2 missing or no CAP_NET_ADMIN)",
            );
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let size = ["--width", "320", "--height", "180", "--spp", "256"];
    let reference = render_reference(dir.path(), &spheres(), &size);

    let coord_addr = format!("{}:7878", addr(1, 2));
    let url = format!("http://{coord_addr}");
    let out = dir.path().join("frames");
    let _coord = Proc(
        in_ns(
            &names[0],
            // The test's own namespaces: no one else can reach this address.
            &[
                "coordinator",
                "--listen",
                &coord_addr,
                "--log",
                "warn",
                "--insecure",
            ],
        )
        .args(["--lease-timeout", "1", "--heartbeat-interval", "0.2"])
        .arg("--output-dir")
        .arg(&out)
        .stdin(Stdio::null())
        .spawn()
        .unwrap(),
    );
    let t0 = Instant::now();
    while TcpStream::connect(&coord_addr).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the coordinator starts"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let seed = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    eprintln!("relay jitter seed {seed}");
    let mut workers = Vec::new();
    for (i, name) in [(2u32, "net-a"), (3, "net-b")] {
        let gateway = format!("{}:7879", addr(i, 1));
        relay(&gateway, coord_addr.clone(), seed + i as u64, stop.clone()).unwrap();
        let ns = &names[i as usize - 1];
        let w = in_ns(
            ns,
            &["worker", "--coordinator", &format!("http://{gateway}")],
        )
        .args(["--threads", "1", "--name", name, "--log", "warn"])
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
        workers.push(Proc(w));
    }
    let exr = dir.path().join("netfault.exr");
    let mut args = vec!["--samples-per-unit", "16"];
    args.extend_from_slice(&size);
    let job = submit(dir.path(), &url, &spheres(), &exr, &args);

    // Cut worker a's link once the job is under way, for three lease timeouts.
    let t0 = Instant::now();
    loop {
        let st = status(&url);
        let done = st["jobs"][0]["units_done"].as_u64().unwrap_or(0);
        if done >= 60 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(100));
    }
    let link = format!("{}i", names[1]);
    assert!(ip(&[
        "netns", "exec", &names[1], "ip", "link", "set", &link, "down"
    ]));
    std::thread::sleep(Duration::from_secs(3));
    let cut = status(&url);
    assert!(ip(&[
        "netns", "exec", &names[1], "ip", "link", "set", &link, "up"
    ]));
    let during = cut["jobs"][0]["units_done"].as_u64().unwrap();
    eprintln!(
        "after 3 s cut off: {} leases expired, {during} units merged",
        cut["leases_expired"]
    );
    assert!(
        cut["leases_expired"].as_u64().unwrap() >= 1,
        "a's leases lapsed"
    );

    // It rejoins: a live session named net-a that traces again.
    let t0 = Instant::now();
    let rejoined = loop {
        let st = status(&url);
        let a = st["workers"]
            .as_array()
            .unwrap()
            .iter()
            .find(|w| w["name"] == "net-a")
            .cloned();
        if let Some(a) = a.filter(|a| a["units_in_flight"].as_u64().unwrap_or(0) > 0) {
            break a;
        }
        if st["jobs"][0]["state"] == "done" {
            break serde_json::Value::Null;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "worker a rejoins");
        std::thread::sleep(Duration::from_millis(100));
    };
    let err = finish(job, Duration::from_secs(300));
    assert!(
        same_file(&reference, &exr),
        "the frame differs from `render` after the cut: {err}"
    );
    let st = status(&url);
    assert_eq!(st["determinism_violations"], 0);
    assert_eq!(st["jobs"][0]["units_done"], st["jobs"][0]["units_total"]);
    assert!(
        !rejoined.is_null(),
        "the job ended before worker a came back: make it longer"
    );
    stop.store(true, Ordering::Relaxed);
    drop(workers);
}
