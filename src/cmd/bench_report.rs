//! `bench error`'s report: the table and CSV of every render, the adaptive summary (where
//! the adaptive renders reach each uniform render's error, and at what mean absolute error
//! and image mean), and the log-log plots of error against CPU time, written by hand.

use super::bench::{write_text, ErrorArgs, Measured};
use anyhow::Result;
use rackfocus_core::sampling::SamplerKind;
use rackfocus_core::Scene;
use std::fmt::Write as _;

/// Writes results.csv, error-vs-time.svg, relmse-vs-time.svg and README.md into the output
/// folder.
pub(super) fn write_report(
    a: &ErrorArgs,
    scene: &Scene,
    samplers: &[(String, SamplerKind)],
    rows: &[Measured],
    reference: (Option<f64>, &str, f64),
) -> Result<()> {
    let (ref_noise, ref_desc, reference_mean) = reference;
    let (w, h) = (scene.settings.width, scene.settings.height);
    let mut csv = String::from(
        "sampler,spp,seconds,cpu_seconds,rmse,relmse,mae,noise_threshold,mean_spp,mean\n",
    );
    for r in rows {
        let _ = writeln!(
            csv,
            "{},{},{:.6},{:.6},{:.8},{:.8},{:.8},{},{:.2},{:.8}",
            r.sampler,
            r.spp,
            r.seconds,
            r.cpu_seconds,
            r.rmse,
            r.relmse,
            r.mae,
            r.threshold,
            r.mean_spp,
            r.mean
        );
    }
    write_text(&a.output.join("results.csv"), &csv)?;
    write_text(
        &a.output.join("error-vs-time.svg"),
        &svg(rows, ref_noise, Metric::Rmse),
    )?;
    write_text(
        &a.output.join("relmse-vs-time.svg"),
        &svg(rows, None, Metric::RelMse),
    )?;
    let mut md = format!(
        "# Run time against error: `{}`\n\n{w}x{h}, path depth {}, {} thread(s). Reference: {ref_desc}.\n",
        a.scene.display(),
        scene.settings.max_depth,
        if a.threads == 0 { "all".to_string() } else { a.threads.to_string() },
    );
    if let Some(n) = ref_noise {
        let _ = writeln!(md, "The reference's own noise is RMSE {n:.6}: errors near it are the reference's, not the render's.");
    }
    let _ = writeln!(md, "The reference's image mean is {reference_mean:.6}.");
    md.push_str("\n![RMSE against CPU time](error-vs-time.svg) ![relative MSE against CPU time](relmse-vs-time.svg)\n\n| sampler | spp | threshold | mean spp | seconds | CPU seconds | RMSE | relative MSE | mean abs error | image mean |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for r in rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.1} | {:.3} | {:.3} | {:.6} | {:.6} | {:.6} | {:.6} |",
            r.sampler,
            r.spp,
            r.threshold,
            r.mean_spp,
            r.seconds,
            r.cpu_seconds,
            r.rmse,
            r.relmse,
            r.mae,
            r.mean
        );
    }
    for (name, _) in samplers {
        adaptive_summary(&mut md, rows, name, reference_mean);
    }
    md.push_str("\nRegenerate with `rackfocus bench error` and the same arguments.\n");
    write_text(&a.output.join("README.md"), &md)?;
    Ok(())
}

/// An error measure of a render: what the report's summaries and plots compare.
#[derive(Clone, Copy, PartialEq)]
enum Metric {
    Rmse,
    RelMse,
}

impl Metric {
    fn of(self, m: &Measured) -> f64 {
        match self {
            Metric::Rmse => m.rmse,
            Metric::RelMse => m.relmse,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Metric::Rmse => "RMSE",
            Metric::RelMse => "relative MSE",
        }
    }
}

/// Where the adaptive renders of a sampler reach the error of one of its uniform renders.
struct Reach {
    /// The uniform render's error.
    target: f64,
    /// The adaptive CPU time there, as a fraction of the uniform render's.
    fraction: f64,
    /// The adaptive mean absolute error and image mean there.
    mae: f64,
    mean: f64,
    /// Even the cheapest adaptive render is below the target: the figures are its own,
    /// the fraction an upper bound.
    bound: bool,
}

