//! `rackfocus dof`: thin-lens depth-of-field arithmetic, distances from the lens.

use anyhow::{bail, Result};
use rackfocus_core::dof::{blur_diameter, limits};

#[derive(clap::Args)]
pub struct DofArgs {
    /// Focal length in millimetres.
    #[arg(long = "focal-length", value_name = "MM")]
    focal_length: f64,
    /// Aperture as an f-number (focal length / aperture diameter).
    #[arg(long = "f-number", value_name = "N")]
    f_number: f64,
    /// Focus distance in metres, from the lens.
    #[arg(long, value_name = "M")]
    focus: f64,
    /// Acceptable circle of confusion on the sensor, mm.
    #[arg(long, value_name = "MM", default_value_t = 0.03)]
    coc: f64,
    /// Sensor width, mm.
    #[arg(long, value_name = "MM", default_value_t = 36.0)]
    sensor: f64,
    /// Image width in pixels, for blur sizes in pixels.
    #[arg(long, value_name = "PX", default_value_t = 1920)]
    width: u32,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(a: DofArgs) -> Result<()> {
    for (name, v) in [
        ("--focal-length", a.focal_length),
        ("--f-number", a.f_number),
        ("--focus", a.focus),
        ("--coc", a.coc),
        ("--sensor", a.sensor),
    ] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} must be a positive number (got {v})");
        }
    }
    if a.width == 0 {
        bail!("--width must be at least 1 pixel");
    }
    let f = a.focal_length;
    let s = a.focus * 1000.0;
    if s <= f {
        bail!(
            "--focus {} m is not beyond the focal length ({} mm): a thin lens cannot focus there",
            a.focus,
            f
        );
    }
    let l = limits(f, a.f_number, a.coc, s);
    let px_per_mm = a.width as f64 / a.sensor;
    let coc_px = a.coc * px_per_mm;
    let bg_px = blur_diameter(f, a.f_number, s, f64::INFINITY) * px_per_mm;
    let m = |mm: f64| mm / 1000.0;
    let front = s - l.near;
    let behind = l.far - s;
    if a.json {
        let v = serde_json::json!({
            "focal_length_mm": f, "f_number": a.f_number, "focus_m": a.focus, "coc_mm": a.coc,
            "sensor_mm": a.sensor, "width_px": a.width,
            "hyperfocal_m": m(l.hyperfocal), "near_m": m(l.near),
            "far_m": if l.far.is_finite() { serde_json::json!(m(l.far)) } else { serde_json::json!("infinity") },
            "front_m": m(front),
            "behind_m": if behind.is_finite() { serde_json::json!(m(behind)) } else { serde_json::json!("infinity") },
            "front_fraction": l.front_fraction,
            "coc_px": coc_px, "background_blur_px": bg_px,
        });
        println!("{v}");
        return Ok(());
    }
    println!(
        "thin lens {f} mm f/{} focused at {} m (c = {} mm, sensor {} mm, {} px wide)",
        a.f_number, a.focus, a.coc, a.sensor, a.width
    );
    println!("  hyperfocal distance  {:>10.3} m", m(l.hyperfocal));
    println!(
        "  near limit           {:>10.3} m  ({:.3} m in front of focus)",
        m(l.near),
        m(front)
    );
    if l.far.is_finite() {
        println!(
            "  far limit            {:>10.3} m  ({:.3} m behind focus)",
            m(l.far),
            m(behind)
        );
        println!("  depth of field       {:>10.3} m", m(l.far - l.near));
    } else {
        println!(
            "  far limit              infinity  (focus is at or beyond the hyperfocal distance)"
        );
    }
    println!(
        "  blur circle limit    {:>10.2} px  (c at {} px over {} mm)",
        coc_px, a.width, a.sensor
    );
    println!(
        "  background blur      {:>10.2} px  (a point at infinity)",
        bg_px
    );
    match l.front_fraction {
        Some(fr) => println!(
            "  in front of focus    {:>10.1} %  (the one-third rule says 33.3 %: {})",
            fr * 100.0,
            if (fr - 1.0 / 3.0).abs() < 0.03 { "close at these settings" } else if fr < 1.0 / 3.0 { "the rule overstates the front" } else { "the rule understates the front" }
        ),
        None => println!("  in front of focus         all of the finite part (the one-third rule does not apply)"),
    }
    Ok(())
}
