//! What [`crate::evaluate()`] returns: [`Scores`] pooled, per channel, per horizon step and per
//! bin, in a serializable [`Report`] with a markdown table.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::bins::Bin;
use crate::config::MetricsParams;
use crate::layout::Layout;

/// Metrics over one set of scored values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Scored `(t, n)` pairs (the NLL's denominator).
    pub steps: usize,
    /// Scored `(t, n, d)` values (`steps · D`; the RMSE's, coverage's and CRPS's denominator).
    pub values: usize,
    /// RMSE of denormalized values (pooled over channels: in mixed units when the channels
    /// have different units; see [`rmse_normalized`](Self::rmse_normalized)).
    pub rmse: f64,
    /// RMSE of normalized values (each channel in its training standard deviations): unit-free,
    /// so a pool over channels of different units means something. `None` only in reports
    /// written before it existed.
    #[serde(default)]
    pub rmse_normalized: Option<f64>,
    /// NLL per step (summed over channels) of normalized values; `None` without variances.
    pub nll: Option<f64>,
    /// Coverage of each configured central interval; `None` without variances.
    pub coverage: Option<Vec<f64>>,
    /// CRPS in denormalized units; `None` without variances.
    pub crps: Option<f64>,
    /// CRPS of normalized values (unit-free); `None` without variances (and in reports written
    /// before it existed).
    #[serde(default)]
    pub crps_normalized: Option<f64>,
}

/// [`Scores`] of one [`Bin`]; `None` where the bin holds no scored value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BinScores {
    /// The horizon steps.
    pub bin: Bin,
    /// Their pooled metrics.
    pub scores: Option<Scores>,
    /// RMSE of each channel over the bin's steps, denormalized (each in its channel's unit);
    /// empty where the bin holds no scored value (and in reports written before it existed).
    #[serde(default)]
    pub rmse_per_channel: Vec<f64>,
    /// RMSE of each channel over the bin's steps, normalized; empty like
    /// [`rmse_per_channel`](Self::rmse_per_channel).
    #[serde(default)]
    pub rmse_per_channel_normalized: Vec<f64>,
}

impl Scores {
    /// The scores of nothing (no step scored: a forecast that left the rollout bounds at its
    /// first predicted step): counts 0, RMSE NaN (`null` in JSON), the rest absent.
    pub fn nothing() -> Self {
        Self {
            steps: 0,
            values: 0,
            rmse: f64::NAN,
            rmse_normalized: None,
            nll: None,
            coverage: None,
            crps: None,
            crps_normalized: None,
        }
    }
}

/// The result of [`evaluate`](crate::evaluate()): pooled, per-channel, per-horizon-step and per-bin metrics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Shape of the scored buffers.
    pub layout: Layout,
    /// The absolute step that is horizon step 1.
    pub origin: usize,
    /// Whether RMSE and CRPS are in data units (statistics were given).
    pub denormalized: bool,
    /// The settings used.
    pub params: MetricsParams,
    /// `z` of each coverage level.
    pub coverage_z: Vec<f64>,
    /// Over every scored value.
    pub pooled: Scores,
    /// RMSE of each channel over every scored step, denormalized (each in its channel's unit).
    pub rmse_per_channel: Vec<f64>,
    /// RMSE of each channel over every scored step, normalized (empty in reports written
    /// before it existed).
    #[serde(default)]
    pub rmse_per_channel_normalized: Vec<f64>,
    /// Entry `h − 1` is horizon step `h` (absolute step `origin + h − 1`); `None` where nothing
    /// is scored.
    pub per_step: Vec<Option<Scores>>,
    /// One entry per configured bin.
    pub bins: Vec<BinScores>,
    /// Where the forecast left the rollout bounds, if it did: nothing from that step on is
    /// scored, and the bins from the one holding it on have no scores (✗ in the tables).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diverged: Option<Diverged>,
}

/// A forecast that left the rollout bounds, as a [`Report`] states it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Diverged {
    /// The earliest divergence: its step is the first unscored one.
    pub first: crate::forecast::Divergence,
    /// Horizon step of `first.step`: horizon steps `1..horizon_step` are scored.
    pub horizon_step: usize,
    /// Sequences whose prediction left the bounds.
    pub sequences: usize,
}

impl Diverged {
    /// One sentence: where the forecast left the bounds, in how many sequences, and what the
    /// scores cover.
    pub fn sentence(&self, of_sequences: usize) -> String {
        let f = &self.first;
        let covered = if self.horizon_step > 1 {
            format!("horizon steps 1–{}", self.horizon_step - 1)
        } else {
            "no horizon step".to_string()
        };
        format!(
            "the open-loop prediction left the bounds at horizon step {} (step {}, sequence {}, \
             in {}: {}); {} of {of_sequences} sequences diverged; the scores cover {covered}, \
             ✗ marks the bins from there on",
            self.horizon_step, f.step, f.sequence, f.level, f.value, self.sequences
        )
    }
}

