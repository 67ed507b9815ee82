//! The long-horizon prediction protocol (docs/math.md §15), the one way the workspace predicts a dataset:
//! [`predict`] a [`Forecast`] (`mts3_metrics`' forecast type) with the first windows observed and
//! the rest open loop, and [`evaluate_nll`], its validation score.

use mts3_data::{Batch, Dataset};
use mts3_metrics::{Divergence, Forecast, Layout};
use mts3_nn::{Tape, Tensor};

use crate::batch::SeqBatch;
use crate::error::{ModelError, Result};
use crate::forecaster::Forecaster;
use crate::micro_batch_rows;

pub use crate::rollout::{
    ROLLOUT_MEAN_BOUND, ROLLOUT_VAR_BOUND, check_rollout, first_beyond, first_implausible,
};

/// Predicts every sequence of `data` (normalized) with the long-horizon protocol (docs/math.md §15): the
/// first `context_windows` windows observed, the rest predicted open loop under the logged
/// actions, in batches split across `threads`.
///
/// The forecast is time-major `T × N × D` in normalized units; row `t` predicts target `t` (the
/// observation after step `t`). Its `context` is `context_windows·H` (capped at `T`): steps
/// `0..context` are observed, and targets `context..T` (`T − context` steps, docs/math.md §15's horizon)
/// are scored. Target `context − 1`, i.e. `o_context`, is unobserved too but is the one-step
/// prediction from the last observation, so the protocol does not score it.
///
/// # Errors
/// [`ModelError::RolloutDiverged`] when the open-loop prediction overflows or leaves the plausible
/// range ([`ROLLOUT_MEAN_BOUND`], [`ROLLOUT_VAR_BOUND`]) — an unstable model over a long
/// horizon — naming the step, the sequence and, for MTS3, the level; shape errors for data that
/// do not fit the model; [`ModelError::OutOfMemory`] when the forecast cannot be allocated.
pub fn predict<F: Forecaster + ?Sized>(
    model: &F,
    data: &Dataset,
    context_windows: usize,
    threads: usize,
) -> Result<Forecast> {
    let context = context_windows.saturating_mul(model.window(data.seq_len()));
    predict_checked(model, data, context, threads, Bounds::Fail, 0)
}

/// [`predict`] with the context given in steps (`[train] context_steps`): steps `0..context`
/// observed (capped at `T`), the rest predicted open loop. The one implementation of the
/// long-horizon protocol: [`predict`], [`evaluate_nll`] and the facade's prediction of a
/// caller's arrays all run it.
///
/// # Errors
/// As [`predict`].
pub fn predict_steps<F: Forecaster + ?Sized>(
    model: &F,
    data: &Dataset,
    context: usize,
    threads: usize,
) -> Result<Forecast> {
    predict_checked(model, data, context, threads, Bounds::Fail, 0)
}

/// [`predict_steps`] for scoring (docs/math.md (M50a)): a sequence whose rollout leaves the
/// bounds is predicted up to
/// the step it did (NaN after) and recorded in the forecast's
/// [`diverged`](Forecast::diverged), instead of failing the whole prediction; the other
/// sequences are predicted as by `predict_steps`. Scoring such a forecast
/// ([`Forecast::horizon`], `mts3_metrics::evaluate`) covers the steps before the first
/// divergence and says so. `mts3 eval`, `compare`, `reproduce` and a run's evaluation use it.
///
/// # Errors
/// As [`predict`], except [`ModelError::RolloutDiverged`].
pub fn predict_for_scoring<F: Forecaster + ?Sized>(
    model: &F,
    data: &Dataset,
    context: usize,
    threads: usize,
) -> Result<Forecast> {
    predict_checked(model, data, context, threads, Bounds::Record, 0)
}

/// [`predict_steps`] for a caller that reads only the horizon and the one-step prediction
/// before it: rows `context − 1..T` (the predictions of `o_context … o_T`) are those of
/// `predict_steps` (to the rounding of products over fewer rows); the rows before are zero,
/// mean and variance, as the model may skip their decoding ([`Forecaster::forecast_from`]).
/// `mts3::Model::predict` runs it.
///
/// # Errors
/// As [`predict`].
pub fn predict_horizon<F: Forecaster + ?Sized>(
    model: &F,
    data: &Dataset,
    context: usize,
    threads: usize,
) -> Result<Forecast> {
    predict_checked(
        model,
        data,
        context,
        threads,
        Bounds::Fail,
        context.saturating_sub(1),
    )
}

