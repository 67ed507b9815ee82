//! What comes out of a forward pass: the tape variables the pass records (the batch that goes
//! in is `mts3_train::SeqBatch`).

use mts3_nn::Var;

/// The tape variables of one slow level's forward pass.
#[derive(Debug, Clone, Copy)]
pub struct SlowTrace {
    /// Abstract observations `β`, `ν` (`T·B × m`, `2m` without memory).
    pub beta: (Var, Var),
    /// Abstract-action elements `α`, `ρ` (`T·B × 2m`; absent without action abstraction).
    pub alpha: Option<(Var, Var)>,
    /// Task priors per window (mean `K·B × 2m`, cov `K·B × 3m`).
    pub prior: (Var, Var),
    /// Task posteriors per window.
    pub post: (Var, Var),
    /// Abstract actions per window (row `k` drives the transition into window `k`; zero
    /// without action abstraction).
    pub action: (Var, Var),
}

/// The tape variables of a forward pass, for the loss and for inspection.
#[derive(Debug, Clone)]
pub struct Trace {
    /// Observation encoder `w`, `r` (`T·B × m`, `2m` without memory); zero at unobserved steps
    /// where recorded by [`crate::Mts3::forecast_with`].
    pub enc: (Var, Var),
    /// Control term `b(a_t)` (`T·B × 2m`).
    pub control: Var,
    /// Fast priors (the predictions into step `t+1`): mean `T·B × 2m`, cov `T·B × 3m`.
    pub prior: (Var, Var),
    /// Fast posteriors after step `t`'s update.
    pub post: (Var, Var),
    /// Decoded prediction of `o_{t+1}`: mean and variance (`T·B × D`).
    pub pred: (Var, Var),
    /// Slow levels, level 1 first.
    pub slow: Vec<SlowTrace>,
}
