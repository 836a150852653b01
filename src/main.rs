//! The `rackfocus` command line: `render` a scene, `animate` its frames, `dof` arithmetic,
//! `diff` two images, `convert` pbrt-v4 scenes, `bench` (error, stress, speed, cluster,
//! animate, soak), and the render farm: `coordinator`, `worker`, `submit`, `status`,
//! `health`, `token`, and `cluster` (a local farm in one command).
//!
//! `main` only parses flags and maps errors to exit codes: 2 for bad input or a failed job
//! (with the message on stderr), 130 when interrupted, 0 on success.

mod cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "rackfocus", version = rackfocus_core::build_id(), about = "A deterministic thin-lens ray tracer for depth of field")]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Memory a scene may take to load, e.g. 12G (files read, triangles built): a hostile or
    /// broken scene fails fast with the numbers [default: half the machine's memory].
    #[arg(long, global = true, value_name = "SIZE", value_parser = cmd::coordinator::parse_size)]
    max_scene_memory: Option<u64>,
}

#[derive(Subcommand)]
enum Command {
    /// Render a scene to EXR (and optionally a PNG preview).
    Render(cmd::render::RenderArgs),
    /// Depth-of-field limits of a thin lens: near and far sharpness, hyperfocal distance.
    Dof(cmd::dof::DofArgs),
    /// Compare two EXR renders: RMSE, mean and maximum absolute difference.
    Diff(cmd::diff::DiffArgs),
    /// Convert a pbrt-v4 scene to the native TOML format.
    Convert(cmd::convert::ConvertArgs),
    /// Render every frame of a scene's animation (here or on a farm), with previews.
    Animate(cmd::animate::AnimateArgs),
    /// Serve a render farm: queue jobs, lease units to workers, merge and write frames.
    Coordinator(cmd::coordinator::CoordinatorArgs),
    /// Trace units for a coordinator.
    Worker(cmd::worker::WorkerArgs),
    /// Send a scene to a coordinator and write the finished frame here.
    Submit(cmd::submit::SubmitArgs),
    /// Workers, jobs, units in flight and determinism violations of a coordinator.
    Status(cmd::status::StatusArgs),
    /// Render on a local farm: a coordinator and N worker processes, torn down afterwards.
    Cluster(cmd::cluster::ClusterArgs),
    /// Print a new random token (256 bits, hex) for a token file.
    Token(cmd::access::TokenArgs),
    /// Whether a coordinator is serving (gRPC health; for container and Kubernetes probes):
    /// exit 0 when it is, 1 when not or unreachable.
    Health(cmd::health::HealthArgs),
    /// Measurements: `bench error` (run time against error), `stress`, `speed`, `cluster`,
    /// `animate`, `soak`.
    #[command(subcommand)]
    Bench(cmd::bench::BenchCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Some(m) = cli.max_scene_memory {
        rackfocus_core::limits::set_scene_memory(m);
    }
    // A render here, not a farm: `animate --workers` runs a coordinator in this process.
    let renders_here = match &cli.command {
        Command::Render(_) => true,
        Command::Animate(a) => a.renders_here(),
        _ => false,
    };
    if renders_here {
        cmd::resources::share_one_malloc_arena();
    }
    let result = match cli.command {
        Command::Render(a) => cmd::render::run(a).map(|()| ExitCode::SUCCESS),
        Command::Dof(a) => cmd::dof::run(a).map(|()| ExitCode::SUCCESS),
        Command::Diff(a) => cmd::diff::run(a),
        Command::Convert(a) => cmd::convert::run(a).map(|()| ExitCode::SUCCESS),
        Command::Bench(c) => cmd::bench::run(c).map(|()| ExitCode::SUCCESS),
        Command::Animate(a) => cmd::animate::run(a).map(|()| ExitCode::SUCCESS),
        Command::Coordinator(a) => cmd::coordinator::run(a).map(|()| ExitCode::SUCCESS),
        Command::Worker(a) => cmd::worker::run(a).map(|()| ExitCode::SUCCESS),
        Command::Submit(a) => cmd::submit::run(a).map(|()| ExitCode::SUCCESS),
        Command::Status(a) => cmd::status::run(a).map(|()| ExitCode::SUCCESS),
        Command::Cluster(a) => cmd::cluster::run(a).map(|()| ExitCode::SUCCESS),
        Command::Token(a) => cmd::access::run_token(a).map(|()| ExitCode::SUCCESS),
        Command::Health(a) => cmd::health::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) if e.is::<cmd::submit::Interrupted>() => {
            eprintln!("rackfocus: interrupted");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("rackfocus: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
