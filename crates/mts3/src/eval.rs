//! Scoring long-horizon predictions (SPEC §7) against "hold the last observation", in tables per
//! horizon bin.

use mts3_baselines::hold_last_observation;
use mts3_data::{Dataset, Normalizer};
use mts3_metrics::{Bin, DataUnits, Forecast, MetricsParams, Report, evaluate, evaluate_point};
use mts3_ssm::Forecaster;
use serde::Serialize;

use crate::config::EvalConfig;
use crate::error::Result;

/// Scores of one model on one dataset under the long-horizon protocol.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// Sequences scored.
    pub sequences: usize,
    /// Observed steps at the start of every sequence.
    pub context: usize,
    /// Predicted (scored) steps after the context.
    pub horizon: usize,
    /// The model's scores: RMSE in the data's units, NLL on normalized values, coverage, CRPS.
    pub model: Report,
    /// "Hold the last observation" on the same steps (RMSE only).
    pub hold_last: Report,
    /// The model's forecast in the data's units, time-major `T × N × D` (row `t` predicts target
    /// `t`, the observation after step `t`).
    #[serde(skip)]
    pub forecast: Forecast,
    /// The hold-last predictions in the data's units, the forecast's layout.
    #[serde(skip)]
    pub hold: Vec<f32>,
}

/// `buf(sequence)` of every sequence of `data`, rearranged time-major `T × N × D`.
pub fn time_major(data: &Dataset, buf: impl Fn(&Dataset, usize) -> &[f32], dim: usize) -> Vec<f32> {
    let (n, t_len) = (data.n_sequences(), data.seq_len());
    let mut out = vec![0.0f32; t_len * n * dim];
    for j in 0..n {
        let s = buf(data, j);
        for t in 0..t_len {
            out[(t * n + j) * dim..(t * n + j + 1) * dim]
                .copy_from_slice(&s[t * dim..(t + 1) * dim]);
        }
    }
    out
}

/// Predicts `raw` (in the data's units) with the long-horizon protocol — the first
/// `context_windows` windows observed, the rest open loop under the logged actions — and scores
/// the predictions and "hold the last observation" over the horizon, in bins of
/// `eval.bin_width` steps.
pub fn evaluate_model(
    net: &dyn Forecaster,
    normalizer: &Normalizer,
    raw: &Dataset,
    context_windows: usize,
    eval: &EvalConfig,
    threads: usize,
) -> Result<Evaluation> {
    let data = normalizer.normalize(raw)?;
    let mut forecast = mts3_ssm::predict(net, &data, context_windows, threads)?;
    let (t_len, n, d) = (data.seq_len(), data.n_sequences(), data.obs_dim());
    let (layout, context) = (forecast.layout, forecast.context);
    let scored = forecast.horizon()?;
    let horizon = t_len - context;
    let bins = Bin::consecutive(eval.bin_width.min(horizon.max(1)), horizon)?;
    let metrics = MetricsParams::paper()
        .with_bins(bins)
        .with_coverage_levels(eval.coverage_levels.clone())
        .check()?;
    let targets = time_major(&data, Dataset::sequence_targets, d);
    let stats = Some(DataUnits {
        mean: &normalizer.targets.mean,
        std: &normalizer.targets.std,
    });
    let model = evaluate(&forecast, &targets, &scored, stats, &metrics)?;
    let obs = time_major(&data, Dataset::sequence_obs, d);
    // The last observation before target `t` is `o_t`: steps `0..context` are observed, and
    // row `context − 1` already predicts the first unobserved observation.
    let observed: Vec<bool> = (0..t_len * n).map(|r| r / n < context).collect();
    let mut hold = hold_last_observation(layout, &obs, &observed)?;
    let hold_last = evaluate_point(layout, &hold, &targets, &scored, stats, &metrics)?;
    normalizer.targets.invert(&mut forecast.mean);
    normalizer.targets.invert_variance(&mut forecast.var);
    normalizer.targets.invert(&mut hold);
    Ok(Evaluation {
        sequences: n,
        context,
        horizon,
        model,
        hold_last,
        forecast,
        hold,
    })
}

impl Evaluation {
    /// Markdown: the model's table and the hold-last baseline's, with a heading line each.
    pub fn to_markdown(&self, name: &str) -> String {
        format!(
            "{name}: {} sequences, observe {} steps, predict {}\n\n{}\nhold the last observation, same steps\n\n{}",
            self.sequences,
            self.context,
            self.horizon,
            self.model.to_markdown(),
            self.hold_last.to_markdown()
        )
    }
}
