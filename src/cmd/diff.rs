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
    /// Also write a PNG of where A is brighter (red) or darker (blue) than B, relative to
    /// B, full colour at 25%.
    #[arg(long, value_name = "PATH")]
    diff_png: Option<PathBuf>,
    /// Also write A and B as PNGs, mapped alike (clamped, sRGB), for a side-by-side.
    #[arg(long, value_name = "PATH")]
    png_a: Option<PathBuf>,
    #[arg(long, value_name = "PATH")]
    png_b: Option<PathBuf>,
}

fn write_png(path: &std::path::Path, w: usize, h: usize, px: &[[f32; 3]]) -> Result<()> {
    let flat: Vec<f32> = px.iter().flatten().copied().collect();
    let bytes = rackfocus_core::output::to_srgb8(&flat, 0.0, Default::default());
    rackfocus_core::output::write_png_rgb8(path, w as u32, h as u32, &bytes)?;
    Ok(())
}

/// Side of the square blocks whose means are compared (`blocks_within_5pct`).
const BLOCK: usize = 12;

/// The share of BLOCK x BLOCK blocks (the image's whole blocks) whose mean over the three
/// channels in `a` is within 5% of `b`'s.
fn blocks_within(w: usize, h: usize, a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let (bw, bh) = (w / BLOCK, h / BLOCK);
    let mut within = 0usize;
    for by in 0..bh {
        for bx in 0..bw {
            let (mut sa, mut sb) = (0.0f64, 0.0f64);
            for y in by * BLOCK..(by + 1) * BLOCK {
                for x in bx * BLOCK..(bx + 1) * BLOCK {
                    let (p, q) = (a[y * w + x], b[y * w + x]);
                    sa += (p[0] + p[1] + p[2]) as f64;
                    sb += (q[0] + q[1] + q[2]) as f64;
                }
            }
            within += usize::from((sa - sb).abs() <= 0.05 * sb.abs());
        }
    }
    within as f64 / (bw * bh).max(1) as f64
}

/// Red where `a` is brighter than `b`, blue where darker, by the relative difference of
/// the channels' mean (full at 25%, against at least 0.01).
fn diff_rgb8(a: &[[f32; 3]], b: &[[f32; 3]]) -> Vec<u8> {
    let mut out = Vec::with_capacity(a.len() * 3);
    for (p, q) in a.iter().zip(b) {
        let (ma, mb) = ((p[0] + p[1] + p[2]) / 3.0, (q[0] + q[1] + q[2]) / 3.0);
        let rel = (ma - mb) / mb.max(0.01);
        let v = ((rel.abs() / 0.25).min(1.0) * 255.0) as u8;
        if rel >= 0.0 {
            out.extend_from_slice(&[v, 0, 0]);
        } else {
            out.extend_from_slice(&[0, 0, v]);
        }
    }
    out
}

pub fn run(a: DiffArgs) -> Result<ExitCode> {
    let (wa, ha, pa) = read_exr_file(&a.a)?;
    let (wb, hb, pb) = read_exr_file(&a.b)?;
    let pa: Vec<[f32; 3]> = pa.iter().map(|p| [p.x, p.y, p.z]).collect();
    let pb: Vec<[f32; 3]> = pb.iter().map(|p| [p.x, p.y, p.z]).collect();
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
    let (mut ch_a, mut ch_b) = ([0.0f64; 3], [0.0f64; 3]);
    for (x, y) in pa.iter().zip(&pb) {
        let (xs, ys) = (*x, *y);
        if xs.iter().zip(&ys).any(|(p, q)| p.to_bits() != q.to_bits()) {
            differ += 1;
        }
        for (c, (p, q)) in xs.iter().zip(&ys).enumerate() {
            ch_a[c] += *p as f64;
            ch_b[c] += *q as f64;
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
    for (path, px) in [(&a.png_a, &pa), (&a.png_b, &pb)] {
        if let Some(path) = path {
            write_png(path, wa, ha, px)?;
        }
    }
    if let Some(path) = &a.diff_png {
        rackfocus_core::output::write_png_rgb8(path, wa as u32, ha as u32, &diff_rgb8(&pa, &pb))?;
    }
    if a.json {
        let px = pa.len().max(1) as f64;
        let means = |c: [f64; 3]| c.map(|v| v / px);
        println!(
            "{}",
            serde_json::json!({"mean_a": sum_a / n, "mean_b": sum_b / n, "rmse": rmse, "mae": mae, "max_abs": max, "pixels_differing": differ, "pixels": pa.len(), "bit_identical": differ == 0, "means_a": means(ch_a), "means_b": means(ch_b), "blocks_within_5pct": blocks_within(wa, ha, &pa, &pb)})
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
