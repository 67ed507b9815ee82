//! `mts3 compare`: several trained run folders — MTS3 and baselines of any kind — scored on the
//! same data with the same long-horizon protocol, in one table and one set of figures whose
//! prediction plots overlay every model's mean.

use std::path::{Path, PathBuf};

use mts3_data::Dataset;
use mts3_metrics::Scores;
use serde::Serialize;

use mts3_run::atomic::write_atomic;
use mts3_run::config::EvalConfig;
use mts3_run::error::{Error, Result};
use mts3_run::eval::scoring_data;
use mts3_run::eval::{Evaluation, evaluate_model};
use mts3_run::model::Model;
use mts3_run::network::display_name;
use mts3_run::report::{Baseline, plot_horizon, plot_sequence};
use mts3_run::run::CHECKPOINT_FILE;

/// What to compare and where to write it.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    /// Run folders of `mts3 train` (or their checkpoint files); the first one's test split is
    /// scored unless `data` is given, and its mean ± 2σ is the band of the prediction plots.
    pub runs: Vec<PathBuf>,
    /// Folder of the table (`compare.md`, `compare.json`) and the figures.
    pub out: PathBuf,
    /// Data to score whole instead of the first run's test split.
    pub data: Option<PathBuf>,
    /// Observed windows at the start of every sequence (default: the first run's training
    /// setting, else 2).
    pub context_windows: Option<usize>,
    /// Width of the horizon bins in steps.
    pub bin_width: usize,
    /// Test sequences drawn, one prediction figure each.
    pub plot_sequences: usize,
    /// Also draw the figures (PNG and SVG).
    pub plots: bool,
}

/// One model's line of the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct Compared {
    /// Legend label: the kind, with the run folder's name when two runs share a kind.
    pub label: String,
    /// The model's kind (`[model] kind`).
    pub kind: String,
    /// The run folder (or checkpoint) given.
    pub run: PathBuf,
    /// Trainable parameters.
    pub parameters: usize,
    /// The scores over the horizon.
    pub evaluation: Evaluation,
}

/// Scores every run of `opts` on the same data and context, writes `compare.md`,
/// `compare.json` and (with `plots`) the figures into `opts.out`, and returns the markdown.
///
/// # Errors
/// [`Error::Usage`] for fewer than one run, a folder without a checkpoint, or runs whose models
/// would observe different contexts (another window `H`) or do not fit the data; the errors of
/// loading and scoring otherwise.
pub fn compare(opts: &CompareOptions) -> Result<(String, Vec<Compared>)> {
    if opts.runs.is_empty() {
        return Err(Error::Usage(
            "give at least one run folder to compare".into(),
        ));
    }
    let (checkpoints, models) = load_models(&opts.runs)?;
    let (raw, run_cfg) = scoring_data(&checkpoints[0], &models[0], opts.data.as_deref())?;
    let steps = raw.seq_len();
    let h0 = check_comparable(&models, &checkpoints, &raw)?;
    let context = match opts.context_windows {
        Some(w) => w * h0,
        None => models[0].context_steps(steps),
    };
    let eval_cfg = EvalConfig {
        bin_width: opts.bin_width,
        ..run_cfg.map(|c| c.eval).unwrap_or_default()
    };
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get().min(8));
    let kinds: Vec<&str> = models.iter().map(|m| m.forecaster().kind()).collect();
    let mut compared = Vec::with_capacity(models.len());
    for ((m, run), kind) in models.iter().zip(&opts.runs).zip(&kinds) {
        let evaluation = evaluate_model(
            m.forecaster(),
            m.normalizer(),
            &raw,
            context,
            &eval_cfg,
            threads,
            m.calibration(),
        )?;
        let shared = kinds.iter().filter(|k| *k == kind).count() > 1;
        let label = if shared {
            format!("{} ({})", display_name(kind), folder_name(run))
        } else {
            display_name(kind).to_string()
        };
        compared.push(Compared {
            label,
            kind: kind.to_string(),
            run: run.clone(),
            parameters: m.parameters(),
            evaluation,
        });
    }

    std::fs::create_dir_all(&opts.out).map_err(|e| Error::io(&opts.out, e))?;
    let md = markdown(&compared, &raw.seq_len());
    write_atomic(&opts.out.join("compare.md"), md.as_bytes())?;
    let json = serde_json::to_string_pretty(&compared).map_err(|e| Error::Usage(e.to_string()))?;
    write_atomic(&opts.out.join("compare.json"), json.as_bytes())?;
    if opts.plots {
        write_figures(opts, &compared, &raw)?;
    }
    Ok((md, compared))
}

/// The checkpoint of each run folder (or file) and its model.
fn load_models(runs: &[PathBuf]) -> Result<(Vec<PathBuf>, Vec<Model>)> {
    let checkpoints: Vec<PathBuf> = runs.iter().map(|r| checkpoint_of(r)).collect();
    let mut models = Vec::with_capacity(checkpoints.len());
    for c in &checkpoints {
        if !c.is_file() {
            return Err(Error::Usage(format!(
                "{} does not exist: give run folders of a finished `mts3 train` (or their {CHECKPOINT_FILE})",
                c.display()
            )));
        }
        models.push(Model::load(c)?);
    }
    Ok((checkpoints, models))
}

