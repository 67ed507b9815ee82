//! The recurrences of MTS3 as fused tape operations: the whole fast-scale filter of a sequence
//! ([`FastFilter`], docs/math.md §7, in `fast.rs`) and the whole slow-scale filter of one level
//! ([`SlowFilter`], docs/math.md §8–§9, in `slow/`), each one [`mts3_nn::CustomOp`] whose forward
//! and hand-written backward are sequences of `mts3-belief` operations and their adjoints: no
//! Gaussian formula is written here. Their inputs and outputs are named in `io.rs`.
//!
//! Fusing the recurrence into one operation keeps the tape small (a few dozen nodes per training
//! step instead of thousands), lets the backward run the reverse recurrence with preallocated
//! buffers (no allocation per time step), and computes each transition's propagation matrix
//! `W(M)` once per sequence.
//!
//! Layout: every per-step tensor is time-major, `T·B × width` with row `t·B + b`, so that step
//! `t` of the whole batch is one contiguous `B × width` block and the encoders and decoders run as
//! one product over all steps, outside the recurrence.

mod fast;
mod io;
mod slow;

pub use fast::FastFilter;
pub use io::{
    ActionInputs, FastFilterInputs, FastFilterOutputs, FastIn, FastOut, SlowFilterInputs,
    SlowFilterOutputs, SlowIn, SlowOut, TaskInputs,
};
pub use slow::SlowFilter;

use std::sync::{Arc, OnceLock};

use mts3_nn::{InGrads, NnError};

use mts3_kernels::Real;

/// Where a filter op's recurrence first produced a NaN or infinity — or, for a prediction, a
/// belief beyond the rollout bounds ([`Divergence::within`]) — and stopped: the window (slow op)
/// or step (fast op), the batch row and the value in words; read by the model to name the step
/// and level in its error ([`ModelError::RolloutDiverged`](mts3_train::ModelError::RolloutDiverged)). The tape's own check would
/// only say which op, and only at the end of the recurrence. Clones share the record.
#[derive(Debug, Clone, Default)]
pub struct Divergence {
    /// `(mean, variance)` bounds; `None`: finiteness only (training).
    bounds: Option<(f64, f64)>,
    first: Arc<OnceLock<(usize, usize, String)>>,
}

impl Divergence {
    /// A record that also stops at a belief beyond `|mean| > mean_bound` or
    /// `|covariance| > var_bound` (an open-loop prediction: [`crate::Mts3::trace_prediction_with`]).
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
    fn check<T: Real>(
        &self,
        op: &'static str,
        at: usize,
        means: &[(&[T], usize)],
        covs: &[(&[T], usize)],
    ) -> Result<(), NnError> {
        let (bm, bv) = self.bounds.unwrap_or((f64::MAX, f64::MAX));
        let found = means
            .iter()
            .filter_map(|&(b, w)| mts3_train::predict::first_beyond(b, w, bm, "mean"))
            .chain(
                covs.iter()
                    .filter_map(|&(b, w)| mts3_train::predict::first_beyond(b, w, bv, "variance")),
            )
            .min_by_key(|f| f.0);
        match found {
            None => Ok(()),
            Some((row, value)) => Err(self.stop(op, at, row, value)),
        }
    }

    fn stop(&self, op: &'static str, at: usize, row: usize, value: String) -> NnError {
        let _ = self.first.set((at, row, value));
        // `mts3_nn`'s FORWARD_NON_FINITE (not exported): the test below holds them together.
        NnError::CustomOp {
            op,
            detail: "forward produced NaN or infinity".into(),
        }
    }
}

fn op_err(op: &'static str) -> impl Fn(mts3_belief::BeliefError) -> NnError {
    move |e| NnError::CustomOp {
        op,
        detail: e.to_string(),
    }
}

/// Gradient bookkeeping (sums of tape buffers), not algebra.
fn add_into<T: Real>(dst: &mut [T], src: &[T]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d += *s;
    }
}

/// Adds each accumulated gradient into the tape's buffer of the input it belongs to, where that
/// input needs one.
fn add_input_grads<T: Real>(grads: &mut InGrads<'_, T>, pairs: &[(usize, &[T])]) {
    for &(i, g) in pairs {
        if let Some(dst) = grads.get_mut(i) {
            add_into(dst, g);
        }
    }
}

fn check_shape<T: Real>(
    op: &'static str,
    what: &str,
    t: &mts3_nn::TensorRef<'_, T>,
    rows: usize,
    cols: usize,
) -> mts3_nn::Result<()> {
    if t.shape() != (rows, cols) {
        return Err(NnError::Shape {
            op,
            detail: format!("{what}: expected {rows}×{cols}, got {:?}", t.shape()),
        });
    }
    Ok(())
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
