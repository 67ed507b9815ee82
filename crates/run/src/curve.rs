//! A run's learning curve (`mts3 train --curve`, [`RunOptions::curve_s`](crate::run::RunOptions)):
//! at each training time asked for, the best model so far is scored on the test split as a run
//! with that budget would select and score it, into `curve.csv`; the scoring's time is taken off
//! the training clock.

use std::time::Instant;

use mts3_data::Dataset;
use mts3_train::{StopReason, Training};

use crate::atomic::write_atomic;
use crate::error::{Error, Result};
use crate::model::Model;
use crate::run::{Saved, calibrate, score_on};
use crate::run_folder::{CHECKPOINT_FILE, CURVE_FILE};

/// The header of `curve.csv`.
pub const CURVE_HEADER: &str = "training_s,epoch,selected_epoch,test_rmse,test_rmse_normalized,\
test_nll,test_coverage_90,diverged_at_horizon_step";

/// The fields of a `curve.csv` line after its training seconds: the test scores of the best
/// model so far (the run folder's checkpoint), after epoch `epoch` with `selected` the best so
/// far (both numbered from 0 here, from 1 in the file, as in metrics.csv).
fn curve_scores(
    saved: &Saved<'_>,
    test: &Dataset,
    epoch: usize,
    selected: usize,
) -> Result<String> {
    let cfg = saved.cfg;
    let mut model = Model::load(&saved.dir.join(CHECKPOINT_FILE))?;
    if cfg.eval.calibrate {
        calibrate(&mut model, saved.validation, cfg)?;
    }
    // A forecast that leaves the bounds is this point's result (its column), not a warning.
    let (e, _) = crate::warnings::collect(|| score_on(&model, test, cfg));
    let r = e?.model;
    let p = &r.pooled;
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    let cov90 = cfg
        .eval
        .coverage_levels
        .iter()
        .position(|&l| (l - 0.9).abs() < 1e-12)
        .and_then(|i| p.coverage.as_ref().map(|c| c[i]));
    Ok(format!(
        "{},{},{},{},{},{},{}",
        epoch + 1,
        selected + 1,
        p.rmse,
        opt(p.rmse_normalized),
        opt(p.nll),
        opt(cov90),
        r.diverged
            .as_ref()
            .map_or(String::new(), |d| d.horizon_step.to_string()),
    ))
}

/// Scores the points of `curve_s` (training seconds) that the last epoch crossed (after the
/// previous epoch's training seconds, up to this one's), appends them to `curve.csv`, and takes
/// the time it took off the training clock. Several points crossed by one epoch share one
/// scoring: the same model.
pub(crate) fn score_curve_points(
    training: &mut Training,
    saved: &Saved<'_>,
    curve_s: &[f64],
) -> Result<()> {
    let Some(test) = saved.test else {
        return Ok(());
    };
    let logs = training.logs();
    let Some(last) = logs.last() else {
        return Ok(());
    };
    let before = logs.iter().rev().nth(1).map_or(0.0, |l| l.elapsed_s);
    // A run that converged (patience) or trained all its epochs has its final model: a run with
    // any later budget would select the same one, so the points beyond its end are this one.
    // A time budget's end says nothing of the model a longer budget would train.
    let converged = training.is_done()
        && matches!(
            training.stop_reason(),
            StopReason::Patience | StopReason::EpochLimit
        );
    let points: Vec<f64> = curve_s
        .iter()
        .copied()
        .filter(|&p| p > before && (p <= last.elapsed_s || converged))
        .collect();
    if points.is_empty() {
        return Ok(());
    }
    let start = Instant::now();
    let (epoch, selected) = (last.epoch, training.best_epoch());
    let path = saved.dir.join(CURVE_FILE);
    let mut text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => format!("{CURVE_HEADER}\n"),
        Err(e) => return Err(Error::io(&path, e)),
    };
    let scores = curve_scores(saved, test, epoch, selected)?;
    for p in points {
        text.push_str(&format!("{p},{scores}\n"));
    }
    write_atomic(&path, text.as_bytes())?;
    training.exclude_seconds(start.elapsed().as_secs_f64());
    Ok(())
}
