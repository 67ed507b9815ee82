//! The epoch loop: every batch of a fresh shuffle through a [`TrainStep`], the validation NLL
//! after each epoch, model selection on it, patience and the time budget; one epoch at a time
//! so that a run can be stopped, saved and resumed.

use std::ops::ControlFlow;
use std::time::Instant;

use mts3_data::{BatchSampler, Curriculum, Dataset};
use mts3_nn::ParamStore;
use serde::{Deserialize, Serialize};

use super::state::{
    TrainProgress, TrainState, check_same_run, copy_values, same_shapes, set_values, values,
};
use super::step::TrainStep;
use crate::config::TrainConfig;
use crate::error::{ModelError, Result};
use crate::forecaster::Forecaster;
use crate::predict::evaluate_validation;

/// One epoch's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochLog {
    /// Epoch index from 0.
    pub epoch: usize,
    /// Mean training loss over the epoch's batches (normalized NLL, imputation masks).
    pub train_nll: f64,
    /// Long-horizon NLL on the validation split (normalized).
    pub val_nll: f64,
    /// Fraction of the same validation values inside their central 90 % interval (0.90 when
    /// calibrated; 0 where the prediction overflowed). Absent (0) in logs of versions before it.
    #[serde(default)]
    pub val_coverage_90: f64,
    /// Seconds since training started.
    pub elapsed_s: f64,
    /// Mean over the epoch's steps of the gradient's global norm before the clip. Absent (0)
    /// in logs of versions before it.
    #[serde(default)]
    pub grad_norm_mean: f64,
    /// The largest of those norms.
    #[serde(default)]
    pub grad_norm_max: f64,
    /// Share of the epoch's steps whose norm the clip (`[train] clip_norm`) cut.
    #[serde(default)]
    pub clipped: f64,
    /// The learning rate of the epoch's steps (`[train] lr`, or lower under `lr_decay`).
    /// Absent (0) in logs of versions before it.
    #[serde(default)]
    pub lr: f64,
}

/// What training did.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    /// Every epoch.
    pub epochs: Vec<EpochLog>,
    /// Epoch whose parameters were kept (best validation NLL).
    pub best_epoch: usize,
    /// Its validation NLL.
    pub best_val_nll: f64,
    /// Training steps taken.
    pub steps: usize,
    /// Wall time in seconds.
    pub seconds: f64,
    /// Why training ended.
    pub stopped_by: StopReason,
}

/// Why a run's training ended: the first of its stop rules that held
/// ([`TrainConfig::stop_rule`]), or a stop from outside.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// All `epochs` were trained (the cap of a convergence budget).
    EpochLimit,
    /// `patience` epochs in a row without a better validation NLL (under `lr_decay`, at its
    /// floor `lr_min`): converged by that rule.
    Patience,
    /// The time budget was spent.
    TimeBudget,
    /// Ended from outside before any rule held (a stop request, a part of a resumed run).
    Stopped,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::EpochLimit => "the epoch limit",
            Self::Patience => "patience (no better validation NLL)",
            Self::TimeBudget => "the time budget",
            Self::Stopped => "a stop from outside",
        })
    }
}

/// The divergence of training at `epoch` (numbered from 0 here, from 1 in the message, as the
/// progress lines count), with what it met and its likely causes in the user's keys.
fn diverged(what: &str, epoch: usize, lr: f64) -> ModelError {
    ModelError::Diverged(format!(
        "{what} in epoch {}; the likely causes: a learning rate too large ([train] lr = {lr}; \
         try a tenth) or data far from unit scale (check the data's units and outliers)",
        epoch + 1
    ))
}

/// Trains `model` on `train`, selecting the parameters with the best validation NLL; both
/// datasets must be normalized. `on_epoch` is called after every epoch (progress, logging).
///
/// The same as [`train_with`] without a state to resume from and without stopping early.
pub fn train<F: Forecaster + ?Sized>(
    model: &mut F,
    train: &Dataset,
    val: &Dataset,
    cfg: &TrainConfig,
    mut on_epoch: impl FnMut(&EpochLog),
) -> Result<TrainReport> {
    train_with(model, train, val, cfg, None, |log, _, _| {
        on_epoch(log);
        ControlFlow::Continue(())
    })
}

