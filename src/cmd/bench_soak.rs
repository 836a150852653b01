//! `rackfocus bench soak`: a farm left running as a night would, with its edges hit on
//! purpose, as real processes: a coordinator killed with SIGKILL every one to three
//! minutes and restarted on the same address, two honest workers, a worker that lies on
//! every third unit after its first few (in this process, registering again after each
//! restart), one episode of a full output disk (a tmpfs, when run as root), floods of
//! silent and idle connections, a flood of registrations, and jobs submitted throughout.
//! Every finished frame is compared with `render`'s, and the coordinator's memory and
//! descriptors are read every few seconds. The report (Markdown) says what happened and
//! what was measured; a frame that differs makes the command fail.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct SoakArgs {
    /// Minutes of faults (then the last jobs are let finish).
    #[arg(long, default_value_t = 30.0)]
    minutes: f64,
    /// Jobs submitted, evenly over the first 70% of the time.
    #[arg(long, default_value_t = 20)]
    jobs: usize,
    /// Distinct images among them (scene seeds), each rendered once as the reference.
    #[arg(long, default_value_t = 4)]
    images: u32,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 360)]
    height: u32,
    #[arg(long, default_value_t = 512)]
    spp: u32,
    /// Seed of the fault schedule (default: from the clock; the report names it).
    #[arg(long)]
    seed: Option<u64>,
    /// The coordinator's --verify-fraction. Below 1 a lie on a unit that is not traced
    /// again is merged by design, and once a kill has ended the liar's session it can no
    /// longer be taken out: bit-identical frames beside a liar are a promise at 1 only.
    #[arg(long, default_value_t = 1.0)]
    verify_fraction: f64,
    /// Markdown report.
    #[arg(short, long, default_value = "soak.md")]
    output: PathBuf,
}

/// The xorshift schedule of faults.
struct Rng(u64);

impl Rng {
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0 % n.max(1)
    }
}

/// A child process, killed when dropped.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// One coordinator run's readings: its peak resident memory and descriptors.
#[derive(Clone, Copy, Default)]
struct RunReading {
    seconds: f64,
    peak_rss_mib: f64,
    peak_fds: usize,
    samples: usize,
}

/// The farm under test and what happened to it.
struct Soak {
    dir: PathBuf,
    out: PathBuf,
    listen: String,
    verify_fraction: String,
    coordinator: Option<Proc>,
    run_start: Instant,
    runs: Vec<RunReading>,
    kills: usize,
    notes: Vec<String>,
    exe: PathBuf,
}

