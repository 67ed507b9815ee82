//! The figures of a run: long-horizon predictions of test sequences, error versus horizon, and
//! training curves (PNG and SVG each).

use std::path::Path;

use mts3_data::Dataset;
use mts3_metrics::{Report, Scores};
use mts3_train::TrainReport;

use crate::config::RunConfig;
use crate::error::Result;
use crate::eval::Evaluation;
use crate::model::Model;
use mts3_plots::{Curve, PredictionPlot, plot_curves, plot_prediction};

/// `(x, y)` points of a curve.
type Series = (Vec<f64>, Vec<f64>);

/// Sequence `j` of a time-major `T × N × D` buffer, as `T × D`.
pub fn sequence_of(buf: &[f32], steps: usize, n: usize, d: usize, j: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(steps * d);
    for t in 0..steps {
        out.extend_from_slice(&buf[(t * n + j) * d..(t * n + j + 1) * d]);
    }
    out
}

/// A per-horizon-step curve of `metric` from a report (steps 1, 2, …; missing steps skipped).
pub fn horizon_curve(report: &Report, metric: impl Fn(&Scores) -> Option<f64>) -> Series {
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for (k, s) in report.per_step.iter().enumerate() {
        if let Some(v) = s.as_ref().and_then(&metric)
            && v.is_finite()
        {
            x.push((k + 1) as f64);
            y.push(v);
        }
    }
    (x, y)
}

/// One model's predictions to draw next to the main model's.
#[derive(Debug, Clone, Copy)]
pub struct Baseline<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Means in the data's units, time-major `T × N × D` like [`Evaluation::forecast`].
    pub mean: &'a [f32],
}