/// Trains like [`train`], optionally continuing a stopped run from `resume` (its parameters are
/// written into `model`), calling `on_epoch` after every epoch with the epoch's log, the
/// [`Training`] (whose [`state`](Training::state) can be saved then) and the model.
/// `on_epoch` returning [`ControlFlow::Break`] stops after that epoch; the report and the
/// parameters kept are then those of the epochs run so far. To report an error out of the
/// callback (a failed save), keep it in a variable it captures and break.
pub fn train_with<F: Forecaster + ?Sized>(
    model: &mut F,
    train: &Dataset,
    val: &Dataset,
    cfg: &TrainConfig,
    resume: Option<TrainState>,
    mut on_epoch: impl FnMut(&EpochLog, &Training<'_>, &F) -> ControlFlow<()>,
) -> Result<TrainReport> {
    let mut training = match resume {
        None => Training::new(model, train, val, cfg)?,
        Some(state) => Training::resume(model, train, val, cfg, state)?,
    };
    while !training.is_done() {
        let log = training.run_epoch(model)?;
        if on_epoch(&log, &training, model).is_break() {
            break;
        }
    }
    training.finish(model)
}

/// A training run one epoch at a time, which can be stopped, saved as a [`TrainState`] and
/// continued in another process with bit-identical results.
///
/// Everything random or stateful of a run lives here or in the model's parameters: the batch
/// shuffling and each worker's mask stream (ChaCha8, continued from their exact word
/// position), Adam's moments and step count, the best parameters so far, the patience counter,
/// the learning-rate decays and the epoch logs. So `k` epochs, [`state`](Self::state), a fresh model,
/// [`resume`](Self::resume) and `E − k` epochs give the same parameters, losses and best epoch
/// as `E` epochs straight (tested in `crates/mts3/tests/resume.rs`, through the files on disk).
///
/// Time: [`TrainConfig::time_budget_s`] counts the training time of all parts of a resumed run
/// together (the time between a save and the resume does not count); each part's time is
/// measured while its `Training` lives.
pub struct Training<'d> {
    train: &'d Dataset,
    val: &'d Dataset,
    cfg: TrainConfig,
    curriculum: Curriculum,
    step: TrainStep,
    sampler: BatchSampler,
    best: ParamStore<f32>,
    logs: Vec<EpochLog>,
    best_epoch: usize,
    best_val_nll: f64,
    since_best: usize,
    // The learning-rate decays so far and the epochs since the better validation NLL or the
    // decay that came last (`since_best` until the first decay).
    lr_decays: u32,
    since_change: usize,
    steps: usize,
    elapsed_before: f64,
    start: Instant,
    failed: bool,
}

impl std::fmt::Debug for Training<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Training")
            .field("epochs_done", &self.logs.len())
            .field("best_epoch", &self.best_epoch)
            .field("best_val_nll", &self.best_val_nll)
            .field("steps", &self.steps)
            .finish_non_exhaustive()
    }
}

