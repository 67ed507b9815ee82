//! What goes in and what comes out of a forward pass: the batch in the model's layout, and the
//! tape variables the pass records.

use mts3_nn::{Tensor, Var};

use crate::config::CheckedModelConfig;
use crate::error::{Result, SsmError};
use crate::scalar::Scalar;

/// A batch of sequences in the model's layout: time-major, row `t·B + b`.
#[derive(Debug, Clone)]
pub struct SeqBatch<T> {
    /// Batch size `B`.
    pub batch: usize,
    /// Steps `T`.
    pub steps: usize,
    /// Observations, `T·B × D` (normalized).
    pub obs: Tensor<T>,
    /// Actions, `T·B × A` (normalized); `a_t` is applied after `o_t`.
    pub act: Tensor<T>,
    /// Observation flags, `T·B`.
    pub observed: Vec<bool>,
}

impl<T: Scalar> SeqBatch<T> {
    /// Checks shapes and values against a model configuration.
    pub fn check(&self, cfg: &CheckedModelConfig) -> Result<()> {
        cfg.check_steps(self.steps)?;
        self.check_dims(cfg.obs_dim, cfg.act_dim)
    }

    /// Checks shapes (`obs_dim` observation and `act_dim` action channels, one flag per row)
    /// and that every value is finite: the part of [`check`](Self::check) every
    /// [`Forecaster`](crate::Forecaster) shares.
    pub fn check_dims(&self, obs_dim: usize, act_dim: usize) -> Result<()> {
        let tb = self.batch * self.steps;
        if self.batch == 0 {
            return Err(SsmError::Shape {
                what: "batch",
                detail: "no sequences".into(),
            });
        }
        if self.obs.shape() != (tb, obs_dim) {
            return Err(SsmError::Shape {
                what: "observations",
                detail: format!("expected {tb}×{obs_dim}, got {:?}", self.obs.shape()),
            });
        }
        if self.act.shape() != (tb, act_dim) {
            return Err(SsmError::Shape {
                what: "actions",
                detail: format!("expected {tb}×{act_dim}, got {:?}", self.act.shape()),
            });
        }
        if self.observed.len() != tb {
            return Err(SsmError::Shape {
                what: "observation flags",
                detail: format!("expected {tb}, got {}", self.observed.len()),
            });
        }
        for (what, t) in [("observations", &self.obs), ("actions", &self.act)] {
            if let Some(index) = t
                .as_slice()
                .iter()
                .position(|v| !mts3_nn::Float::is_finite(*v))
            {
                return Err(SsmError::NonFinite { what, index });
            }
        }
        Ok(())
    }
}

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
