//! `rackfocus bench stress`: numerical stability. spheres-dof under extreme focus distances
//! and lens radii, moved far from the origin and scaled, each render's invalid and
//! saturated samples counted and its error against the untransformed render set beside the
//! render's own noise; a Markdown table.

use super::bench::{errors, render_film, write_text};
use anyhow::{bail, Result};
use rackfocus_core::Scene;
use rackfocus_scene::Overrides;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct StressArgs {
    /// Report file.
    #[arg(short, long, default_value = "stress.md")]
    output: PathBuf,
    /// Samples per pixel of each render.
    #[arg(long, default_value_t = 16)]
    spp: u32,
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

/// The spheres-dof scene (320x240 in the file; 96x72 here), moved by `o` and scaled by `k`
/// about the origin, camera included.
fn spheres_text(o: f64, k: f64, lens: f64, focus: f64, spp: u32, seed: u64) -> String {
    let p = |x: f64, y: f64, z: f64| format!("[{}, {}, {}]", x * k + o, y * k + o, z * k + o);
    let mut t = format!(
        "[camera]\nlook_from = {}\nlook_at = {}\nvfov = 45\nlens_radius = {}\nfocus_distance = {}\n[image]\nwidth = 96\nheight = 72\nspp = {spp}\nseed = {seed}\n[render]\nmax_depth = 5\n[environment]\nradiance = [1, 1, 1]\n",
        p(0.0, 1.0, 0.0),
        p(0.0, 1.0, 5.0),
        lens * k,
        focus * k
    );
    let spheres = [
        ((0.0, -1000.0, 0.0), 1000.0, [0.5, 0.5, 0.5]),
        ((-1.2, 0.5, 2.5), 0.5, [0.8, 0.2, 0.2]),
        ((1.0, 0.3, 3.5), 0.3, [0.9, 0.9, 0.9]),
        ((0.0, 1.0, 5.0), 1.0, [0.2, 0.7, 0.2]),
        ((2.0, 0.75, 8.0), 0.75, [0.2, 0.3, 0.8]),
        ((-2.5, 1.0, 12.0), 1.0, [0.8, 0.7, 0.2]),
    ];
    for (i, (c, r, a)) in spheres.iter().enumerate() {
        t += &format!(
            "[materials.m{i}]\ntype = \"diffuse\"\nalbedo = [{}, {}, {}]\n[[shapes]]\ntype = \"sphere\"\ncenter = {}\nradius = {}\nmaterial = \"m{i}\"\n",
            a[0], a[1], a[2], p(c.0, c.1, c.2), r * k
        );
    }
    t
}

pub fn run(a: StressArgs) -> Result<()> {
    let build = |text: String| -> Result<Scene> {
        Ok(rackfocus_scene::parse_scene(
            Path::new("stress.toml"),
            text.as_bytes(),
            &Overrides::default(),
            &|_| Err(std::io::Error::other("no files")),
            Path::new("."),
        )?)
    };
    let base = render_film(
        &build(spheres_text(0.0, 1.0, 0.1, 5.0, a.spp, 0))?,
        a.spp,
        a.threads,
    )?
    .0;
    let other = render_film(
        &build(spheres_text(0.0, 1.0, 0.1, 5.0, a.spp, 1))?,
        a.spp,
        a.threads,
    )?
    .0;
    let (pair, _, _) = errors(&base.rgb(), &other.rgb());
    let noise = pair / 2f64.sqrt();
    let mut md = format!("# Numerical stability: spheres-dof\n\n96x72, {} spp. The render's own noise (from two seeds): RMSE {noise:.6}. \"Growth\" is the RMSE against the untransformed render (same seed) relative to that noise.\n\n| case | invalid samples | saturated | RMSE vs untransformed | growth |\n|---|---|---|---|---|\n", a.spp);
    let mut total_invalid = 0;
    let mut cases: Vec<(String, String, bool)> = Vec::new();
    for f in [1e-3, 1.0, 1e3, 1e7] {
        cases.push((
            format!("focus distance {f:e}"),
            spheres_text(0.0, 1.0, 0.1, f, a.spp, 0),
            false,
        ));
    }
    for l in [0.0, 1.0, 10.0, 100.0] {
        cases.push((
            format!("lens radius {l} (scene ~20 units)"),
            spheres_text(0.0, 1.0, l, 5.0, a.spp, 0),
            false,
        ));
    }
    for o in [1e3, 1e5, 1e6, 1e7] {
        cases.push((
            format!("moved by {o:e}"),
            spheres_text(o, 1.0, 0.1, 5.0, a.spp, 0),
            true,
        ));
    }
    for k in [1e-4, 1e-2, 1e2, 1e4] {
        cases.push((
            format!("scaled by {k:e}"),
            spheres_text(0.0, k, 0.1, 5.0, a.spp, 0),
            true,
        ));
    }
    for (name, text, compare) in cases {
        let f = render_film(&build(text)?, a.spp, a.threads)?.0;
        total_invalid += f.invalid_samples();
        let (cmp, growth) = if compare {
            let (e, _, _) = errors(&f.rgb(), &base.rgb());
            (format!("{e:.3e}"), format!("{:.3}%", 100.0 * e / noise))
        } else {
            ("-".into(), "-".into())
        };
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {cmp} | {growth} |",
            f.invalid_samples(),
            f.saturated_samples()
        );
        eprintln!("{name}: invalid {}, {cmp}", f.invalid_samples());
    }
    let _ = writeln!(
        md,
        "\nInvalid (NaN or infinite) samples in all: {total_invalid}."
    );
    write_text(&a.output, &md)?;
    eprintln!("wrote {}", a.output.display());
    if total_invalid > 0 {
        bail!("{total_invalid} invalid samples");
    }
    Ok(())
}
