//! Helpers for the tests that run a farm as real processes: a coordinator, workers and
//! submits on loopback ports, signals, and the reference render they must match.

use crate::util::{bin, repo, run, stderr};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub fn spheres() -> String {
    repo()
        .join("scenes/spheres-dof.toml")
        .to_string_lossy()
        .into()
}

pub fn render_reference(dir: &Path, scene: &str, size: &[&str]) -> Vec<u8> {
    let out = dir.join("reference.exr");
    let mut args = vec!["render", scene, "--threads", "2", "-o"];
    let o = out.to_string_lossy().to_string();
    args.push(&o);
    args.extend_from_slice(size);
    let r = run(&args, dir);
    assert!(r.status.success(), "{}", stderr(&r));
    std::fs::read(out).unwrap()
}

pub fn same_file(a: &[u8], b: &Path) -> bool {
    std::fs::read(b).map(|x| x == a).unwrap_or(false)
}

/// A process that is killed when the test ends, however it ends.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn signal(c: &Child, sig: libc::c_int) {
    // SAFETY: sends a signal to our own child process.
    unsafe {
        libc::kill(c.id() as libc::pid_t, sig);
    }
}

pub fn wait_exit(c: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let t = Instant::now();
    while t.elapsed() < limit {
        if let Ok(Some(s)) = c.try_wait() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// Starts `rackfocus coordinator` on a free port; returns it and its URL.
pub fn coordinator(dir: &Path, extra: &[&str]) -> (Proc, String) {
    coordinator_on(dir, "127.0.0.1:0", extra)
}

/// Starts `rackfocus coordinator` listening on `listen` (a restart reuses the address).
pub fn coordinator_on(dir: &Path, listen: &str, extra: &[&str]) -> (Proc, String) {
    let addr_file = dir.join("coordinator.addr");
    let _ = std::fs::remove_file(&addr_file);
    let child = Command::new(bin())
        .args(["coordinator", "--listen", listen, "--log", "warn"])
        .arg("--address-file")
        .arg(&addr_file)
        .arg("--output-dir")
        .arg(dir.join("frames"))
        .args(extra)
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    let p = Proc(child);
    let t = Instant::now();
    loop {
        if let Ok(a) = std::fs::read_to_string(&addr_file) {
            return (p, format!("http://{}", a.trim()));
        }
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "coordinator did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn worker(url: &str, threads: u32, json: bool) -> Proc {
    let mut c = Command::new(bin());
    c.args(["worker", "--coordinator", url, "--log", "warn"])
        .args(["--threads", &threads.to_string()])
        .stdin(Stdio::null());
    if json {
        c.arg("--json").stdout(Stdio::piped());
    }
    Proc(c.spawn().unwrap())
}

pub fn submit(dir: &Path, url: &str, scene: &str, out: &Path, extra: &[&str]) -> Proc {
    Proc(
        Command::new(bin())
            .current_dir(dir)
            .args(["submit", scene, "--coordinator", url, "-o"])
            .arg(out)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    )
}

pub fn finish(mut p: Proc, limit: Duration) -> String {
    let s = wait_exit(&mut p.0, limit).expect("the process finishes in time");
    let mut err = String::new();
    if let Some(mut e) = p.0.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    assert!(s.success(), "exit {s}: {err}");
    err
}

pub fn status(url: &str) -> serde_json::Value {
    let o = run(&["status", "--coordinator", url, "--json"], Path::new("."));
    assert!(o.status.success(), "{}", stderr(&o));
    crate::util::json(&o)
}

/// A small xorshift generator: the moments of the faults vary from run to run (the seed is
/// printed so a failure can be replayed by hand).
pub struct Rng(u64);

impl Rng {
    pub fn from_time() -> Rng {
        let seed = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64
            | 1;
        eprintln!("fault schedule seed {seed}");
        Rng(seed)
    }
    pub fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0 % n
    }
}
