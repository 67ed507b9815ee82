//! The task term of the fast predict, `C μtask` and `fact(C, Σtask)` (docs/math.md (M21), paper
//! §4.1).
//!
//! The fast time scale's predict adds the task belief of window `k` through the coupling `C`.
//! The task belief is constant over the window's `H` steps, so the term is computed once per
//! window ([`TaskTerm::compute`]) and added at every step ([`crate::fast_predict`]). Because it
//! enters each step's prior linearly, its backward also runs once per window, on the window's
//! summed prior gradient ([`task_term_backward_input`]), and `∂L/∂C` once per sequence over
//! all windows ([`task_term_backward_params`]).

use faer::Accum;

use crate::belief::{BeliefMut, BeliefRef, BeliefShape};
use crate::error::{Result, check_len};
use crate::transition::{FactorizedTransition, TransitionGrad};
use mts3_kernels::Real;

/// `C μtask` (`B × 2m`) and `fact(C, Σtask)` (`B × 3m`, rows `[u | l | s]`) of one window.
///
/// Not a belief: `fact(C, Σ)` of a singular `C` need not be positive definite; it only ever
/// adds to a prior.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskTerm<T> {
    mean: Vec<T>,
    cov: Vec<T>,
    shape: BeliefShape,
}

impl<T: Real> TaskTerm<T> {
    /// A zero term (the one-level model's "no task") of the given shape.
    pub fn zeros(shape: BeliefShape) -> Self {
        Self {
            mean: vec![T::zero(); shape.mean_len()],
            cov: vec![T::zero(); shape.cov_len()],
            shape,
        }
    }

    /// Batch size and latent size.
    pub fn shape(&self) -> BeliefShape {
        self.shape
    }

    /// Overwrites the term with `C μtask`, `fact(C, Σtask)` of the task belief `task`. No
    /// allocation.
    pub fn compute(&mut self, c: &FactorizedTransition<T>, task: BeliefRef<'_, T>) -> Result<()> {
        check_len("coupling latent size", c.m(), self.shape.m)?;
        check_len("task belief mean", task.mean.len(), self.mean.len())?;
        check_len("task belief covariance", task.cov.len(), self.cov.len())?;
        c.forward_mean(task.mean, &mut self.mean, Accum::Replace)?;
        c.forward_cov(task.cov, &mut self.cov, Accum::Replace)
    }

    /// `C μtask`, `B × 2m`.
    pub fn mean(&self) -> &[T] {
        &self.mean
    }

    /// `fact(C, Σtask)`, `B × 3m`.
    pub fn cov(&self) -> &[T] {
        &self.cov
    }
}

/// The input part of the task term's backward: **adds** `∂L/∂task` for the term's gradient
/// `grad_term` (the gradient of every prior the term was added to, summed over the window).
pub fn task_term_backward_input<T: Real>(
    c: &FactorizedTransition<T>,
    grad_term: BeliefRef<'_, T>,
    grad_task: BeliefMut<'_, T>,
) -> Result<()> {
    check_len("coupling latent size", c.m(), grad_term.shape().m)?;
    c.backward_mean_input(grad_term.mean, grad_task.mean)?;
    c.backward_cov_input(grad_term.cov, grad_task.cov)
}

/// The parameter part of the task term's backward: `∂L/∂C += …` for any number of rows at once
/// (all windows of a sequence: `task` and `grad_term` `N × 2m` / `N × 3m`), one product each
/// instead of one per window. Finish `grad_c` with [`TransitionGrad::finish`].
pub fn task_term_backward_params<T: Real>(
    c: &FactorizedTransition<T>,
    task: BeliefRef<'_, T>,
    grad_term: BeliefRef<'_, T>,
    grad_c: &mut TransitionGrad<T>,
) -> Result<()> {
    grad_c.accumulate_mean(c, task.mean, grad_term.mean)?;
    grad_c.accumulate_cov(c, task.cov, grad_term.cov)
}
