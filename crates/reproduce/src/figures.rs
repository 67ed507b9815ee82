//! The figures of the generated section, in `docs/img/` as `reproduce-DATASET-WHAT.{png,svg}`:
//! RMSE against the horizon in seconds with one line per model and a band over seeds (Figure 3),
//! the ablations and the levels the same way, the H-sweep curve (Figure 4(a)), and a prediction
//! of one test sequence by every model (mean ± 2σ).

use std::path::Path;

use mts3_metrics::Report;

use super::Outcome;
use super::plan::Experiment;
use super::tables::{Group, datasets_of, groups};
use mts3_plots::{Chart, Curve, plot_charts, plot_curves};
use mts3_run::error::Result;
use mts3_run::report::{horizon_curve, sequence_of};

/// `(x, mean, std)` of a curve over seeds.
type Band = (Vec<f64>, Vec<f64>, Vec<f64>);

/// Mean and std over seeds of the RMSE at every horizon step, `x` in seconds.
fn rmse_band(reports: &[&Report], dt: f64) -> Band {
    let curves: Vec<(Vec<f64>, Vec<f64>)> = reports
        .iter()
        .map(|r| horizon_curve(r, |s| Some(s.rmse)))
        .collect();
    let len = curves.iter().map(|c| c.0.len()).min().unwrap_or(0);
    let (mut x, mut mean, mut std) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..len {
        let v: Vec<f64> = curves.iter().map(|c| c.1[k]).collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let var = if v.len() > 1 {
            v.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / (v.len() - 1) as f64
        } else {
            0.0
        };
        x.push(curves[0].0[k] * dt);
        mean.push(m);
        std.push(var.sqrt());
    }
    (x, mean, std)
}

