//! The `rackfocus` command line: `render` a scene, `dof` arithmetic, `diff` two images, `convert` pbrt-v4 scenes.
//!
//! `main` only parses flags and maps errors to exit codes: 2 for bad input (with the
//! message on stderr), 0 on success.

mod cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "rackfocus", version = rackfocus_core::build_id(), about = "A deterministic thin-lens ray tracer for depth of field")]
struct Cli {
    #[command(subcommand)]
    command: Command,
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
    /// Measurements: `bench error` (run time against error).
    #[command(subcommand)]
    Bench(cmd::bench::BenchCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Render(a) => cmd::render::run(a).map(|()| ExitCode::SUCCESS),
        Command::Dof(a) => cmd::dof::run(a).map(|()| ExitCode::SUCCESS),
        Command::Diff(a) => cmd::diff::run(a),
        Command::Convert(a) => cmd::convert::run(a).map(|()| ExitCode::SUCCESS),
        Command::Bench(c) => cmd::bench::run(c).map(|()| ExitCode::SUCCESS),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("rackfocus: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
