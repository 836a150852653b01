//! Time and size of each lossless EXR compression on real renders, to choose the default
//! (`docs/perf/exr-compression.sh` runs it into docs/perf/exr-compression.txt).
//!
//! ```text
//! cargo run --release -p rackfocus-core --example exr_compression -- scenes/spheres-dof.toml 320x240 64
//! ```
//! It renders the scene once at the size and spp given, then writes the frame with every
//! compression in turn, round after round (interleaved, so the machine's noise falls on
//! all alike), and prints each one's median write time and file size.

use rackfocus_core::output::{render_metadata, write_exr_as, ExrCompression};
use rackfocus_core::{render, RenderOptions};
use rackfocus_scene::{load_scene, Overrides};
use std::time::Instant;

const ROUNDS: usize = 9;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: exr_compression SCENE.toml WIDTHxHEIGHT SPP";
    let scene_path = std::path::Path::new(args.get(1).ok_or(usage)?);
    let (w, h) = args.get(2).and_then(|s| s.split_once('x')).ok_or(usage)?;
    let spp: u32 = args.get(3).ok_or(usage)?.parse()?;
    let ov = Overrides {
        width: Some(w.parse()?),
        height: Some(h.parse()?),
        spp: Some(spp),
        ..Default::default()
    };
    let scene = load_scene(scene_path, &ov)?;
    let opts = RenderOptions {
        threads: 0,
        tile: 32,
        frame: 1,
        s0: 0,
        s1: spp as u64,
    };
    let (film, _) = render(&scene, &opts, None, None)?;
    let meta = render_metadata(&scene_path.display().to_string(), &scene, 1);
    let dir = tempfile::tempdir()?;
    let mut times = vec![Vec::new(); ExrCompression::ALL.len()];
    let mut files: Vec<Vec<u8>> = vec![Vec::new(); ExrCompression::ALL.len()];
    for round in 0..ROUNDS {
        for (i, c) in ExrCompression::ALL.into_iter().enumerate() {
            let p = dir.path().join(format!("{}.exr", c.name()));
            let t = Instant::now();
            write_exr_as(&p, &film, &meta, c)?;
            times[i].push(t.elapsed().as_secs_f64());
            // Compression runs on several threads: the file must still be the same bytes.
            let bytes = std::fs::read(&p)?;
            if round == 0 {
                files[i] = bytes;
            } else if bytes != files[i] {
                return Err(format!("{} wrote different bytes in round {round}", c.name()).into());
            }
        }
    }
    let sizes: Vec<u64> = files.iter().map(|f| f.len() as u64).collect();
    println!(
        "{} at {w}x{h}, {spp} spp: median of {ROUNDS} interleaved writes each",
        scene_path.display()
    );
    println!("every compression wrote the same bytes in every round");
    println!("compression  ms      KiB    size vs none");
    for (i, c) in ExrCompression::ALL.into_iter().enumerate() {
        times[i].sort_by(f64::total_cmp);
        println!(
            "{:<11}  {:>6.2}  {:>6.0}  {:.3}",
            c.name(),
            times[i][ROUNDS / 2] * 1000.0,
            sizes[i] as f64 / 1024.0,
            sizes[i] as f64 / sizes[0] as f64
        );
    }
    Ok(())
}