/// What the adaptive renders of `sampler` cost to reach the error (by `metric`) its
/// uniform render at `spp` reached: CPU time and mean absolute error interpolated log-log
/// along the adaptive curve, the image mean linearly. `None` without such renders or when
/// no adaptive render reaches that error.
fn reach(rows: &[Measured], sampler: &str, spp: u32, metric: Metric) -> Option<Reach> {
    let u = rows.iter().find(|m| m.sampler == sampler && m.spp == spp)?;
    let name = format!("{sampler}+adaptive");
    let mut pts: Vec<&Measured> = rows
        .iter()
        .filter(|m| m.sampler == name && metric.of(m) > 0.0 && m.cpu_seconds > 0.0 && m.mae > 0.0)
        .collect();
    pts.sort_by(|a, b| metric.of(b).total_cmp(&metric.of(a)));
    let target = metric.of(u);
    let at = |m: &Measured, bound| Reach {
        target,
        fraction: m.cpu_seconds / u.cpu_seconds,
        mae: m.mae,
        mean: m.mean,
        bound,
    };
    if let Some(first) = pts.first().filter(|m| metric.of(m) <= target) {
        return Some(at(first, true));
    }
    let lt = target.ln();
    for w in pts.windows(2) {
        let (e0, e1) = (metric.of(w[0]).ln(), metric.of(w[1]).ln());
        if e0 >= lt && lt >= e1 && e0 > e1 {
            let f = (e0 - lt) / (e0 - e1);
            let log_lerp = |a: f64, b: f64| (a.ln() + (b.ln() - a.ln()) * f).exp();
            return Some(Reach {
                target,
                fraction: log_lerp(w[0].cpu_seconds, w[1].cpu_seconds) / u.cpu_seconds,
                mae: log_lerp(w[0].mae, w[1].mae),
                mean: w[0].mean + (w[1].mean - w[0].mean) * f,
                bound: false,
            });
        }
    }
    None
}

/// The report's summary of adaptive against uniform: the RMSE line of uniform 256 spp,
/// and by relative MSE (the error the threshold targets) a row for every uniform budget.
fn adaptive_summary(md: &mut String, rows: &[Measured], sampler: &str, reference_mean: f64) {
    if !rows
        .iter()
        .any(|m| m.sampler == format!("{sampler}+adaptive"))
    {
        return;
    }
    if let Some(r) = reach(rows, sampler, 256, Metric::Rmse) {
        let (bound, how) = if r.bound {
            ("at most ", "its cheapest render is already below it")
        } else {
            ("", "interpolated between thresholds")
        };
        let _ = writeln!(
            md,
            "\n{sampler}: adaptive reaches uniform 256 spp's RMSE {:.6} in {bound}{:.3} of its CPU time ({how}).",
            r.target, r.fraction,
        );
    }
    let _ = writeln!(
        md,
        "\n{sampler}, by relative MSE (the error the threshold targets): where adaptive first reaches each uniform render's, interpolated between thresholds (\"at most\": its cheapest render is already below it).\n\n| uniform spp | its relative MSE | adaptive CPU time, of uniform's | mean abs error, adaptive / uniform | adaptive image mean, against the reference's |\n|---|---|---|---|---|"
    );
    let mut budgets: Vec<&Measured> = rows.iter().filter(|m| m.sampler == sampler).collect();
    budgets.sort_by_key(|m| m.spp);
    for u in budgets {
        let Some(r) = reach(rows, sampler, u.spp, Metric::RelMse) else {
            let _ = writeln!(md, "| {} | {:.6} | not reached | | |", u.spp, u.relmse);
            continue;
        };
        let shift = if reference_mean > 0.0 {
            format!("{:+.3}%", 100.0 * (r.mean / reference_mean - 1.0))
        } else {
            format!("{:.6} (the reference is black)", r.mean)
        };
        let _ = writeln!(
            md,
            "| {} | {:.6} | {}{:.3} | {:.3} | {shift} |",
            u.spp,
            r.target,
            if r.bound { "at most " } else { "" },
            r.fraction,
            r.mae / u.mae,
        );
    }
}

