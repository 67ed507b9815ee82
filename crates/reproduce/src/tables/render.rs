//! The tables' pieces: cells (significant digits, mean ± std), the groups of runs by variant,
//! and one function per table kind (bins over the horizon, calibration and training, pooled
//! rows, the reasons of divergence) that the generated section ([`super::markdown`]) lays out.

use std::fmt::Write as _;

use mts3_metrics::{MeanStd, Report, SeedSummary, summarize_seeds};

use crate::plan::Experiment;
use crate::{Outcome, Scores};

/// `n` significant digits, scientific outside `[1e-3, 1e5)`.
pub fn sig_n(x: f64, n: i32) -> String {
    let a = x.abs();
    if !x.is_finite() {
        format!("{x}")
    } else if x == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{x:.prec$e}", prec = (n - 1).max(0) as usize)
    } else {
        let digits = (n - 1 - a.log10().floor() as i32).max(0) as usize;
        format!("{x:.digits$}")
    }
}

/// Four significant digits.
pub fn sig(x: f64) -> String {
    sig_n(x, 4)
}

/// Seconds with at most two decimals, trailing zeros dropped.
pub fn secs(x: f64) -> String {
    let s = format!("{x:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

/// Mean (four digits) ± std (two); the mean alone where the std is exactly 0 (one seed).
pub(super) fn cell(m: Option<&MeanStd>) -> String {
    match m {
        Some(m) if m.std == 0.0 => sig(m.mean),
        m => cell_pm(m),
    }
}

pub(super) fn cell_pm(m: Option<&MeanStd>) -> String {
    m.map_or_else(
        || "–".into(),
        |m| format!("{} ± {}", sig(m.mean), sig_n(m.std, 2)),
    )
}

/// The runs of one group (experiment, dataset, variant), in seed order.
#[derive(Debug)]
pub struct Group<'a> {
    /// Variant label.
    pub variant: &'a str,
    /// Kind.
    pub kind: &'a str,
    /// The outcomes.
    pub runs: Vec<&'a Outcome>,
}

impl Group<'_> {
    /// The scores of the seeds that did not diverge (test split, or the long open loop); a test
    /// forecast that left the rollout bounds counts as diverged, as the paper's ✗.
    pub fn scores(&self, long: bool) -> Vec<&Scores> {
        self.runs
            .iter()
            .filter_map(|o| o.result.as_ref().ok())
            .filter_map(|t| {
                if long {
                    t.long.as_ref().and_then(|l| l.as_ref().ok())
                } else {
                    test_divergence(t).is_none().then_some(&t.test)
                }
            })
            .collect()
    }
    /// Mean ± std over seeds, `None` where every seed diverged.
    pub fn summary(&self, long: bool) -> Option<SeedSummary> {
        let reports: Vec<Report> = self.scores(long).iter().map(|s| s.model.clone()).collect();
        summarize_seeds(&reports).ok()
    }
    /// Seeds that diverged in training, or (`long`) whose long open loop overflowed.
    pub fn diverged(&self, long: bool) -> usize {
        self.runs
            .iter()
            .filter(|o| match &o.result {
                Err(_) => true,
                Ok(t) if long => matches!(t.long, Some(Err(_))),
                Ok(t) => test_divergence(t).is_some(),
            })
            .count()
    }
    /// Seeds that count: all of them, or (`long`) those whose long open loop was scored or
    /// whose training diverged.
    pub fn counted(&self, long: bool) -> usize {
        self.runs
            .iter()
            .filter(|o| !long || o.result.as_ref().map_or(true, |t| t.long.is_some()))
            .count()
    }
    /// `"(k of n diverged)"` or nothing.
    fn note(&self, long: bool) -> String {
        match self.diverged(long) {
            0 => String::new(),
            k => format!(" ({k} of {} diverged)", self.counted(long)),
        }
    }
    /// The first reason a seed has no scores (training diverged, or the long open loop).
    pub fn why(&self, long: bool) -> Option<String> {
        self.runs.iter().find_map(|o| match &o.result {
            Err(e) => Some(e.clone()),
            Ok(t) if long => t.long.as_ref().and_then(|l| l.as_ref().err().cloned()),
            Ok(t) => test_divergence(t),
        })
    }
}

