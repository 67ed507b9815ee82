//! Training hyperparameters (docs/math.md §12–§13); the defaults are the paper's.

use mts3_data::{Curriculum, TrainMaskConfig, TrainMaskParams};
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};

/// Most worker threads a run may ask for: each holds a copy of the parameters and its own tape,
/// so beyond this a count is a typo, not a machine.
pub const MAX_THREADS: usize = 1024;

fn bad(field: &'static str, reason: impl Into<String>) -> ModelError {
    ModelError::Config {
        field,
        reason: reason.into(),
    }
}

/// Training hyperparameters; defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Passes over the training set; 0 = no epoch limit, so that the time budget (or
    /// `patience`) ends training. Which ends first ends it: see [`TrainConfig::stop_rule`].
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
    /// Observed context of the protocol (validation for model selection, and the test), in
    /// windows `H` of the model (paper 2): MTS3's first slow level's stride; a one-level MTS3's
    /// `tbptt`, else a sixth of the sequence (at most 75 steps); a baseline's `window`.
    pub context_windows: usize,
    /// Observed context in steps instead (0 = `context_windows` windows). Need not be a whole
    /// number of windows. Written to config files only when set.
    #[serde(skip_serializing_if = "is_zero")]
    pub context_steps: usize,
    /// Width in steps of the masked windows of the imputation curriculum (0 = the model's
    /// window `H`, as for `context_windows`). Written to config files only when set.
    #[serde(skip_serializing_if = "is_zero")]
    pub mask_window: usize,
    /// Stop after this many epochs without a better validation NLL (0 = never), counted from
    /// the first epoch of the curriculum's last stage (epoch 70 under the paper's curriculum):
    /// before it the masked share still rises, and the validation NLL with it.
    pub patience: usize,
    /// A patience that grows with training (0 = `patience` alone): stop only after
    /// `max(patience, ⌈patience_fraction · epochs trained⌉)` epochs without a better
    /// validation NLL ([`patience_at`](Self::patience_at)), so that a plateau must last a share
    /// of the run before it ends it. With 0.5 a run ends once its best epoch lies in the first
    /// half of its epochs. In `[0, 1)`, and needs `patience ≥ 1` (the least patience). Written
    /// to config files only when set.
    #[serde(skip_serializing_if = "is_zero_f64")]
    pub patience_fraction: f64,
    /// Learning-rate decay on a plateau (0 = the paper's constant `lr`; docs/math.md (M44a)): after
    /// `lr_decay_patience` epochs without a better validation NLL (counted from the
    /// curriculum's last stage and from the last decay), the learning rate is multiplied by
    /// this factor, down to `lr_min` ([`lr_after`](Self::lr_after)). With a decay, `patience`
    /// counts only at `lr_min`, from the epoch the rate reached it: a run stops once the
    /// smallest rate brings no better validation NLL. In `[0, 1)`; written to config files
    /// only when set.
    #[serde(skip_serializing_if = "is_zero_f64")]
    pub lr_decay: f64,
    /// Epochs without a better validation NLL before each decay (needs `lr_decay`; ≥ 1 with
    /// it). Written to config files only when set.
    #[serde(skip_serializing_if = "is_zero")]
    pub lr_decay_patience: usize,
    /// The learning rate's floor under `lr_decay` (needs it; in `(0, lr)` with it). Written to
    /// config files only when set.
    #[serde(skip_serializing_if = "is_zero_f64")]
    pub lr_min: f64,
    /// Worker threads splitting each batch.
    pub threads: usize,
    /// Rows (steps × sequences) of each worker's micro-batches; 0 = from the L2 cache detected
    /// at run time ([`micro_batch_rows`](super::micro_batch_rows)). Only the order in which
    /// floating-point gradients are summed depends on it: set it for the same numbers to the
    /// bit on machines whose caches differ. Written to config files only when set.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub micro_batch_rows: usize,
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
            context_steps: 0,
            mask_window: 0,
            patience: 0,
            patience_fraction: 0.0,
            lr_decay: 0.0,
            lr_decay_patience: 0,
            lr_min: 0.0,
            threads: 2,
            micro_batch_rows: 0,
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
    /// at least one window, docs/math.md (M49)) and `time_budget_s` finite and ≥ 0 (0 = no limit; a
    /// negative budget is an error, not "no limit").
    ///
    /// # Errors
    /// [`ModelError::Config`] naming the field as the config writes it (`curriculum_start`, not
    /// the mask module's `curriculum.start`).
    pub fn check(&self) -> Result<()> {
        for (field, v) in [
            ("batch_size", self.batch_size),
            ("threads", self.threads),
            ("curriculum_every", self.curriculum_every),
        ] {
            if v == 0 {
                return Err(bad(field, "must be positive"));
            }
        }
        // Unlike the keys whose 0 means "the program's default" (context_steps, mask_window,
        // micro_batch_rows), 0 windows would be a protocol that observes nothing.
        if self.context_windows == 0 {
            return Err(bad(
                "context_windows",
                "must be at least 1: 0 would observe nothing before the prediction (leave \
                 the key out for the default, 2; context_steps sets the context in steps)",
            ));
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
        if !(self.patience_fraction.is_finite() && (0.0..1.0).contains(&self.patience_fraction)) {
            return Err(bad(
                "patience_fraction",
                "must be in [0, 1) (0 = the fixed patience alone; 1 would never stop)",
            ));
        }
        if self.patience_fraction > 0.0 && self.patience == 0 {
            return Err(bad(
                "patience_fraction",
                "needs patience ≥ 1, the least number of epochs without a better validation \
                 NLL (patience = 0 turns early stopping off)",
            ));
        }
        self.check_lr_decay()?;
        if self.epochs == 0 && self.time_budget_s == 0.0 && self.patience == 0 {
            return Err(bad(
                "epochs",
                "is 0 (no epoch limit) but neither time_budget_s nor patience is set: \
                 training would never end",
            ));
        }
        Ok(())
    }

    /// The learning-rate decay's keys: all three set (a factor in `(0, 1)`, a patience ≥ 1, a
    /// floor in `(0, lr)`) or none, so that no key a user wrote is silently ignored.
    fn check_lr_decay(&self) -> Result<()> {
        if !(self.lr_decay.is_finite() && (0.0..1.0).contains(&self.lr_decay)) {
            return Err(bad(
                "lr_decay",
                "must be in [0, 1) (the factor on the learning rate after a plateau; 0 = a \
                 constant learning rate)",
            ));
        }
        if self.lr_decay == 0.0 {
            for (field, set) in [
                ("lr_decay_patience", self.lr_decay_patience > 0),
                ("lr_min", self.lr_min != 0.0),
            ] {
                if set {
                    return Err(bad(
                        field,
                        "needs lr_decay, the factor on the learning rate after a plateau \
                         (without it the learning rate is constant)",
                    ));
                }
            }
            return Ok(());
        }
        if self.lr_decay_patience == 0 {
            return Err(bad(
                "lr_decay_patience",
                "must be at least 1 with lr_decay: the epochs without a better validation \
                 NLL before each decay",
            ));
        }
        if !(self.lr_min.is_finite() && self.lr_min > 0.0 && self.lr_min < self.lr) {
            return Err(bad(
                "lr_min",
                format!(
                    "must be positive and below lr = {} with lr_decay: the floor the decay \
                     stops at, where patience counts",
                    self.lr
                ),
            ));
        }
        Ok(())
    }

    /// The learning rate after `decays` decays: `max(lr · lr_decay^decays, lr_min)`, or `lr`
    /// without a decay (`lr_decay = 0`).
    pub fn lr_after(&self, decays: u32) -> f64 {
        if self.lr_decay == 0.0 {
            return self.lr;
        }
        let k = i32::try_from(decays).unwrap_or(i32::MAX);
        (self.lr * self.lr_decay.powi(k)).max(self.lr_min)
    }

    /// Whether the learning rate after `decays` decays is the last one: always without a decay,
    /// else once it has reached `lr_min`.
    pub fn lr_at_floor(&self, decays: u32) -> bool {
        self.lr_decay == 0.0 || self.lr_after(decays) <= self.lr_min
    }

    /// The epochs without a better validation NLL that end a run after `epochs_trained` epochs:
    /// `max(patience, ⌈patience_fraction · epochs_trained⌉)`; 0 when `patience` is 0 (no early
    /// stopping).
    pub fn patience_at(&self, epochs_trained: usize) -> usize {
        if self.patience == 0 {
            return 0;
        }
        // The product is below `epochs_trained` (the fraction is below 1), so it fits; the
        // tolerance keeps a product that rounding puts just above a whole number (0.1 · 30 is
        // 3.0000000000000004 in f64) at that number.
        let grown = (self.patience_fraction * epochs_trained as f64 - 1e-9).ceil() as usize;
        self.patience.max(grown)
    }

    /// Observed steps of the protocol for a model whose window is `window`: `context_steps`, or
    /// `context_windows · window`.
    pub fn context(&self, window: usize) -> usize {
        if self.context_steps > 0 {
            self.context_steps
        } else {
            self.context_windows.saturating_mul(window)
        }
    }

    /// The key that sets the context, as the config writes it, for messages:
    /// `context_steps = 40`, or `context_windows = 2` with the window.
    pub fn context_key(&self, window: usize) -> String {
        if self.context_steps > 0 {
            format!("context_steps = {}", self.context_steps)
        } else {
            format!(
                "context_windows = {} (windows of {window} steps)",
                self.context_windows
            )
        }
    }

    /// The masked windows' width for a model whose window is `window`.
    pub fn mask_window_or(&self, window: usize) -> usize {
        if self.mask_window > 0 {
            self.mask_window
        } else {
            window
        }
    }

    /// What ends training under these settings, in words for a progress line: `"100 epochs"`,
    /// `"a time budget of 10 min"`, `"100 epochs or 10 min, whichever ends first"`, each
    /// followed by `", or 20 epochs without a better validation NLL (not before epoch 90: …)"`
    /// under `patience`.
    pub fn stop_rule(&self) -> String {
        let time = (self.time_budget_s > 0.0).then(|| duration_words(self.time_budget_s));
        let mut s = match (self.epochs, time) {
            (0, Some(t)) => format!("a time budget of {t}"),
            (0, None) => String::from("early stopping"),
            (e, None) => format!("{e} epoch{}", if e == 1 { "" } else { "s" }),
            (e, Some(t)) => format!(
                "{e} epoch{} or {t}, whichever ends first",
                if e == 1 { "" } else { "s" }
            ),
        };
        if self.patience > 0 {
            let epochs = if self.patience_fraction > 0.0 {
                format!(
                    "max({}, {} × the epochs trained)",
                    self.patience, self.patience_fraction
                )
            } else {
                self.patience.to_string()
            };
            let at_floor = if self.lr_decay > 0.0 {
                format!(" at lr_min = {}", self.lr_min)
            } else {
                String::new()
            };
            s.push_str(&format!(
                ", or {epochs} epochs without a better validation NLL{at_floor} (not before \
                 epoch {}: counted from the curriculum's last stage)",
                self.curriculum()
                    .map_or(0, |c| c.last_stage_epoch() + self.patience)
            ));
        }
        if self.lr_decay > 0.0 {
            s.push_str(&format!(
                "; the learning rate × {} after each {} epochs without a better validation \
                 NLL, from {} down to {}",
                self.lr_decay, self.lr_decay_patience, self.lr, self.lr_min
            ));
        }
        s
    }

    /// The window-mask curriculum of these settings, validated.
    ///
    /// # Errors
    /// [`crate::ModelError::Data`] for rates outside `[0, 1]`, `start > max`, a negative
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
    /// [`crate::ModelError::Data`] for `step_observed ∉ [0, 1]` or `window = 0`.
    pub fn mask_params(&self, window: usize) -> Result<TrainMaskParams> {
        Ok(TrainMaskConfig {
            step_observed: self.step_observed,
            ..TrainMaskConfig::paper(window)
        }
        .check()?)
    }
}

fn is_zero(x: &usize) -> bool {
    *x == 0
}

fn is_zero_f64(x: &f64) -> bool {
    *x == 0.0
}

/// Seconds as a person writes a duration: `45 s`, `10 min`, `1 h 30 min`.
pub fn duration_words(s: f64) -> String {
    if s < 60.0 {
        return format!("{} s", trim_number(s));
    }
    if s < 3600.0 {
        return format!("{} min", trim_number(s / 60.0));
    }
    let h = (s / 3600.0).floor();
    let min = ((s - h * 3600.0) / 60.0).round();
    if min == 0.0 {
        format!("{h} h")
    } else {
        format!("{h} h {min} min")
    }
}

/// At most one decimal, none when whole: `10`, `2.5`.
fn trim_number(x: f64) -> String {
    let r = (x * 10.0).round() / 10.0;
    if r.fract() == 0.0 {
        format!("{r:.0}")
    } else {
        format!("{r:.1}")
    }
}
