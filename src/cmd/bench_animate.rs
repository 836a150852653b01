//! `rackfocus bench animate`: a focus pull rendered on a local farm and here, timed as whole
//! processes, with every frame checked to be the same file both ways.

use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

#[derive(clap::Args)]
pub struct AnimateBenchArgs {
    /// Scene with an `[animation]` (default: scenes/focus-pull.toml).
    #[arg(default_value = "scenes/focus-pull.toml")]
    scene: PathBuf,
    #[arg(long, default_value_t = 24)]
    frames: u32,
    #[arg(long, default_value_t = 320)]
    width: u32,
    #[arg(long, default_value_t = 180)]
    height: u32,
    /// Workers of the local farm (one thread each).
    #[arg(long, default_value_t = 2)]
    workers: u32,
}

/// `rackfocus bench animate`: a focus pull on a local farm against the same frames rendered
/// here, frames per second, and what each worker loaded.
pub fn run(a: AnimateBenchArgs) -> Result<()> {
    let scene = std::fs::canonicalize(&a.scene)
        .with_context(|| format!("{}: cannot open the scene", a.scene.display()))?
        .to_string_lossy()
        .to_string();
    let tmp = std::env::temp_dir().join(format!("rackfocus-bench-animate-{}", std::process::id()));
    std::fs::create_dir_all(&tmp)?;
    let exe = std::env::current_exe()?;
    let run = |out: &str, extra: &[String]| -> Result<(f64, String)> {
        let t = Instant::now();
        let o = Command::new(&exe)
            .args(["animate", &scene, "-o", out, "--no-preview"])
            .args(["--frames", &a.frames.to_string()])
            .args([
                "--width",
                &a.width.to_string(),
                "--height",
                &a.height.to_string(),
            ])
            .args(extra)
            .current_dir(&tmp)
            .output()?;
        let secs = t.elapsed().as_secs_f64();
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        if !o.status.success() {
            bail!("animate failed: {err}");
        }
        Ok((secs, err))
    };
    let (farm, log) = run("farm", &["--workers".into(), a.workers.to_string()])?;
    let (here, _) = run("here", &["--threads".into(), a.workers.to_string()])?;
    for k in 1..=a.frames {
        let f = format!("frame_{k:04}.exr");
        if std::fs::read(tmp.join("farm").join(&f))? != std::fs::read(tmp.join("here").join(&f))? {
            bail!("frame {k} differs between the farm and the local render");
        }
    }
    println!(
        "{} frames of {} at {}x{}: farm of {} workers {:.2} s ({:.2} frames/s), here on {} threads {:.2} s ({:.2} frames/s), ratio {:.3}; frames identical",
        a.frames, a.scene.display(), a.width, a.height, a.workers, farm,
        a.frames as f64 / farm, a.workers, here, a.frames as f64 / here, farm / here
    );
    for line in log.lines().filter(|l| l.starts_with("worker:")) {
        println!("  {line}");
    }
    let _ = std::fs::remove_dir_all(&tmp);
    Ok(())
}
