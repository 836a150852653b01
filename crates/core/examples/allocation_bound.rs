//! How far any per-pixel choice of sample counts can go on a scene: the CPU time an oracle
//! allocation needs to reach the RMSE, and the relative MSE (`bench error`'s: each
//! channel's squared error over `reference^2 + 0.01`), of uniform 256 spp, as a fraction of
//! uniform's; and the least for both the relative MSE and the mean absolute error at once.
//!
//! Adaptive sampling only chooses how many samples each pixel gets. Given each pixel's
//! cost per sample `c` and its error at each stage's sample count, the allocation with the
//! least total cost for a given mean squared error picks, for some multiplier `lam`, the
//! stage minimising `error + lam * c * n` in every pixel (the error weighted by the metric) (a Lagrangian relaxation; exact
//! for this separable problem up to the stage quantisation). Two oracles, both honest (no
//! hindsight on the realisation being scored):
//!
//! - *variance*: the expected error `var / n` from each pixel's sample variance at 1024 spp;
//! - *error curves*: each pixel's measured error at every stage in an independent render
//!   (another seed), averaged over its 3x3 neighbourhood, scored on the default seed.
//!
//! A threshold rule on an error estimate can do no better than an oracle that knows the
//! errors: if the fraction printed is above a target, no estimator reaches it.
//!
//! ```text
//! cargo run --release -p rackfocus-core --example allocation_bound -- scenes/spheres-dof.toml
//! ```
//! It renders a 4096-spp reference and two 1024-spp renders pixel by pixel, on every core.

use rackfocus_core::adaptive::RELATIVE_MSE_EPSILON;
use rackfocus_core::{render_region, Film, Region, Scene};
use rackfocus_scene::{load_scene, Overrides};
use rayon::prelude::*;
use std::time::Instant;

/// The stages of the default adaptive schedule up to 1024 spp.
const STAGES: [u64; 6] = [32, 64, 128, 256, 512, 1024];
const UNIFORM: usize = 3; // 256 spp
const REFERENCE_SPP: u64 = 4096;

/// What one pixel's renders measured.
struct Measured {
    reference: [f32; 3],
    /// The pixel's mean at each stage, in the scored render and in the independent one.
    means: [[f32; 3]; 6],
    means_other: [[f32; 3]; 6],
    /// Sample variance of each channel at 1024 spp.
    var: [f64; 3],
    /// Seconds per sample.
    cost: f64,
}

struct Pixel {
    /// Error (summed over channels, weighted by the metric) against the reference at each
    /// stage.
    err: [f64; 6],
    /// The same for the independent render.
    err_other: [f64; 6],
    /// Sample variance summed over channels (weighted by the metric) at 1024 spp.
    var: f64,
    cost: f64,
}

impl Measured {
    /// The pixel's errors by a metric whose weight of a channel depends on the reference.
    fn score(&self, weight: impl Fn(f32) -> f64) -> Pixel {
        let err = |means: &[[f32; 3]; 6]| {
            means.map(|m| {
                (0..3)
                    .map(|c| {
                        ((m[c] - self.reference[c]) as f64).powi(2) * weight(self.reference[c])
                    })
                    .sum()
            })
        };
        Pixel {
            err: err(&self.means),
            err_other: err(&self.means_other),
            var: (0..3)
                .map(|c| self.var[c] * weight(self.reference[c]))
                .sum(),
            cost: self.cost,
        }
    }

    /// The pixel's absolute error (channels summed) at each stage.
    fn abs_errors(&self) -> [f64; 6] {
        self.means.map(|m| {
            (0..3)
                .map(|c| ((m[c] - self.reference[c]) as f64).abs())
                .sum()
        })
    }

    /// The expected absolute error of the pixel's mean at each stage from its variance
    /// (a normal error: sqrt(2 / pi) standard errors).
    fn expected_abs(&self) -> [f64; 6] {
        STAGES.map(|n| {
            (0..3)
                .map(|c| (2.0 / std::f64::consts::PI * self.var[c] / n as f64).sqrt())
                .sum()
        })
    }
}

fn one_pixel(x: u32, y: u32, r: u64) -> Region {
    Region {
        x0: x,
        y0: y,
        width: 1,
        height: 1,
        s0: 0,
        s1: r,
    }
}

