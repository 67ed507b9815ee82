//! One optimisation step (docs/math.md §12): the batch split across worker threads, each going
//! through its slice in micro-batches on its own tape and parameter copy; their gradients summed,
//! the norm clipped, one Adam step.
//!
//! Each worker records the forward pass of its slice, back-propagates, and the master sums the
//! workers' gradients weighted by slice size, so the result is the gradient of the whole
//! batch's mean loss. Masks are resampled every batch with the curriculum of docs/math.md (M46)
//! from each worker's own stream, seeded from `TrainConfig::seed`.

use mts3_data::batch::RngState;
use mts3_data::{Batch, Dataset, MaskSampler};
use mts3_nn::{Adam, AdamConfig, CacheSizes, ParamStore, Tape, Tensor, clip_grad_norm};

use super::state::copy_values;
use crate::SeqBatch;
use crate::config::TrainConfig;
use crate::error::{ModelError, Result};
use crate::forecaster::Forecaster;
use crate::loss::gaussian_nll_loss;
use crate::predict::to_seq;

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

/// Rows (`steps × sequences`) of a micro-batch of training or prediction for a model with
/// parameters `store`: `configured` ([`TrainConfig::micro_batch_rows`]) when positive, else as
/// many rows as keep one activation of the widest layer (`f32`) within the L2 cache `cache`
/// (`CacheSizes::detect()` in training and prediction). A worker splits its slice of the batch
/// into micro-batches of `max(1, rows / T)` sequences: 4 at `T = 450` with the Schunk setting's
/// 240-wide layers and a 2 MiB L2, 1 with a 512 KiB L2.
///
/// Why: at 14 400 rows (32 sequences of 450 steps) a 240-wide hidden layer is 13.8 MB and the
/// products stream it from memory; at 1 800 rows faer's products ran 1.3–1.9× faster in the
/// same runs (`docs/PERFORMANCE.md`, section `mts3-ssm`). Fewer sequences per micro-batch make
/// the filters' per-step products smaller and their overhead larger, so the micro-batch is as
/// large as the cache allows. The split changes only the order in which floating-point
/// gradients are summed, not the mathematics: the loss is a mean over rows and each
/// micro-batch's gradient is weighted by its share of the batch.
pub fn micro_batch_rows(store: &ParamStore<f32>, configured: usize, cache: CacheSizes) -> usize {
    if configured > 0 {
        return configured;
    }
    let widest = store
        .ids()
        .filter_map(|id| store.value(id).ok())
        .map(|t| t.rows().max(t.cols()))
        .max()
        .unwrap_or(1)
        .max(1);
    (cache.l2 / (widest * std::mem::size_of::<f32>())).max(1)
}

/// The training loss of one micro-batch, `seq` against `targets` with the NLL epsilon `eps`,
/// recorded on `tape` with the parameter values of `store` (the model's or a worker's clone);
/// its gradient times `weight` (the micro-batch's share of the step's batch) is added into
/// `store`'s gradients. Returns the unweighted loss. The gradient half of [`TrainStep::run`];
/// public so that the training-path parity test checks the code that trains.
pub fn accumulate_gradient<F: Forecaster + ?Sized>(
    model: &F,
    store: &mut ParamStore<f32>,
    tape: &mut Tape<f32>,
    seq: &SeqBatch<f32>,
    targets: &Tensor<f32>,
    eps: f64,
    weight: f32,
) -> Result<f64> {
    tape.reset();
    let (mean, var) = model.forward_with(store, tape, seq)?;
    let loss = gaussian_nll_loss(tape, mean, var, targets, eps)?;
    let value = f64::from(tape.value(loss)?.as_slice()[0]);
    tape.backward_with(loss, &[weight])?;
    tape.accumulate_param_grads(store)?;
    Ok(value)
}

/// The update half of [`TrainStep::run`], on the gradients already in `model`'s store: their
/// global norm clipped to `clip_norm` (docs/math.md §12), one `adam` step, then the model's
/// constraints. Returns the norm before clipping.
pub fn apply_update<F: Forecaster + ?Sized>(
    model: &mut F,
    adam: &mut Adam<f32>,
    clip_norm: f64,
) -> Result<f64> {
    let norm = clip_grad_norm(model.store_mut(), clip_norm)?;
    adam.step(model.store_mut())?;
    model.constrain()?;
    Ok(norm)
}

/// One optimisation step, taken again and again: the workers, their tapes and parameter copies,
/// and Adam's state, reused from step to step (no allocation per time step; a warmed-up step
/// reuses every buffer of the tapes). [`Training`](super::Training) takes one per batch; the
/// user-facing run builder is `mts3::Trainer`.
pub struct TrainStep {
    cfg: TrainConfig,
    adam: Adam<f32>,
    workers: Vec<Worker>,
    eps: f64,
    /// Rows per micro-batch, [`micro_batch_rows`].
    micro_rows: usize,
    /// The global gradient norm of the last step, before the clip.
    grad_norm: f64,
}

