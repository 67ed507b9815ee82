//! Training (SPEC §6) and long-horizon prediction (SPEC §7).
//!
//! One training step: `threads` workers each record the forward pass of their slice of the batch
//! on their own tape and parameter copy, back-propagate, and the master sums their gradients
//! (weighted by slice size, so the result is the gradient of the whole batch's mean loss),
//! clips the norm to 5 and takes an Adam step. A worker goes through its slice in micro-batches
//! of about [`MICRO_BATCH_ROWS`] rows, accumulating their gradients: the activations of a
//! micro-batch stay in the core's L2 cache from one layer to the next and from the forward pass
//! to the backward pass. Masks are resampled every batch with the curriculum of SPEC §6; every
//! random draw comes from `TrainConfig::seed`.
//!
//! A run can be stopped and continued: [`Training`] drives it one epoch at a time, its
//! [`Training::state`] is a serialisable [`TrainState`] (the `mts3` crate's `checkpoint`
//! module writes it as a safetensors file), and [`Training::resume`] continues it with
//! bit-identical results. [`train`] is [`train_with`] without resuming; [`train_with`]'s callback
//! can save a state after every epoch and stop early.

use std::ops::ControlFlow;
use std::time::Instant;

use mts3_data::batch::RngState;
use mts3_data::{Batch, BatchSampler, Curriculum, Dataset, MaskSampler, TrainMaskConfig};
use mts3_nn::{Adam, AdamConfig, ParamStore, Tape, Tensor, clip_grad_norm};
use serde::{Deserialize, Serialize};

use crate::config::ModelConfig;
use crate::error::{Result, SsmError};
use crate::model::{Mts3, SeqBatch};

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
    /// resumed run ([`Training::resume`]) counts the seconds of all its parts together.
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

/// One epoch's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochLog {
    /// Epoch index from 0.
    pub epoch: usize,
    /// Mean training loss over the epoch's batches (normalized NLL, imputation masks).
    pub train_nll: f64,
    /// Long-horizon NLL on the validation split (normalized).
    pub val_nll: f64,
    /// Seconds since training started.
    pub elapsed_s: f64,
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
}

fn to_seq(batch: &Batch, observed: &[bool]) -> Result<SeqBatch<f32>> {
    let (b, t) = (batch.batch(), batch.seq_len());
    Ok(SeqBatch {
        batch: b,
        steps: t,
        obs: Tensor::from_slice(t * b, batch.obs_dim(), batch.obs())?,
        act: Tensor::from_slice(t * b, batch.act_dim(), batch.act())?,
        observed: observed.to_vec(),
    })
}

/// Window length the masks and the evaluation protocol use: the first slow level's stride, or
/// for a one-level model its `tbptt` window (else 75 steps, capped at `T`), so that one- and
/// two-level models of the same `H` are trained and scored alike.
fn mask_window(model: &Mts3<f32>, steps: usize) -> usize {
    let cfg = model.config();
    match (cfg.strides.first(), cfg.tbptt) {
        (Some(&h), _) => h,
        (None, 0) => steps.clamp(1, 75),
        (None, h) => h.min(steps),
    }
}

/// Copies every parameter value of `src` into `dst` (same names and shapes, as clones are).
fn copy_values(dst: &mut ParamStore<f32>, src: &ParamStore<f32>) -> Result<()> {
    for id in src.ids() {
        let v = src.value(id)?.as_slice();
        dst.value_mut(id)?.as_mut_slice().copy_from_slice(v);
    }
    Ok(())
}

/// Adds every gradient of `src` into `dst`.
fn add_grads(dst: &mut ParamStore<f32>, src: &ParamStore<f32>) -> Result<()> {
    for id in src.ids() {
        let g = src.grad(id)?.as_slice();
        for (d, s) in dst.grad_mut(id)?.as_mut_slice().iter_mut().zip(g) {
            *d += *s;
        }
    }
    Ok(())
}

struct Worker {
    store: ParamStore<f32>,
    tape: Tape<f32>,
    batch: Batch,
    masks: MaskSampler,
    /// The observation flags of the current micro-batch (time-major).
    observed: Vec<bool>,
    loss: f64,
}

/// Rows (`steps × sequences`) of a training micro-batch: a worker splits its slice of the batch
/// into micro-batches of `max(1, MICRO_BATCH_ROWS / T)` sequences (4 for `T = 450`).
///
/// Why: at 14 400 rows (32 sequences of 450 steps) a 240-wide hidden layer is 13.8 MB and the
/// products stream it from memory; at 1 800 rows faer's products ran 1.3–1.9× faster in the
/// same runs (`docs/PERFORMANCE.md`, section `mts3-ssm`). Fewer sequences per micro-batch make
/// the filters' per-step products smaller and their overhead larger: of 1, 2, 3, 4, 6, 8 and 16
/// sequences per micro-batch in the Schunk setting, 2 and 4 were the fastest, within noise of
/// each other. The split changes only the order in which floating-point gradients are summed,
/// not the mathematics: the loss is a mean over rows and each micro-batch's gradient is weighted
/// by its share of the batch.
pub const MICRO_BATCH_ROWS: usize = 2048;

/// One optimisation step at a time: the workers, their tapes and parameter copies, and Adam's
/// state, reused from step to step (no allocation per time step; a warmed-up step reuses every
/// buffer of the tapes).
pub struct Trainer {
    cfg: TrainConfig,
    adam: Adam<f32>,
    workers: Vec<Worker>,
    eps: f64,
    /// Rows per micro-batch, [`MICRO_BATCH_ROWS`] (the unit tests vary it).
    micro_rows: usize,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("cfg", &self.cfg)
            .field("workers", &self.workers.len())
            .finish()
    }
}

