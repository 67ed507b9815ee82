//! The generated section of `docs/RESULTS.md`: per experiment and dataset, mean ± std over seeds
//! of the test scores, laid out as the paper's Table 1 where it has one. The tables' pieces are
//! in `render.rs`.

mod render;

use std::fmt::Write as _;

use mts3_metrics::MeanStd;

use super::plan::{self, Budget, Experiment};
use super::{Outcome, ReproduceOptions};
use mts3_run::error::Result;

pub use render::{Group, datasets_of, groups, secs, sig, sig_n};
use render::{
    bin_table, calibration_table, cell, cell_pm, pooled_table, protocol, protocol_line, reasons,
};

/// The budget in words, and the command that reproduces these tables.
fn budget_and_command(opts: &ReproduceOptions) -> (String, String) {
    let budget = match opts.budget {
        Budget::Quick => {
            "`--quick`: small models, 2 epochs per run — a check of the pipeline, not a result"
                .to_string()
        }
        Budget::Default => "the default budget: the presets' paper-size models, epochs cut to \
                            fit about two hours on two cores"
            .to_string(),
        Budget::Full => {
            "`--full`: the presets' paper-size models and the paper's epochs".to_string()
        }
        Budget::Converge => format!(
            "`--budget converge`: the presets' paper-size models, each trained until max({}, \
             {} × the epochs trained) epochs brought no better validation NLL, at most the \
             paper's epochs",
            plan::CONVERGE_PATIENCE,
            plan::CONVERGE_PATIENCE_FRACTION
        ),
    };
    let mut command = String::from("cargo xtask reproduce");
    match opts.budget {
        Budget::Quick => command.push_str(" --quick"),
        Budget::Full => command.push_str(" --full"),
        Budget::Converge => command.push_str(" --budget converge"),
        Budget::Default => {}
    }
    if opts.seeds != if opts.budget == Budget::Quick { 2 } else { 3 } {
        let _ = write!(command, " --seeds {}", opts.seeds);
    }
    if !opts.only.is_empty() {
        let _ = write!(command, " --only {}", opts.only.join(","));
    }
    (budget, command)
}

/// The whole generated section.
pub fn markdown(done: &[Outcome], opts: &ReproduceOptions, seconds: f64) -> Result<String> {
    let mut md = String::new();
    let (budget, command) = budget_and_command(opts);
    let trained: f64 = unique_seconds(done);
    let _ = writeln!(
        md,
        "## Every model and experiment on the built-in datasets\n"
    );
    let _ = writeln!(
        md,
        "Produced by `{command}` ({budget}){}: {} seeds per configuration, {} runs, {:.1} min of \
         training (the runs' own training time, summed; this call took {:.1} min). Model selection on the validation split, scores on the \
         test split, the protocol of docs/math.md §15. RMSE in the data's units, NLL on normalized values \
         (lower is better), coverage of the central 50 / 90 / 95 % intervals (calibrated: 0.50 / \
         0.90 / 0.95), CRPS in the data's units; mean ± std over the seeds that did not diverge; \
         ✗ where every seed diverged (NaN or infinity), as the paper's ✗. The run folders are \
         under `{}`.\n",
        opts.commit
            .as_ref()
            .map_or(String::new(), |c| format!(" at commit {c}")),
        opts.seeds,
        unique_runs(done),
        trained / 60.0,
        seconds / 60.0,
        opts.out.display()
    );
    md.push_str(&summary_table(done));
    md.push_str(&open_loop_table(done));
    for dataset in datasets_of(done, Experiment::Models) {
        let gs = groups(done, Experiment::Models, dataset);
        let Some(p) = protocol(&gs, false) else {
            continue;
        };
        let seqs = p.model.layout.sequences();
        let _ = writeln!(md, "\n### {dataset}\n\n{}\n", protocol_line(&p, seqs));
        let _ = writeln!(md, "NLL per horizon bin (steps, seconds):\n");
        md.push_str(&bin_table(&gs, false, &p, |r| r.nll.as_ref(), false));
        let _ = writeln!(md, "\nRMSE per horizon bin:\n");
        md.push_str(&bin_table(&gs, false, &p, |r| r.rmse.as_ref(), true));
        let _ = writeln!(md, "\nCalibration and training, pooled over the horizon:\n");
        md.push_str(&calibration_table(&gs, false));
        md.push_str(&reasons(&gs, false));
        md.push_str(
            "\n† appendix E gives no learning rate for this kind on this dataset: the preset's \
             3e-3 (MTS3's) is used. ‡ appendix E gives none either: the rate a sweep chose \
             (`network::SWEPT_LR`, docs/cluster.md).\n",
        );
        if opts.docs.is_some() {
            let _ = writeln!(
                md,
                "\n![{dataset}: RMSE vs horizon](img/reproduce-{dataset}-rmse.png)\n\
                 ![{dataset}: predictions](img/reproduce-{dataset}-prediction.png)"
            );
        }
    }
    section(
        &mut md,
        done,
        opts,
        Experiment::Ablation,
        "Ablations (Figure 3(c), §6.3)",
        "The full model and the three variants of §6.3: no memory (`[model] memory = false`: \
         observation model H = I, diagonal covariances), no action abstraction \
         (`[model] action_abstraction = false`), no imputation (`[train] step_observed = 1`, no \
         window masks: trained for one-step prediction).",
        "variant",
        "ablation",
    );
    section(
        &mut md,
        done,
        opts,
        Experiment::HSweep,
        "The time scale H·Δt (Figure 4(a), appendix D)",
        &format!(
            "MTS3 with windows of H steps; every H observes the same {} steps.",
            plan::H_SWEEP_CONTEXT
        ),
        "H (steps)",
        "hsweep",
    );
    section(
        &mut md,
        done,
        opts,
        Experiment::Levels,
        "Three levels against two (§3.4)",
        &format!(
            "Strides [30] against {:?} (the rule H_i = (T^(1/N))^i gives 11 and 122 for T = 1350).",
            plan::THREE_LEVEL_STRIDES
        ),
        "model",
        "levels",
    );
    long_section(&mut md, done, opts);
    Ok(md)
}