/// Why a trained run's test forecast counts as diverged: it left the rollout bounds (its
/// scores cover only the steps before), as the program's warning says it.
pub(super) fn test_divergence(t: &crate::Trained) -> Option<String> {
    let report = &t.test.model;
    report
        .diverged
        .as_ref()
        .map(|d| d.sentence(report.layout.sequences()))
}

/// The groups of `experiment` on `dataset`, in plan order.
pub fn groups<'a>(done: &'a [Outcome], experiment: Experiment, dataset: &str) -> Vec<Group<'a>> {
    let mut out: Vec<Group<'a>> = Vec::new();
    for o in done
        .iter()
        .filter(|o| o.spec.experiment == experiment && o.spec.dataset == dataset)
    {
        match out.iter_mut().find(|g| g.variant == o.spec.variant) {
            Some(g) => g.runs.push(o),
            None => out.push(Group {
                variant: &o.spec.variant,
                kind: &o.spec.kind,
                runs: vec![o],
            }),
        }
    }
    out
}

/// Datasets of `experiment` in `done`, in plan order.
pub fn datasets_of(done: &[Outcome], experiment: Experiment) -> Vec<&str> {
    let mut out: Vec<&str> = Vec::new();
    for o in done.iter().filter(|o| o.spec.experiment == experiment) {
        if !out.contains(&o.spec.dataset.as_str()) {
            out.push(&o.spec.dataset);
        }
    }
    out
}