impl Trainer {
    /// Prepares `cfg.threads` workers for `model`.
    pub fn new(model: &Mts3<f32>, cfg: &TrainConfig) -> Result<Self> {
        if cfg.threads == 0 || cfg.batch_size == 0 {
            return Err(SsmError::Config {
                field: "threads / batch_size",
                reason: "must be positive".into(),
            });
        }
        let mask_cfg = TrainMaskConfig {
            step_observed: cfg.step_observed,
            ..TrainMaskConfig::paper(mask_window(model, usize::MAX))
        }
        .check()?;
        let adam = Adam::new(
            AdamConfig {
                lr: cfg.lr,
                ..AdamConfig::default()
            }
            .check()?,
        );
        let workers = (0..cfg.threads)
            .map(|w| Worker {
                store: model.store.clone(),
                tape: Tape::new(),
                batch: Batch::default(),
                masks: MaskSampler::new(mask_cfg, cfg.seed.wrapping_add(1 + w as u64)),
                observed: Vec::new(),
                loss: 0.0,
            })
            .collect();
        Ok(Self {
            cfg: cfg.clone(),
            adam,
            workers,
            eps: model.config().compat.train_nll_eps(),
            micro_rows: MICRO_BATCH_ROWS,
        })
    }

    /// One step on the sequences `indices` of `data` (normalized) with window-mask rate
    /// `p_task`: forward and backward split across the workers, gradient clip, Adam. Returns the
    /// batch's mean training loss.
    pub fn step(
        &mut self,
        model: &mut Mts3<f32>,
        data: &Dataset,
        indices: &[usize],
        p_task: f64,
    ) -> Result<f64> {
        let total = indices.len();
        if total == 0 {
            return Err(SsmError::Shape {
                what: "batch",
                detail: "no sequences".into(),
            });
        }
        let steps = data.seq_len();
        let per = total.div_ceil(self.workers.len());
        let micro_len = (self.micro_rows / steps.max(1)).max(1);
        let eps = self.eps;
        let model_ref: &Mts3<f32> = model;
        let results: Vec<Result<()>> = std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .workers
                .iter_mut()
                .zip(indices.chunks(per))
                .map(|(wk, chunk)| {
                    scope.spawn(move || -> Result<()> {
                        copy_values(&mut wk.store, &model_ref.store)?;
                        // One mask draw for the worker's whole slice, as without micro-batches:
                        // the masks do not depend on the micro-batch size.
                        let n = chunk.len();
                        let mask = wk.masks.sample(n, steps, p_task)?;
                        wk.store.zero_grad();
                        wk.loss = 0.0;
                        for (i, micro) in chunk.chunks(micro_len).enumerate() {
                            let (s0, s1) = (i * micro_len, i * micro_len + micro.len());
                            wk.observed.clear();
                            for t in 0..steps {
                                wk.observed
                                    .extend_from_slice(&mask.observed()[t * n + s0..t * n + s1]);
                            }
                            wk.batch.gather_into(data, micro)?;
                            let seq = to_seq(&wk.batch, &wk.observed)?;
                            let targets = Tensor::from_slice(
                                steps * micro.len(),
                                wk.batch.obs_dim(),
                                wk.batch.targets(),
                            )?;
                            wk.tape.reset();
                            let trace = model_ref.forward_with(&wk.store, &mut wk.tape, &seq)?;
                            let loss = model_ref.nll(&mut wk.tape, &trace, &targets, eps)?;
                            let share = micro.len() as f64 / n as f64;
                            wk.loss += f64::from(wk.tape.value(loss)?.as_slice()[0]) * share;
                            let weight = micro.len() as f32 / total as f32;
                            wk.tape.backward_with(loss, &[weight])?;
                            wk.tape.accumulate_param_grads(&mut wk.store)?;
                        }
                        Ok(())
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("worker panicked"))
                .collect()
        });
        for r in results {
            r?;
        }
        model.store.zero_grad();
        let mut loss = 0.0;
        for (wk, chunk) in self.workers.iter().zip(indices.chunks(per)) {
            add_grads(&mut model.store, &wk.store)?;
            loss += wk.loss * chunk.len() as f64 / total as f64;
        }
        if loss.is_finite() {
            clip_grad_norm(&mut model.store, self.cfg.clip_norm)?;
            self.adam.step(&mut model.store)?;
        }
        Ok(loss)
    }

    /// Adam's moments and step count.
    fn adam_state(&self) -> (Vec<Vec<f32>>, Vec<Vec<f32>>, u64) {
        (
            self.adam.first_moments().to_vec(),
            self.adam.second_moments().to_vec(),
            self.adam.steps(),
        )
    }

    /// Each worker's mask stream.
    fn mask_states(&self) -> Vec<RngState> {
        self.workers.iter().map(|w| w.masks.rng_state()).collect()
    }

    /// Continues from saved Adam moments and mask streams (one per worker).
    fn restore(
        &mut self,
        store: &ParamStore<f32>,
        m: Vec<Vec<f32>>,
        v: Vec<Vec<f32>>,
        steps: u64,
        masks: &[RngState],
    ) -> Result<()> {
        if masks.len() != self.workers.len() {
            return Err(SsmError::Shape {
                what: "training state",
                detail: format!(
                    "{} mask streams for {} workers",
                    masks.len(),
                    self.workers.len()
                ),
            });
        }
        self.adam.set_state(store, m, v, steps)?;
        for (w, r) in self.workers.iter_mut().zip(masks) {
            w.masks.set_rng_state(r);
        }
        Ok(())
    }
}

/// Trains `model` on `train`, selecting the parameters with the best validation NLL; both
/// datasets must be normalized. `on_epoch` is called after every epoch (progress, logging).
///
/// The same as [`train_with`] without a state to resume from and without stopping early.
pub fn train(
    model: &mut Mts3<f32>,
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
pub fn train_with(
    model: &mut Mts3<f32>,
    train: &Dataset,
    val: &Dataset,
    cfg: &TrainConfig,
    resume: Option<TrainState>,
    mut on_epoch: impl FnMut(&EpochLog, &Training<'_>, &Mts3<f32>) -> ControlFlow<()>,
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
/// position), Adam's moments and step count, the best parameters so far, the patience counter
/// and the epoch logs. So `k` epochs, [`state`](Self::state), a fresh model,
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
    trainer: Trainer,
    sampler: BatchSampler,
    best: ParamStore<f32>,
    logs: Vec<EpochLog>,
    best_epoch: usize,
    best_val_nll: f64,
    since_best: usize,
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
    /// [`SsmError::Config`] for zero threads, batch size or epochs, or an invalid curriculum;
    /// a shape error when `train`'s sequence length does not fit the model's strides.
    pub fn new(
        model: &Mts3<f32>,
        train: &'d Dataset,
        val: &'d Dataset,
        cfg: &TrainConfig,
    ) -> Result<Self> {
        if cfg.threads == 0 || cfg.batch_size == 0 || cfg.epochs == 0 {
            return Err(SsmError::Config {
                field: "threads / batch_size / epochs",
                reason: "must be positive".into(),
            });
        }
        model.config().check_steps(train.seq_len())?;
        let curriculum = Curriculum {
            start: cfg.curriculum_start,
            increment: cfg.curriculum_increment,
            every: cfg.curriculum_every,
            max: cfg.curriculum_max,
        }
        .check()?;
        Ok(Self {
            train,
            val,
            cfg: cfg.clone(),
            curriculum,
            trainer: Trainer::new(model, cfg)?,
            sampler: BatchSampler::new(train.n_sequences(), cfg.batch_size, true, cfg.seed)?,
            best: model.store.clone(),
            logs: Vec::new(),
            best_epoch: 0,
            best_val_nll: f64::INFINITY,
            since_best: 0,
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
    /// `cfg` may differ from the saved run's only in `epochs`, `patience` and `time_budget_s`
    /// (to train longer or stop sooner); any other difference would make a different run and
    /// is an error, as is a state of another architecture or training set size, or one whose
    /// parts do not fit together.
    pub fn resume(
        model: &mut Mts3<f32>,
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
            return Err(SsmError::Shape {
                what: "training state",
                detail: format!(
                    "taken on a training set of {} sequences, this one has {}",
                    p.batch_order.len(),
                    train.n_sequences()
                ),
            });
        }
        run.sampler.restore(&p.batch_order, &p.batch_rng)?;
        run.trainer
            .restore(&model.store, adam_m, adam_v, p.adam_steps, &p.mask_rngs)?;
        set_values(&mut run.best, &best)?;
        set_values(&mut model.store, &params)?;
        run.logs = p.epochs;
        run.best_epoch = p.best_epoch;
        run.best_val_nll = p.best_val_nll;
        run.since_best = p.since_best;
        run.steps = p.steps;
        run.elapsed_before = p.elapsed_s;
        Ok(run)
    }

    /// Trains one more epoch: every batch of a fresh shuffle with new masks, then the
    /// validation NLL and model selection. Returns the epoch's log.
    ///
    /// # Errors
    /// [`SsmError::Diverged`] for a non-finite loss; any error leaves the run unusable
    /// (continue from the last saved state instead), and so does a `model` of another
    /// architecture.
    pub fn run_epoch(&mut self, model: &mut Mts3<f32>) -> Result<EpochLog> {
        self.usable(model)?;
        let result = self.epoch(model);
        if result.is_err() {
            self.failed = true;
        }
        result
    }

    fn epoch(&mut self, model: &mut Mts3<f32>) -> Result<EpochLog> {
        let epoch = self.logs.len();
        let p_task = self.curriculum.p_task(epoch);
        let batches: Vec<Vec<usize>> = self.sampler.epoch().map(<[usize]>::to_vec).collect();
        let (mut loss_sum, mut n_batches) = (0.0, 0usize);
        for indices in &batches {
            let loss = self.trainer.step(model, self.train, indices, p_task)?;
            if !loss.is_finite() {
                return Err(SsmError::Diverged(format!("loss {loss} at epoch {epoch}")));
            }
            loss_sum += loss;
            n_batches += 1;
            self.steps += 1;
        }
        let val_nll = evaluate_nll(model, self.val, self.cfg.context_windows, self.cfg.threads)?;
        let log = EpochLog {
            epoch,
            train_nll: loss_sum / n_batches.max(1) as f64,
            val_nll,
            elapsed_s: self.elapsed_s(),
        };
        if val_nll < self.best_val_nll {
            self.best_val_nll = val_nll;
            self.best_epoch = epoch;
            copy_values(&mut self.best, &model.store)?;
            self.since_best = 0;
        } else {
            self.since_best += 1;
        }
        self.logs.push(log.clone());
        Ok(log)
    }

    /// Whether the run has ended: all `epochs` done, `patience` epochs without a better
    /// validation NLL, the time budget spent (checked after at least one epoch, so a fresh run
    /// trains at least one), or an epoch failed.
    pub fn is_done(&self) -> bool {
        let (cfg, done) = (&self.cfg, self.logs.len());
        self.failed
            || done >= cfg.epochs
            || (cfg.patience > 0 && self.since_best >= cfg.patience)
            || (cfg.time_budget_s > 0.0 && done > 0 && self.elapsed_s() >= cfg.time_budget_s)
    }

    /// Epochs completed, including those before a resume.
    pub fn epochs_done(&self) -> usize {
        self.logs.len()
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
    pub fn state(&self, model: &Mts3<f32>) -> Result<TrainState> {
        self.usable(model)?;
        let (adam_m, adam_v, adam_steps) = self.trainer.adam_state();
        Ok(TrainState {
            param_names: model
                .store
                .ids()
                .map(|id| model.store.name(id).map(str::to_string))
                .collect::<std::result::Result<_, _>>()?,
            param_shapes: model
                .store
                .ids()
                .map(|id| model.store.value(id).map(|t| [t.rows(), t.cols()]))
                .collect::<std::result::Result<_, _>>()?,
            progress: TrainProgress {
                config: self.cfg.clone(),
                model_config: model.config().as_config().clone(),
                epoch: self.logs.len(),
                steps: self.steps,
                adam_steps,
                elapsed_s: self.elapsed_s(),
                best_epoch: self.best_epoch,
                best_val_nll: self.best_val_nll,
                since_best: self.since_best,
                epochs: self.logs.clone(),
                batch_order: self.sampler.order().to_vec(),
                batch_rng: self.sampler.rng_state(),
                mask_rngs: self.trainer.mask_states(),
            },
            params: values(&model.store),
            best: values(&self.best),
            adam_m,
            adam_v,
        })
    }

    /// Ends the run: writes the best parameters into `model` and reports every epoch (with
    /// those before a resume).
    pub fn finish(self, model: &mut Mts3<f32>) -> Result<TrainReport> {
        same_shapes(&self.best, &model.store)?;
        copy_values(&mut model.store, &self.best)?;
        Ok(TrainReport {
            seconds: self.elapsed_s(),
            epochs: self.logs,
            best_epoch: self.best_epoch,
            best_val_nll: self.best_val_nll,
            steps: self.steps,
        })
    }

    fn usable(&self, model: &Mts3<f32>) -> Result<()> {
        if self.failed {
            return Err(SsmError::Config {
                field: "training",
                reason: "an epoch of this run failed; continue from the last saved state".into(),
            });
        }
        same_shapes(&self.best, &model.store)
    }
}

/// Everything a stopped run needs to continue with the same numbers (see [`Training`]): its
/// progress (serialisable on its own, e.g. as JSON) and four sets of tensors, each one buffer
/// per parameter in the model's [`ParamStore`] order, named and shaped by `param_names` and
/// `param_shapes`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Counters, logs, random streams, configurations.
    pub progress: TrainProgress,
    /// The parameters' names, in the store's order.
    pub param_names: Vec<String>,
    /// The parameters' shapes `[rows, cols]`.
    pub param_shapes: Vec<[usize; 2]>,
    /// The parameters when the state was taken.
    pub params: Vec<Vec<f32>>,
    /// The parameters of the best epoch so far.
    pub best: Vec<Vec<f32>>,
    /// Adam's first moments (empty before the first step).
    pub adam_m: Vec<Vec<f32>>,
    /// Adam's second moments (empty before the first step).
    pub adam_v: Vec<Vec<f32>>,
}

/// The non-tensor part of a [`TrainState`]. Its floats are serialised as strings of their
/// shortest exact decimal form (`"0.1"`, `"inf"`), so that a round trip through JSON gives the
/// same bits (JSON parsers in general, serde_json's default one included, may round the last
/// digit).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainProgress {
    /// The configuration the run was started with.
    pub config: TrainConfig,
    /// The configuration of the model trained.
    pub model_config: ModelConfig,
    /// Epochs completed.
    pub epoch: usize,
    /// Training steps taken.
    pub steps: usize,
    /// Adam's step count.
    pub adam_steps: u64,
    /// Training seconds so far.
    #[serde(with = "exact_f64")]
    pub elapsed_s: f64,
    /// Epoch of the best validation NLL so far.
    pub best_epoch: usize,
    /// The best validation NLL so far (infinite before the first epoch).
    #[serde(with = "exact_f64")]
    pub best_val_nll: f64,
    /// Epochs since the best one.
    pub since_best: usize,
    /// The log of every epoch completed.
    #[serde(with = "exact_logs")]
    pub epochs: Vec<EpochLog>,
    /// The batch sampler's current order of the training sequences.
    pub batch_order: Vec<usize>,
    /// The batch sampler's random stream.
    pub batch_rng: RngState,
    /// Each worker's mask stream, worker 0 first.
    pub mask_rngs: Vec<RngState>,
}

impl TrainState {
    /// Checks that the parts fit together and fit `model`'s parameters (number, sizes), and that
    /// every value is finite.
    pub fn check(&self, model: &Mts3<f32>) -> Result<()> {
        let p = &self.progress;
        let bad = |detail: String| SsmError::Shape {
            what: "training state",
            detail,
        };
        if p.epochs.len() != p.epoch || p.epochs.iter().enumerate().any(|(i, e)| e.epoch != i) {
            return Err(bad(format!(
                "{} epochs completed but {} logs (numbered 0, 1, …)",
                p.epoch,
                p.epochs.len()
            )));
        }
        if p.epoch > 0 && (p.best_epoch >= p.epoch || p.since_best > p.epoch) {
            return Err(bad(format!(
                "best epoch {} / {} since best, of {} epochs",
                p.best_epoch, p.since_best, p.epoch
            )));
        }
        if p.mask_rngs.len() != p.config.threads {
            return Err(bad(format!(
                "{} mask streams for {} threads",
                p.mask_rngs.len(),
                p.config.threads
            )));
        }
        if let Some(key) = json_difference(&p.model_config, model.config().as_config()) {
            return Err(bad(format!(
                "taken on a model with another configuration (`{key}` differs)"
            )));
        }
        let store = &model.store;
        if self.param_names.len() != store.len() || self.param_shapes.len() != store.len() {
            return Err(bad(format!(
                "{} parameter names and {} shapes, the model has {} parameters",
                self.param_names.len(),
                self.param_shapes.len(),
                store.len()
            )));
        }
        for ((id, name), shape) in store.ids().zip(&self.param_names).zip(&self.param_shapes) {
            let t = store.value(id)?;
            let (ours, theirs) = (store.name(id)?, [t.rows(), t.cols()]);
            if ours != name || theirs != *shape {
                return Err(bad(format!(
                    "parameter {} is `{name}` {shape:?} in the state, `{ours}` {theirs:?} in the model",
                    id.index()
                )));
            }
        }
        let sets: [(&str, &Vec<Vec<f32>>); 4] = [
            ("params", &self.params),
            ("best", &self.best),
            ("adam_m", &self.adam_m),
            ("adam_v", &self.adam_v),
        ];
        for (what, set) in sets {
            if set.is_empty() && what.starts_with("adam") && p.adam_steps == 0 {
                continue;
            }
            if set.len() != store.len() {
                return Err(bad(format!(
                    "{what}: {} tensors, the model has {} parameters",
                    set.len(),
                    store.len()
                )));
            }
            for (id, buf) in store.ids().zip(set) {
                let n = store.value(id)?.as_slice().len();
                if buf.len() != n {
                    return Err(bad(format!(
                        "{what}.{}: {} values, the model's parameter has {n}",
                        store.name(id)?,
                        buf.len()
                    )));
                }
                if let Some(i) = buf.iter().position(|v| !v.is_finite()) {
                    return Err(SsmError::NonFinite {
                        what: "training state tensor",
                        index: i,
                    });
                }
            }
        }
        Ok(())
    }
}

/// The first key (a dotted path) where `a` and `b` differ as JSON, with floats compared to 1e-12
/// relative (configs may have come through a JSON file whose parser rounds the last digit).
fn json_difference<T: Serialize>(a: &T, b: &T) -> Option<String> {
    use serde_json::Value;
    fn diff(a: &Value, b: &Value, at: &str) -> Option<String> {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                for (k, v) in x {
                    let path = if at.is_empty() {
                        k.clone()
                    } else {
                        format!("{at}.{k}")
                    };
                    match y.get(k) {
                        Some(w) => {
                            if let Some(d) = diff(v, w, &path) {
                                return Some(d);
                            }
                        }
                        None => return Some(path),
                    }
                }
                y.keys()
                    .find(|k| !x.contains_key(*k))
                    .map(|k| format!("{at}.{k}"))
            }
            (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
                .iter()
                .zip(y)
                .enumerate()
                .find_map(|(i, (v, w))| diff(v, w, &format!("{at}[{i}]"))),
            (Value::Number(x), Value::Number(y)) => match (x.as_f64(), y.as_f64()) {
                (Some(u), Some(v)) if u == v || (u - v).abs() <= 1e-12 * u.abs().max(v.abs()) => {
                    None
                }
                _ if x == y => None,
                _ => Some(at.to_string()),
            },
            _ if a == b => None,
            _ => Some(at.to_string()),
        }
    }
    match (serde_json::to_value(a), serde_json::to_value(b)) {
        (Ok(x), Ok(y)) => diff(&x, &y, ""),
        _ => Some("(not serialisable)".into()),
    }
}

/// A resumed run must be the same run: only its length and stopping rules may change.
fn check_same_run(saved: &TrainConfig, cfg: &TrainConfig) -> Result<()> {
    // Floats may have come through JSON, whose parsers may round the last digit: compare the
    // values as they read back.
    let json = |v: f64| {
        serde_json::to_string(&v)
            .ok()
            .and_then(|s| serde_json::from_str::<f64>(&s).ok())
    };
    let same_f = |a: f64, b: f64| a == b || json(a) == Some(b) || json(b) == Some(a);
    let floats = [
        ("lr", saved.lr, cfg.lr),
        ("clip_norm", saved.clip_norm, cfg.clip_norm),
        ("step_observed", saved.step_observed, cfg.step_observed),
        (
            "curriculum_start",
            saved.curriculum_start,
            cfg.curriculum_start,
        ),
        (
            "curriculum_increment",
            saved.curriculum_increment,
            cfg.curriculum_increment,
        ),
        ("curriculum_max", saved.curriculum_max, cfg.curriculum_max),
    ];
    let ints = [
        ("batch_size", saved.batch_size as u64, cfg.batch_size as u64),
        ("seed", saved.seed, cfg.seed),
        (
            "curriculum_every",
            saved.curriculum_every as u64,
            cfg.curriculum_every as u64,
        ),
        (
            "context_windows",
            saved.context_windows as u64,
            cfg.context_windows as u64,
        ),
        ("threads", saved.threads as u64, cfg.threads as u64),
    ];
    let differs = floats
        .iter()
        .find(|(_, a, b)| !same_f(*a, *b))
        .map(|(f, a, b)| (*f, a.to_string(), b.to_string()))
        .or_else(|| {
            ints.iter()
                .find(|(_, a, b)| a != b)
                .map(|(f, a, b)| (*f, a.to_string(), b.to_string()))
        });
    match differs {
        None => Ok(()),
        Some((field, a, b)) => Err(SsmError::Config {
            field,
            reason: format!(
                "the saved run used {a}, resuming with {b}; a resumed run continues the same \
                 run, so only epochs, patience and time_budget_s may change"
            ),
        }),
    }
}

/// Every value of `store`, one buffer per parameter.
fn values(store: &ParamStore<f32>) -> Vec<Vec<f32>> {
    store
        .ids()
        .map(|id| {
            store
                .value(id)
                .map(|t| t.as_slice().to_vec())
                .unwrap_or_default()
        })
        .collect()
}

/// Writes `bufs` (checked sizes) into `store`'s values.
fn set_values(store: &mut ParamStore<f32>, bufs: &[Vec<f32>]) -> Result<()> {
    let ids: Vec<_> = store.ids().collect();
    for (id, b) in ids.into_iter().zip(bufs) {
        store.value_mut(id)?.as_mut_slice().copy_from_slice(b);
    }
    Ok(())
}

/// `Ok` when `a` and `b` hold parameters of the same names and shapes.
fn same_shapes(a: &ParamStore<f32>, b: &ParamStore<f32>) -> Result<()> {
    let differs = a.len() != b.len()
        || a.ids().zip(b.ids()).any(|(i, j)| {
            a.name(i).ok() != b.name(j).ok()
                || a.value(i).map(Tensor::shape).ok() != b.value(j).map(Tensor::shape).ok()
        });
    if differs {
        return Err(SsmError::Weights(
            "the model is not the one this run trains (other parameters or shapes)".into(),
        ));
    }
    Ok(())
}

/// Floats as strings of their shortest round-trip decimal form (`{:?}`), parsed back exactly.
mod exact_f64 {
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    pub(super) fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format!("{v:?}"))
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        let s = String::deserialize(d)?;
        s.parse()
            .map_err(|_| D::Error::custom(format!("`{s}` is not a number")))
    }
}

/// Epoch logs with exact floats.
mod exact_logs {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use super::EpochLog;