/// RMSE vs horizon (seconds) of every group, with hold-last, to `stem`.
fn horizon_figure(title: &str, gs: &[Group<'_>], long: bool, stem: &Path) -> Result<()> {
    let mut bands: Vec<(String, Band)> = Vec::new();
    let mut hold: Option<(Vec<f64>, Vec<f64>)> = None;
    for g in gs {
        let scores = g.scores(long);
        let Some(first) = scores.first() else {
            continue;
        };
        let reports: Vec<&Report> = scores.iter().map(|s| &s.model).collect();
        let band = rmse_band(&reports, first.dt);
        if band.0.is_empty() || band.1.iter().all(|v| !v.is_finite()) {
            continue;
        }
        if hold.is_none() {
            let (x, y) = horizon_curve(&first.hold_last, |s| Some(s.rmse));
            hold = Some((x.iter().map(|x| x * first.dt).collect(), y));
        }
        bands.push((g.variant.to_string(), band));
    }
    if bands.is_empty() {
        return Ok(());
    }
    let mut curves: Vec<Curve<'_>> = bands
        .iter()
        .map(|(label, (x, m, s))| Curve {
            label,
            x,
            y: m,
            band: Some(s),
        })
        .collect();
    if let Some((x, y)) = &hold
        && !x.is_empty()
    {
        curves.push(Curve {
            label: "hold last observation",
            x,
            y,
            band: None,
        });
    }
    // A log axis: a diverging model (RMSE 10⁶) and a good one (0.1) are both readable.
    plot_curves(
        title,
        "horizon [s]",
        "RMSE (log scale)",
        &curves,
        true,
        stem,
    )?;
    Ok(())
}

/// Test sequence 0 of seed 0, first channel: truth and each model's mean ± 2σ, one chart per
/// model.
fn prediction_figure(dataset: &str, gs: &[Group<'_>], stem: &Path) -> Result<()> {
    struct Panel {
        label: String,
        x: Vec<f64>,
        truth: Vec<f64>,
        mean: Vec<f64>,
        band: Vec<f64>,
    }
    let mut panels = Vec::new();
    let mut ylabel = String::new();
    for g in gs {
        let Some(first) = g
            .runs
            .iter()
            .filter_map(|o| o.result.as_ref().ok())
            .find_map(|t| t.first.as_deref())
        else {
            continue;
        };
        let (eval, data) = first;
        let (t_len, n, d) = (data.seq_len(), data.n_sequences(), data.obs_dim());
        let mean = sequence_of(&eval.forecast.mean, t_len, n, d, 0);
        let var = sequence_of(&eval.forecast.var, t_len, n, d, 0);
        let truth = &data.sequence_targets(0)[..t_len * d];
        let dt = data.dt();
        if ylabel.is_empty() {
            ylabel = data.obs_channels().first().map_or(String::new(), |c| {
                if c.unit.is_empty() {
                    c.name.clone()
                } else {
                    format!("{} [{}]", c.name, c.unit)
                }
            });
        }
        let clip = |v: f64| if v.is_finite() { v } else { f64::NAN };
        panels.push(Panel {
            label: g.variant.to_string(),
            x: (0..t_len).map(|t| (t + 1) as f64 * dt).collect(),
            truth: (0..t_len).map(|t| f64::from(truth[t * d])).collect(),
            mean: (0..t_len).map(|t| clip(f64::from(mean[t * d]))).collect(),
            band: (0..t_len)
                .map(|t| clip(2.0 * f64::from(var[t * d]).max(0.0).sqrt()))
                .collect(),
        });
    }
    if panels.is_empty() {
        return Ok(());
    }
    let curves: Vec<[Curve<'_>; 2]> = panels
        .iter()
        .map(|p| {
            [
                Curve {
                    label: "truth",
                    x: &p.x,
                    y: &p.truth,
                    band: None,
                },
                Curve {
                    label: &p.label,
                    x: &p.x,
                    y: &p.mean,
                    band: Some(&p.band),
                },
            ]
        })
        .collect();
    let charts: Vec<Chart<'_>> = panels
        .iter()
        .zip(&curves)
        .map(|(p, c)| Chart {
            title: &p.label,
            x_label: "time [s]",
            y_label: &ylabel,
            curves: c,
            log_y: false,
        })
        .collect();
    // A model whose mean is not finite anywhere has nothing to draw; leave its chart out.
    let charts: Vec<Chart<'_>> = charts
        .into_iter()
        .filter(|c| c.curves[1].y.iter().any(|v| v.is_finite()))
        .collect();
    plot_charts(
        &format!("{dataset}: test sequence 0, seed 0, mean ± 2σ of the first channel"),
        &charts,
        stem,
    )?;
    Ok(())
}

/// Pooled RMSE against H·Δt, mean ± std over seeds.
fn sweep_figure(dataset: &str, gs: &[Group<'_>], stem: &Path) -> Result<()> {
    let (mut x, mut y, mut band) = (Vec::new(), Vec::new(), Vec::new());
    for g in gs {
        let scores = g.scores(false);
        let Some(first) = scores.first() else {
            continue;
        };
        let h = g.runs[0].spec.window as f64;
        let v: Vec<f64> = scores.iter().map(|s| s.model.pooled.rmse).collect();
        let Ok(m) = mts3_metrics::MeanStd::of(&v) else {
            continue;
        };
        if m.mean.is_finite() {
            x.push(h * first.dt);
            y.push(m.mean);
            band.push(m.std);
        }
    }
    if x.is_empty() {
        return Ok(());
    }
    plot_curves(
        &format!("{dataset}: MTS3 against its time scale (mean ± std over seeds)"),
        "H·Δt [s]",
        "RMSE over the horizon (log scale)",
        &[Curve {
            label: crate::plan::STABLE_LABEL,
            x: &x,
            y: &y,
            band: Some(&band),
        }],
        true,
        stem,
    )?;
    Ok(())
}

/// Every figure of `done` into `img`.
pub fn draw(img: &Path, done: &[Outcome]) -> Result<()> {
    for dataset in datasets_of(done, Experiment::Models) {
        let gs = groups(done, Experiment::Models, dataset);
        horizon_figure(
            &format!("{dataset}: RMSE vs horizon (mean ± std over seeds)"),
            &gs,
            false,
            &img.join(format!("reproduce-{dataset}-rmse")),
        )?;
        prediction_figure(
            dataset,
            &gs,
            &img.join(format!("reproduce-{dataset}-prediction")),
        )?;
        if gs.iter().any(|g| !g.scores(true).is_empty()) {
            horizon_figure(
                &format!("{dataset}: long open loop, RMSE vs horizon"),
                &gs,
                true,
                &img.join(format!("reproduce-{dataset}-long")),
            )?;
        }
    }
    for (experiment, name, what) in [
        (Experiment::Ablation, "ablation", "ablations"),
        (Experiment::Levels, "levels", "two and three levels"),
    ] {
        for dataset in datasets_of(done, experiment) {
            let gs = groups(done, experiment, dataset);
            horizon_figure(
                &format!("{dataset}: {what}, RMSE vs horizon"),
                &gs,
                false,
                &img.join(format!("reproduce-{dataset}-{name}")),
            )?;
        }
    }
    for dataset in datasets_of(done, Experiment::HSweep) {
        let gs = groups(done, Experiment::HSweep, dataset);
        sweep_figure(
            dataset,
            &gs,
            &img.join(format!("reproduce-{dataset}-hsweep")),
        )?;
    }
    Ok(())
}