/// Every model fits the data and observes the same window `H` (returned), so that all are
/// scored on the same contexts.
fn check_comparable(models: &[Model], checkpoints: &[PathBuf], raw: &Dataset) -> Result<usize> {
    let steps = raw.seq_len();
    for (m, c) in models.iter().zip(checkpoints) {
        if raw.obs_dim() != m.obs_dim() || raw.act_dim() != m.act_dim() {
            return Err(Error::Usage(format!(
                "{}: the model has {} observation and {} action channels, the data {} and {}",
                c.display(),
                m.obs_dim(),
                m.act_dim(),
                raw.obs_dim(),
                raw.act_dim()
            )));
        }
        m.forecaster().check_steps(steps)?;
    }
    let h0 = models[0].forecaster().window(steps);
    if let Some((m, c)) = models
        .iter()
        .zip(checkpoints)
        .find(|(m, _)| m.forecaster().window(steps) != h0)
    {
        return Err(Error::Usage(format!(
            "{} observes windows of H = {} steps, {} of H = {h0}: the models would be scored on \
             different contexts (set the same `window` / `strides` when training)",
            c.display(),
            m.forecaster().window(steps),
            checkpoints[0].display()
        )));
    }
    Ok(h0)
}

/// The figures of a comparison: the first `plot_sequences` predictions of the first run with
/// the others (and hold-last) overlaid, and the scores by horizon of all.
fn write_figures(opts: &CompareOptions, compared: &[Compared], raw: &Dataset) -> Result<()> {
    let first = &compared[0].evaluation;
    let mut overlays: Vec<Baseline<'_>> = compared[1..]
        .iter()
        .map(|c| Baseline {
            label: &c.label,
            mean: &c.evaluation.forecast.mean,
        })
        .collect();
    overlays.push(Baseline {
        label: "hold last observation",
        mean: &first.hold,
    });
    for j in 0..opts.plot_sequences.min(raw.n_sequences()) {
        let stem = opts.out.join(if j == 0 {
            "prediction".to_string()
        } else {
            format!("prediction-{j}")
        });
        plot_sequence(
            &stem,
            &format!("{} (band) and others: sequence {j}", compared[0].label),
            raw,
            first,
            &overlays,
            j,
        )?;
    }
    let mut curves: Vec<(&str, &mts3_metrics::Report)> = compared
        .iter()
        .map(|c| (c.label.as_str(), &c.evaluation.model))
        .collect();
    curves.push(("hold last observation", &first.hold_last));
    plot_horizon(&opts.out, "comparison", &curves)?;
    Ok(())
}

/// `RUN/checkpoint.safetensors`, or `run` itself when it names a file.
fn checkpoint_of(run: &Path) -> PathBuf {
    if run.is_file() {
        run.to_path_buf()
    } else {
        run.join(CHECKPOINT_FILE)
    }
}

fn folder_name(run: &Path) -> String {
    let dir = if run.is_file() {
        run.parent().unwrap_or(run)
    } else {
        run
    };
    dir.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string())
}

/// The summary table (pooled over the horizon) and each model's table per horizon bin.
fn markdown(compared: &[Compared], steps: &usize) -> String {
    let first = &compared[0].evaluation;
    let levels = &first.model.params.coverage_levels;
    let mut out = format!(
        "{} sequences of {steps} steps, observe {}, predict {} (pooled over the horizon and the \
         channels, so RMSE and CRPS normalized: each channel in its training standard \
         deviations; NLL of normalized values)\n\n\
         | model | kind | parameters | RMSE (normalized) | NLL |",
        first.sequences, first.context, first.horizon
    );
    for l in levels {
        out.push_str(&format!(" cov {} % |", (l * 1e5).round() / 1e3));
    }
    out.push_str(" CRPS (normalized) | run |\n|---|---|---:|---:|---:|");
    for _ in levels {
        out.push_str("---:|");
    }
    out.push_str("---:|---|\n");
    let row = |out: &mut String, label: &str, kind: &str, params: String, s: &Scores, run: &str| {
        let f = |v: Option<f64>| v.map_or("–".to_string(), |x| format!("{x:.4}"));
        out.push_str(&format!(
            "| {label} | {kind} | {params} | {:.4} | {} |",
            s.rmse_normalized.unwrap_or(s.rmse),
            f(s.nll)
        ));
        for k in 0..levels.len() {
            out.push_str(&format!(
                " {} |",
                s.coverage
                    .as_ref()
                    .map_or("–".to_string(), |c| format!("{:.3}", c[k]))
            ));
        }
        out.push_str(&format!(" {} | {run} |\n", f(s.crps_normalized.or(s.crps))));
    };
    for c in compared {
        // A forecast that left the rollout bounds is scored on fewer steps: say so in its row.
        let label = match &c.evaluation.model.diverged {
            Some(d) => format!("{} (✗ from horizon step {})", c.label, d.horizon_step),
            None => c.label.clone(),
        };
        row(
            &mut out,
            &label,
            &c.kind,
            c.parameters.to_string(),
            &c.evaluation.model.pooled,
            &c.run.display().to_string(),
        );
    }
    row(
        &mut out,
        "hold last observation",
        "–",
        "0".into(),
        &first.hold_last.pooled,
        "–",
    );
    for c in compared {
        if let Some(d) = &c.evaluation.model.diverged {
            out.push_str(&format!(
                "\n✗ {}: {}.\n",
                c.label,
                d.sentence(c.evaluation.sequences)
            ));
        }
    }
    for c in compared {
        // Per channel (normalized and in each channel's unit), then by bin in steps and seconds.
        out.push_str(&format!(
            "\n### {} ({})\n\n{}\n{}",
            c.label,
            c.run.display(),
            c.evaluation.channel_table(),
            c.evaluation.model.to_markdown_at(c.evaluation.dt())
        ));
    }
    out
}