    #[derive(Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Exact {
        epoch: usize,
        #[serde(with = "super::exact_f64")]
        train_nll: f64,
        #[serde(with = "super::exact_f64")]
        val_nll: f64,
        #[serde(with = "super::exact_f64")]
        elapsed_s: f64,
    }

    pub(super) fn serialize<S: Serializer>(logs: &[EpochLog], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(logs.iter().map(|l| Exact {
            epoch: l.epoch,
            train_nll: l.train_nll,
            val_nll: l.val_nll,
            elapsed_s: l.elapsed_s,
        }))
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<EpochLog>, D::Error> {
        Ok(Vec::<Exact>::deserialize(d)?
            .into_iter()
            .map(|e| EpochLog {
                epoch: e.epoch,
                train_nll: e.train_nll,
                val_nll: e.val_nll,
                elapsed_s: e.elapsed_s,
            })
            .collect())
    }
}

/// Long-horizon predictions of a whole dataset (SPEC §7): the first `context_windows` windows
/// observed, the rest predicted open loop under the true actions.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Sequences `N`.
    pub n: usize,
    /// Steps `T`.
    pub steps: usize,
    /// Channels `D`.
    pub dim: usize,
    /// First scored target step of the long-horizon protocol, `context_windows·H`: steps
    /// `0..context` are observed, and targets `context..T` (`T − context` steps, SPEC §7's
    /// horizon) are scored. (Target `context − 1`, i.e. `o_context`, is unobserved too but is
    /// the one-step prediction from the last observation, so the protocol does not score it.)
    pub context: usize,
    /// Predicted means, time-major `T × N × D` (row `t·N + n`), normalized.
    pub mean: Vec<f32>,
    /// Predicted variances, same layout.
    pub var: Vec<f32>,
}