/// The paper's Table 1 layout: a row per dataset, a column per model, NLL over the whole
/// horizon; the best mean of a row in bold.
fn summary_table(done: &[Outcome]) -> String {
    let mut s = String::from(
        "NLL over the whole horizon, as the paper's Table 1:\n\n| dataset | horizon |",
    );
    let mut variants: Vec<&str> = Vec::new();
    for o in done
        .iter()
        .filter(|o| o.spec.experiment == Experiment::Models)
    {
        if !variants.contains(&o.spec.variant.as_str()) {
            variants.push(&o.spec.variant);
        }
    }
    for v in &variants {
        let _ = write!(s, " {v} |");
    }
    s.push_str("\n|---|---:|");
    s.push_str(&"---:|".repeat(variants.len()));
    s.push('\n');
    for dataset in datasets_of(done, Experiment::Models) {
        let gs = groups(done, Experiment::Models, dataset);
        let Some(p) = protocol(&gs, false) else {
            continue;
        };
        let _ = write!(s, "| {dataset} | {} s |", secs(p.horizon as f64 * p.dt));
        let nll = |g: &Group<'_>| -> Option<MeanStd> {
            g.summary(false)
                .and_then(|m| m.rows.last().and_then(|r| r.nll))
        };
        let best = gs
            .iter()
            .filter_map(|g| nll(g).map(|n| n.mean))
            .fold(f64::INFINITY, f64::min);
        for v in &variants {
            let c = match gs.iter().find(|g| g.variant == *v) {
                None => String::new(),
                Some(g) => match (g.summary(false), nll(g)) {
                    (None, _) => "✗".into(),
                    (Some(_), Some(n)) if n.mean == best => format!("**{}**", cell(Some(&n))),
                    (Some(_), n) => cell(n.as_ref()),
                },
            };
            let _ = write!(s, " {c} |");
        }
        s.push('\n');
    }
    s
}

