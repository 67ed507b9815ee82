//! The batch every [`Forecaster`](crate::Forecaster) reads: sequences in the models' layout.

use mts3_kernels::Real;
use mts3_nn::Tensor;

use crate::error::{ModelError, Result};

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

impl<T: Real> SeqBatch<T> {
    /// Checks shapes (`obs_dim` observation and `act_dim` action channels, one flag per row)
    /// and that every value is finite: what every [`Forecaster`](crate::Forecaster) checks
    /// before its forward pass.
    pub fn check_dims(&self, obs_dim: usize, act_dim: usize) -> Result<()> {
        let tb = self.batch * self.steps;
        if self.batch == 0 {
            return Err(ModelError::Shape {
                what: "batch",
                detail: "no sequences".into(),
            });
        }
        if self.obs.shape() != (tb, obs_dim) {
            return Err(ModelError::Shape {
                what: "observations",
                detail: format!("expected {tb}×{obs_dim}, got {:?}", self.obs.shape()),
            });
        }
        if self.act.shape() != (tb, act_dim) {
            return Err(ModelError::Shape {
                what: "actions",
                detail: format!("expected {tb}×{act_dim}, got {:?}", self.act.shape()),
            });
        }
        if self.observed.len() != tb {
            return Err(ModelError::Shape {
                what: "observation flags",
                detail: format!("expected {tb}, got {}", self.observed.len()),
            });
        }
        for (what, t) in [("observations", &self.obs), ("actions", &self.act)] {
            if let Some(index) = t.as_slice().iter().position(|v| !v.is_finite()) {
                return Err(ModelError::NonFinite { what, index });
            }
        }
        Ok(())
    }
}