/// Predictions of the sequences from index `.0` on: means and variances, time-major.
type ChunkPrediction = (usize, Vec<f32>, Vec<f32>);

/// Predicts every sequence of `data` (normalized) with the long-horizon protocol, in batches
/// split across `threads`.
pub fn predict(
    model: &Mts3<f32>,
    data: &Dataset,
    context_windows: usize,
    threads: usize,
) -> Result<Prediction> {
    let (n, steps, dim) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    model.config().check_steps(steps)?;
    let h = mask_window(model, steps);
    let context = (context_windows * h).min(steps);
    let mut mean = vec![0.0f32; steps * n * dim];
    let mut var = vec![0.0f32; steps * n * dim];
    let threads = threads.max(1);
    // Micro-batches as in training (see `MICRO_BATCH_ROWS`), at least two per thread.
    let chunk = (MICRO_BATCH_ROWS / steps.max(1)).clamp(1, n.div_ceil(2 * threads).max(1));
    let starts: Vec<usize> = (0..n).step_by(chunk).collect();
    let results: Vec<Result<ChunkPrediction>> = std::thread::scope(|scope| {
        let handles: Vec<_> = starts
            .chunks(starts.len().div_ceil(threads))
            .map(|group| {
                let group = group.to_vec();
                scope.spawn(move || {
                    let mut out = Vec::new();
                    // One tape per thread: a reset tape reuses its buffers.
                    let mut tape = Tape::new();
                    for s in group {
                        let idx: Vec<usize> = (s..(s + chunk).min(n)).collect();
                        let b = idx.len();
                        let batch = Batch::gather(data, &idx)?;
                        let observed: Vec<bool> = (0..steps * b).map(|r| r / b < context).collect();
                        let seq = to_seq(&batch, &observed)?;
                        tape.reset();
                        let trace = model.forward(&mut tape, &seq)?;
                        out.push((
                            s,
                            tape.value(trace.pred.0)?.as_slice().to_vec(),
                            tape.value(trace.pred.1)?.as_slice().to_vec(),
                        ));
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| match h.join().expect("prediction worker panicked") {
                Ok(v) => v.into_iter().map(Ok).collect::<Vec<_>>(),
                Err(e) => vec![Err(e)],
            })
            .collect()
    });
    for r in results {
        let (s, m, v) = r?;
        // An unstable (e.g. untrained) transition can overflow over a long open-loop horizon:
        // say so instead of returning infinities.
        if let Some(i) = m.iter().chain(&v).position(|x| !x.is_finite()) {
            let b = m.len() / (steps * dim);
            let t = (i % m.len()) / (b * dim);
            return Err(SsmError::Diverged(format!(
                "prediction overflowed at step {t} of {steps} (sequences from {s}): the model's \
                 open-loop dynamics are unstable over this horizon"
            )));
        }
        let b = m.len() / (steps * dim);
        for t in 0..steps {
            for j in 0..b {
                let src = (t * b + j) * dim;
                let dst = (t * n + s + j) * dim;
                mean[dst..dst + dim].copy_from_slice(&m[src..src + dim]);
                var[dst..dst + dim].copy_from_slice(&v[src..src + dim]);
            }
        }
    }
    Ok(Prediction {
        n,
        steps,
        dim,
        context,
        mean,
        var,
    })
}

/// Mean NLL per step (normalized, summed over channels) of the long-horizon predictions over the
/// predicted horizon; `+∞` when the prediction overflows ([`SsmError::is_overflow`]).
pub fn evaluate_nll(
    model: &Mts3<f32>,
    data: &Dataset,
    context_windows: usize,
    threads: usize,
) -> Result<f64> {
    let p = match predict(model, data, context_windows, threads) {
        Ok(p) => p,
        // An open-loop prediction that overflows (an unstable model early in training, over a
        // long horizon) is infinitely bad, not a failure: model selection passes it over.
        Err(e) if e.is_overflow() => return Ok(f64::INFINITY),
        Err(e) => return Err(e),
    };
    let eps = model.config().compat.eval_nll_eps();
    let ln2pi = (2.0 * std::f64::consts::PI).ln();
    let (n, dim) = (p.n, p.dim);
    let (mut total, mut count) = (0.0, 0usize);
    for t in p.context..p.steps {
        for j in 0..n {
            let y = &data.sequence_targets(j)[t * dim..(t + 1) * dim];
            let base = (t * n + j) * dim;
            for d in 0..dim {
                let v = f64::from(p.var[base + d]) + eps;
                let e = f64::from(y[d]) - f64::from(p.mean[base + d]);
                total += 0.5 * (v.ln() + ln2pi + e * e / v);
            }
            count += 1;
        }
    }
    if count == 0 {
        return Err(SsmError::Shape {
            what: "evaluation horizon",
            detail: "no predicted steps after the context".into(),
        });
    }
    Ok(total / count as f64)
}

/// Root mean squared error of the long-horizon means over the predicted horizon, after mapping
/// both through `denorm(channel, value)` (e.g. the inverse of the normalizer).
pub fn horizon_rmse(p: &Prediction, data: &Dataset, denorm: impl Fn(usize, f32) -> f64) -> f64 {
    let (n, dim) = (p.n, p.dim);
    let (mut se, mut count) = (0.0, 0usize);
    for t in p.context..p.steps {
        for j in 0..n {
            let y = &data.sequence_targets(j)[t * dim..(t + 1) * dim];
            let base = (t * n + j) * dim;
            for d in 0..dim {
                let e = denorm(d, y[d]) - denorm(d, p.mean[base + d]);
                se += e * e;
                count += 1;
            }
        }
    }
    (se / count.max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mts3_data::Normalizer;

    fn data() -> Dataset {
        let sim = mts3_sim::preset("switching-lds").unwrap().simulator;
        let d = sim.simulate(6, 30, 2).unwrap().to_dataset().unwrap();
        Normalizer::fit(&d).unwrap().normalize(&d).unwrap()
    }

    fn model(d: &Dataset, latent: usize, seed: u64) -> Mts3<f32> {
        let cfg = ModelConfig {
            obs_dim: d.obs_dim(),
            act_dim: d.act_dim(),
            latent,
            strides: vec![10],
            encoder_hidden: 8,
            control_hidden: 8,
            abstract_hidden: 8,
            decoder_hidden: 8,
            ..ModelConfig::default()
        }
        .check()
        .unwrap();
        Mts3::new(cfg, seed).unwrap()
    }

    fn cfg() -> TrainConfig {
        TrainConfig {
            epochs: 4,
            batch_size: 2,
            threads: 2,
            seed: 5,
            ..TrainConfig::default()
        }
    }

    fn bits(m: &Mts3<f32>) -> Vec<u32> {
        values(&m.store)
            .concat()
            .iter()
            .map(|v| v.to_bits())
            .collect()
    }

    fn losses(r: &TrainReport) -> Vec<(u64, u64)> {
        r.epochs
            .iter()
            .map(|e| (e.train_nll.to_bits(), e.val_nll.to_bits()))
            .collect()
    }

    /// A step through micro-batches of one sequence gives the loss and the gradient of the same
    /// step on each worker's whole slice at once (up to the order of float summation).
    #[test]
    fn micro_batches_give_the_whole_slice_gradient() {
        let d = data();
        let cfg = TrainConfig {
            batch_size: 5,
            ..cfg()
        };
        let indices = [0, 3, 1, 5, 2];
        let step = |micro_rows: usize| {
            let mut m = model(&d, 3, 1);
            let mut trainer = Trainer::new(&m, &cfg).unwrap();
            trainer.micro_rows = micro_rows;
            let loss = trainer.step(&mut m, &d, &indices, 0.5).unwrap();
            let grads: Vec<Vec<f32>> = m
                .store
                .ids()
                .map(|id| m.store.grad(id).unwrap().as_slice().to_vec())
                .collect();
            (loss, grads)
        };
        // 30 steps: one sequence per micro-batch, against one micro-batch per worker slice.
        let (loss_1, g_1) = step(1);
        let (loss_all, g_all) = step(usize::MAX);
        assert!((loss_1 - loss_all).abs() <= 1e-5 * loss_all.abs().max(1.0));
        let norm: f64 = g_all
            .concat()
            .iter()
            .map(|&x| f64::from(x).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            norm > 1e-3,
            "a vanishing gradient would prove nothing ({norm})"
        );
        for (a, b) in g_1.concat().iter().zip(g_all.concat().iter()) {
            assert!((a - b).abs() <= 1e-5 * norm as f32, "{a} vs {b}");
        }
    }

    #[test]
    fn a_resumed_run_is_bit_identical_to_a_straight_one() {
        let d = data();
        let mut straight = model(&d, 3, 1);
        let a = train(&mut straight, &d, &d, &cfg(), |_| {}).unwrap();

        let mut first = model(&d, 3, 1);
        let mut run = Training::new(&first, &d, &d, &cfg()).unwrap();
        for _ in 0..2 {
            run.run_epoch(&mut first).unwrap();
        }
        let json = serde_json::to_string(&run.state(&first).unwrap()).unwrap();
        drop(run);
        let state: TrainState = serde_json::from_str(&json).unwrap();
        assert_eq!(state.progress.epoch, 2);

        // Another initialisation: every parameter must come from the state.
        let mut resumed = model(&d, 3, 99);
        let b = train_with(&mut resumed, &d, &d, &cfg(), Some(state), |_, _, _| {
            ControlFlow::Continue(())
        })
        .unwrap();
        let (x, y) = (bits(&straight), bits(&resumed));
        assert_eq!(x.len(), y.len());
        let differ = x.iter().zip(&y).filter(|(a, b)| a != b).count();
        assert_eq!(differ, 0, "{differ} of {} parameters differ", x.len());
        assert_eq!(losses(&a), losses(&b));
        assert_eq!((a.best_epoch, a.steps), (b.best_epoch, b.steps));
        assert_eq!(a.best_val_nll.to_bits(), b.best_val_nll.to_bits());
    }

    #[test]
    fn the_callback_can_stop_and_a_changed_run_is_refused() {
        let d = data();
        let mut m = model(&d, 3, 1);
        let mut saved = None;
        let r = train_with(&mut m, &d, &d, &cfg(), None, |log, run, model| {
            assert_eq!(run.epochs_done(), log.epoch + 1);
            saved = Some(run.state(model).unwrap());
            ControlFlow::Break(())
        })
        .unwrap();
        assert_eq!(r.epochs.len(), 1);
        let state = saved.unwrap();

        // A different learning rate would be another run.
        let lr = TrainConfig { lr: 1e-3, ..cfg() };
        let err = Training::resume(&mut model(&d, 3, 0), &d, &d, &lr, state.clone()).unwrap_err();
        assert!(matches!(err, SsmError::Config { field: "lr", .. }), "{err}");
        // Another architecture.
        let err = Training::resume(&mut model(&d, 4, 0), &d, &d, &cfg(), state.clone());
        assert!(err.is_err());
        // Same shapes, another configuration.
        let mut other_cfg = model(&d, 3, 0).config().as_config().clone();
        other_cfg.initial_variance = 5.0;
        let mut other = Mts3::new(other_cfg.check().unwrap(), 0).unwrap();
        let err = Training::resume(&mut other, &d, &d, &cfg(), state.clone()).unwrap_err();
        assert!(err.to_string().contains("initial_variance"), "{err}");
        // Another training set size.
        let sim = mts3_sim::preset("switching-lds").unwrap().simulator;
        let other = sim.simulate(5, 30, 2).unwrap().to_dataset().unwrap();
        assert!(Training::resume(&mut model(&d, 3, 0), &other, &d, &cfg(), state.clone()).is_err());
        // Parts that do not fit together.
        let mut broken = state.clone();
        broken.progress.epoch = 3;
        assert!(Training::resume(&mut model(&d, 3, 0), &d, &d, &cfg(), broken).is_err());
        let mut broken = state.clone();
        broken.best[0][0] = f32::NAN;
        assert!(Training::resume(&mut model(&d, 3, 0), &d, &d, &cfg(), broken).is_err());

        // More epochs may be asked for; the time budget counts the time before the resume.
        let longer = TrainConfig { epochs: 9, ..cfg() };
        let run = Training::resume(&mut model(&d, 3, 0), &d, &d, &longer, state.clone()).unwrap();
        assert!(!run.is_done());
        let mut spent = state;
        spent.progress.elapsed_s = 100.0;
        let budget = TrainConfig {
            time_budget_s: 50.0,
            ..cfg()
        };
        let run = Training::resume(&mut model(&d, 3, 0), &d, &d, &budget, spent).unwrap();
        assert!(run.is_done() && run.elapsed_s() >= 100.0);
    }

    #[test]
    fn progress_floats_survive_json_exactly() {
        for v in [
            0.1,
            1.0 / 3.0,
            -12.345_678_901_234_567,
            1e-300,
            f64::INFINITY,
        ] {
            #[derive(Serialize, Deserialize)]
            struct W(#[serde(with = "exact_f64")] f64);
            let back: W = serde_json::from_str(&serde_json::to_string(&W(v)).unwrap()).unwrap();
            assert_eq!(back.0.to_bits(), v.to_bits());
        }
    }
}
