//! The window `H` every baseline names: the unit of the imputation masks (docs/math.md §13) and of
//! the evaluation protocol's context (docs/math.md §15), shared with MTS3's first slow level's
//! stride so that the models compared are trained and scored on the same masks and contexts.

use mts3_train::{ModelError, Result};

/// A window length `H ≥ 1` in steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window(usize);

impl Window {
    /// `h` steps; `field` names the config key in the error.
    ///
    /// # Errors
    /// [`ModelError::Config`] for `h = 0`.
    pub fn new(h: usize, field: &'static str) -> Result<Self> {
        if h == 0 {
            return Err(ModelError::Config {
                field,
                reason: "the window must be at least one step".into(),
            });
        }
        Ok(Self(h))
    }

    /// The window for sequences of `steps` steps: `H`, capped at `steps` (at least 1).
    pub fn for_steps(self, steps: usize) -> usize {
        self.0.min(steps).max(1)
    }

    /// `H`.
    pub fn get(self) -> usize {
        self.0
    }
}

/// Checks that a baseline can take sequences of `steps` steps (any positive length).
///
/// # Errors
/// A shape error for `steps = 0`.
pub fn check_steps(steps: usize) -> Result<()> {
    if steps == 0 {
        return Err(ModelError::Shape {
            what: "sequence length",
            detail: "a sequence needs at least one step".into(),
        });
    }
    Ok(())
}
