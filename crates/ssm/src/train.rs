//! Training (SPEC §6) and long-horizon prediction (SPEC §7).
//!
//! One training step: `threads` workers each record the forward pass of their slice of the batch
//! on their own tape and parameter copy, back-propagate, and the master sums their gradients
//! (weighted by slice size, so the result is the gradient of the whole batch's mean loss),
//! clips the norm to 5 and takes an Adam step. Masks are resampled every batch with the
//! curriculum of SPEC §6; every random draw comes from `TrainConfig::seed`.

use std::time::Instant;

use mts3_data::{Batch, BatchSampler, Curriculum, Dataset, MaskSampler, TrainMaskConfig};
use mts3_nn::{Adam, AdamConfig, ParamStore, Tape, Tensor, clip_grad_norm};
use serde::{Deserialize, Serialize};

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
    /// Stop after this many seconds of training (0 = no limit); checked between epochs.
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
#[derive(Debug, Clone, Serialize)]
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
    loss: f64,
}

/// One optimisation step at a time: the workers, their tapes and parameter copies, and Adam's
/// state, reused from step to step (no allocation per time step; a warmed-up step reuses every
/// buffer of the tapes).
pub struct Trainer {
    cfg: TrainConfig,
    adam: Adam<f32>,
    workers: Vec<Worker>,
    eps: f64,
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
                loss: 0.0,
            })
            .collect();
        Ok(Self {
            cfg: cfg.clone(),
            adam,
            workers,
            eps: model.config().compat.train_nll_eps(),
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
                        wk.batch.gather_into(data, chunk)?;
                        let mask = wk.masks.sample(chunk.len(), steps, p_task)?;
                        let seq = to_seq(&wk.batch, mask.observed())?;
                        let targets = Tensor::from_slice(
                            steps * chunk.len(),
                            wk.batch.obs_dim(),
                            wk.batch.targets(),
                        )?;
                        wk.tape.reset();
                        let trace = model_ref.forward_with(&wk.store, &mut wk.tape, &seq)?;
                        let loss = model_ref.nll(&mut wk.tape, &trace, &targets, eps)?;
                        wk.loss = f64::from(wk.tape.value(loss)?.as_slice()[0]);
                        let weight = chunk.len() as f32 / total as f32;
                        wk.tape.backward_with(loss, &[weight])?;
                        wk.store.zero_grad();
                        wk.tape.accumulate_param_grads(&mut wk.store)?;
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
}

/// Trains `model` on `train`, selecting the parameters with the best validation NLL; both
/// datasets must be normalized. `on_epoch` is called after every epoch (progress, logging).
pub fn train(
    model: &mut Mts3<f32>,
    train: &Dataset,
    val: &Dataset,
    cfg: &TrainConfig,
    mut on_epoch: impl FnMut(&EpochLog),
) -> Result<TrainReport> {
    if cfg.threads == 0 || cfg.batch_size == 0 || cfg.epochs == 0 {
        return Err(SsmError::Config {
            field: "threads / batch_size / epochs",
            reason: "must be positive".into(),
        });
    }
    let steps = train.seq_len();
    model.config().check_steps(steps)?;
    let curriculum = Curriculum {
        start: cfg.curriculum_start,
        increment: cfg.curriculum_increment,
        every: cfg.curriculum_every,
        max: cfg.curriculum_max,
    }
    .check()?;
    let mut trainer = Trainer::new(model, cfg)?;
    let mut sampler = BatchSampler::new(train.n_sequences(), cfg.batch_size, true, cfg.seed)?;
    let start = Instant::now();
    let mut report = TrainReport {
        epochs: Vec::new(),
        best_epoch: 0,
        best_val_nll: f64::INFINITY,
        steps: 0,
        seconds: 0.0,
    };
    let mut best = model.store.clone();
    let mut since_best = 0usize;
    for epoch in 0..cfg.epochs {
        let p_task = curriculum.p_task(epoch);
        let batches: Vec<Vec<usize>> = sampler.epoch().map(|c| c.to_vec()).collect();
        let (mut loss_sum, mut n_batches) = (0.0, 0usize);
        for indices in &batches {
            let loss = trainer.step(model, train, indices, p_task)?;
            if !loss.is_finite() {
                return Err(SsmError::Diverged(format!("loss {loss} at epoch {epoch}")));
            }
            loss_sum += loss;
            n_batches += 1;
            report.steps += 1;
        }
        let val_nll = evaluate_nll(model, val, cfg.context_windows, cfg.threads)?;
        let log = EpochLog {
            epoch,
            train_nll: loss_sum / n_batches.max(1) as f64,
            val_nll,
            elapsed_s: start.elapsed().as_secs_f64(),
        };
        on_epoch(&log);
        report.epochs.push(log);
        if val_nll < report.best_val_nll {
            report.best_val_nll = val_nll;
            report.best_epoch = epoch;
            copy_values(&mut best, &model.store)?;
            since_best = 0;
        } else {
            since_best += 1;
        }
        if cfg.patience > 0 && since_best >= cfg.patience {
            break;
        }
        if cfg.time_budget_s > 0.0 && start.elapsed().as_secs_f64() >= cfg.time_budget_s {
            break;
        }
    }
    copy_values(&mut model.store, &best)?;
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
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
    let chunk = n.div_ceil(threads).clamp(1, 64);
    let starts: Vec<usize> = (0..n).step_by(chunk).collect();
    let results: Vec<Result<ChunkPrediction>> = std::thread::scope(|scope| {
        let handles: Vec<_> = starts
            .chunks(starts.len().div_ceil(threads))
            .map(|group| {
                let group = group.to_vec();
                scope.spawn(move || {
                    let mut out = Vec::new();
                    for s in group {
                        let idx: Vec<usize> = (s..(s + chunk).min(n)).collect();
                        let b = idx.len();
                        let batch = Batch::gather(data, &idx)?;
                        let observed: Vec<bool> = (0..steps * b).map(|r| r / b < context).collect();
                        let seq = to_seq(&batch, &observed)?;
                        let mut tape = Tape::new();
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
/// predicted horizon.
pub fn evaluate_nll(
    model: &Mts3<f32>,
    data: &Dataset,
    context_windows: usize,
    threads: usize,
) -> Result<f64> {
    let p = predict(model, data, context_windows, threads)?;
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