/// The paper's MTS3, stable MTS3 and stable MTS3 with its calibrated variances, side by side
/// on every dataset: pooled RMSE (normalized), NLL and coverage over the test horizon, mean ± std
/// over the seeds whose forecast held, and how many diverged (docs/math.md (M50a), (M55a)).
fn open_loop_table(done: &[Outcome]) -> String {
    let mut s = String::from(
        "\nOpen loops: the paper's MTS3, stable MTS3 (its own variances) and stable MTS3 with \
         the variance calibration fitted on the validation split (a run's default), on the test \
         horizon; RMSE normalized (pooled over channels), NLL of normalized values, coverage of \
         the central 50 / 90 / 95 % intervals; mean ± std over the seeds whose forecast held; \
         \"diverged\": seeds whose training or test forecast left the rollout bounds:\n\n\
         | dataset | model | RMSE | NLL | cov 50 % | cov 90 % | cov 95 % | diverged |\n\
         |---|---|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut any = false;
    for dataset in datasets_of(done, Experiment::Models) {
        let gs = groups(done, Experiment::Models, dataset);
        let rows: [(&str, &str, bool); 3] = [
            (crate::plan::PAPER_LABEL, "MTS3 (paper)", false),
            (crate::plan::STABLE_LABEL, "MTS3 (stable)", false),
            (
                crate::plan::STABLE_LABEL,
                "MTS3 (stable + calibrated)",
                true,
            ),
        ];
        for (variant, label, calibrated) in rows {
            let Some(g) = gs.iter().find(|g| g.variant == variant) else {
                continue;
            };
            any = true;
            // The paper's and the stable model's own variances: the scores before calibration.
            let pooled: Vec<mts3_metrics::Scores> = g
                .scores(false)
                .iter()
                .map(|sc| match (&sc.uncalibrated, calibrated) {
                    (Some(u), false) => u.clone(),
                    _ => sc.model.pooled.clone(),
                })
                .collect();
            let stat = |f: &dyn Fn(&mts3_metrics::Scores) -> Option<f64>| -> String {
                let v: Vec<f64> = pooled.iter().filter_map(f).collect();
                cell_pm(MeanStd::of(&v).ok().as_ref())
            };
            let cov = |k: usize| stat(&|p| p.coverage.as_ref().and_then(|c| c.get(k).copied()));
            let _ = writeln!(
                s,
                "| {dataset} | {label} | {} | {} | {} | {} | {} | {} of {} |",
                stat(&|p| Some(p.rmse_normalized.unwrap_or(p.rmse))),
                stat(&|p| p.nll),
                cov(0),
                cov(1),
                cov(2),
                g.diverged(false),
                g.counted(false)
            );
        }
    }
    if any { s } else { String::new() }
}

#[allow(clippy::too_many_arguments)]
fn section(
    md: &mut String,
    done: &[Outcome],
    opts: &ReproduceOptions,
    experiment: Experiment,
    title: &str,
    what: &str,
    first_col: &str,
    figure: &str,
) {
    let sets = datasets_of(done, experiment);
    if sets.is_empty() {
        return;
    }
    let _ = writeln!(md, "\n### {title}\n\n{what}\n");
    for dataset in sets {
        let gs = groups(done, experiment, dataset);
        let Some(p) = protocol(&gs, false) else {
            continue;
        };
        let _ = writeln!(
            md,
            "**{dataset}**: {}\n",
            protocol_line(&p, p.model.layout.sequences())
        );
        md.push_str(&pooled_table(&gs, false, first_col));
        md.push('\n');
        if opts.docs.is_some() {
            let _ = writeln!(
                md,
                "![{dataset}: {figure}](img/reproduce-{dataset}-{figure}.png)\n"
            );
        }
    }
}

fn long_section(md: &mut String, done: &[Outcome], opts: &ReproduceOptions) {
    let sets: Vec<&str> = datasets_of(done, Experiment::Models)
        .into_iter()
        .filter(|d| {
            groups(done, Experiment::Models, d)
                .iter()
                .any(|g| !g.scores(true).is_empty())
        })
        .collect();
    if sets.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "\n### Long open loops\n\nThe models above, scored on fresh trajectories of each \
         simulator: observe two windows, predict 100 windows open loop under the true actions; \
         seed 0 of each model, 8 sequences. \"hold last observation\" in the last row.\n"
    );
    for dataset in sets {
        let gs = groups(done, Experiment::Models, dataset);
        let Some(p) = protocol(&gs, true) else {
            continue;
        };
        let _ = writeln!(
            md,
            "**{dataset}**: {}\n",
            protocol_line(&p, p.model.layout.sequences())
        );
        md.push_str(&pooled_table(&gs, true, "model"));
        let h = &p.hold_last;
        let _ = writeln!(
            md,
            "| hold last observation | {} | – | – | {} |",
            sig(h.pooled.rmse),
            h.bins
                .last()
                .and_then(|b| b.scores.as_ref())
                .map_or("–".into(), |x| sig(x.rmse))
        );
        md.push('\n');
        md.push_str(&reasons(&gs, true));
        let mut notes = String::new();
        for g in &gs {
            let first = g
                .runs
                .iter()
                .filter_map(|o| o.result.as_ref().ok())
                .find_map(|t| t.long_diagnosis.as_ref().map(|d| (t.first.is_some(), d)));
            if let Some((seed0, d)) = first {
                let which = if seed0 {
                    "seed 0"
                } else {
                    "first seed that scored"
                };
                let _ = writeln!(notes, "- {} ({which}): {d}", g.variant);
            }
        }
        if !notes.is_empty() {
            md.push_str("\nDiagnostics of the long open loop:\n\n");
            md.push_str(&notes);
        }
        if opts.docs.is_some() {
            md.push('\n');
            let _ = writeln!(
                md,
                "![{dataset}: long open loop](img/reproduce-{dataset}-long.png)\n"
            );
        }
    }
}

fn unique_runs(done: &[Outcome]) -> usize {
    let mut dirs: Vec<_> = done.iter().map(|o| &o.dir).collect();
    dirs.sort();
    dirs.dedup();
    dirs.len()
}

fn unique_seconds(done: &[Outcome]) -> f64 {
    let mut seen = std::collections::HashSet::new();
    done.iter()
        .filter(|o| seen.insert(&o.dir))
        .filter_map(|o| o.result.as_ref().ok())
        .map(|t| t.seconds)
        .sum()
}
