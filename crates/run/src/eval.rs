//! Scoring long-horizon predictions (docs/math.md §15) against "hold the last observation", in
//! tables per channel and per horizon bin.
//!
//! The headline is per channel: a pool of RMSEs over channels of different units (joint degrees
//! with newtons) means nothing, so the tables that pool channels pool normalized values (each
//! channel in its training standard deviations), and each channel's RMSE is also given in its own
//! unit. Bins are labelled in steps and in seconds at the data's rate.

use std::fmt::Write as _;

use mts3_baselines::hold_last_observation;
use mts3_data::{Channel, Dataset, Normalizer};
use mts3_metrics::{
    Bin, DataUnits, Forecast, MetricsParams, Report, VarianceCalibration, evaluate, evaluate_point,
    fmt_plain, fmt_sig,
};
use mts3_train::Forecaster;
use serde::Serialize;

use std::path::Path;

use crate::config::{EvalConfig, RunConfig};
use crate::error::{Error, Result};
use crate::model::Model;

/// Scores of one model on one dataset under the long-horizon protocol.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// Sequences scored.
    pub sequences: usize,
    /// Observed steps at the start of every sequence.
    pub context: usize,
    /// Predicted (scored) steps after the context.
    pub horizon: usize,
    /// The observation channels, in the order of the per-channel scores (names and units of
    /// the tables and plots).
    pub channels: Vec<Channel>,
    /// Sampling rate of the steps, Hz (bins in seconds).
    pub rate_hz: f64,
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
    /// The variance calibration applied to the model's forecast, if any, and the model's pooled
    /// scores without it (the same forecast before its variances were scaled).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration: Option<CalibrationApplied>,
}