pub use crate::number::fmt_sig;

impl Report {
    /// One curve over horizon steps, e.g. `report.curve(|s| Some(s.rmse))`; `None` where nothing
    /// is scored.
    pub fn curve(&self, metric: impl Fn(&Scores) -> Option<f64>) -> Vec<Option<f64>> {
        self.per_step
            .iter()
            .map(|s| s.as_ref().and_then(&metric))
            .collect()
    }

    /// A markdown table: one row per bin and a last row over all scored steps; columns scored
    /// values, RMSE, NLL, coverage at each level, CRPS (`–` where not computed).
    ///
    /// RMSE and CRPS pool the channels, so a denormalized report shows them in normalized units
    /// (`RMSE (normalized)`): a pool of joint degrees with newtons means nothing. Per-channel
    /// numbers in each channel's unit are [`rmse_per_channel`](Self::rmse_per_channel) and
    /// [`BinScores::rmse_per_channel`].
    pub fn to_markdown(&self) -> String {
        self.table(None)
    }

    /// [`to_markdown`](Self::to_markdown) with each bin's span in seconds too, at `dt` seconds
    /// per step: `1–50 (0–0.5 s)` ([`Bin::label`]).
    pub fn to_markdown_at(&self, dt: f64) -> String {
        self.table(Some(dt))
    }

    fn table(&self, dt: Option<f64>) -> String {
        let (rmse_head, crps_head) = if self.denormalized {
            ("RMSE (normalized)", "CRPS (normalized)")
        } else {
            ("RMSE", "CRPS")
        };
        let mut out = format!("| horizon steps | values | {rmse_head} | NLL |");
        for level in &self.params.coverage_levels {
            // Percent rounded to 1e-3 so that 0.95 prints as 95, not 94.99999999999999.
            let pct = (level * 1e5).round() / 1e3;
            let _ = write!(out, " cov {pct} % |");
        }
        let _ = write!(out, " {crps_head} |\n|---|---:|---:|---:|");
        for _ in &self.params.coverage_levels {
            out.push_str("---:|");
        }
        out.push_str("---:|\n");
        let denormalized = self.denormalized;
        // The pooled numbers shown: normalized where the report is denormalized (a report
        // read from an older file without them shows its stored ones).
        let rmse_of = |s: &Scores| match (denormalized, s.rmse_normalized) {
            (true, Some(r)) => r,
            _ => s.rmse,
        };
        let crps_of = |s: &Scores| match (denormalized, s.crps_normalized) {
            (true, Some(c)) => Some(c),
            _ => s.crps,
        };
        let dash = || "–".to_string();
        let diverged = self.diverged.is_some();
        let mut row = |label: String, scores: Option<&Scores>| {
            let _ = write!(out, "| {label} |");
            match scores {
                None if diverged => {
                    let _ = write!(out, " ✗ | ✗ | ✗ |");
                    for _ in &self.params.coverage_levels {
                        out.push_str(" ✗ |");
                    }
                    out.push_str(" ✗ |\n");
                }
                None => {
                    let _ = write!(out, " 0 | – | – |");
                    for _ in &self.params.coverage_levels {
                        out.push_str(" – |");
                    }
                    out.push_str(" – |\n");
                }
                Some(s) => {
                    let nll = s.nll.map_or_else(dash, fmt_sig);
                    let _ = write!(out, " {} | {} | {nll} |", s.values, fmt_sig(rmse_of(s)));
                    for k in 0..self.params.coverage_levels.len() {
                        let c = s
                            .coverage
                            .as_ref()
                            .map_or_else(dash, |c| format!("{:.3}", c[k]));
                        let _ = write!(out, " {c} |");
                    }
                    let _ = writeln!(out, " {} |", crps_of(s).map_or_else(dash, fmt_sig));
                }
            }
        };
        for b in &self.bins {
            row(b.bin.label(dt), b.scores.as_ref());
        }
        // The steps the pooled row covers: up to the last scored one (all of them, unless the
        // forecast diverged and the steps after are unscored).
        let all = Bin {
            first: 1,
            last: self
                .per_step
                .iter()
                .rposition(Option::is_some)
                .map_or(self.per_step.len(), |i| i + 1),
        };
        let all = match dt {
            None => format!("all ({})", all.label(None)),
            Some(_) => format!("all, {}", all.label(dt)),
        };
        row(all, (self.pooled.steps > 0).then_some(&self.pooled));
        if let Some(d) = &self.diverged {
            let _ = writeln!(out, "\n✗: {}.", d.sentence(self.layout.sequences));
        }
        out
    }
}