/// The pixel's mean at every stage of `scene`, and its film.
fn stage_means(scene: &Scene, x: u32, y: u32) -> ([[f32; 3]; 6], Film) {
    let mut film: Option<Film> = None;
    let mut means = [[0.0; 3]; 6];
    let mut s0 = 0;
    for (k, &n) in STAGES.iter().enumerate() {
        let region = Region {
            s0,
            ..one_pixel(x, y, n)
        };
        let (f, _) = render_region(scene, 0, &region, None);
        let film = match film.as_mut() {
            Some(g) => {
                g.merge(&f);
                g
            }
            None => film.insert(f),
        };
        s0 = n;
        means[k] = film.pixels[0].mean();
    }
    (means, film.expect("six stages"))
}

fn measure(scenes: &[Scene; 3], x: u32, y: u32) -> Measured {
    let [scene, other, reference] = scenes;
    let (rf, _) = render_region(reference, 0, &one_pixel(x, y, REFERENCE_SPP), None);
    let t = Instant::now();
    let (means, film) = stage_means(scene, x, y);
    let cost = t.elapsed().as_secs_f64() / STAGES[5] as f64;
    let (means_other, _) = stage_means(other, x, y);
    Measured {
        reference: rf.pixels[0].mean(),
        means,
        means_other,
        var: film.pixels[0].variance(),
        cost,
    }
}

