//! Draws every kind of figure of `mts3_plots` from synthetic data, to look at them.
//!
//! `cargo run -p mts3-plots --release --example plots -- OUTDIR` (prints each PNG's path and the time
//! to render and write both files).

use std::path::{Path, PathBuf};
use std::time::Instant;

use mts3_plots::{Chart, Curve, PredictionPlot, plot_charts, plot_curves, plot_prediction};

/// Deterministic noise in `[-1, 1)` (xorshift, seeded), so the pictures are reproducible.
struct Noise(u64);

impl Noise {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }
}

/// A `T × D` trajectory at 250 Hz, its MTS3-like prediction (drifting slowly after the
/// context, variance growing), and a hold-last baseline.
fn synthetic(t: usize, d: usize, context: usize, seed: u64) -> [Vec<f32>; 4] {
    let mut noise = Noise(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let dt = 0.004f32;
    let mut truth = vec![0f32; t * d];
    let mut mean = vec![0f32; t * d];
    let mut var = vec![0f32; t * d];
    let mut hold = vec![0f32; t * d];
    for c in 0..d {
        let (f, a, phase) = (0.3 + 0.17 * c as f32, 0.5 + 0.1 * c as f32, c as f32);
        for s in 0..t {
            let time = s as f32 * dt;
            let v = a * (2.0 * std::f32::consts::PI * f * time + phase).sin()
                + 0.3 * a * (7.0 * time + 2.0 * phase).cos();
            truth[s * d + c] = v + 0.01 * noise.next();
            let ahead = s.saturating_sub(context) as f32 * dt;
            mean[s * d + c] = v + 0.04 * ahead * (1.3 * time).sin() + 0.004 * noise.next();
            var[s * d + c] = 1e-4 + 2e-3 * ahead;
        }
        for s in 0..t {
            let last = s.min(context.saturating_sub(1));
            hold[s * d + c] = truth[last * d + c];
        }
    }
    [truth, mean, var, hold]
}

type AnyResult<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> AnyResult<()> {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "plots".into()));
    std::fs::create_dir_all(&out)?;
    plot_predictions(&out)?;
    plot_horizon_curves(&out)?;
    plot_training(&out)?;
    Ok(())
}

/// Prints the PNG's path of a figure and the time since `started`.
fn print_written(files: &[PathBuf; 2], started: Instant) {
    println!(
        "{} ({:.0} ms)",
        files[0].display(),
        started.elapsed().as_secs_f64() * 1e3
    );
}

/// Long-horizon predictions with 1, 4, 7 and 12 channels.
fn plot_predictions(out: &Path) -> AnyResult<()> {
    for (d, t) in [(1, 1500), (4, 1500), (7, 1500), (12, 2500)] {
        let context = t * 2 / 5;
        let [truth, mean, var, hold] = synthetic(t, d, context, d as u64);
        let names: Vec<String> = (1..=d).map(|j| format!("joint {j} [rad]")).collect();
        let baselines: &[(&str, &[f32])] = &[("hold last observation", &hold)];
        let title = format!("MTS3 long-horizon prediction, {d} channels (synthetic)");
        let started = Instant::now();
        let files = plot_prediction(
            &PredictionPlot {
                title: &title,
                channel_names: &names,
                dt: 0.004,
                context,
                truth: &truth,
                mean: &mean,
                var: &var,
                baselines,
            },
            &out.join(format!("prediction-d{d}")),
        )?;
        print_written(&files, started);
    }
    Ok(())
}

/// RMSE and NLL versus horizon, mean ± std over 3 seeds, three models: one figure of RMSE, one
/// of both side by side.
fn plot_horizon_curves(out: &Path) -> AnyResult<()> {
    let horizon: Vec<f64> = (1..=12).map(|k| k as f64 * 0.5).collect();
    let curve = |base: f64, growth: f64| -> Vec<f64> {
        horizon.iter().map(|h| base + growth * h).collect()
    };
    let rmse = [curve(0.01, 0.004), curve(0.02, 0.012), curve(0.05, 0.06)];
    let nll = [curve(-12.0, 0.6), curve(-9.0, 1.5), curve(-2.0, 2.5)];
    let std: Vec<Vec<f64>> = rmse
        .iter()
        .map(|r| r.iter().map(|v| 0.15 * v).collect())
        .collect();
    let nll_std = vec![0.4; horizon.len()];
    let labels = ["MTS3", "MTS3 without the slow scale", "GRU"];
    let rmse_curves: Vec<Curve> = (0..3)
        .map(|i| Curve {
            label: labels[i],
            x: &horizon,
            y: &rmse[i],
            band: Some(&std[i]),
        })
        .collect();
    let nll_curves: Vec<Curve> = (0..3)
        .map(|i| Curve {
            label: labels[i],
            x: &horizon,
            y: &nll[i],
            band: Some(&nll_std),
        })
        .collect();
    let started = Instant::now();
    let files = plot_curves(
        "RMSE versus horizon (mean ± std over 3 seeds)",
        "horizon [s]",
        "RMSE [rad]",
        &rmse_curves,
        false,
        &out.join("rmse"),
    )?;
    print_written(&files, started);
    let started = Instant::now();
    let files = plot_charts(
        "Long-horizon prediction on the Schunk arm (synthetic numbers)",
        &[
            Chart {
                title: "RMSE",
                x_label: "horizon [s]",
                y_label: "RMSE [rad]",
                curves: &rmse_curves,
                log_y: true,
            },
            Chart {
                title: "NLL",
                x_label: "horizon [s]",
                y_label: "NLL per step",
                curves: &nll_curves,
                log_y: false,
            },
        ],
        &out.join("rmse-nll"),
    )?;
    print_written(&files, started);
    Ok(())
}

/// Training curves: 200 epochs, a validation NaN at epoch 120 (a diverged evaluation).
fn plot_training(out: &Path) -> AnyResult<()> {
    let epochs: Vec<f64> = (1..=200).map(f64::from).collect();
    let mut noise = Noise(7);
    let train: Vec<f64> = epochs
        .iter()
        .map(|e| 40.0 * (-e / 30.0).exp() + 2.0 + 0.3 * f64::from(noise.next()))
        .collect();
    let mut valid: Vec<f64> = epochs
        .iter()
        .map(|e| 45.0 * (-e / 32.0).exp() + 2.6 + 0.5 * f64::from(noise.next()))
        .collect();
    valid[119] = f64::NAN;
    let started = Instant::now();
    let files = plot_curves(
        "Training (synthetic)",
        "epoch",
        "NLL + 14 (shifted positive for the log axis)",
        &[
            Curve {
                label: "train",
                x: &epochs,
                y: &train,
                band: None,
            },
            Curve {
                label: "validation",
                x: &epochs,
                y: &valid,
                band: None,
            },
        ],
        true,
        &out.join("training"),
    )?;
    print_written(&files, started);
    Ok(())
}
