//! The one forecast type of the workspace: a Gaussian per value of a time-major buffer.
//!
//! `mts3_train::predict` returns it (normalized units, row `t` predicting target `t`, the
//! observation after step `t`), `mts3::Model::predict` returns it in the data's units, and
//! [`crate::evaluate()`] scores it. A point prediction (the hold-last baseline) is only a buffer
//! of means, scored by [`crate::evaluate_point`].

use serde::{Deserialize, Serialize};

use crate::error::{Result, check_len, invalid};
use crate::layout::{Layout, Scored};

/// Where the open-loop prediction of one sequence left the rollout bounds (finite, and
/// plausible in the data's standard deviations): its rows from `step` on are no forecast (NaN),
/// and no sequence is scored from the first such step on ([`Forecast::horizon`]).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Divergence {
    /// The sequence.
    pub sequence: usize,
    /// The first row without a prediction (NaN from here on): `left_at`, or earlier where the
    /// model predicts only lengths of a multiple of its top stride.
    pub step: usize,
    /// The row (step) whose prediction, or a latent belief behind it, left the bounds.
    pub left_at: usize,
    /// Where it was seen, in the model's words (`"the fast level"`, `"slow level 1 (H = 75)"`,
    /// `"the model's output"`).
    pub level: String,
    /// The value and the bound it broke.
    pub value: String,
}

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
    /// The sequences whose open-loop prediction left the rollout bounds, by sequence; empty for
    /// a forecast that held.
    pub diverged: Vec<Divergence>,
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
            diverged: Vec::new(),
        })
    }

    /// This forecast with the sequences that left the rollout bounds (sorted by sequence here).
    ///
    /// # Errors
    /// [`crate::MetricsError::InvalidParam`] for a sequence or step outside the layout, or a
    /// sequence named twice.
    pub fn with_divergences(mut self, mut diverged: Vec<Divergence>) -> Result<Self> {
        diverged.sort_by_key(|d| d.sequence);
        for (i, d) in diverged.iter().enumerate() {
            if d.sequence >= self.layout.sequences || d.step >= self.layout.steps {
                return Err(invalid(
                    "divergence",
                    format!(
                        "sequence {} at step {} in a forecast of {} sequences × {} steps",
                        d.sequence, d.step, self.layout.sequences, self.layout.steps
                    ),
                ));
            }
            if i > 0 && diverged[i - 1].sequence == d.sequence {
                return Err(invalid(
                    "divergence",
                    format!("sequence {} named twice", d.sequence),
                ));
            }
        }
        self.diverged = diverged;
        Ok(self)
    }

    /// The earliest divergence (smallest step, then sequence), if any sequence diverged.
    pub fn first_divergence(&self) -> Option<&Divergence> {
        self.diverged.iter().min_by_key(|d| (d.step, d.sequence))
    }

    /// The long-horizon protocol's scored set: every sequence at rows `context..T`, or, where a
    /// sequence's prediction left the bounds, every sequence at the rows before the first step
    /// that did (so that every score covers the same steps of every sequence; the horizon is
    /// still counted from `context`, and the steps after are unscored).
    ///
    /// Where the prediction diverged at its first predicted step, nothing is scored: the
    /// scoring functions then report that (`Report::diverged`, [`crate::Scores::nothing`]).
    ///
    /// # Errors
    /// [`crate::MetricsError::Empty`] when the context covers every row.
    pub fn horizon(&self) -> Result<Scored> {
        let mut scored = Scored::horizon(self.layout, self.context..self.layout.steps)?;
        if let Some(first) = self.first_divergence() {
            scored.unscore_from(first.step);
        }
        Ok(scored)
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
