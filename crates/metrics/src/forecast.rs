//! The one forecast type of the workspace: a Gaussian per value of a time-major buffer.
//!
//! `mts3_train::predict` returns it (normalized units, row `t` predicting target `t`, the
//! observation after step `t`), `mts3::Model::predict` returns it in the data's units, and
//! [`crate::evaluate()`] scores it. A point prediction (the hold-last baseline) is only a buffer
//! of means, scored by [`crate::evaluate_point`].

use crate::error::{Result, check_len, invalid};
use crate::layout::{Layout, Scored};

/// Predicted Gaussians `N(mean, var)` of every element `(t, n, d)` of a time-major `T × N × D`
/// buffer ([`Layout`]), and where their horizon starts.
#[derive(Clone, Debug, PartialEq)]
pub struct Forecast {
    /// Shape `T × N × D`.
    pub layout: Layout,
    /// Rows `0..context` are the observed context: each was predicted with observations up to
    /// its step. Row `context` is horizon step 1, the first row the protocol scores
    /// (docs/math.md (M49)).
    pub context: usize,
    /// Means `μ`, time-major (element `(t, n, d)` at [`Layout::index`]).
    pub mean: Vec<f32>,
    /// Variances `v`, same layout.
    pub var: Vec<f32>,
}

impl Forecast {
    /// A forecast of `layout` whose horizon starts at row `context`.
    ///
    /// # Errors
    /// [`crate::MetricsError::Shape`] if `mean` or `var` does not have `layout.len()` values,
    /// [`crate::MetricsError::InvalidParam`] if `context > T`.
    pub fn new(layout: Layout, context: usize, mean: Vec<f32>, var: Vec<f32>) -> Result<Self> {
        check_len("forecast means", mean.len(), layout.len())?;
        check_len("forecast variances", var.len(), layout.len())?;
        if context > layout.steps {
            return Err(invalid(
                "context",
                format!(
                    "{context} steps of context in a forecast of {}",
                    layout.steps
                ),
            ));
        }
        Ok(Self {
            layout,
            context,
            mean,
            var,
        })
    }

    /// The long-horizon protocol's scored set: every sequence at rows `context..T`.
    ///
    /// # Errors
    /// [`crate::MetricsError::Empty`] when the context covers every row.
    pub fn horizon(&self) -> Result<Scored> {
        Scored::horizon(self.layout, self.context..self.layout.steps)
    }
}

/// The per-channel statistics that map normalized values into the data's units,
/// `x̃ = x · std + mean` (a normalizer's target statistics, e.g. `mts3_data::ChannelStats`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DataUnits<'a> {
    /// Per-channel mean.
    pub mean: &'a [f32],
    /// Per-channel standard deviation.
    pub std: &'a [f32],
}
