//! Training hyperparameters (SPEC §6); the defaults are the paper's.

use mts3_data::{Curriculum, TrainMaskConfig, TrainMaskParams};
use serde::{Deserialize, Serialize};

use crate::error::Result;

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