/// A log-log plot of an error (by `metric`) against CPU time, one line per sampler
/// (adaptive ones apart), written by hand (no font or plotting library needed);
/// `ref_noise`, an RMSE, is drawn as a line.
fn svg(rows: &[Measured], ref_noise: Option<f64>, metric: Metric) -> String {
    let (w, h, l, r, t, b) = (640.0, 420.0, 70.0, 150.0, 30.0, 50.0);
    let pts: Vec<(f64, f64)> = rows
        .iter()
        .filter(|m| m.cpu_seconds > 0.0 && metric.of(m) > 0.0)
        .map(|m| (m.cpu_seconds.log10(), metric.of(m).log10()))
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in &pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if let Some(n) = ref_noise.filter(|n| *n > 0.0) {
        y0 = y0.min(n.log10());
    }
    if pts.is_empty() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let (x0, x1, y0, y1) = (
        x0.floor(),
        x1.ceil().max(x0.floor() + 1.0),
        y0.floor(),
        y1.ceil().max(y0.floor() + 1.0),
    );
    let px = |x: f64| l + (x - x0) / (x1 - x0) * (w - l - r);
    let py = |y: f64| t + (y1 - y) / (y1 - y0) * (h - t - b);
    let mut s = format!("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n");
    for e in (x0 as i32)..=(x1 as i32) {
        let x = px(e as f64);
        let _ = writeln!(s, "<line x1=\"{x}\" y1=\"{t}\" x2=\"{x}\" y2=\"{}\" stroke=\"#ddd\"/><text x=\"{x}\" y=\"{}\" text-anchor=\"middle\">1e{e}</text>", h - b, h - b + 18.0);
    }
    for e in (y0 as i32)..=(y1 as i32) {
        let y = py(e as f64);
        let _ = writeln!(s, "<line x1=\"{l}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#ddd\"/><text x=\"{}\" y=\"{}\" text-anchor=\"end\">1e{e}</text>", w - r, l - 6.0, y + 4.0);
    }
    let _ = writeln!(s, "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">CPU seconds</text><text x=\"16\" y=\"{}\" transform=\"rotate(-90 16 {})\" text-anchor=\"middle\">{}</text>", (l + w - r) / 2.0, h - 10.0, h / 2.0, h / 2.0, metric.name());
    if let Some(n) = ref_noise.filter(|n| *n > 0.0) {
        let y = py(n.log10());
        let _ = writeln!(s, "<line x1=\"{l}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#999\" stroke-dasharray=\"4 3\"/><text x=\"{}\" y=\"{}\" fill=\"#666\">reference noise</text>", w - r, w - r + 6.0, y + 4.0);
    }
    let colours = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"];
    let mut names: Vec<&str> = rows.iter().map(|m| m.sampler.as_str()).collect();
    names.dedup();
    for (k, name) in names.iter().enumerate() {
        let c = colours[k % colours.len()];
        let line: Vec<String> = rows
            .iter()
            .filter(|m| m.sampler == *name && m.cpu_seconds > 0.0 && metric.of(m) > 0.0)
            .map(|m| {
                format!(
                    "{:.1},{:.1}",
                    px(m.cpu_seconds.log10()),
                    py(metric.of(m).log10())
                )
            })
            .collect();
        let _ = writeln!(
            s,
            "<polyline fill=\"none\" stroke=\"{c}\" stroke-width=\"2\" points=\"{}\"/>",
            line.join(" ")
        );
        for p in &line {
            let (x, y) = p.split_once(',').unwrap_or(("0", "0"));
            let _ = writeln!(s, "<circle cx=\"{x}\" cy=\"{y}\" r=\"3\" fill=\"{c}\"/>");
        }
        let ly = t + 20.0 * (k as f64 + 1.0);
        let _ = writeln!(s, "<line x1=\"{}\" y1=\"{ly}\" x2=\"{}\" y2=\"{ly}\" stroke=\"{c}\" stroke-width=\"2\"/><text x=\"{}\" y=\"{}\">{name}</text>", w - r + 8.0, w - r + 30.0, w - r + 36.0, ly + 4.0);
    }
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(sampler: &str, spp: u32, cpu: f64, relmse: f64, mae: f64, mean: f64) -> Measured {
        Measured {
            sampler: sampler.into(),
            spp,
            threshold: 0.0,
            mean_spp: spp as f64,
            mean,
            seconds: cpu / 2.0,
            cpu_seconds: cpu,
            rmse: relmse.sqrt(),
            relmse,
            mae,
        }
    }

    #[test]
    fn adaptive_reaches_a_uniform_error_where_its_curve_crosses_it() {
        let mut rows = vec![
            row("sobol", 256, 10.0, 1e-4, 0.01, 1.0),
            row("sobol+adaptive", 1024, 2.0, 4e-4, 0.02, 0.9),
            row("sobol+adaptive", 1024, 8.0, 2.5e-5, 0.005, 1.1),
        ];
        // Half way along the log of the error: the CPU time and MAE half way along theirs.
        let r = reach(&rows, "sobol", 256, Metric::RelMse).unwrap();
        assert!(!r.bound);
        assert!((r.fraction - 0.4).abs() < 1e-12, "{}", r.fraction);
        assert!((r.mae - 0.01).abs() < 1e-12 && (r.mean - 1.0).abs() < 1e-12);
        // By RMSE the same point (the square root halves both logs).
        let r = reach(&rows, "sobol", 256, Metric::Rmse).unwrap();
        assert!((r.fraction - 0.4).abs() < 1e-12, "{}", r.fraction);
        // The cheapest adaptive render already below: its own figures, as a bound.
        rows[1].relmse = 5e-5;
        rows[2].relmse = 1e-5;
        let r = reach(&rows, "sobol", 256, Metric::RelMse).unwrap();
        assert!(r.bound && r.fraction == 0.2 && r.mae == 0.02);
        // Never reached, or no adaptive renders: nothing.
        rows[1].relmse = 3e-4;
        rows[2].relmse = 2e-4;
        assert!(reach(&rows, "sobol", 256, Metric::RelMse).is_none());
        assert!(reach(&rows[..1], "sobol", 256, Metric::RelMse).is_none());
    }
}
