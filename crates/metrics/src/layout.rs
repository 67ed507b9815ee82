//! Where values are: the time-major [`Layout`] of every buffer and the [`Scored`] set of
//! `(t, n)` pairs with its horizon origin.

use std::ops::Range;

use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result, check_len, invalid};

/// Shape `T × N × D` of a time-major buffer: element `(t, n, d)` at `(t · N + n) · D + d`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Layout {
    pub(crate) steps: usize,
    pub(crate) sequences: usize,
    pub(crate) channels: usize,
}

impl Layout {
    /// `steps` `T`, `sequences` `N`, `channels` `D`.
    ///
    /// # Errors
    /// [`MetricsError::Empty`] if any of them is 0.
    pub fn new(steps: usize, sequences: usize, channels: usize) -> Result<Self> {
        if steps == 0 || sequences == 0 || channels == 0 {
            return Err(MetricsError::Empty {
                what: format!("layout {steps} steps × {sequences} sequences × {channels} channels"),
            });
        }
        Ok(Self {
            steps,
            sequences,
            channels,
        })
    }

    /// Steps `T`.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Sequences `N`.
    pub fn sequences(&self) -> usize {
        self.sequences
    }

    /// Channels `D`.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// `T · N · D`, the length of a value buffer.
    pub fn len(&self) -> usize {
        self.steps * self.sequences * self.channels
    }

    /// Always `false`: a layout has at least one element.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Offset of element `(t, n, d)`.
    pub fn index(&self, t: usize, n: usize, d: usize) -> usize {
        (t * self.sequences + n) * self.channels + d
    }
}

/// The `(t, n)` pairs that are scored (time-major `T × N` booleans), and the step `origin` that is
/// horizon step 1. Never empty.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Scored {
    pub(crate) steps: usize,
    pub(crate) sequences: usize,
    pub(crate) mask: Vec<bool>,
    pub(crate) origin: usize,
}

impl Scored {
    /// Every sequence at the steps `range` (the long-horizon protocol: `2H..T`); origin
    /// `range.start`.
    ///
    /// # Errors
    /// [`MetricsError::Empty`] for an empty range, [`MetricsError::InvalidParam`] if it ends
    /// after `T`.
    pub fn horizon(layout: Layout, range: Range<usize>) -> Result<Self> {
        if range.end > layout.steps {
            return Err(invalid(
                "range",
                format!("steps {range:?} end after T = {}", layout.steps),
            ));
        }
        if range.is_empty() {
            return Err(MetricsError::Empty {
                what: format!("step range {range:?}"),
            });
        }
        let n = layout.sequences;
        let mut mask = vec![false; layout.steps * n];
        mask[range.start * n..range.end * n].fill(true);
        Ok(Self {
            steps: layout.steps,
            sequences: n,
            mask,
            origin: range.start,
        })
    }

    /// Every step after an observed context of `context` steps: `horizon(layout, context..T)`.
    ///
    /// # Errors
    /// As [`horizon`](Self::horizon).
    pub fn after_context(layout: Layout, context: usize) -> Result<Self> {
        Self::horizon(layout, context..layout.steps)
    }

    /// The pairs where `mask[t · N + n]` is `true`; origin the first scored step.
    ///
    /// # Errors
    /// [`MetricsError::Shape`] if `mask` is not `T × N`, [`MetricsError::Empty`] if it is all
    /// `false`.
    pub fn from_mask(layout: Layout, mask: &[bool]) -> Result<Self> {
        check_len(
            "scored mask (T × N)",
            mask.len(),
            layout.steps * layout.sequences,
        )?;
        let first = mask
            .iter()
            .position(|&m| m)
            .ok_or_else(|| MetricsError::Empty {
                what: "scored mask (all false)".into(),
            })?;
        Ok(Self {
            steps: layout.steps,
            sequences: layout.sequences,
            mask: mask.to_vec(),
            origin: first / layout.sequences,
        })
    }

    /// The pairs that were **not** observed, from an observation mask such as
    /// `mts3_data::Mask::observed` (`true` = observed): what the model had to impute.
    ///
    /// # Errors
    /// As [`from_mask`](Self::from_mask).
    pub fn unobserved(layout: Layout, observed: &[bool]) -> Result<Self> {
        let mask: Vec<bool> = observed.iter().map(|&o| !o).collect();
        Self::from_mask(layout, &mask)
    }

    /// The same pairs counted from another origin, e.g. 0 to index curves by absolute step.
    ///
    /// # Errors
    /// [`MetricsError::InvalidParam`] if a pair before `origin` is scored.
    pub fn with_origin(mut self, origin: usize) -> Result<Self> {
        let first = self.mask.iter().position(|&m| m).unwrap_or(0) / self.sequences;
        if origin > first {
            return Err(invalid(
                "origin",
                format!("{origin} is after the first scored step {first}"),
            ));
        }
        self.origin = origin;
        Ok(self)
    }

    /// No pair from step `step` on is scored (the origin and the horizon's length stay).
    pub(crate) fn unscore_from(&mut self, step: usize) {
        let from = step.min(self.steps) * self.sequences;
        self.mask[from..].fill(false);
    }

    /// The step that is horizon step 1.
    pub fn origin(&self) -> usize {
        self.origin
    }

    /// Number of horizon steps, `T − origin`.
    pub fn horizon_len(&self) -> usize {
        self.steps - self.origin
    }

    /// Whether `(t, n)` is scored (`false` out of range).
    pub fn is_scored(&self, t: usize, n: usize) -> bool {
        t < self.steps && n < self.sequences && self.mask[t * self.sequences + n]
    }

    /// Number of scored `(t, n)` pairs.
    pub fn count(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }

    /// The `T × N` mask.
    pub fn mask(&self) -> &[bool] {
        &self.mask
    }
}
