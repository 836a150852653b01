//! `rackfocus diff A.exr B.exr`: how far apart two renders are. Exit 0 when every channel's
//! bits agree (prints `bit-identical`), 1 when they differ, 2 on an error.

use anyhow::{bail, Result};
use rackfocus_core::output::read_exr_file;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct DiffArgs {
    a: PathBuf,
    b: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(a: DiffArgs) -> Result<ExitCode> {
    let (wa, ha, pa) = read_exr_file(&a.a)?;
    let (wb, hb, pb) = read_exr_file(&a.b)?;
    if (wa, ha) != (wb, hb) {
        bail!(
            "{} is {wa}x{ha} but {} is {wb}x{hb}",
            a.a.display(),
            a.b.display()
        );
    }
    let mut se = 0.0f64;
    let mut ae = 0.0f64;
    let mut max = 0.0f64;
    let mut differ = 0usize;
    let (mut sum_a, mut sum_b) = (0.0f64, 0.0f64);
    for (x, y) in pa.iter().zip(&pb) {
        let xs = [x.x, x.y, x.z];
        let ys = [y.x, y.y, y.z];
        if xs.iter().zip(&ys).any(|(p, q)| p.to_bits() != q.to_bits()) {
            differ += 1;
        }
        for (p, q) in xs.iter().zip(&ys) {
            sum_a += *p as f64;
            sum_b += *q as f64;
            let d = (*p as f64 - *q as f64).abs();
            se += d * d;
            ae += d;
            max = max.max(d);
        }
    }
    let n = (pa.len() * 3).max(1) as f64;
    let rmse = (se / n).sqrt();
    let mae = ae / n;
    if a.json {
        println!(
            "{}",
            serde_json::json!({"mean_a": sum_a / n, "mean_b": sum_b / n, "rmse": rmse, "mae": mae, "max_abs": max, "pixels_differing": differ, "pixels": pa.len(), "bit_identical": differ == 0})
        );
    } else if differ == 0 {
        println!("bit-identical");
    } else {
        println!(
            "{differ} of {} pixels differ: rmse {rmse:.6}, mean abs {mae:.6}, max abs {max:.6}; means {:.6} and {:.6}",
            pa.len(),
            sum_a / n,
            sum_b / n
        );
    }
    Ok(if differ == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
