//! The bounds every open-loop prediction is held to (docs/math.md (M50)): finite, means within
//! [`ROLLOUT_MEAN_BOUND`] and variances within [`ROLLOUT_VAR_BOUND`] in normalized units, and
//! the check that names the first step and sequence beyond them. Every forecaster's prediction
//! passes it ([`Forecaster::predict_with`](crate::Forecaster::predict_with)); MTS3 checks its
//! latent beliefs with it too.

use mts3_kernels::Real;
use std::sync::{Arc, OnceLock};

use mts3_nn::{NnError, Tape, Var};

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

/// Where a filter op's recurrence first produced a NaN or infinity — or, for a prediction, a
/// belief beyond the rollout bounds ([`Divergence::within`]) — and stopped: the window (slow op)
/// or step (fast op), the batch row and the value in words; read by the model to name the step
/// and level in its error ([`ModelError::RolloutDiverged`]). The tape's own check would
/// only say which op, and only at the end of the recurrence. Clones share the record.
#[derive(Debug, Clone, Default)]
pub struct Divergence {
    /// `(mean, variance)` bounds; `None`: finiteness only (training).
    bounds: Option<(f64, f64)>,
    first: Arc<OnceLock<(usize, usize, String)>>,
}

impl Divergence {
    /// A record that also stops at a belief beyond `|mean| > mean_bound` or
    /// `|covariance| > var_bound` (an open-loop prediction: `mts3_ssm::Mts3::trace_prediction_with`).
    pub fn within(mean_bound: f64, var_bound: f64) -> Self {
        Self {
            bounds: Some((mean_bound, var_bound)),
            first: Arc::default(),
        }
    }

    /// The first window or step out of range, its batch row and the value, if the op stopped.
    pub fn get(&self) -> Option<(usize, usize, String)> {
        self.first.get().cloned()
    }

    /// Checks window or step `at`'s beliefs (`means` and `covs`, each `B × width` with its
    /// width); at the first row out of range records it and returns the tape's non-finite
    /// error, so that callers that score predictions still see an overflow
    /// (`NnError::is_non_finite`).
    pub fn check<T: Real>(
        &self,
        op: &'static str,
        at: usize,
        means: &[(&[T], usize)],
        covs: &[(&[T], usize)],
    ) -> Result<(), NnError> {
        let (bm, bv) = self.bounds.unwrap_or((f64::MAX, f64::MAX));
        let found = means
            .iter()
            .filter_map(|&(b, w)| first_beyond(b, w, bm, "mean"))
            .chain(
                covs.iter()
                    .filter_map(|&(b, w)| first_beyond(b, w, bv, "variance")),
            )
            .min_by_key(|f| f.0);
        match found {
            None => Ok(()),
            Some((row, value)) => Err(self.stop(op, at, row, value)),
        }
    }

    fn stop(&self, op: &'static str, at: usize, row: usize, value: String) -> NnError {
        let _ = self.first.set((at, row, value));
        NnError::CustomOp {
            op,
            detail: mts3_nn::FORWARD_NON_FINITE.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_recorded_divergence_is_an_overflow_of_the_tape() {
        let d = super::Divergence::default();
        let ok: [(&[f32], usize); 1] = [(&[1e30, 2.0], 2)];
        assert!(d.check("fast filter", 3, &ok, &ok).is_ok());
        let bad: [(&[f32], usize); 1] = [(&[0.0, 1.0, 2.0, f32::NAN], 2)];
        let e = d.check("fast filter", 7, &ok, &bad).unwrap_err();
        assert!(e.is_non_finite(), "{e}");
        let _ = d.check("fast filter", 9, &bad, &ok);
        let (at, row, value) = d.clone().get().unwrap();
        assert_eq!((at, row), (7, 1));
        assert!(value.contains("NaN"), "{value}");
        // Bounded (a prediction), 1e30 is out of range.
        let d = super::Divergence::within(1e6, 1e12);
        assert!(d.check("fast filter", 3, &ok, &ok).is_err());
        assert!(d.get().unwrap().2.contains("beyond"));
    }
}