/// Draws the prediction of test sequence `j`: ground truth, the model's mean ± 2σ, the baselines'
/// means, and the observed context.
pub fn plot_sequence(
    stem: &Path,
    title: &str,
    test: &Dataset,
    eval: &Evaluation,
    baselines: &[Baseline<'_>],
    j: usize,
) -> Result<()> {
    let (t_len, n, d) = (test.seq_len(), test.n_sequences(), test.obs_dim());
    let truth = test.sequence_targets(j)[..t_len * d].to_vec();
    let mean = sequence_of(&eval.forecast.mean, t_len, n, d, j);
    let var = sequence_of(&eval.forecast.var, t_len, n, d, j);
    let others: Vec<Vec<f32>> = baselines
        .iter()
        .map(|b| sequence_of(b.mean, t_len, n, d, j))
        .collect();
    let named: Vec<(&str, &[f32])> = baselines
        .iter()
        .zip(&others)
        .map(|(b, v)| (b.label, v.as_slice()))
        .collect();
    // The evaluation's channels: the model's names, whatever the scored file called them.
    let names: Vec<String> = eval
        .channels
        .iter()
        .map(mts3_data::Channel::label)
        .collect();
    plot_prediction(
        &PredictionPlot {
            title,
            channel_names: &names,
            dt: test.dt(),
            context: eval.context,
            truth: &truth,
            mean: &mean,
            var: &var,
            baselines: &named,
        },
        stem,
    )?;
    Ok(())
}

/// RMSE and NLL versus horizon step of several evaluations (label, report). The RMSE pools the
/// channels, so it is drawn in normalized units (a report without them, from an older file, in
/// its stored ones).
pub fn plot_horizon(dir: &Path, title: &str, models: &[(&str, &Report)]) -> Result<()> {
    let rmse = |s: &Scores| s.rmse_normalized.or(Some(s.rmse));
    plot_horizon_metric(
        dir,
        title,
        models,
        ("RMSE", crate::run_folder::HORIZON_RMSE_FIGURE),
        rmse,
    )?;
    plot_horizon_metric(
        dir,
        title,
        models,
        ("NLL", crate::run_folder::HORIZON_NLL_FIGURE),
        |s| s.nll,
    )
}

/// One metric of [`plot_horizon`] (`name`, file `stem`), a curve per model that has a point:
/// a model whose forecast left the rollout bounds at its first predicted step has none, so its
/// curve is left out (its tables say why), and with no curve at all, so is the figure.
fn plot_horizon_metric(
    dir: &Path,
    title: &str,
    models: &[(&str, &Report)],
    (name, stem): (&str, &str),
    metric: impl Fn(&Scores) -> Option<f64> + Copy,
) -> Result<()> {
    let series: Vec<(&str, Series)> = models
        .iter()
        .map(|(label, r)| (*label, horizon_curve(r, metric)))
        .filter(|(_, (x, _))| !x.is_empty())
        .collect();
    if series.is_empty() {
        return Ok(());
    }
    let curves: Vec<Curve<'_>> = series
        .iter()
        .map(|(label, (x, y))| Curve {
            label,
            x,
            y,
            band: None,
        })
        .collect();
    plot_curves(
        &format!("{title}: {name} vs horizon"),
        "horizon step",
        &format!("{name} (normalized)"),
        &curves,
        false,
        &dir.join(stem),
    )?;
    Ok(())
}

/// Training and validation NLL per epoch.
pub fn plot_training(dir: &Path, title: &str, report: &TrainReport) -> Result<()> {
    // Epochs are numbered from 1 wherever a user reads them.
    let x: Vec<f64> = report.epochs.iter().map(|e| (e.epoch + 1) as f64).collect();
    let train: Vec<f64> = report.epochs.iter().map(|e| e.train_nll).collect();
    let val: Vec<f64> = report.epochs.iter().map(|e| e.val_nll).collect();
    plot_curves(
        &format!("{title}: training"),
        "epoch",
        "NLL (normalized)",
        &[
            Curve {
                label: "training loss (masked)",
                x: &x,
                y: &train,
                band: None,
            },
            Curve {
                label: "validation long-horizon NLL",
                x: &x,
                y: &val,
                band: None,
            },
        ],
        false,
        &dir.join(crate::run_folder::TRAINING_FIGURE),
    )?;
    Ok(())
}

/// Every figure of a finished run.
pub fn plot_run(
    dir: &Path,
    title: &str,
    model: &Model,
    test: &Dataset,
    eval: &Evaluation,
    report: &TrainReport,
    cfg: &RunConfig,
) -> Result<()> {
    let hold = [Baseline {
        label: "hold last observation",
        mean: &eval.hold,
    }];
    for j in 0..cfg.eval.plot_sequences.min(test.n_sequences()) {
        let stem = if j == 0 {
            dir.join(crate::run_folder::PREDICTION_FIGURE)
        } else {
            dir.join(format!("prediction-{j}"))
        };
        plot_sequence(
            &stem,
            &format!("{title}: test sequence {j}"),
            test,
            eval,
            &hold,
            j,
        )?;
    }
    plot_horizon(
        dir,
        title,
        &[
            (
                crate::network::display_name(model.forecaster().kind()),
                &eval.model,
            ),
            ("hold last observation", &eval.hold_last),
        ],
    )?;
    plot_training(dir, title, report)
}

/// The figure of `mts3 control`: the first (up to 3) episodes, one chart each, every
/// controller's closed-loop trajectory — the path in the maze, or the joints' distance to
/// their target over time for the arm — and the goal, to `STEM.png` and `STEM.svg`.
///
/// # Errors
/// The plotter's, e.g. a file that cannot be written.
pub fn plot_control(
    task: &mts3_sim::Task,
    reports: &[crate::control::ControlReport],
    stem: &Path,
) -> Result<()> {
    let d = task.spec().obs_dim();
    let dt = 1.0 / task.spec().rate_hz;
    let episodes = reports
        .iter()
        .map(|r| r.episodes.len())
        .min()
        .unwrap_or(0)
        .min(3);
    let maze = task.name() == mts3_sim::tasks::maze_goal::NAME;
    let mut series: Vec<Vec<(String, Series)>> = Vec::new();
    for e in 0..episodes {
        let mut lines = Vec::new();
        for r in reports {
            let ep = &r.episodes[e];
            let rows = ep.observations.chunks_exact(d);
            let line: Series = if maze {
                rows.map(|o| (f64::from(o[0]), f64::from(o[1]))).unzip()
            } else {
                rows.enumerate()
                    .map(|(t, o)| {
                        let err = (o[0] - ep.goal[0]).hypot(o[1] - ep.goal[1]);
                        (t as f64 * dt, f64::from(err))
                    })
                    .unzip()
            };
            lines.push((r.label.clone(), line));
        }
        if let Some(r) = reports.first() {
            let g = r.episodes[e].goal;
            let goal: Series = if maze {
                (vec![f64::from(g[0])], vec![f64::from(g[1])])
            } else {
                let end = task.steps() as f64 * dt;
                (vec![0.0, end], vec![0.1, 0.1])
            };
            let name = if maze {
                "goal"
            } else {
                "success bound (0.1 rad)"
            };
            lines.push((name.to_string(), goal));
        }
        series.push(lines);
    }
    let titles: Vec<String> = (0..episodes).map(|e| format!("episode {e}")).collect();
    let curves: Vec<Vec<Curve<'_>>> = series
        .iter()
        .map(|lines| {
            lines
                .iter()
                .map(|(label, (x, y))| Curve {
                    label,
                    x,
                    y,
                    band: None,
                })
                .collect()
        })
        .collect();
    let (x_label, y_label) = if maze {
        ("x [m]", "y [m]")
    } else {
        ("time [s]", "|q − q*| [rad]")
    };
    let charts: Vec<mts3_plots::Chart<'_>> = curves
        .iter()
        .zip(&titles)
        .map(|(c, title)| mts3_plots::Chart {
            title,
            x_label,
            y_label,
            curves: c,
            log_y: false,
        })
        .collect();
    mts3_plots::plot_charts(
        &format!("{}: closed-loop trajectories", task.name()),
        &charts,
        stem,
    )?;
    Ok(())
}