/// The first successful scores of a dataset's groups (for the protocol line and the bins).
pub(super) fn protocol(groups: &[Group<'_>], long: bool) -> Option<Scores> {
    groups.iter().flat_map(|g| g.scores(long)).next().cloned()
}

pub(super) fn bin_header(s: &Scores) -> Vec<String> {
    let mut h: Vec<String> = s
        .model
        .bins
        .iter()
        .map(|b| {
            format!(
                "{}–{} ({}–{} s)",
                b.bin.first,
                b.bin.last,
                secs((b.bin.first - 1) as f64 * s.dt),
                secs(b.bin.last as f64 * s.dt)
            )
        })
        .collect();
    h.push(format!(
        "all 1–{} ({} s)",
        s.horizon,
        secs(s.horizon as f64 * s.dt)
    ));
    h
}

/// One metric per bin: a row per group, `metric` picking mean ± std from a summary row.
pub(super) fn bin_table(
    groups: &[Group<'_>],
    long: bool,
    proto: &Scores,
    metric: fn(&mts3_metrics::SummaryRow) -> Option<&MeanStd>,
    hold_last: bool,
) -> String {
    let header = bin_header(proto);
    let mut s = format!("| model | {} |\n|---|", header.join(" | "));
    s.push_str(&"---:|".repeat(header.len()));
    s.push('\n');
    for g in groups {
        let _ = write!(s, "| {}{} |", g.variant, g.note(long));
        match g.summary(long) {
            Some(sum) => {
                for row in &sum.rows {
                    let _ = write!(s, " {} |", cell(metric(row)));
                }
            }
            None => s.push_str(&" ✗ |".repeat(header.len())),
        }
        s.push('\n');
    }
    if hold_last {
        s.push_str("| hold last observation |");
        let h = &proto.hold_last;
        for b in &h.bins {
            let _ = write!(
                s,
                " {} |",
                b.scores.as_ref().map_or("–".into(), |x| sig(x.rmse))
            );
        }
        let _ = writeln!(s, " {} |", sig(h.pooled.rmse));
    }
    s
}

/// Coverage, CRPS and training: a row per group, pooled over the horizon.
pub(super) fn calibration_table(groups: &[Group<'_>], long: bool) -> String {
    let mut s = String::from(
        "| model | cov 50 % | cov 90 % | cov 95 % | CRPS | lr | epochs (selected) | training s | parameters |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for g in groups {
        let _ = write!(s, "| {}{} |", g.variant, g.note(long));
        match g.summary(long) {
            Some(sum) => {
                let pooled = sum.rows.last().expect("a pooled row");
                for k in 0..3 {
                    let c = pooled.coverage.as_ref().and_then(|c| c.get(k));
                    let _ = write!(s, " {} |", cell(c));
                }
                let _ = write!(s, " {} |", cell(pooled.crps.as_ref()));
            }
            None => s.push_str(&" ✗ |".repeat(4)),
        }
        // The learning rate, and where it comes from: appendix E (no mark), a sweep (‡:
        // `network::SWEPT_LR`), or neither (†: the preset's 3e-3).
        let spec = &g.runs[0].spec;
        let model = &spec.cfg.model;
        let mark = if g.kind == "mts3" || model.paper_lr(&spec.dataset).is_some() {
            ""
        } else if model.swept_lr(&spec.dataset) == Some(spec.cfg.train.lr) {
            " ‡"
        } else {
            " †"
        };
        let _ = write!(s, " {}{mark} |", spec.cfg.train.lr);
        let ok: Vec<_> = g
            .runs
            .iter()
            .filter_map(|o| o.result.as_ref().ok())
            .collect();
        // Under a patience (the convergence budget), which rule ended each run: "patience"
        // (converged by it) or "cap" (the epoch limit came first).
        let patience = spec.cfg.train.patience > 0;
        let epochs: Vec<String> = ok
            .iter()
            .map(|t| match (patience, t.stopped_by.as_deref()) {
                (true, Some("patience")) => format!("{} ({}, patience)", t.epochs, t.best_epoch),
                (true, Some("epoch_limit")) => format!("{} ({}, cap)", t.epochs, t.best_epoch),
                _ => format!("{} ({})", t.epochs, t.best_epoch),
            })
            .collect();
        let secs: Vec<f64> = ok.iter().map(|t| t.seconds).collect();
        let _ = writeln!(
            s,
            " {} | {} | {} |",
            if epochs.is_empty() {
                "–".into()
            } else {
                epochs.join(", ")
            },
            MeanStd::of(&secs).map_or("–".into(), |m| format!("{:.0}", m.mean)),
            ok.first().map_or("–".into(), |t| t.parameters.to_string())
        );
    }
    s
}

/// A compact row per group: pooled RMSE, NLL and 90 % coverage.
pub(super) fn pooled_table(groups: &[Group<'_>], long: bool, first_col: &str) -> String {
    let mut s = format!(
        "| {first_col} | RMSE | NLL | cov 90 % | RMSE, last bin |\n|---|---:|---:|---:|---:|\n"
    );
    for g in groups {
        let _ = write!(s, "| {}{} |", g.variant, g.note(long));
        match g.summary(long) {
            Some(sum) => {
                let p = sum.rows.last().expect("a pooled row");
                let last = sum.rows.len().checked_sub(2).map(|k| &sum.rows[k]);
                let cov = p.coverage.as_ref().and_then(|c| c.get(1));
                let _ = writeln!(
                    s,
                    " {} | {} | {} | {} |",
                    cell(p.rmse.as_ref()),
                    cell(p.nll.as_ref()),
                    cell(cov),
                    cell(last.and_then(|r| r.rmse.as_ref()))
                );
            }
            None => s.push_str(" ✗ | ✗ | ✗ | ✗ |\n"),
        }
    }
    s
}

pub(super) fn protocol_line(p: &Scores, sequences: usize) -> String {
    format!(
        "{sequences} test sequences; observe {} steps ({} s), predict {} ({} s).",
        p.context,
        secs(p.context as f64 * p.dt),
        p.horizon,
        secs(p.horizon as f64 * p.dt)
    )
}

/// One line per group with a diverged seed: the first error, as the program reported it.
pub(super) fn reasons(groups: &[Group<'_>], long: bool) -> String {
    let mut s = String::new();
    for g in groups {
        if let Some(why) = g.why(long) {
            let _ = writeln!(
                s,
                "- {}, {} of {} seeds: {why}",
                g.variant,
                g.diverged(long),
                g.counted(long)
            );
        }
    }
    if !s.is_empty() {
        s.insert_str(0, "\nWhere seeds diverged:\n\n");
    }
    s
}
