//! Training hyperparameters (SPEC §6); the defaults are the paper's.

use mts3_data::{Curriculum, TrainMaskConfig, TrainMaskParams};
use serde::{Deserialize, Serialize};

use crate::error::{Result, SsmError};

/// Most worker threads a run may ask for: each holds a copy of the parameters and its own tape,
/// so beyond this a count is a typo, not a machine.
pub const MAX_THREADS: usize = 1024;

fn bad(field: &'static str, reason: impl Into<String>) -> SsmError {
    SsmError::Config {
        field,
        reason: reason.into(),
    }
}

/// Training hyperparameters; defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Passes over the training set.
    pub epochs: usize,
    /// Sequences per batch.
    pub batch_size: usize,
    /// Adam learning rate (paper 3e-3).
    pub lr: f64,
    /// Gradient-norm clip (paper 5).
    pub clip_norm: f64,
    /// Seed of shuffling, masks and initialisation.
    pub seed: u64,
    /// Probability that a step is observed in training (paper 0.85).
    pub step_observed: f64,
    /// Window-masking curriculum (paper: from 0.05, +0.1 every 10 epochs, up to 0.75).
    pub curriculum_start: f64,
    /// Curriculum increment.
    pub curriculum_increment: f64,
    /// Epochs per curriculum stage.
    pub curriculum_every: usize,
    /// Curriculum cap.
    pub curriculum_max: f64,
    /// Observed context of the validation protocol, in windows of the first slow level
    /// (paper 2; for a one-level model, in units of `context_steps`).
    pub context_windows: usize,
    /// Stop after this many epochs without a better validation NLL (0 = never).
    pub patience: usize,
    /// Worker threads splitting each batch.
    pub threads: usize,
    /// Stop after this many seconds of training (0 = no limit); checked between epochs. A
    /// resumed run ([`Training::resume`](super::Training::resume)) counts the seconds of all its parts together.
    pub time_budget_s: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 100,
            batch_size: 64,
            lr: 3e-3,
            clip_norm: 5.0,
            seed: 0,
            step_observed: 0.85,
            curriculum_start: 0.05,
            curriculum_increment: 0.1,
            curriculum_every: 10,
            curriculum_max: 0.75,
            context_windows: 2,
            patience: 0,
            threads: 2,
            time_budget_s: 0.0,
        }
    }
}

impl TrainConfig {
    /// The paper's third ablation (§6.3, "no imputation"): trained for one-step-ahead prediction
    /// only. Every step is observed (`step_observed = 1`) and no window is ever masked (the
    /// curriculum holds `p_task = 0`: `curriculum_start = curriculum_increment =
    /// curriculum_max = 0`), so every training mask is all-observed; the rest of `self` stays.
    pub fn without_imputation(self) -> Self {
        Self {
            step_observed: 1.0,
            curriculum_start: 0.0,
            curriculum_increment: 0.0,
            curriculum_max: 0.0,
            ..self
        }
    }

    /// Validates every field once, before any data is read or anything is written: counts
    /// positive (`threads` at most [`MAX_THREADS`]), `lr` and `clip_norm` finite and positive,
    /// rates in `[0, 1]` and a valid curriculum, `context_windows ≥ 1` (the protocol observes
    /// at least one window, SPEC §7) and `time_budget_s` finite and ≥ 0 (0 = no limit; a
    /// negative budget is an error, not "no limit").
    ///
    /// # Errors
    /// [`SsmError::Config`] naming the field as the config writes it (`curriculum_start`, not
    /// the mask module's `curriculum.start`).
    pub fn check(&self) -> Result<()> {
        for (field, v) in [
            ("epochs", self.epochs),
            ("batch_size", self.batch_size),
            ("threads", self.threads),
            ("curriculum_every", self.curriculum_every),
            ("context_windows", self.context_windows),
        ] {
            if v == 0 {
                return Err(bad(field, "must be positive"));
            }
        }
        if self.threads > MAX_THREADS {
            return Err(bad("threads", format!("must be at most {MAX_THREADS}")));
        }
        for (field, v) in [("lr", self.lr), ("clip_norm", self.clip_norm)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, "must be finite and positive"));
            }
        }
        for (field, v) in [
            ("step_observed", self.step_observed),
            ("curriculum_start", self.curriculum_start),
            ("curriculum_max", self.curriculum_max),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(bad(field, "must be in [0, 1]"));
            }
        }
        if !(self.curriculum_increment.is_finite() && self.curriculum_increment >= 0.0) {
            return Err(bad("curriculum_increment", "must be finite and ≥ 0"));
        }
        if self.curriculum_start > self.curriculum_max {
            return Err(bad(
                "curriculum_start",
                format!("exceeds curriculum_max = {}", self.curriculum_max),
            ));
        }
        if !(self.time_budget_s.is_finite() && self.time_budget_s >= 0.0) {
            return Err(bad(
                "time_budget_s",
                "must be finite and ≥ 0 (0 = no limit)",
            ));
        }
        Ok(())
    }

    /// The window-mask curriculum of these settings, validated.
    ///
    /// # Errors
    /// [`crate::SsmError::Data`] for rates outside `[0, 1]`, `start > max`, a negative
    /// increment or `curriculum_every = 0`.
    pub fn curriculum(&self) -> Result<Curriculum> {
        Ok(Curriculum {
            start: self.curriculum_start,
            increment: self.curriculum_increment,
            every: self.curriculum_every,
            max: self.curriculum_max,
        }
        .check()?)
    }

    /// The training-mask parameters of these settings for windows of `window` steps,
    /// validated.
    ///
    /// # Errors
    /// [`crate::SsmError::Data`] for `step_observed ∉ [0, 1]` or `window = 0`.
    pub fn mask_params(&self, window: usize) -> Result<TrainMaskParams> {
        Ok(TrainMaskConfig {
            step_observed: self.step_observed,
            ..TrainMaskConfig::paper(window)
        }
        .check()?)
    }
}
