//! `rackfocus cluster`: a whole farm on this machine for one job. A coordinator runs in
//! this process on a free loopback port, N worker processes join it, the job runs as
//! `submit` would run it, and everything is torn down afterwards, on Ctrl-C too. Workers
//! are also told to stop if this process dies (Linux's parent-death signal).

use super::client::{self, block_on, init_logging, interrupted};
use super::image_args::ImageArgs;
use super::submit::{drive, prepare, Interrupted, SplitArgs};
use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct ClusterArgs {
    /// Scene file (TOML, or pbrt-v4 by its `.pbrt` extension).
    scene: PathBuf,
    #[command(flatten)]
    image: ImageArgs,
    #[command(flatten)]
    split: SplitArgs,
    /// Worker processes to start.
    #[arg(long, default_value_t = 2)]
    workers: u32,
    /// Tracing threads per worker (default: the cores shared out among the workers).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Seconds without a heartbeat after which a worker's leases lapse.
    #[arg(long, default_value_t = rackfocus_coordinator::defaults::LEASE_TIMEOUT_SECS)]
    lease_timeout: f64,
    /// Fraction of units traced twice and compared (see `coordinator --verify-fraction`).
    #[arg(long, default_value_t = rackfocus_coordinator::defaults::VERIFY_FRACTION)]
    verify_fraction: f64,
}

/// The worker processes; dropping the set stops them.
struct Workers(Vec<Child>);

impl Workers {
    fn spawn(n: u32, threads: usize, url: &str, token: &str) -> Result<Workers> {
        let exe = std::env::current_exe().context("finding the rackfocus executable")?;
        let mut set = Workers(Vec::new());
        for i in 0..n {
            let mut cmd = Command::new(&exe);
            cmd.args(["worker", "--coordinator", url, "--log", "warn"])
                .args(["--threads", &threads.to_string()])
                .args(["--name", &format!("cluster-worker-{}", i + 1)])
                .env(rackfocus_proto::access::TOKEN_ENV, token)
                .stdin(Stdio::null())
                .stdout(Stdio::null());
            #[cfg(target_os = "linux")]
            {
                use std::os::unix::process::CommandExt;
                // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
                unsafe {
                    cmd.pre_exec(|| {
                        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                        Ok(())
                    });
                }
            }
            set.0
                .push(cmd.spawn().context("starting a worker process")?);
        }
        Ok(set)
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        for c in &self.0 {
            // SAFETY: kill only sends a signal to our own child.
            unsafe {
                libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
            }
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        for c in &mut self.0 {
            loop {
                match c.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    Ok(None) => {
                        let _ = c.kill();
                        let _ = c.wait();
                        break;
                    }
                }
            }
        }
    }
}

/// A scratch folder for the coordinator's frames, removed afterwards.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A farm on this machine: a coordinator in this process on a free loopback port, writing
/// into a scratch folder, and worker processes. A token made for this farm alone keeps
/// other users of the machine from its port. `stop` tears it down in order (workers,
/// coordinator, folder).
pub(super) struct LocalFarm {
    pub(super) url: String,
    /// The farm's token, for both roles.
    pub(super) access: rackfocus_proto::access::ClientAccess,
    workers: Workers,
    stop: tokio::sync::oneshot::Sender<()>,
    coordinator: tokio::task::JoinHandle<Result<(), rackfocus_coordinator::CoordinatorError>>,
    scratch: Scratch,
}

impl LocalFarm {
    /// `threads` 0 shares the cores out among the workers.
    pub(super) async fn start(
        workers: u32,
        threads: usize,
        lease_timeout: Duration,
        verify_fraction: f64,
    ) -> Result<LocalFarm> {
        let scratch = Scratch(std::env::temp_dir().join(format!(
            "rackfocus-farm-{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos())
        )));
        let token = super::access::new_token()?;
        let config = rackfocus_coordinator::Config {
            lease_timeout,
            verify_fraction,
            output_dir: scratch.0.clone(),
            tokens: Some(rackfocus_coordinator::Tokens::new(
                std::slice::from_ref(&token),
                std::slice::from_ref(&token),
            )),
            ..Default::default()
        };
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .context("binding a loopback port for the coordinator")?;
        let url = format!("http://{}", listener.local_addr()?);
        let (stop, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let coordinator = tokio::spawn(rackfocus_coordinator::run(listener, config, async {
            let _ = stop_rx.await;
        }));
        let workers = Workers::spawn(workers, threads_per_worker(workers, threads), &url, &token)?;
        Ok(LocalFarm {
            url,
            access: rackfocus_proto::access::ClientAccess {
                token: Some(rackfocus_proto::access::Secret::new(token)),
                ..Default::default()
            },
            workers,
            stop,
            coordinator,
            scratch,
        })
    }

    pub(super) async fn stop(self) {
        drop(self.workers);
        let _ = self.stop.send(());
        let _ = self.coordinator.await;
        drop(self.scratch);
    }
}

/// Threads per worker: the given number, or the cores shared out among the workers.
pub(super) fn threads_per_worker(workers: u32, threads: usize) -> usize {
    if threads > 0 {
        return threads;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (cores / workers.max(1) as usize).max(1)
}

pub fn run(a: ClusterArgs) -> Result<()> {
    init_logging("warn");
    if a.workers == 0 {
        bail!("--workers must be at least 1");
    }
    if !(0.0..=1.0).contains(&a.verify_fraction) {
        bail!("--verify-fraction must be a number from 0 to 1");
    }
    if !(a.lease_timeout.is_finite() && a.lease_timeout > 0.0) {
        bail!("--lease-timeout must be a positive number of seconds");
    }
    let s = prepare(&a.scene, &a.image, &a.split)?;
    let threads = threads_per_worker(a.workers, a.threads);
    let lease_timeout = Duration::from_secs_f64(a.lease_timeout);
    let extra = serde_json::json!({ "workers": a.workers, "threads_per_worker": threads });
    block_on(async move {
        let stop = interrupted();
        let farm = LocalFarm::start(a.workers, threads, lease_timeout, a.verify_fraction).await?;
        let result = async {
            let reach = client::Reach {
                url: farm.url.clone(),
                patience: Duration::from_secs(10),
                access: farm.access.clone(),
            };
            let mut c = client::connect(&reach, reach.patience).await?;
            tokio::select! {
                r = drive(&mut c, &reach, &s, &a.split, false, extra) => r,
                _ = stop => Err(Interrupted.into()),
            }
        }
        .await;
        farm.stop().await;
        result
    })?
}