fn rss_mib(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb: f64 = s
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

fn fds(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

impl Soak {
    fn url(&self) -> String {
        format!("http://{}", self.listen)
    }

    /// Starts the coordinator (on the address of the last one, after the first).
    fn start(&mut self) -> Result<()> {
        let addr_file = self.dir.join("coordinator.addr");
        let _ = std::fs::remove_file(&addr_file);
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join("coordinator.log"))?;
        let child = Command::new(&self.exe)
            .args(["coordinator", "--listen", &self.listen, "--log", "info"])
            .args(["--checkpoint-interval", "2"])
            .args(["--verify-fraction", &self.verify_fraction])
            .arg("--address-file")
            .arg(&addr_file)
            .arg("--output-dir")
            .arg(&self.out)
            .arg("--state-dir")
            .arg(self.dir.join("state"))
            .stdin(Stdio::null())
            .stderr(log)
            .spawn()
            .context("starting the coordinator")?;
        self.coordinator = Some(Proc(child));
        let t0 = Instant::now();
        loop {
            if let Ok(a) = std::fs::read_to_string(&addr_file) {
                self.listen = a.trim().to_string();
                break;
            }
            if t0.elapsed() > Duration::from_secs(30) {
                bail!(
                    "the coordinator did not start: see {}/coordinator.log",
                    self.dir.display()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.run_start = Instant::now();
        self.runs.push(RunReading::default());
        Ok(())
    }

    /// kill -9, then a restart with the same flags.
    fn kill_and_restart(&mut self) -> Result<()> {
        if let Some(mut p) = self.coordinator.take() {
            let _ = p.0.kill();
            let _ = p.0.wait();
        }
        self.kills += 1;
        self.close_run();
        self.start()
    }

    fn close_run(&mut self) {
        if let Some(r) = self.runs.last_mut() {
            r.seconds = self.run_start.elapsed().as_secs_f64();
        }
    }

    /// Reads the running coordinator's memory and descriptors into its run's peaks.
    fn sample(&mut self) {
        let Some(pid) = self.coordinator.as_ref().map(|p| p.0.id()) else {
            return;
        };
        let (rss, n) = (rss_mib(pid).unwrap_or(0.0), fds(pid));
        if let Some(r) = self.runs.last_mut() {
            r.peak_rss_mib = r.peak_rss_mib.max(rss);
            r.peak_fds = r.peak_fds.max(n);
            r.samples += 1;
        }
    }

    /// Seconds a `status` call takes to answer.
    fn status_seconds(&self) -> f64 {
        let t0 = Instant::now();
        let ok = Command::new(&self.exe)
            .args(["status", "--coordinator", &self.url(), "--json"])
            .args(["--connect-timeout", "30"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if ok {
            t0.elapsed().as_secs_f64()
        } else {
            f64::INFINITY
        }
    }
}

fn spawn_worker(exe: &Path, dir: &Path, url: &str, name: &str) -> Result<Proc> {
    let log = std::fs::File::create(dir.join(format!("{name}.log")))?;
    Ok(Proc(
        Command::new(exe)
            .args(["worker", "--coordinator", url, "--threads", "1"])
            .args(["--log", "warn", "--name", name])
            .stderr(log)
            .stdin(Stdio::null())
            .spawn()
            .context("starting a worker")?,
    ))
}

/// A submit of job `i` (image `i % images`), writing `out/job-i.exr` once it is done.
fn spawn_submit(
    a: &SoakArgs,
    exe: &Path,
    url: &str,
    scene: &str,
    out: &Path,
    i: usize,
) -> Result<Proc> {
    let seed = (i as u32 % a.images + 1).to_string();
    let log = std::fs::File::create(out.with_extension("log"))?;
    Ok(Proc(
        Command::new(exe)
            .args(["submit", scene, "--coordinator", url, "-o"])
            .arg(out)
            .args([
                "--width",
                &a.width.to_string(),
                "--height",
                &a.height.to_string(),
            ])
            .args(["--spp", &a.spp.to_string(), "--seed", &seed])
            .args([
                "--tile",
                "32",
                "--samples-per-unit",
                "64",
                "--connect-timeout",
                "900",
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .context("starting a submit")?,
    ))
}

/// A worker that traces its first units of each session for real, then zeroes the sums
/// of every third one (keeping the sample counts). It registers again when its session
/// ends or gives it nothing for 10 s (as after a quarantine), until `stop`.
async fn liar(url: String, scene: PathBuf, stop: std::sync::Arc<std::sync::atomic::AtomicBool>) {
    use rackfocus_proto::v1::{self, render_farm_client::RenderFarmClient};
    use std::sync::atomic::Ordering;
    let mut scenes = std::collections::HashMap::new();
    while !stop.load(Ordering::Relaxed) {
        tokio::time::sleep(Duration::from_millis(500)).await;
        let Ok(mut c) = RenderFarmClient::connect(url.clone()).await else {
            continue;
        };
        let req = v1::RegisterRequest {
            name: "liar".into(),
            threads: 1,
            protocol_version: rackfocus_proto::PROTOCOL_VERSION,
            build_id: rackfocus_core::build_id().into(),
            capacity: 2,
        };
        let Ok(reg) = c.register(req).await.map(|r| r.into_inner()) else {
            continue;
        };
        let token = reg.session_token.clone();
        let work = v1::WorkRequest {
            worker_id: reg.worker_id,
            session_token: token.clone(),
        };
        let Ok(mut units) = c.work(work).await.map(|r| r.into_inner()) else {
            continue;
        };
        let mut sent = 0u64;
        while let Ok(Ok(Some(u))) =
            tokio::time::timeout(Duration::from_secs(10), units.message()).await
        {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            let ov = u
                .overrides
                .as_ref()
                .map(rackfocus_bundle::overrides_from_wire)
                .unwrap_or_default();
            let key = (ov.width, ov.height, ov.spp, ov.seed);
            if let std::collections::hash_map::Entry::Vacant(e) = scenes.entry(key) {
                match rackfocus_scene::load_scene(&scene, &ov) {
                    Ok(s) => {
                        e.insert(s);
                    }
                    Err(_) => break,
                }
            }
            let t = u.tile.unwrap_or_default();
            let r = rackfocus_core::Region {
                x0: t.x0,
                y0: t.y0,
                width: t.width,
                height: t.height,
                s0: u.s0,
                s1: u.s1,
            };
            let (mut film, _) =
                rackfocus_core::render::render_region(&scenes[&key], u.frame, &r, None);
            if sent >= 4 && sent.is_multiple_of(3) {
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
            let beat = v1::HeartbeatRequest {
                worker_id: reg.worker_id,
                stats: None,
                session_token: token.clone(),
            };
            let _ = c.heartbeat(beat).await;
        }
    }
}

/// Opens `silent` connections that send nothing and `idle` ones that send the HTTP/2
/// preface and then nothing, holds them for `hold`; returns how many were opened.
async fn connection_flood(addr: String, silent: usize, idle: usize, hold: Duration) -> usize {
    use tokio::io::AsyncWriteExt;
    let mut held = Vec::new();
    for i in 0..silent + idle {
        let Ok(mut s) = tokio::net::TcpStream::connect(&addr).await else {
            continue;
        };
        if i >= silent {
            let _ = s
                .write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\0\0\0\x04\0\0\0\0\0")
                .await;
        }
        held.push(s);
    }
    let n = held.len();
    tokio::time::sleep(hold).await;
    n
}

/// Registers `n` sessions that never open a work stream; returns (accepted, refused).
async fn registration_flood(url: String, n: usize) -> (usize, usize) {
    use rackfocus_proto::v1::{self, render_farm_client::RenderFarmClient};
    let Ok(mut c) = RenderFarmClient::connect(url).await else {
        return (0, n);
    };
    let (mut ok, mut refused) = (0, 0);
    for i in 0..n {
        let req = v1::RegisterRequest {
            name: format!("flood-{i}"),
            threads: 1,
            protocol_version: rackfocus_proto::PROTOCOL_VERSION,
            build_id: rackfocus_core::build_id().into(),
            capacity: 1,
        };
        match c.register(req).await {
            Ok(_) => ok += 1,
            Err(_) => refused += 1,
        }
    }
    (ok, refused)
}

/// A tmpfs over `dir` while the soak runs (root only).
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Option<Tmpfs> {
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

fn free_bytes(p: &Path) -> u64 {
    let Ok(c) = std::ffi::CString::new(p.as_os_str().as_encoded_bytes()) else {
        return 0;
    };
    // SAFETY: statvfs writes the struct it is given.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
        return 0;
    }
    s.f_bavail as u64 * s.f_frsize as u64
}

/// When each fault happens, in seconds from the start.
struct Schedule {
    total: f64,
    jobs: Vec<f64>,
    floods: [f64; 2],
    registrations: f64,
    full_disk: f64,
    /// How long a flood holds its connections, and the disk stays full.
    hold: f64,
}

impl Schedule {
    fn new(a: &SoakArgs) -> Schedule {
        let total = a.minutes * 60.0;
        Schedule {
            total,
            jobs: (0..a.jobs)
                .map(|i| i as f64 * 0.7 * total / a.jobs.max(1) as f64)
                .collect(),
            floods: [0.2 * total, 0.75 * total],
            registrations: 0.5 * total,
            full_disk: 0.4 * total,
            hold: (total / 30.0).clamp(5.0, 60.0),
        }
    }
    /// Seconds to the next kill: one to three minutes, shorter for a short soak.
    fn next_kill(&self, rng: &mut Rng) -> f64 {
        let lo = (self.total / 30.0).min(60.0);
        lo + rng.below((2.0 * lo) as u64 + 1) as f64
    }
}

/// What the faults did, for the report.
#[derive(Default)]
struct Observed {
    status_in_floods: Vec<f64>,
    flood_opened: Vec<usize>,
    registrations: (usize, usize, f64),
    full_disk_seconds: f64,
    full_disk: bool,
    /// Jobs whose submit had ended when the faults did, and the seconds the rest took.
    finished_in_faults: usize,
    finish_seconds: f64,
}

pub fn run(a: SoakArgs) -> Result<()> {
    if a.jobs == 0 || a.images == 0 || a.minutes.is_nan() || a.minutes <= 0.0 {
        bail!("--jobs, --images and --minutes must be positive");
    }
    let exe = std::env::current_exe()?;
    let scene = std::fs::canonicalize("scenes/spheres-dof.toml")
        .context("scenes/spheres-dof.toml: run from the repository")?;
    let scene_s = scene.to_string_lossy().to_string();
    let dir = std::env::temp_dir().join(format!("rackfocus-soak-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("out"))?;
    std::fs::create_dir_all(dir.join("frames"))?;
    let seed = a.seed.unwrap_or_else(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(1, |d| d.as_nanos() as u64)
            | 1
    });
    eprintln!(
        "soak in {} (fault seed {seed}); rendering the references",
        dir.display()
    );
    let references = render_references(&a, &exe, &scene_s, &dir)?;
    let tmpfs = Tmpfs::mount(&dir.join("out"), "1g");
    let mut soak = Soak {
        out: dir.join("out"),
        dir: dir.clone(),
        listen: "127.0.0.1:0".into(),
        verify_fraction: a.verify_fraction.to_string(),
        coordinator: None,
        run_start: Instant::now(),
        runs: Vec::new(),
        kills: 0,
        notes: Vec::new(),
        exe: exe.clone(),
    };
    soak.start()?;
    let url = soak.url();
    let workers = [
        spawn_worker(&exe, &dir, &url, "honest-0")?,
        spawn_worker(&exe, &dir, &url, "honest-1")?,
    ];
    let rt = tokio::runtime::Runtime::new()?;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let liar_task = rt.spawn(liar(url.clone(), scene.clone(), stop.clone()));
    let sched = Schedule::new(&a);
    let mut obs = Observed {
        full_disk: tmpfs.is_some(),
        ..Default::default()
    };
    let mut submits = drive(&a, &mut soak, &sched, &rt, &scene_s, seed, &mut obs)?;
    eprintln!(
        "faults over after {:.0} s; letting the last jobs finish",
        sched.total
    );
    // The liar is a fault too: it stops with the others, and the jobs it held back finish.
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = rt.block_on(async { tokio::time::timeout(Duration::from_secs(15), liar_task).await });
    obs.finished_in_faults = submits
        .iter_mut()
        .filter_map(|(p, _)| p.0.try_wait().ok().flatten())
        .count();
    let t_end = Instant::now();
    let results = finish_submits(submits);
    obs.finish_seconds = t_end.elapsed().as_secs_f64();
    soak.close_run();
    drop(workers);
    let exact = exact_frames(&references, &results);
    let report = report(&a, &soak, &obs, seed, exact, &results)?;
    std::fs::write(&a.output, &report).with_context(|| a.output.display().to_string())?;
    print!("{report}");
    drop(soak.coordinator.take());
    drop(tmpfs);
    if exact != a.jobs {
        bail!(
            "{} of {} frames differ from `render` or are missing (kept in {})",
            a.jobs - exact,
            a.jobs,
            dir.display()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn render_references(a: &SoakArgs, exe: &Path, scene: &str, dir: &Path) -> Result<Vec<Vec<u8>>> {
    (0..a.images)
        .map(|k| {
            let out = dir.join(format!("reference-{}.exr", k + 1));
            let o = Command::new(exe)
                .args([
                    "render",
                    scene,
                    "--threads",
                    "2",
                    "--seed",
                    &(k + 1).to_string(),
                ])
                .args([
                    "--width",
                    &a.width.to_string(),
                    "--height",
                    &a.height.to_string(),
                ])
                .args(["--spp", &a.spp.to_string(), "-o"])
                .arg(&out)
                .output()?;
            if !o.status.success() {
                bail!("render: {}", String::from_utf8_lossy(&o.stderr));
            }
            Ok(std::fs::read(&out)?)
        })
        .collect()
}

/// Runs the schedule: submits, kills, floods, the full disk; samples the coordinator.
/// Returns the submits, in job order.
fn drive(
    a: &SoakArgs,
    soak: &mut Soak,
    sched: &Schedule,
    rt: &tokio::runtime::Runtime,
    scene: &str,
    seed: u64,
    obs: &mut Observed,
) -> Result<Vec<(Proc, PathBuf)>> {
    let mut rng = Rng(seed);
    let t0 = Instant::now();
    let mut submits = Vec::new();
    let mut next_kill = sched.next_kill(&mut rng);
    let mut last_submit = -10.0;
    let (mut flooded, mut registered, mut filled) = (0, false, false);
    let mut next_sample = 0.0;
    while t0.elapsed().as_secs_f64() < sched.total {
        let t = t0.elapsed().as_secs_f64();
        if submits.len() < sched.jobs.len() && t >= sched.jobs[submits.len()] {
            let out = soak
                .dir
                .join("frames")
                .join(format!("job-{}.exr", submits.len()));
            let p = spawn_submit(a, &soak.exe, &soak.url(), scene, &out, submits.len())?;
            submits.push((p, out));
            last_submit = t;
        }
        // A kill is not sent while a submit uploads (its Submit call is not retried: a
        // retry could run the job twice).
        if t >= next_kill && t - last_submit > 3.0 {
            soak.kill_and_restart()?;
            next_kill = t + sched.next_kill(&mut rng);
        }
        if flooded < 2 && t >= sched.floods[flooded] {
            let hold = Duration::from_secs_f64(sched.hold);
            let f = rt.spawn(connection_flood(soak.listen.clone(), 2000, 200, hold));
            std::thread::sleep(Duration::from_secs(1));
            obs.status_in_floods.push(soak.status_seconds());
            obs.flood_opened.push(rt.block_on(f).unwrap_or(0));
            flooded += 1;
        }
        if !registered && t >= sched.registrations {
            let t1 = Instant::now();
            let (ok, refused) = rt.block_on(registration_flood(soak.url(), 5000));
            obs.registrations = (ok, refused, t1.elapsed().as_secs_f64());
            registered = true;
        }
        if !filled && obs.full_disk && t >= sched.full_disk {
            obs.full_disk_seconds = fill_disk(soak, sched.hold)?;
            filled = true;
        }
        if t >= next_sample {
            soak.sample();
            next_sample = t + 5.0;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    Ok(submits)
}

/// Fills the output folder for `hold` seconds (sampling as it waits); returns how long.
fn fill_disk(soak: &mut Soak, hold: f64) -> Result<f64> {
    let filler = soak.out.join("filler");
    let free = free_bytes(&soak.out);
    std::fs::write(&filler, vec![0u8; free.saturating_sub(16 << 10) as usize])?;
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < hold {
        soak.sample();
        std::thread::sleep(Duration::from_secs(1));
    }
    std::fs::remove_file(&filler)?;
    soak.notes.push(format!(
        "output full for {:.0} s",
        t0.elapsed().as_secs_f64()
    ));
    Ok(t0.elapsed().as_secs_f64())
}

/// Waits for every submit (15 minutes at most each); the frame file, or why not.
/// Waits for every submit, 15 minutes at most in all.
fn finish_submits(submits: Vec<(Proc, PathBuf)>) -> Vec<Result<PathBuf, String>> {
    let t0 = Instant::now();
    submits
        .into_iter()
        .map(|(mut p, out)| loop {
            match p.0.try_wait() {
                Ok(Some(s)) if s.success() => return Ok(out),
                Ok(Some(s)) => {
                    let e = std::fs::read_to_string(out.with_extension("log")).unwrap_or_default();
                    return Err(format!("submit {s}: {}", e.trim()));
                }
                _ if t0.elapsed() > Duration::from_secs(900) => {
                    return Err("not finished 15 minutes after the faults".into())
                }
                _ => std::thread::sleep(Duration::from_millis(200)),
            }
        })
        .collect()
}

/// The `key=N` numbers of the log's lines that hold `what`, summed, and how many lines.
fn log_lines(dir: &Path, what: &str, key: &str) -> (usize, u64) {
    let log = std::fs::read_to_string(dir.join("coordinator.log")).unwrap_or_default();
    let lines: Vec<&str> = log.lines().filter(|l| l.contains(what)).collect();
    let sum = lines
        .iter()
        .filter_map(|l| {
            l.split(&format!("{key}="))
                .nth(1)?
                .split_whitespace()
                .next()?
                .parse::<u64>()
                .ok()
        })
        .sum();
    (lines.len(), sum)
}

/// How many of the frames are byte for byte the reference of their image.
fn exact_frames(references: &[Vec<u8>], results: &[Result<PathBuf, String>]) -> usize {
    results
        .iter()
        .enumerate()
        .filter(|(i, r)| {
            r.as_ref()
                .ok()
                .and_then(|p| std::fs::read(p).ok())
                .as_deref()
                == Some(&references[*i % references.len()][..])
        })
        .count()
}

fn report(
    a: &SoakArgs,
    soak: &Soak,
    obs: &Observed,
    seed: u64,
    exact: usize,
    results: &[Result<PathBuf, String>],
) -> Result<String> {
    use std::fmt::Write;
    let mut s = String::new();
    let finished = results.iter().filter(|r| r.is_ok()).count();
    let (quarantines, retraced) = log_lines(&soak.dir, "worker quarantined", "units_retraced");
    let (resets, reset_units) =
        log_lines(&soak.dir, "a merged result was outvoted", "units_retraced");
    let (blocked, _) = log_lines(&soak.dir, "the output was blocked for", "");
    let (ckpt_failed, _) = log_lines(&soak.dir, "checkpoint failed", "");
    writeln!(
        s,
        "# Soak: a night of the farm with its edges hit (`rackfocus bench soak`)\n"
    )?;
    writeln!(
        s,
        "Build {}, fault seed {seed}, {:.0} minutes of faults, {} jobs of spheres-dof at \
         {}x{} and {} spp ({} distinct images), two one-thread workers and a liar, \
         `--verify-fraction {}`, on {} cores.\n",
        rackfocus_core::build_id(),
        a.minutes,
        a.jobs,
        a.width,
        a.height,
        a.spp,
        a.images,
        a.verify_fraction,
        std::thread::available_parallelism().map_or(1, |n| n.get())
    )?;
    writeln!(s, "| what | measured |\n|---|---|")?;
    writeln!(s, "| jobs finished | {finished} of {} |", a.jobs)?;
    writeln!(
        s,
        "| of them while the faults ran | {} (the rest in the {:.0} s after the faults and the liar stopped) |",
        obs.finished_in_faults, obs.finish_seconds
    )?;
    writeln!(
        s,
        "| frames bit-identical to `render` | {exact} of {} |",
        a.jobs
    )?;
    writeln!(
        s,
        "| coordinator kills (SIGKILL, restarted on the same address) | {} |",
        soak.kills
    )?;
    writeln!(s, "| liar sessions quarantined (log lines after the commit) | {quarantines}, {retraced} units they answered for checked again |")?;
    writeln!(s, "| frames started again (a merged result outvoted) | {resets}, {reset_units} units traced again |")?;
    let disk = if obs.full_disk {
        format!(
            "{:.0} s full; {blocked} frames written after being blocked",
            obs.full_disk_seconds
        )
    } else {
        "not run (mounting the tmpfs needs root)".to_string()
    };
    writeln!(s, "| full output disk | {disk} |")?;
    writeln!(
        s,
        "| checkpoints that failed and were retried | {ckpt_failed} |"
    )?;
    let floods: Vec<String> = obs
        .flood_opened
        .iter()
        .zip(&obs.status_in_floods)
        .map(|(n, t)| format!("{n} connections, `status` answered in {t:.2} s"))
        .collect();
    writeln!(
        s,
        "| connection floods (2,000 silent + 200 idle, held {:.0} s) | {} |",
        (a.minutes * 2.0).clamp(5.0, 60.0),
        floods.join("; ")
    )?;
    let (ok, refused, secs) = obs.registrations;
    writeln!(s, "| registration flood (sessions that never ask for work) | {ok} accepted, {refused} refused, in {secs:.1} s |")?;
    let runs: Vec<&RunReading> = soak.runs.iter().filter(|r| r.samples > 0).collect();
    if let (Some(first), Some(last)) = (runs.first(), runs.last()) {
        let max_rss = runs.iter().map(|r| r.peak_rss_mib).fold(0.0, f64::max);
        let max_fds = runs.iter().map(|r| r.peak_fds).max().unwrap_or(0);
        writeln!(s, "| coordinator peak memory (resident) per run | first {:.1} MiB, last {:.1} MiB, highest {max_rss:.1} MiB over {} runs |", first.peak_rss_mib, last.peak_rss_mib, runs.len())?;
        writeln!(
            s,
            "| coordinator peak descriptors per run | first {}, last {}, highest {max_fds} |",
            first.peak_fds, last.peak_fds
        )?;
    }
    writeln!(
        s,
        "\nPer coordinator run (seconds alive, peak resident MiB, peak descriptors):\n"
    )?;
    let cells: Vec<String> = runs
        .iter()
        .map(|r| {
            format!(
                "{:.0} s / {:.1} / {}",
                r.seconds, r.peak_rss_mib, r.peak_fds
            )
        })
        .collect();
    writeln!(s, "{}", cells.join(" · "))?;
    for (i, r) in results.iter().enumerate() {
        if let Err(e) = r {
            writeln!(s, "\njob {i}: {e}")?;
        }
    }
    Ok(s)
}
