//! The bounds every open-loop prediction is held to (docs/math.md (M50)): finite, means within
//! [`ROLLOUT_MEAN_BOUND`] and variances within [`ROLLOUT_VAR_BOUND`] in normalized units, and
//! the check that names the first step and sequence beyond them. Every forecaster's prediction
//! passes it ([`Forecaster::predict_with`](crate::Forecaster::predict_with)); MTS3 checks its
//! latent beliefs with it too.

use mts3_kernels::Real;
use mts3_nn::{Tape, Var};

use crate::error::{ModelError, Result};

/// Largest plausible `|mean|` of an open-loop prediction, in normalized units (the data's
/// standard deviations): a million standard deviations is no forecast of any data this model was
/// trained on. Beyond it [`predict`](crate::predict()) stops with [`ModelError::RolloutDiverged`] instead of
/// returning values such as 7·10³² (docs/math.md (M50)). MTS3's latent beliefs are held to the same bound.
pub const ROLLOUT_MEAN_BOUND: f64 = 1e6;

/// Largest plausible variance (or, in a latent belief, `|covariance|`) of an open-loop
/// prediction, in normalized units: [`ROLLOUT_MEAN_BOUND`] squared.
pub const ROLLOUT_VAR_BOUND: f64 = 1e12;

/// The first row of `mean` (`width_mean` values a row) or `var` (`width_var`) whose value is not
/// finite or beyond [`ROLLOUT_MEAN_BOUND`] / [`ROLLOUT_VAR_BOUND`], with the value in words.
pub fn first_implausible<T: Real>(
    mean: &[T],
    width_mean: usize,
    var: &[T],
    width_var: usize,
) -> Option<(usize, String)> {
    match (
        first_beyond(mean, width_mean, ROLLOUT_MEAN_BOUND, "mean"),
        first_beyond(var, width_var, ROLLOUT_VAR_BOUND, "variance"),
    ) {
        (Some(a), Some(b)) => Some(if b.0 < a.0 { b } else { a }),
        (a, b) => a.or(b),
    }
}

/// The first row of `buf` (`width` values a row) with a value that is NaN or whose magnitude
/// exceeds `bound` (infinity always does), with that `what` (`"mean"`) in words.
pub fn first_beyond<T: Real>(
    buf: &[T],
    width: usize,
    bound: f64,
    what: &str,
) -> Option<(usize, String)> {
    let to = |v: T| v.to_f64();
    // The common case first, in `T` and without an early exit, so that it vectorizes (the
    // filters check every belief they make): every value within `lo`, a finite `T` below
    // `bound` (and below `f32::MAX`, so that a finiteness-only check stays finite in `f32`).
    // NaN and ±∞ fail it. Only then the exact scan, in f64, for the first value beyond.
    let lo = T::from_f64(bound.min(f64::from(f32::MAX)) * (1.0 - 1.0 / 1_048_576.0));
    if buf.iter().fold(true, |ok, &v| ok & (v <= lo) & (-v <= lo)) {
        return None;
    }
    buf.iter()
        .position(|&v| to(v).is_nan() || to(v).abs() > bound)
        .map(|i| {
            let v = to(buf[i]);
            let words = if v.is_finite() {
                format!("{what} {v:.2e} beyond ±{bound:e} (normalized units)")
            } else {
                format!("{what} {v} (NaN or infinity)")
            };
            (i / width.max(1), words)
        })
}

/// Checks a forecast recorded on `tape` (`mean`, `var`: `T·B × D`, time-major) against the
/// bounds of [`first_implausible`]: the check every forecaster's prediction passes
/// ([`Forecaster::predict_with`](crate::Forecaster::predict_with)).
///
/// # Errors
/// [`ModelError::RolloutDiverged`] naming the first step and sequence, `level` being where the
/// value was seen.
pub fn check_rollout<T: Real>(
    tape: &Tape<T>,
    (mean, var): (Var, Var),
    batch: usize,
    steps: usize,
    level: &str,
) -> Result<()> {
    let (m, v) = (tape.value(mean)?, tape.value(var)?);
    let d = m.cols();
    if let Some((row, value)) = first_implausible(m.as_slice(), d, v.as_slice(), v.cols()) {
        return Err(ModelError::RolloutDiverged {
            level: level.to_string(),
            step: row / batch.max(1),
            steps,
            sequence: row % batch.max(1),
            value,
        });
    }
    Ok(())
}
