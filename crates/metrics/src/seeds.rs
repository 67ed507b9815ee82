//! Mean ± std over seeds of every pooled and per-bin metric (docs/math.md (M56)).

use std::fmt::Write as _;

use serde::Serialize;

use crate::error::{MetricsError, Result, invalid};
use crate::report::{Report, Scores, fmt_sig};

/// Mean and sample standard deviation (`n − 1` in the denominator; 0 for one value) over seeds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation.
    pub std: f64,
}

impl MeanStd {
    /// Of `values` (in `f64`, two passes).
    ///
    /// # Errors
    /// [`MetricsError::Empty`] for no values.
    pub fn of(values: &[f64]) -> Result<Self> {
        if values.is_empty() {
            return Err(MetricsError::Empty {
                what: "values to average".into(),
            });
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let std = if values.len() > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Ok(Self { mean, std })
    }

    /// `mean ± std` with four significant digits each.
    fn fmt(&self) -> String {
        format!("{} ± {}", fmt_sig(self.mean), fmt_sig(self.std))
    }
}

/// One row of a [`SeedSummary`]: each metric's mean ± std over the seeds; `None` where some
/// report lacks it (nothing scored in the bin, or a point prediction).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SummaryRow {
    /// `"first–last"` for a bin, `"all (1–len)"` for the pooled row.
    pub label: String,
    /// RMSE.
    pub rmse: Option<MeanStd>,
    /// NLL.
    pub nll: Option<MeanStd>,
    /// Coverage at each level.
    pub coverage: Option<Vec<MeanStd>>,
    /// CRPS.
    pub crps: Option<MeanStd>,
}

/// Metrics as mean ± std over seeds (docs/math.md (M56)), one row per bin and
/// a last pooled row, from [`summarize_seeds`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeedSummary {
    /// Number of reports (seeds).
    pub seeds: usize,
    /// The coverage levels of the reports.
    pub coverage_levels: Vec<f64>,
    /// Bins, then pooled.
    pub rows: Vec<SummaryRow>,
}

/// Mean ± std of every pooled and per-bin metric over `reports`, one per seed, all evaluated with
/// the same bins and coverage levels.
///
/// # Errors
/// [`MetricsError::Empty`] for no reports, [`MetricsError::InvalidParam`] if their bins or
/// coverage levels differ.
pub fn summarize_seeds(reports: &[Report]) -> Result<SeedSummary> {
    let first = reports.first().ok_or_else(|| MetricsError::Empty {
        what: "reports to summarize (0 seeds)".into(),
    })?;
    let levels = &first.params.coverage_levels;
    for r in reports {
        let bins = |r: &Report| r.bins.iter().map(|b| b.bin).collect::<Vec<_>>();
        if &r.params.coverage_levels != levels || bins(r) != bins(first) {
            return Err(invalid(
                "reports",
                "all reports need the same bins and coverage levels",
            ));
        }
    }
    // Each row's scores in every report, or None where one lacks them.
    let summarize = |label: String, scores: Vec<Option<&Scores>>| -> Result<SummaryRow> {
        let all: Option<Vec<&Scores>> = scores.into_iter().collect();
        let stat = |f: &dyn Fn(&Scores) -> Option<f64>| -> Result<Option<MeanStd>> {
            let values: Option<Vec<f64>> =
                all.as_ref().and_then(|a| a.iter().map(|s| f(s)).collect());
            values.map(|v| MeanStd::of(&v)).transpose()
        };
        let coverage = (0..levels.len())
            .map(|k| stat(&|s: &Scores| s.coverage.as_ref().map(|c| c[k])))
            .collect::<Result<Option<Vec<_>>>>()?;
        Ok(SummaryRow {
            label,
            rmse: stat(&|s: &Scores| Some(s.rmse))?,
            nll: stat(&|s: &Scores| s.nll)?,
            coverage: if levels.is_empty() { None } else { coverage },
            crps: stat(&|s: &Scores| s.crps)?,
        })
    };
    let mut rows = Vec::with_capacity(first.bins.len() + 1);
    for (i, b) in first.bins.iter().enumerate() {
        rows.push(summarize(
            format!("{}–{}", b.bin.first, b.bin.last),
            reports.iter().map(|r| r.bins[i].scores.as_ref()).collect(),
        )?);
    }
    rows.push(summarize(
        format!("all (1–{})", first.per_step.len()),
        reports.iter().map(|r| Some(&r.pooled)).collect(),
    )?);
    Ok(SeedSummary {
        seeds: reports.len(),
        coverage_levels: levels.clone(),
        rows,
    })
}

impl SeedSummary {
    /// A markdown table like [`Report::to_markdown`] with `mean ± std` cells (`–` where absent).
    pub fn to_markdown(&self) -> String {
        let mut out = format!("| horizon steps ({} seeds) | RMSE | NLL |", self.seeds);
        for level in &self.coverage_levels {
            let pct = (level * 1e5).round() / 1e3;
            let _ = write!(out, " cov {pct} % |");
        }
        out.push_str(" CRPS |\n|---|---:|---:|");
        for _ in &self.coverage_levels {
            out.push_str("---:|");
        }
        out.push_str("---:|\n");
        let cell = |m: Option<&MeanStd>| m.map_or_else(|| "–".to_string(), MeanStd::fmt);
        for row in &self.rows {
            let _ = write!(
                out,
                "| {} | {} | {} |",
                row.label,
                cell(row.rmse.as_ref()),
                cell(row.nll.as_ref())
            );
            for k in 0..self.coverage_levels.len() {
                let _ = write!(out, " {} |", cell(row.coverage.as_ref().map(|c| &c[k])));
            }
            let _ = writeln!(out, " {} |", cell(row.crps.as_ref()));
        }
        out
    }
}