/// The cheapest allocation whose mean squared error is at most `target`, choosing each
/// pixel's stage by `predicted` and scoring it by the pixel's real errors: its cost.
fn cheapest(px: &[Pixel], predicted: &[[f64; 6]], target: f64) -> f64 {
    let pick = |lam: f64| {
        let (mut mse, mut cost) = (0.0, 0.0);
        for (p, e) in px.iter().zip(predicted) {
            let score = |k: usize| e[k] + lam * p.cost * STAGES[k] as f64;
            let k = (0..STAGES.len())
                .min_by(|&a, &b| score(a).total_cmp(&score(b)))
                .unwrap_or(0);
            mse += p.err[k];
            cost += p.cost * STAGES[k] as f64;
        }
        (mse / px.len() as f64, cost)
    };
    // The error falls as lam does; bisect on a log scale for the largest lam that meets
    // the target.
    let (mut lo, mut hi) = (1e-12f64, 1e9f64);
    for _ in 0..200 {
        let mid = (lo * hi).sqrt();
        if pick(mid).0 > target {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    pick(lo).1
}

/// The cheapest allocation whose relative MSE and mean absolute error are both at most the
/// targets (uniform 256 spp's): each pixel's stage minimises `rel + mu * abs + lam * cost`
/// by the predictions, for `mu` on a grid and `lam` bisected to meet the relative MSE; the
/// least cost of those that meet the mean absolute error too, or of uniform with the
/// pixels without variance at the first stage (which meets both) when none is cheaper.
fn cheapest_both(
    px: &[Pixel],
    abs: &[[f64; 6]],
    predicted: (&[[f64; 6]], &[[f64; 6]]),
    targets: (f64, f64),
) -> f64 {
    let n = px.len() as f64;
    let pick = |mu: f64, lam: f64| {
        let (mut rel, mut ae, mut cost) = (0.0, 0.0, 0.0);
        for (((p, a), r), e) in px.iter().zip(abs).zip(predicted.0).zip(predicted.1) {
            let score = |k: usize| r[k] + mu * e[k] + lam * p.cost * STAGES[k] as f64;
            let k = (0..STAGES.len())
                .min_by(|&a, &b| score(a).total_cmp(&score(b)))
                .unwrap_or(0);
            rel += p.err[k];
            ae += a[k];
            cost += p.cost * STAGES[k] as f64;
        }
        (rel / n, ae / n, cost)
    };
    let mut best: f64 = px
        .iter()
        .map(|p| p.cost * STAGES[if p.var == 0.0 { 0 } else { UNIFORM }] as f64)
        .sum();
    for i in 0..=40 {
        let mu = if i == 0 {
            0.0
        } else {
            1e-5 * libm::pow(10.0, i as f64 / 5.0)
        };
        let (mut lo, mut hi) = (1e-12f64, 1e9f64);
        for _ in 0..80 {
            let mid = (lo * hi).sqrt();
            if pick(mu, mid).0 > targets.0 {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        let (rel, abs, cost) = pick(mu, lo);
        if rel <= targets.0 && abs <= targets.1 {
            best = best.min(cost);
        }
    }
    best
}

/// Each pixel's expected error at each stage from its variance.
fn by_variance(px: &[Pixel]) -> Vec<[f64; 6]> {
    px.iter()
        .map(|p| STAGES.map(|s| p.var / s as f64))
        .collect()
}

/// Each pixel's stage errors averaged over its 3x3 neighbourhood inside the image.
fn smoothed(px: &[Pixel], w: usize, h: usize) -> Vec<[f64; 6]> {
    let mut out = vec![[0.0; 6]; px.len()];
    for y in 0..h {
        for x in 0..w {
            let mut n = 0.0;
            for yy in y.saturating_sub(1)..(y + 2).min(h) {
                for xx in x.saturating_sub(1)..(x + 2).min(w) {
                    n += 1.0;
                    let o = &mut out[y * w + x];
                    for (e, p) in o.iter_mut().zip(&px[yy * w + xx].err_other) {
                        *e += p;
                    }
                }
            }
            out[y * w + x].iter_mut().for_each(|e| *e /= n);
        }
    }
    out
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: allocation_bound SCENE.toml")?;
    let path = std::path::Path::new(&path);
    let with_seed = |seed| {
        let ov = Overrides {
            seed,
            ..Default::default()
        };
        load_scene(path, &ov)
    };
    let scenes = [
        with_seed(None)?,
        with_seed(Some(0x5eed_0001))?,
        with_seed(Some(0x5eed_0002))?,
    ];
    let (w, h) = (scenes[0].settings.width, scenes[0].settings.height);
    let measured: Vec<Measured> = (0..w * h)
        .into_par_iter()
        .map(|i| measure(&scenes, i % w, i / w))
        .collect();
    println!("scene: {}", path.display());
    println!("pixels: {w}x{h}, reference {REFERENCE_SPP} spp, stages {STAGES:?}");
    let squared: Vec<Pixel> = measured.iter().map(|m| m.score(|_| 1.0)).collect();
    let n = squared.len() as f64;
    let uniform = squared.iter().map(|p| p.cost).sum::<f64>() * STAGES[UNIFORM] as f64;
    let flat: Vec<&Pixel> = squared.iter().filter(|p| p.var == 0.0).collect();
    println!(
        "pixels without variance: {:.1}%, their share of uniform CPU time: {:.1}%",
        100.0 * flat.len() as f64 / n,
        100.0 * flat.iter().map(|p| p.cost).sum::<f64>() * STAGES[UNIFORM] as f64 / uniform
    );
    let relative: Vec<Pixel> = measured
        .iter()
        .map(|m| m.score(|r| 1.0 / ((r as f64).powi(2) + RELATIVE_MSE_EPSILON)))
        .collect();
    for (name, px) in [("RMSE", &squared), ("relative MSE", &relative)] {
        let target = px.iter().map(|p| p.err[UNIFORM]).sum::<f64>() / n;
        let by_var = by_variance(px);
        let by_curve = smoothed(px, w as usize, h as usize);
        let shown = if name == "RMSE" {
            (target / 3.0).sqrt()
        } else {
            target / 3.0
        };
        println!("uniform 256 spp {name}: {shown:.6}");
        println!(
            "  variance oracle: {:.3} of uniform's CPU time",
            cheapest(px, &by_var, target) / uniform
        );
        println!(
            "  error-curve oracle: {:.3} of uniform's CPU time",
            cheapest(px, &by_curve, target) / uniform
        );
    }
    // Both at once: the relative MSE and the mean absolute error at most uniform's.
    let abs: Vec<[f64; 6]> = measured.iter().map(Measured::abs_errors).collect();
    let targets = (
        relative.iter().map(|p| p.err[UNIFORM]).sum::<f64>() / n,
        abs.iter().map(|a| a[UNIFORM]).sum::<f64>() / n,
    );
    let abs_pred: Vec<[f64; 6]> = measured.iter().map(Measured::expected_abs).collect();
    println!(
        "uniform 256 spp mean absolute error: {:.6}, with its relative MSE",
        targets.1 / 3.0
    );
    let predicted = (by_variance(&relative), abs_pred);
    println!(
        "  variance oracle, both at most uniform's: {:.3} of uniform's CPU time",
        cheapest_both(&relative, &abs, (&predicted.0, &predicted.1), targets) / uniform
    );
    Ok(())
}
