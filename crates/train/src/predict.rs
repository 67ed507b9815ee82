//! The long-horizon prediction protocol (docs/math.md §15), the one way the workspace predicts a dataset:
//! [`predict`] a [`Forecast`] (`mts3_metrics`' forecast type) with the first windows observed and
//! the rest open loop, and [`evaluate_nll`], its validation score.

use mts3_data::{Batch, Dataset};
use mts3_metrics::{Forecast, Layout, mean_nll};
use mts3_nn::{Tape, Tensor};

use crate::batch::SeqBatch;
use crate::error::{ModelError, Result};
use crate::forecaster::Forecaster;
use crate::micro_batch_rows;

pub use crate::rollout::{
    ROLLOUT_MEAN_BOUND, ROLLOUT_VAR_BOUND, check_rollout, first_beyond, first_implausible,
};

/// Predictions of the sequences from index `.0` on: means and variances, time-major.
type ChunkPrediction = (usize, Vec<f32>, Vec<f32>);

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
    predict_checked(model, data, context, threads, true, 0)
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
    predict_checked(model, data, context, threads, true, 0)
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
        true,
        context.saturating_sub(1),
    )
}

/// [`predict`], with the rollout bounds (`checked`, through [`Forecaster::predict_with`]) or,
/// for model selection, finiteness only (through `forward_with`, as training records it): an
/// epoch whose validation means reach 10⁷ is a bad epoch with a large NLL, not a failure, and a
/// NaN or infinity scores +∞ either way. Rows before `read_from` are read by nobody
/// ([`Forecaster::forecast_from`]).
fn predict_checked<F: Forecaster + ?Sized>(
    model: &F,
    data: &Dataset,
    context: usize,
    threads: usize,
    checked: bool,
    read_from: usize,
) -> Result<Forecast> {
    let (n, steps, dim) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    model.check_steps(steps)?;
    let context = context.min(steps);
    let len = steps.saturating_mul(n).saturating_mul(dim);
    let mut mean = crate::bounds::try_zeroed::<f32>(len, "the forecast's means")?;
    let mut var = crate::bounds::try_zeroed::<f32>(len, "the forecast's variances")?;
    let threads = threads.max(1);
    // Micro-batches as in training (see `micro_batch_rows`), at least two per thread.
    let rows = micro_batch_rows(model.store(), 0, mts3_nn::CacheSizes::detect());
    let chunk = (rows / steps.max(1)).clamp(1, n.div_ceil(2 * threads).max(1));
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
                        let recorded =
                            model.forecast_from(model.store(), &mut tape, &seq, checked, read_from);
                        let (mean, var) = recorded.map_err(|e| match e {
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
                                sequence: s + sequence,
                                value,
                            },
                            e => e,
                        })?;
                        out.push((
                            s,
                            tape.value(mean)?.as_slice().to_vec(),
                            tape.value(var)?.as_slice().to_vec(),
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
        // (`predict_with` has checked; this guards a forecaster that overrides it, and is the
        // finiteness check of model selection.)
        let bad = if checked {
            first_implausible(&m, dim, &v, dim)
        } else {
            first_beyond(&m, dim, f64::MAX, "mean").or(first_beyond(&v, dim, f64::MAX, "variance"))
        };
        if let Some((row, value)) = bad {
            let b = m.len() / (steps * dim);
            return Err(ModelError::RolloutDiverged {
                level: "the model's output".into(),
                step: row / b.max(1),
                steps,
                sequence: s + row % b.max(1),
                value,
            });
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
    let layout = Layout::new(steps, n, dim)?;
    Ok(Forecast::new(layout, context, mean, var)?)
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
    // The scored targets are `context..T` (`Forecast::horizon`): nothing reads the rows before.
    let f = match predict_checked(model, data, context, threads, false, context) {
        Ok(f) => f,
        // An open-loop prediction that overflows (an unstable model early in training, over a
        // long horizon) is infinitely bad, not a failure: model selection passes it over.
        Err(e) if e.is_overflow() => return Ok(f64::INFINITY),
        Err(e) => return Err(e),
    };
    let scored = f.horizon()?;
    let targets = time_major_targets(data);
    let eps = model.eval_nll_eps();
    Ok(mean_nll(&f, &targets, &scored, eps)?)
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
pub(crate) fn to_seq(batch: &Batch, observed: &[bool]) -> Result<SeqBatch<f32>> {
    let (b, t) = (batch.batch(), batch.seq_len());
    Ok(SeqBatch {
        batch: b,
        steps: t,
        obs: Tensor::from_slice(t * b, batch.obs_dim(), batch.obs())?,
        act: Tensor::from_slice(t * b, batch.act_dim(), batch.act())?,
        observed: observed.to_vec(),
    })
}