impl<'d> Training<'d> {
    /// A fresh run of `model` on `train` (model selection on `val`; both normalized).
    ///
    /// # Errors
    /// [`ModelError::Config`] for zero threads or batch size, no way to end (epochs, time budget and patience all 0), or an invalid curriculum;
    /// a shape error when `train`'s sequence length does not fit the model's strides.
    pub fn new<F: Forecaster + ?Sized>(
        model: &F,
        train: &'d Dataset,
        val: &'d Dataset,
        cfg: &TrainConfig,
    ) -> Result<Self> {
        cfg.check()?;
        model.check_steps(train.seq_len())?;
        // The protocol scores the steps after the context (docs/math.md (M49)): a context that
        // covers the validation sequences would leave nothing to select on, found only after
        // training.
        let (h, steps) = (model.window(val.seq_len()), val.seq_len());
        if val.n_sequences() > 0 && cfg.context(h) >= steps {
            return Err(ModelError::Config {
                field: if cfg.context_steps > 0 {
                    "context_steps"
                } else {
                    "context_windows"
                },
                reason: format!(
                    "{} observes {} of the {steps} steps of a validation sequence: nothing is \
                     left to predict (at most {} steps)",
                    cfg.context_key(h),
                    cfg.context(h),
                    steps.saturating_sub(1)
                ),
            });
        }
        // The masks' window from the training data's length (a one-level model's default
        // depends on it), fixed for the whole run.
        // (Resolved for the step only: the run's settings stay as given, so that a resumed
        // run's are compared as written.)
        let mut step_cfg = cfg.clone();
        if step_cfg.mask_window == 0 {
            step_cfg.mask_window = model.window(train.seq_len());
        }
        let curriculum = cfg.curriculum()?;
        Ok(Self {
            train,
            val,
            cfg: cfg.clone(),
            curriculum,
            step: TrainStep::new(model, &step_cfg)?,
            sampler: BatchSampler::new(train.n_sequences(), cfg.batch_size, true, cfg.seed)?,
            best: model.store().clone(),
            logs: Vec::new(),
            best_epoch: 0,
            best_val_nll: f64::INFINITY,
            since_best: 0,
            lr_decays: 0,
            since_change: 0,
            steps: 0,
            elapsed_before: 0.0,
            start: Instant::now(),
            failed: false,
        })
    }

    /// Continues the run saved in `state` (taken with [`state`](Self::state), possibly in
    /// another process) and writes its current parameters into `model`, which must have the
    /// architecture the state was taken with.
    ///
    /// `cfg` may differ from the saved run's only in `epochs`, `patience`, `patience_fraction`
    /// and `time_budget_s` (to train longer or stop sooner); any other difference would make a
    /// different run and is an error, as is a state of another architecture or training set
    /// size, or one whose parts do not fit together.
    pub fn resume<F: Forecaster + ?Sized>(
        model: &mut F,
        train: &'d Dataset,
        val: &'d Dataset,
        cfg: &TrainConfig,
        state: TrainState,
    ) -> Result<Self> {
        check_same_run(&state.progress.config, cfg)?;
        state.check(model)?;
        let TrainState {
            progress: p,
            param_names: _,
            param_shapes: _,
            params,
            best,
            adam_m,
            adam_v,
        } = state;
        let mut run = Self::new(model, train, val, cfg)?;
        if p.batch_order.len() != train.n_sequences() {
            return Err(ModelError::Shape {
                what: "training state",
                detail: format!(
                    "taken on a training set of {} sequences, this one has {}",
                    p.batch_order.len(),
                    train.n_sequences()
                ),
            });
        }
        run.sampler.restore(&p.batch_order, &p.batch_rng)?;
        run.step
            .restore(model.store(), adam_m, adam_v, p.adam_steps, &p.mask_rngs)?;
        set_values(&mut run.best, &best)?;
        set_values(model.store_mut(), &params)?;
        run.logs = p.epochs;
        run.best_epoch = p.best_epoch;
        run.best_val_nll = p.best_val_nll;
        run.since_best = p.since_best;
        run.lr_decays = p.lr_decays;
        run.since_change = p.since_change.unwrap_or(p.since_best);
        run.steps = p.steps;
        run.elapsed_before = p.elapsed_s;
        Ok(run)
    }

    /// Trains one more epoch: every batch of a fresh shuffle with new masks, then the
    /// validation NLL and model selection. Returns the epoch's log.
    ///
    /// # Errors
    /// [`ModelError::Diverged`] for a non-finite loss; any error leaves the run unusable
    /// (continue from the last saved state instead), and so does a `model` of another
    /// architecture.
    pub fn run_epoch<F: Forecaster + ?Sized>(&mut self, model: &mut F) -> Result<EpochLog> {
        self.usable(model)?;
        let result = self.epoch(model);
        if result.is_err() {
            self.failed = true;
        }
        result
    }