impl std::fmt::Debug for TrainStep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrainStep")
            .field("cfg", &self.cfg)
            .field("workers", &self.workers.len())
            .finish()
    }
}

impl TrainStep {
    /// Prepares `cfg.threads` workers for `model`.
    pub fn new<F: Forecaster + ?Sized>(model: &F, cfg: &TrainConfig) -> Result<Self> {
        if cfg.threads == 0 || cfg.batch_size == 0 {
            return Err(ModelError::Config {
                field: "threads / batch_size",
                reason: "must be positive".into(),
            });
        }
        let mask_cfg = cfg.mask_params(cfg.mask_window_or(model.window(usize::MAX)))?;
        let adam = Adam::new(
            AdamConfig {
                lr: cfg.lr,
                ..AdamConfig::default()
            }
            .check()?,
        );
        let workers = (0..cfg.threads)
            .map(|w| Worker {
                store: model.store().clone(),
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
            eps: model.train_nll_eps(),
            micro_rows: micro_batch_rows(model.store(), cfg.micro_batch_rows, CacheSizes::detect()),
            grad_norm: 0.0,
        })
    }

    /// One step on the sequences `indices` of `data` (normalized) with window-mask rate
    /// `p_task`: forward and backward split across the workers, gradient clip, Adam. Returns the
    /// batch's mean training loss.
    pub fn run<F: Forecaster + ?Sized>(
        &mut self,
        model: &mut F,
        data: &Dataset,
        indices: &[usize],
        p_task: f64,
    ) -> Result<f64> {
        let total = indices.len();
        if total == 0 {
            return Err(ModelError::Shape {
                what: "batch",
                detail: "no sequences".into(),
            });
        }
        let steps = data.seq_len();
        let per = total.div_ceil(self.workers.len());
        let micro_len = (self.micro_rows / steps.max(1)).max(1);
        let eps = self.eps;
        let model_ref: &F = model;
        let results: Vec<Result<()>> = std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .workers
                .iter_mut()
                .zip(indices.chunks(per))
                .map(|(wk, chunk)| {
                    scope.spawn(move || -> Result<()> {
                        copy_values(&mut wk.store, model_ref.store())?;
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
                            let seq = to_seq(&wk.batch, &wk.observed, wk.batch.seq_len())?;
                            let targets = Tensor::from_slice(
                                steps * micro.len(),
                                wk.batch.obs_dim(),
                                wk.batch.targets(),
                            )?;
                            let weight = micro.len() as f32 / total as f32;
                            let loss = accumulate_gradient(
                                model_ref,
                                &mut wk.store,
                                &mut wk.tape,
                                &seq,
                                &targets,
                                eps,
                                weight,
                            )?;
                            wk.loss += loss * micro.len() as f64 / n as f64;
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
        let store = model.store_mut();
        store.zero_grad();
        let mut loss = 0.0;
        for (wk, chunk) in self.workers.iter().zip(indices.chunks(per)) {
            add_grads(store, &wk.store)?;
            loss += wk.loss * chunk.len() as f64 / total as f64;
        }
        self.grad_norm = if loss.is_finite() {
            apply_update(model, &mut self.adam, self.cfg.clip_norm)?
        } else {
            f64::NAN
        };
        Ok(loss)
    }

    /// The global norm of the last step's gradient before the clip (NaN after a non-finite
    /// loss, 0 before the first step).
    pub fn grad_norm(&self) -> f64 {
        self.grad_norm
    }

    /// Adam's moments and step count.
    /// Sets the learning rate of the next steps (a schedule's, `[train] lr_decay`).
    pub(super) fn set_lr(&mut self, lr: f64) -> Result<()> {
        Ok(self.adam.set_lr(lr)?)
    }

    pub(super) fn adam_state(&self) -> (Vec<Vec<f32>>, Vec<Vec<f32>>, u64) {
        (
            self.adam.first_moments().to_vec(),
            self.adam.second_moments().to_vec(),
            self.adam.steps(),
        )
    }

    /// Each worker's mask stream.
    pub(super) fn mask_states(&self) -> Vec<RngState> {
        self.workers.iter().map(|w| w.masks.rng_state()).collect()
    }

    /// Continues from saved Adam moments and mask streams (one per worker).
    pub(super) fn restore(
        &mut self,
        store: &ParamStore<f32>,
        m: Vec<Vec<f32>>,
        v: Vec<Vec<f32>>,
        steps: u64,
        masks: &[RngState],
    ) -> Result<()> {
        if masks.len() != self.workers.len() {
            return Err(ModelError::Shape {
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
