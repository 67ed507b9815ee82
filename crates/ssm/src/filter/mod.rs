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

use mts3_nn::{InGrads, NnError};

use mts3_kernels::Real;

// The record of where a filter op's recurrence left the range: shared with the baselines' filter
// ops (RKN, HiP-RSSM), so it lives beside the bounds it checks.
pub use mts3_train::rollout::Divergence;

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