    fn epoch<F: Forecaster + ?Sized>(&mut self, model: &mut F) -> Result<EpochLog> {
        let epoch = self.logs.len();
        let p_task = self.curriculum.p_task(epoch);
        let batches: Vec<Vec<usize>> = self.sampler.epoch().map(<[usize]>::to_vec).collect();
        let (mut loss_sum, mut n_batches) = (0.0, 0usize);
        let (mut norm_sum, mut norm_max, mut n_clipped) = (0.0, 0.0f64, 0usize);
        let lr = self.lr();
        self.step.set_lr(lr)?;
        for indices in &batches {
            let loss = match self.step.run(model, self.train, indices, p_task) {
                Ok(loss) => loss,
                Err(e) if e.is_overflow() => return Err(diverged(&e.to_string(), epoch, lr)),
                Err(e) => return Err(e),
            };
            if !loss.is_finite() {
                return Err(diverged(&format!("loss {loss}"), epoch, lr));
            }
            let norm = self.step.grad_norm();
            norm_sum += norm;
            norm_max = norm_max.max(norm);
            n_clipped += usize::from(norm > self.cfg.clip_norm);
            loss_sum += loss;
            n_batches += 1;
            self.steps += 1;
        }
        let context = self.cfg.context(model.window(self.val.seq_len()));
        let (val_nll, val_coverage_90) =
            evaluate_validation(model, self.val, context, self.cfg.threads)?;
        let log = EpochLog {
            epoch,
            train_nll: loss_sum / n_batches.max(1) as f64,
            val_nll,
            val_coverage_90,
            elapsed_s: self.elapsed_s(),
            grad_norm_mean: norm_sum / n_batches.max(1) as f64,
            grad_norm_max: norm_max,
            clipped: n_clipped as f64 / n_batches.max(1) as f64,
            lr,
        };
        if val_nll < self.best_val_nll {
            self.best_val_nll = val_nll;
            self.best_epoch = epoch;
            copy_values(&mut self.best, model.store())?;
            self.since_best = 0;
            self.since_change = 0;
        } else {
            self.since_best += 1;
            self.since_change += 1;
        }
        self.logs.push(log.clone());
        self.decay_on_plateau();
        Ok(log)
    }

    /// Under `lr_decay`, lowers the next epochs' learning rate after `lr_decay_patience` epochs
    /// without a better validation NLL, counted from the curriculum's last stage (as patience
    /// is: a validation NLL that rises with the masked share is no plateau) and from the last
    /// decay, until the rate is at `lr_min`.
    fn decay_on_plateau(&mut self) {
        let cfg = &self.cfg;
        if !cfg.lr_at_floor(self.lr_decays)
            && self.since_change >= cfg.lr_decay_patience
            && self.since_last_stage() >= cfg.lr_decay_patience
        {
            self.lr_decays += 1;
            self.since_change = 0;
        }
    }

    /// Epochs completed since the curriculum's last stage began (0 before it).
    fn since_last_stage(&self) -> usize {
        self.logs
            .len()
            .saturating_sub(self.curriculum.last_stage_epoch())
    }

    /// The learning rate of the next epoch.
    pub fn lr(&self) -> f64 {
        self.cfg.lr_after(self.lr_decays)
    }

    /// Whether the run has ended: all `epochs` done (unless 0, no limit), `patience` epochs
    /// (grown by `patience_fraction`: [`TrainConfig::patience_at`]) without a better validation NLL, the time budget spent (checked after at least one epoch, so a fresh run
    /// trains at least one), or an epoch failed.
    pub fn is_done(&self) -> bool {
        self.failed || self.stop_reason() != StopReason::Stopped
    }

    /// Which stop rule holds now, patience before the epoch limit before the time budget
    /// ([`StopReason::Stopped`] while none does).
    pub fn stop_reason(&self) -> StopReason {
        let (cfg, done) = (&self.cfg, self.logs.len());
        // Patience counts from the curriculum's last stage: while the masked share still rises,
        // a validation NLL that stops improving says the task got harder, not that the model
        // converged (it ended the convergence budget's GRU at epoch 22 with epoch 1 selected).
        let since_last_stage = self.since_last_stage();
        // `patience_at` grows with the epochs trained under `patience_fraction`. Under a
        // learning-rate decay it counts at the floor only, from the decay that reached it: a
        // plateau at a larger rate lowers the rate instead.
        // Without a decay the rate is always at its floor and `since_change` is `since_best`.
        let waited = if cfg.lr_at_floor(self.lr_decays) {
            self.since_change
        } else {
            0
        };
        if cfg.patience > 0 && waited >= cfg.patience_at(done) && since_last_stage >= cfg.patience {
            StopReason::Patience
        } else if cfg.epochs > 0 && done >= cfg.epochs {
            StopReason::EpochLimit
        } else if cfg.time_budget_s > 0.0 && done > 0 && self.elapsed_s() >= cfg.time_budget_s {
            StopReason::TimeBudget
        } else {
            StopReason::Stopped
        }
    }