/// A calibration as an evaluation applied it.
#[derive(Debug, Clone, Serialize)]
pub struct CalibrationApplied {
    /// What was applied (its scales, and its effect on the split it was fitted on).
    pub fitted: VarianceCalibration,
    /// The model's pooled scores on these data before the scales were applied.
    pub uncalibrated: mts3_metrics::Scores,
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

/// Predicts `raw` (in the data's units) with the long-horizon protocol — the first `context`
/// steps observed, the rest open loop under the logged actions
/// ([`mts3_train::predict_for_scoring`]) — and scores the predictions and "hold the last
/// observation" over the horizon, in bins of `eval.bin_width` steps.
///
/// A forecast that leaves the rollout bounds is a result, not an error: both are scored on the
/// steps before the first divergence, the model's bins from there on are ✗
/// ([`mts3_metrics::Report::diverged`]), and one warning line says so with the remedies.
pub fn evaluate_model(
    net: &dyn Forecaster,
    normalizer: &Normalizer,
    raw: &Dataset,
    context: usize,
    eval: &EvalConfig,
    threads: usize,
    calibration: Option<&VarianceCalibration>,
) -> Result<Evaluation> {
    let data = normalizer.normalize(raw)?;
    let mut forecast = mts3_train::predict_for_scoring(net, &data, context, threads)?;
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
    let calibration = match calibration {
        Some(c) => {
            let uncalibrated = evaluate(&forecast, &targets, &scored, stats, &metrics)?.pooled;
            forecast.scale_variances(&c.variance_scale)?;
            Some(CalibrationApplied {
                fitted: c.clone(),
                uncalibrated,
            })
        }
        None => None,
    };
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
    if let Some(d) = &model.diverged {
        crate::warnings::warn(divergence_warning(d, n, net.kind()));
    }
    Ok(Evaluation {
        sequences: n,
        context,
        horizon,
        channels: raw.obs_channels().to_vec(),
        rate_hz: raw.rate_hz(),
        model,
        hold_last,
        forecast,
        hold,
        calibration,
    })
}

/// Fits the variance calibration of `net` on `data` (normalized, the validation split) under the
/// long-horizon protocol with `context` observed steps (docs/math.md (M55a)): one scale per
/// channel, with the split's NLL and coverage before and after. `None` where nothing can be
/// scored (the context covers every step, or the forecast diverged before its first predicted
/// step).
///
/// # Errors
/// Those of the prediction and the metrics.
pub fn fit_calibration(
    net: &dyn Forecaster,
    data: &Dataset,
    context: usize,
    coverage_levels: &[f64],
    threads: usize,
) -> Result<Option<VarianceCalibration>> {
    let mut forecast = mts3_train::predict_for_scoring(net, data, context, threads)?;
    let scored = match forecast.horizon() {
        Ok(s) if s.count() > 0 => s,
        _ => return Ok(None),
    };
    let targets = time_major(data, Dataset::sequence_targets, data.obs_dim());
    let metrics = MetricsParams::paper()
        .with_coverage_levels(coverage_levels.to_vec())
        .check()?;
    let before = evaluate(&forecast, &targets, &scored, None, &metrics)?.pooled;
    let scale = mts3_metrics::fit_variance_scale(&forecast, &targets, &scored)?;
    forecast.scale_variances(&scale)?;
    let after = evaluate(&forecast, &targets, &scored, None, &metrics)?.pooled;
    let nll = |s: &mts3_metrics::Scores| s.nll.unwrap_or(f64::NAN);
    let coverage = |s: &mts3_metrics::Scores| s.coverage.clone().unwrap_or_default();
    Ok(Some(VarianceCalibration {
        variance_scale: scale,
        fitted_on: format!(
            "the validation split: {} sequences, {context} of {} steps observed, the rest \
             predicted",
            data.n_sequences(),
            data.seq_len()
        ),
        nll: (nll(&before), nll(&after)),
        coverage_levels: coverage_levels.to_vec(),
        coverage: (coverage(&before), coverage(&after)),
    }))
}

/// The one warning line of a forecast that left the rollout bounds: where, how much is scored,
/// and what helps.
pub fn divergence_warning(d: &mts3_metrics::Diverged, sequences: usize, kind: &str) -> String {
    let remedy = if matches!(kind, "mts3" | "rkn" | "hip-rssm") {
        "set `stable_transitions = true` in [model], train longer (`[train] epochs` or \
         `time_budget_s`), or score a shorter horizon"
    } else {
        "train longer (`[train] epochs` or `time_budget_s`) or score a shorter horizon"
    };
    format!("{}; remedies: {remedy}", d.sentence(sequences))
}

impl Evaluation {
    /// Seconds per step.
    pub fn dt(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Markdown: the RMSE of every channel (normalized and in its unit, the model's and
    /// hold-last's), the model's table and hold-last's per horizon bin (channels pooled in
    /// normalized units), and every channel's RMSE per bin in its unit.
    pub fn to_markdown(&self, name: &str) -> String {
        let dt = self.dt();
        let calibration = self.calibration_note();
        format!(
            "{name}: {} sequences, observe {} steps, predict {} ({} s at {} Hz)\n\n\
             RMSE per channel over the {} predicted steps: normalized (in the channel's \
             standard deviations on the training data; comparable across channels) and in the \
             channel's unit\n\n{}\n\
             model by horizon bin: RMSE and CRPS normalized and pooled over channels, NLL of \
             normalized values\n\n{}\n\
             hold the last observation, same steps\n\n{}\n\
             RMSE per channel and horizon bin, in the channel's unit\n\n{}{calibration}",
            self.sequences,
            self.context,
            self.horizon,
            fmt_plain(self.horizon as f64 * dt),
            fmt_plain(self.rate_hz),
            self.horizon,
            self.channel_table(),
            self.model.to_markdown_at(dt),
            self.hold_last.to_markdown_at(dt),
            self.channel_bin_table(),
        )
    }

    /// What the variance calibration did, in words (empty without one): its scales, and the
    /// coverage and NLL before and after on the split it was fitted on and on these data.
    pub fn calibration_note(&self) -> String {
        let Some(c) = &self.calibration else {
            return String::new();
        };
        let f = &c.fitted;
        let levels = |cov: &[f64]| -> String {
            f.coverage_levels
                .iter()
                .zip(cov)
                .map(|(l, v)| format!("{} %: {v:.3}", (l * 1e5).round() / 1e3))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let scales: Vec<String> = f.variance_scale.iter().map(|s| fmt_sig(*s)).collect();
        let here = |s: &mts3_metrics::Scores| {
            (
                s.nll.map_or_else(|| "–".to_string(), fmt_sig),
                s.coverage.as_deref().map_or_else(String::new, levels),
            )
        };
        let (nll_before, cov_before) = here(&c.uncalibrated);
        let (nll_after, cov_after) = here(&self.model.pooled);
        format!(
            "\nvariances calibrated (`[eval] calibrate`, docs/math.md (M55a)): × [{}] per channel, \
             fitted on {}: NLL {} → {}, coverage {} → {}; on these data: NLL {nll_before} → \
             {nll_after}, coverage {cov_before} → {cov_after}\n",
            scales.join(", "),
            f.fitted_on,
            fmt_sig(f.nll.0),
            fmt_sig(f.nll.1),
            levels(&f.coverage.0),
            levels(&f.coverage.1),
        )
    }

    /// One row per channel: the model's and hold-last's RMSE, normalized and in the channel's
    /// unit; a last row pools the normalized numbers over channels.
    pub fn channel_table(&self) -> String {
        let mut out = String::from(
            "| channel | unit | model (normalized) | hold last (normalized) | model | hold last |\n\
             |---|---|---:|---:|---:|---:|\n",
        );
        let at = |v: &[f64], d: usize| v.get(d).map_or_else(|| "–".to_string(), |x| fmt_sig(*x));
        let (m, h) = (&self.model, &self.hold_last);
        for (d, c) in self.channels.iter().enumerate() {
            let unit = if c.unit.is_empty() { "–" } else { &c.unit };
            let _ = writeln!(
                out,
                "| {} | {unit} | {} | {} | {} | {} |",
                c.name,
                at(&m.rmse_per_channel_normalized, d),
                at(&h.rmse_per_channel_normalized, d),
                at(&m.rmse_per_channel, d),
                at(&h.rmse_per_channel, d),
            );
        }
        let pooled = |r: &Report| r.pooled.rmse_normalized.map_or_else(|| "–".into(), fmt_sig);
        let _ = writeln!(
            out,
            "| all channels | normalized | {} | {} | – | – |",
            pooled(m),
            pooled(h)
        );
        out
    }

    /// Rows: each channel (with its unit) for the model and for hold-last; columns: the horizon
    /// bins (steps and seconds) and all steps; RMSE in the channel's unit.
    pub fn channel_bin_table(&self) -> String {
        let dt = self.dt();
        let bins: Vec<Bin> = self.model.bins.iter().map(|b| b.bin).collect();
        let mut out = String::from("| channel | unit | predictor |");
        for b in &bins {
            let _ = write!(out, " {} |", b.label(Some(dt)));
        }
        out.push_str(" all |\n|---|---|---|");
        for _ in &bins {
            out.push_str("---:|");
        }
        out.push_str("---:|\n");
        for (d, c) in self.channels.iter().enumerate() {
            let unit = if c.unit.is_empty() { "–" } else { &c.unit };
            for (label, r) in [("model", &self.model), ("hold last", &self.hold_last)] {
                let _ = write!(out, "| {} | {unit} | {label} |", c.name);
                for b in &r.bins {
                    let none = if r.diverged.is_some() { "✗" } else { "–" };
                    let cell = b
                        .rmse_per_channel
                        .get(d)
                        .map_or_else(|| none.to_string(), |x| fmt_sig(*x));
                    let _ = write!(out, " {cell} |");
                }
                let all = r
                    .rmse_per_channel
                    .get(d)
                    .map_or_else(|| "–".to_string(), |x| fmt_sig(*x));
                let _ = writeln!(out, " {all} |");
            }
        }
        out
    }
}

/// The data `mts3 eval` and `mts3 compare` score for the checkpoint at `checkpoint` (loaded as
/// `model`): `data` whole, or else the test split of the run folder the checkpoint is in; with
/// that run's config when there is one.
pub fn scoring_data(
    checkpoint: &Path,
    model: &Model,
    data: Option<&Path>,
) -> Result<(mts3_data::Dataset, Option<RunConfig>)> {
    let run_dir = checkpoint.parent().unwrap_or(Path::new("."));
    let run_cfg = RunConfig::load_run_folder(&run_dir.join(crate::run_folder::CONFIG_FILE)).ok();
    let mut data_cfg = match &run_cfg {
        Some(c) => c.data.clone(),
        None => crate::config::DataConfig::default(),
    };
    let raw = match data {
        Some(p) => {
            // The user's data: scored whole, as a test set, in the checkpoint's windows and at
            // its rate (for a CSV folder without time files).
            data_cfg.simulator = None;
            data_cfg.path = Some(p.to_path_buf());
            (data_cfg.split, data_cfg.schunk_split) = (None, None);
            (
                data_cfg.train_path,
                data_cfg.validation_path,
                data_cfg.test_path,
            ) = (None, None, None);
            if data_cfg.rate_hz.is_none() {
                data_cfg.rate_hz = Some(model.data().rate_hz);
            }
            crate::splits::load_all(&data_cfg, model.data().seq_len)?
        }
        None => {
            let Some(c) = &run_cfg else {
                return Err(Error::Usage(format!(
                    "no --data given and no {} next to {}: say which data to score",
                    crate::run_folder::CONFIG_FILE,
                    checkpoint.display()
                )));
            };
            // The run's own test split, of the data it was trained on (not of whatever is at
            // its paths now).
            if let Some(saved) = crate::data_record::DataRecord::read(run_dir)? {
                saved.check_same(&crate::data_record::record(c)?, run_dir)?;
            }
            crate::splits::load(&c.data, c.data.seq_len)?
                .test
                .ok_or_else(|| crate::splits::no_test_part(&run_dir.display().to_string()))?
        }
    };
    // Scored under the model's channel names (and refused with another count).
    let d = model.data();
    let raw = crate::channels::as_model_channels(raw, &d.obs_channels, &d.act_channels)?;
    Ok((raw, run_cfg))
}