/// How a prediction holds its rollout to the bounds ([`first_implausible`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Bounds {
    /// A rollout beyond them is an error ([`ModelError::RolloutDiverged`]).
    Fail,
    /// A sequence whose rollout leaves them is predicted up to the step it does, and recorded
    /// in the forecast ([`Forecast::diverged`]): the scoring protocol's forecast.
    Record,
    /// Finiteness only, through `forward_with` as training records it: model selection's
    /// forecast (an epoch whose validation means reach 10⁷ is a bad epoch with a large NLL, not
    /// a failure, and a NaN or infinity scores +∞ either way).
    FiniteOnly,
}

/// One sequence's (or one chunk's) prediction: the sequences from index `first` on, means and
/// variances time-major `steps × b × D`, and the sequences that left the bounds.
struct Chunk {
    first: usize,
    mean: Vec<f32>,
    var: Vec<f32>,
    diverged: Vec<Divergence>,
}

/// [`predict`], under `bounds`. Rows before `read_from` are read by nobody
/// ([`Forecaster::forecast_from`]).
fn predict_checked<F: Forecaster + ?Sized>(
    model: &F,
    data: &Dataset,
    context: usize,
    threads: usize,
    bounds: Bounds,
    read_from: usize,
) -> Result<Forecast> {
    let (n, steps, dim) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    model.check_steps(steps)?;
    // A caller that knows which of its options makes the length checks first, naming it; this
    // is the check of every other caller (a library's), before anything of this size exists.
    check_prediction_memory(model, n, steps, threads, "steps", steps)?;
    let context = context.min(steps);
    let len = steps.saturating_mul(n).saturating_mul(dim);
    let mut mean = crate::bounds::try_zeroed::<f32>(len, "the forecast's means")?;
    let mut var = crate::bounds::try_zeroed::<f32>(len, "the forecast's variances")?;
    let Plan {
        chunk, per_thread, ..
    } = plan(model, n, steps, threads);
    let starts: Vec<usize> = (0..n).step_by(chunk).collect();
    let results: Vec<Result<Chunk>> = std::thread::scope(|scope| {
        let handles: Vec<_> = starts
            .chunks(per_thread)
            .map(|group| {
                let group = group.to_vec();
                scope.spawn(move || {
                    let mut out = Vec::new();
                    // One tape per thread: a reset tape reuses its buffers.
                    let mut tape = Tape::new();
                    let protocol = Protocol {
                        model,
                        data,
                        context,
                        bounds,
                        read_from,
                    };
                    for s in group {
                        let idx: Vec<usize> = (s..(s + chunk).min(n)).collect();
                        out.push(protocol.chunk(&mut tape, &idx)?);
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
    let mut diverged = Vec::new();
    for r in results {
        let Chunk {
            first: s,
            mean: m,
            var: v,
            diverged: d,
        } = r?;
        let b = m.len() / (steps * dim);
        for t in 0..steps {
            for j in 0..b {
                let src = (t * b + j) * dim;
                let dst = (t * n + s + j) * dim;
                mean[dst..dst + dim].copy_from_slice(&m[src..src + dim]);
                var[dst..dst + dim].copy_from_slice(&v[src..src + dim]);
            }
        }
        diverged.extend(d);
    }
    let layout = Layout::new(steps, n, dim)?;
    Ok(Forecast::new(layout, context, mean, var)?.with_divergences(diverged)?)
}

/// How a prediction splits its sequences: `chunk` sequences per call of the model, `per_thread`
/// calls per worker thread, `threads` workers.
struct Plan {
    threads: usize,
    chunk: usize,
    per_thread: usize,
}

/// The split of [`predict_checked`]: micro-batches as in training (see `micro_batch_rows`), at
/// least two per thread.
fn plan<F: Forecaster + ?Sized>(model: &F, n: usize, steps: usize, threads: usize) -> Plan {
    let threads = threads.max(1);
    let rows = micro_batch_rows(model.store(), 0, mts3_nn::CacheSizes::detect());
    let chunk = (rows / steps.max(1)).clamp(1, n.div_ceil(2 * threads).max(1));
    let per_thread = n.div_ceil(chunk).div_ceil(threads).max(1);
    Plan {
        threads: n.div_ceil(chunk).div_ceil(per_thread).max(1),
        chunk,
        per_thread,
    }
}

/// Bytes a prediction of `sequences` sequences of `steps` steps on `threads` threads surely holds
/// at once, a lower bound (saturating): the forecast's means and variances twice (the
/// assembled forecast and the chunks' own), and for each sequence predicted at the same time
/// the model's attention weights over its steps ([`Forecaster::attention_bytes`]: quadratic in
/// `steps`) and what its tape records per step (measured on a short prediction,
/// `recorded_bytes_per_step`). `sequences` at once are `threads` chunks of the split the prediction uses.
pub fn prediction_bytes<F: Forecaster + ?Sized>(
    model: &F,
    sequences: usize,
    steps: usize,
    threads: usize,
) -> u64 {
    let Plan { threads, chunk, .. } = plan(model, sequences, steps, threads);
    let at_once = (chunk.saturating_mul(threads)).min(sequences) as u64;
    let per_step = recorded_bytes_per_step(model, steps);
    let (steps, n, d) = (steps as u64, sequences as u64, model.obs_dim() as u64);
    let forecast = steps.saturating_mul(n).saturating_mul(d).saturating_mul(16);
    let per_sequence = model
        .attention_bytes(steps as usize)
        .unwrap_or(0)
        .saturating_add(steps.saturating_mul(per_step));
    forecast.saturating_add(at_once.saturating_mul(per_sequence))
}

/// Bytes the model's tape records per predicted step of one sequence, measured: the growth of
/// the recording from `k` to `2k` steps of a short prediction of zeros (the first half
/// observed, the last row read), over `k` — a recurrent model's recording is affine in the steps, so this slope
/// times the steps is at most what a long one records. Without a short length the model takes
/// (or should the short prediction fail), one value of its widest layer per step instead.
/// Attention's quadratic part is counted apart ([`Forecaster::attention_bytes`]).
fn recorded_bytes_per_step<F: Forecaster + ?Sized>(model: &F, steps: usize) -> u64 {
    let store = model.store();
    let widest = store
        .ids()
        .filter_map(|id| store.value(id).ok())
        .map(|t| t.rows().max(t.cols()))
        .max()
        .unwrap_or(1) as u64;
    let fallback = widest.saturating_mul(4);
    // The shortest length from 8 steps on that the model takes (MTS3: a multiple of its top
    // stride), and twice it; both far below the length checked, else nothing is gained.
    let Some(k) =
        (8..=4096).find(|&k| model.check_steps(k).is_ok() && model.check_steps(2 * k).is_ok())
    else {
        return fallback;
    };
    if steps < 4 * k {
        return fallback;
    }
    let recorded = |len: usize| -> Option<u64> {
        let (d, a) = (model.obs_dim(), model.act_dim());
        let batch = SeqBatch {
            batch: 1,
            steps: len,
            obs: Tensor::zeros(len, d),
            act: Tensor::zeros(len, a),
            observed: (0..len).map(|t| t < len / 2).collect(),
        };
        let mut tape = Tape::new();
        // Only the last row read, as the least any caller reads (MTS3 then skips decoding
        // the others): the slope stays below every prediction's.
        model
            .forecast_from(store, &mut tape, &batch, true, len - 1)
            .ok()?;
        Some(tape.recorded_bytes())
    };
    match (recorded(k), recorded(2 * k)) {
        (Some(a), Some(b)) if b > a => ((b - a) / k as u64).max(fallback),
        _ => fallback,
    }
}

/// Refuses a prediction whose [`prediction_bytes`] exceed the memory this process may still take
/// ([`crate::bounds::available_memory`]) or the hard cap, naming `field = value`, the option or
/// key that makes the length (`[data] seq_len`, `--windows`), and the bytes. Why before the
/// prediction: a Transformer's attention over 30 000 steps needs tens of gigabytes, allocated
/// a buffer at a time by the layers (an abort, or the kernel's OOM kill, half-way through).
///
/// # Errors
/// [`ModelError::TooLarge`].
pub fn check_prediction_memory<F: Forecaster + ?Sized>(
    model: &F,
    sequences: usize,
    steps: usize,
    threads: usize,
    field: &'static str,
    value: impl std::fmt::Display,
) -> Result<()> {
    let bytes = prediction_bytes(model, sequences, steps, threads);
    let Plan { threads, chunk, .. } = plan(model, sequences, steps, threads);
    let at_once = chunk.saturating_mul(threads).min(sequences);
    let attention = model.attention_bytes(steps).map_or_else(String::new, |b| {
        format!(
            ", each with {} of attention weights over its steps",
            crate::bounds::human_bytes(b)
        )
    });
    crate::bounds::check_bytes(
        field,
        value,
        &format!(
            "the {} model's prediction of {sequences} sequence(s) of {steps} steps ({at_once} at \
             once{attention})",
            model.kind()
        ),
        (bytes < u64::MAX).then_some(bytes),
        crate::bounds::available_memory(),
    )
}

/// What every chunk of one prediction shares.
struct Protocol<'a, F: ?Sized> {
    model: &'a F,
    data: &'a Dataset,
    context: usize,
    bounds: Bounds,
    read_from: usize,
}

impl<F: Forecaster + ?Sized> Protocol<'_, F> {
    /// The prediction of the sequences `idx` (consecutive). Under [`Bounds::Record`] a chunk
    /// whose rollout leaves the bounds is halved until each sequence that does is alone, and
    /// that one is predicted up to the step it left them at (NaN after): the other sequences'
    /// predictions are those of a rollout that held.
    fn chunk(&self, tape: &mut Tape<f32>, idx: &[usize]) -> Result<Chunk> {
        let steps = self.data.seq_len();
        match self.record(tape, idx, steps) {
            Ok((mean, var)) => Ok(Chunk {
                first: idx[0],
                mean,
                var,
                diverged: Vec::new(),
            }),
            Err(ModelError::RolloutDiverged {
                level,
                step,
                sequence,
                value,
                ..
            }) if self.bounds == Bounds::Record => {
                if idx.len() > 1 {
                    let (a, b) = idx.split_at(idx.len() / 2);
                    let (a, b) = (self.chunk(tape, a)?, self.chunk(tape, b)?);
                    return Ok(interleave(a, b, steps, self.data.obs_dim()));
                }
                let divergence = Divergence {
                    sequence,
                    step,
                    left_at: step,
                    level,
                    value,
                };
                self.prefix(tape, idx[0], divergence)
            }
            Err(e) => Err(e),
        }
    }

    /// Sequence `s`, whose rollout left the bounds at `divergence.left_at`: its prediction over
    /// the longest length the model takes (a multiple of its top stride) that ends before that
    /// step, NaN after; `divergence.step` becomes the first row it has no prediction for.
    fn prefix(&self, tape: &mut Tape<f32>, s: usize, mut divergence: Divergence) -> Result<Chunk> {
        let (steps, dim) = (self.data.seq_len(), self.data.obs_dim());
        let mut mean = vec![f32::NAN; steps * dim];
        let mut var = vec![f32::NAN; steps * dim];
        divergence.step = 0;
        // A shorter rollout of a causal model computes the same rows up to rounding; should
        // rounding move the divergence earlier, the shorter length is tried in turn.
        let mut end = divergence.left_at;
        while let Some(keep) = (1..=end).rev().find(|&k| self.model.check_steps(k).is_ok()) {
            match self.record(tape, &[s], keep) {
                Ok((m, v)) => {
                    mean[..keep * dim].copy_from_slice(&m);
                    var[..keep * dim].copy_from_slice(&v);
                    divergence.step = keep;
                    break;
                }
                Err(ModelError::RolloutDiverged {
                    level, step, value, ..
                }) if step < end => {
                    divergence = Divergence {
                        sequence: s,
                        step: 0,
                        left_at: step,
                        level,
                        value,
                    };
                    end = step;
                }
                Err(e) => return Err(e),
            }
        }
        Ok(Chunk {
            first: s,
            mean,
            var,
            diverged: vec![divergence],
        })
    }

    /// The model's forecast of the sequences `idx` (consecutive), their first `steps` steps,
    /// time-major; a divergence names the sequence in the dataset.
    fn record(
        &self,
        tape: &mut Tape<f32>,
        idx: &[usize],
        steps: usize,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let b = idx.len();
        let batch = Batch::gather(self.data, idx)?;
        let observed: Vec<bool> = (0..steps * b).map(|r| r / b < self.context).collect();
        let seq = to_seq(&batch, &observed, steps)?;
        tape.reset();
        let checked = self.bounds != Bounds::FiniteOnly;
        let (mean, var) = self
            .model
            .forecast_from(self.model.store(), tape, &seq, checked, self.read_from)
            .map_err(|e| match e {
                // Name the sequence in the dataset, not in its chunk.
                ModelError::RolloutDiverged {
                    level,
                    step,
                    steps,
                    sequence,
                    value,
                } => ModelError::RolloutDiverged {
                    level,
                    step,
                    steps,
                    sequence: idx[0] + sequence,
                    value,
                },
                e => e,
            })?;
        let (m, v) = (tape.value(mean)?.as_slice(), tape.value(var)?.as_slice());
        let dim = self.data.obs_dim();
        // `predict_with` has checked; this guards a forecaster that overrides it, and is the
        // finiteness check of model selection.
        let bad = if checked {
            first_implausible(m, dim, v, dim)
        } else {
            first_beyond(m, dim, f64::MAX, "mean").or(first_beyond(v, dim, f64::MAX, "variance"))
        };
        if let Some((row, value)) = bad {
            return Err(ModelError::RolloutDiverged {
                level: "the model's output".into(),
                step: row / b.max(1),
                steps,
                sequence: idx[0] + row % b.max(1),
                value,
            });
        }
        Ok((m.to_vec(), v.to_vec()))
    }
}

/// Chunks `a` and `b` (consecutive sequences, `a` first) as one.
fn interleave(a: Chunk, b: Chunk, steps: usize, dim: usize) -> Chunk {
    let (na, nb) = (a.mean.len() / (steps * dim), b.mean.len() / (steps * dim));
    let mut mean = Vec::with_capacity(a.mean.len() + b.mean.len());
    let mut var = Vec::with_capacity(mean.capacity());
    for t in 0..steps {
        mean.extend_from_slice(&a.mean[t * na * dim..(t + 1) * na * dim]);
        mean.extend_from_slice(&b.mean[t * nb * dim..(t + 1) * nb * dim]);
        var.extend_from_slice(&a.var[t * na * dim..(t + 1) * na * dim]);
        var.extend_from_slice(&b.var[t * nb * dim..(t + 1) * nb * dim]);
    }
    let mut diverged = a.diverged;
    diverged.extend(b.diverged);
    Chunk {
        first: a.first,
        mean,
        var,
        diverged,
    }
}

/// Mean NLL per step (normalized, summed over channels) of the long-horizon forecast over its
/// horizon, each variance plus the model's `Compat::eval_nll_eps`: the validation score of
/// model selection, computed by [`mts3_metrics::mean_nll`]; `+∞` when the prediction overflows
/// ([`ModelError::is_overflow`]). Unlike [`predict`] it does not hold the prediction to the
/// rollout bounds: a finite NLL, however large, ranks an epoch.
///
/// # Errors
/// [`ModelError::Metrics`] when the context covers every step (nothing to score); shape errors
/// as [`predict`]. The context is in steps, as for [`predict_steps`].
pub fn evaluate_nll<F: Forecaster + ?Sized>(
    model: &F,
    data: &Dataset,
    context: usize,
    threads: usize,
) -> Result<f64> {
    Ok(evaluate_validation(model, data, context, threads)?.0)
}

/// [`evaluate_nll`] and the 90 % interval's coverage of the same scored values
/// ([`mts3_metrics::mean_nll_and_coverage_90`]; 0 where the prediction overflowed): what an
/// epoch reports on the validation split.
///
/// # Errors
/// As [`evaluate_nll`].
pub fn evaluate_validation<F: Forecaster + ?Sized>(
    model: &F,
    data: &Dataset,
    context: usize,
    threads: usize,
) -> Result<(f64, f64)> {
    // The scored targets are `context..T` (`Forecast::horizon`): nothing reads the rows before.
    let f = match predict_checked(model, data, context, threads, Bounds::FiniteOnly, context) {
        Ok(f) => f,
        // An open-loop prediction that overflows (an unstable model early in training, over a
        // long horizon) is infinitely bad, not a failure: model selection passes it over.
        Err(e) if e.is_overflow() => return Ok((f64::INFINITY, 0.0)),
        Err(e) => return Err(e),
    };
    let scored = f.horizon()?;
    let targets = time_major_targets(data);
    let eps = model.eval_nll_eps();
    Ok(mts3_metrics::mean_nll_and_coverage_90(
        &f, &targets, &scored, eps,
    )?)
}

/// The targets of every sequence of `data`, time-major `T × N × D` like a [`Forecast`].
pub(crate) fn time_major_targets(data: &Dataset) -> Vec<f32> {
    let (n, steps, dim) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    let mut out = vec![0.0f32; steps * n * dim];
    for j in 0..n {
        let y = data.sequence_targets(j);
        for t in 0..steps {
            out[(t * n + j) * dim..(t * n + j + 1) * dim]
                .copy_from_slice(&y[t * dim..(t + 1) * dim]);
        }
    }
    out
}

/// The model's input for `batch` with these observation flags (time-major).
/// The model's input for the first `steps` steps of `batch` with these observation flags
/// (time-major: the first `steps · B` rows).
pub(crate) fn to_seq(batch: &Batch, observed: &[bool], steps: usize) -> Result<SeqBatch<f32>> {
    let b = batch.batch();
    let t = steps.min(batch.seq_len());
    let (od, ad) = (batch.obs_dim(), batch.act_dim());
    Ok(SeqBatch {
        batch: b,
        steps: t,
        obs: Tensor::from_slice(t * b, od, &batch.obs()[..t * b * od])?,
        act: Tensor::from_slice(t * b, ad, &batch.act()[..t * b * ad])?,
        observed: observed[..t * b].to_vec(),
    })
}