    /// Epochs completed, including those before a resume.
    pub fn epochs_done(&self) -> usize {
        self.logs.len()
    }

    /// Takes `seconds` off the training clock: time spent between epochs on work that is not
    /// training (a learning curve's test scoring), which neither the time budget nor the
    /// epochs' `elapsed_s` should count. At most the time since the run started is taken.
    pub fn exclude_seconds(&mut self, seconds: f64) {
        let s = seconds.clamp(0.0, self.elapsed_s());
        self.elapsed_before -= s;
    }

    /// The epoch with the best validation NLL so far (the one [`finish`](Self::finish) selects).
    pub fn best_epoch(&self) -> usize {
        self.best_epoch
    }

    /// The logs of the epochs completed.
    pub fn logs(&self) -> &[EpochLog] {
        &self.logs
    }

    /// The configuration this part of the run uses.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// Training seconds so far, over all parts of a resumed run.
    pub fn elapsed_s(&self) -> f64 {
        self.elapsed_before + self.start.elapsed().as_secs_f64()
    }

    /// Everything needed to continue the run later: pass it to [`resume`](Self::resume).
    ///
    /// # Errors
    /// When an epoch failed, or `model` is not the one being trained.
    pub fn state<F: Forecaster + ?Sized>(&self, model: &F) -> Result<TrainState> {
        self.usable(model)?;
        let (adam_m, adam_v, adam_steps) = self.step.adam_state();
        Ok(TrainState {
            param_names: model
                .store()
                .ids()
                .map(|id| model.store().name(id).map(str::to_string))
                .collect::<std::result::Result<_, _>>()?,
            param_shapes: model
                .store()
                .ids()
                .map(|id| model.store().value(id).map(|t| [t.rows(), t.cols()]))
                .collect::<std::result::Result<_, _>>()?,
            progress: TrainProgress {
                config: self.cfg.clone(),
                model_kind: model.kind().to_string(),
                model_config: model.config_value()?,
                epoch: self.logs.len(),
                steps: self.steps,
                adam_steps,
                elapsed_s: self.elapsed_s(),
                best_epoch: self.best_epoch,
                best_val_nll: self.best_val_nll,
                since_best: self.since_best,
                lr_decays: self.lr_decays,
                since_change: Some(self.since_change),
                epochs: self.logs.clone(),
                batch_order: self.sampler.order().to_vec(),
                batch_rng: self.sampler.rng_state(),
                mask_rngs: self.step.mask_states(),
            },
            params: values(model.store()),
            best: values(&self.best),
            adam_m,
            adam_v,
        })
    }

    /// Ends the run: writes the best parameters into `model` and reports every epoch (with
    /// those before a resume).
    pub fn finish<F: Forecaster + ?Sized>(self, model: &mut F) -> Result<TrainReport> {
        same_shapes(&self.best, model.store())?;
        copy_values(model.store_mut(), &self.best)?;
        Ok(TrainReport {
            stopped_by: self.stop_reason(),
            seconds: self.elapsed_s(),
            epochs: self.logs,
            best_epoch: self.best_epoch,
            best_val_nll: self.best_val_nll,
            steps: self.steps,
        })
    }

    fn usable<F: Forecaster + ?Sized>(&self, model: &F) -> Result<()> {
        if self.failed {
            return Err(ModelError::Config {
                field: "training",
                reason: "an epoch of this run failed; continue from the last saved state".into(),
            });
        }
        same_shapes(&self.best, model.store())
    }
}
