//! `mts3 demo`: the newcomer's first run. Trains the two-level MTS3 and the one-level model
//! (MTS3 without the slow scale: a single linear transition, not the RKN of Becker et al., whose
//! transition is locally linear) on a built-in simulator with the same data, budget and
//! settings, scores both and "hold the last observation" on held-out trajectories, and writes the figures,
//! checkpoints and tables.

use std::fmt::Write as _;
use std::path::Path;

use mts3_metrics::Report;

use mts3_run::atomic::write_atomic;
use mts3_run::config::RunConfig;
use mts3_run::error::{Error, Result};
use mts3_run::progress::ProgressHandle;
use mts3_run::report::{Baseline, plot_horizon, plot_sequence, plot_training};
use mts3_run::run::{RunMode, RunOptions, RunOutcome, RunSummary, run_training};

/// The demo's default simulator: the switching linear system with rare mode switches, where the
/// slow scale has a hidden condition to infer (see `crates/ssm/tests/two_levels.rs`).
pub const DEFAULT_SIMULATOR: &str = "switching-lds-rare";

/// The demo's run configuration of `simulator` for the two-level model with a training budget of
/// `minutes`: small models that learn in minutes on two cores. For the default simulator the
/// setting of `crates/ssm/tests/two_levels.rs` (T = 150, H = 15, observe 30 steps, predict 120);
/// for another, its preset's time scales (docs/math.md §16).
pub fn demo_config(simulator: &str, seed: u64, minutes: f64) -> Result<RunConfig> {
    if !(minutes.is_finite() && minutes > 0.0) {
        return Err(Error::Usage(format!(
            "--minutes {minutes}: must be positive"
        )));
    }
    let mut cfg = if simulator == DEFAULT_SIMULATOR {
        let mut c = RunConfig::from_preset("switching-lds", None)?;
        let p = mts3_sim::preset(simulator)?;
        c.data.simulator = Some(simulator.to_string());
        c.data.trajectories = p.trajectories;
        c.data.trajectory_steps = p.steps;
        c.data.seq_len = 150;
        c.data.test = mts3_data::PartSize::Fraction(0.2);
        let m = c.mts3_mut()?;
        m.strides = vec![15];
        m.tbptt = 15;
        m.latent = 6;
        m.encoder_hidden = 24;
        m.control_hidden = 24;
        m.abstract_hidden = 24;
        m.decoder_hidden = 24;
        c.train.batch_size = 16;
        c
    } else {
        let mut c = RunConfig::from_preset(simulator, None)?;
        let m = c.mts3_mut()?;
        m.latent = m.latent.min(8);
        m.encoder_hidden = 32;
        m.control_hidden = 32;
        m.abstract_hidden = 64;
        m.decoder_hidden = 64;
        c.train.batch_size = 32;
        c
    };
    cfg.name = format!("{simulator} demo");
    cfg.data.seed = seed;
    cfg.data.split_seed = seed;
    cfg.train.seed = seed;
    cfg.train.epochs = 0; // until the time budget is spent
    cfg.train.curriculum_start = 0.25;
    cfg.train.curriculum_every = 3;
    cfg.train.time_budget_s = minutes * 60.0;
    cfg.validate(Path::new(""))?;
    Ok(cfg)
}

fn finished(outcome: RunOutcome) -> Result<Box<RunSummary>> {
    match outcome {
        RunOutcome::Finished(s) => Ok(s),
        RunOutcome::Stopped { epochs } => Err(Error::Usage(format!(
            "demo run stopped after {epochs} epochs"
        ))),
    }
}

/// RMSE (pooled over channels, so normalized: never a pool of mixed units) and NLL per bin.
fn bin_table(models: &[(&str, &Report)]) -> String {
    let mut s = String::from("| horizon steps |");
    for (name, _) in models {
        let _ = write!(s, " {name} RMSE (normalized) |");
    }
    for (name, r) in models {
        if r.pooled.nll.is_some() {
            let _ = write!(s, " {name} NLL |");
        }
    }
    s.push_str("\n|---|");
    for (_, r) in models {
        s.push_str("---:|");
        if r.pooled.nll.is_some() {
            s.push_str("---:|");
        }
    }
    s.push('\n');
    let Some((_, first)) = models.first() else {
        return s;
    };
    let rows = first.bins.len() + 1;
    for k in 0..rows {
        let label = if k < first.bins.len() {
            let b = first.bins[k].bin;
            format!("{}–{}", b.first, b.last)
        } else {
            format!("all (1–{})", first.per_step.len())
        };
        let scores = |r: &Report| {
            if k < r.bins.len() {
                r.bins[k].scores.clone()
            } else {
                Some(r.pooled.clone())
            }
        };
        let _ = write!(s, "| {label} |");
        for (_, r) in models {
            match scores(r) {
                Some(sc) => {
                    let _ = write!(s, " {:.4} |", sc.rmse_normalized.unwrap_or(sc.rmse));
                }
                None => s.push_str(" – |"),
            }
        }
        for (_, r) in models {
            if r.pooled.nll.is_some() {
                match scores(r).and_then(|sc| sc.nll) {
                    Some(v) => {
                        let _ = write!(s, " {v:.3} |");
                    }
                    None => s.push_str(" – |"),
                }
            }
        }
        s.push('\n');
    }
    s
}

/// Runs the demo into `out`; returns the summary it also writes to `out/results.md`. Its two run
/// folders (`out/mts3`, `out/one-level`) are refused when they hold runs, unless `mode` is
/// [`RunMode::Replace`].
pub fn run(
    out: &Path,
    minutes: f64,
    simulator: &str,
    seed: u64,
    progress: ProgressHandle,
    mode: RunMode,
) -> Result<String> {
    // The same data, settings and budget for both; only the levels differ.
    let mut two = demo_config(simulator, seed, minutes / 2.0)?;
    let h = two.mts3_mut()?.strides.first().copied().unwrap_or(0);
    let mut one = two.clone();
    one.name = format!("{simulator} demo, one level");
    let m = one.mts3_mut()?;
    m.strides = vec![];
    m.tbptt = h;
    let opts = RunOptions {
        progress: progress.clone(),
        stop_after: None,
        no_plots: true,
        config_file: None,
        curve_s: Vec::new(),
    };
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    progress.note(&format!(
        "training MTS3 (two levels, H = {h}) on {simulator} for up to {:.1} min …",
        two.train.time_budget_s / 60.0
    ));
    let mts3 = finished(run_training(two.clone(), &out.join("mts3"), mode, &opts)?)?;
    progress.note(&format!(
        "training the one-level model for up to {:.1} min …",
        one.train.time_budget_s / 60.0
    ));
    let rkn = finished(run_training(one, &out.join("one-level"), mode, &opts)?)?;

    let title = simulator.to_string();
    let (mts3_test, test) = mts3.tested()?;
    let (rkn_test, _) = rkn.tested()?;
    let baselines = [
        Baseline {
            label: mts3_run::network::ONE_LEVEL_NAME,
            mean: &rkn_test.forecast.mean,
        },
        Baseline {
            label: "hold last observation",
            mean: &mts3_test.hold,
        },
    ];
    for j in 0..two.eval.plot_sequences.clamp(1, test.n_sequences()) {
        let stem = if j == 0 {
            out.join("prediction")
        } else {
            out.join(format!("prediction-{j}"))
        };
        plot_sequence(
            &stem,
            &format!("{title}: MTS3 on test sequence {j}"),
            test,
            mts3_test,
            &baselines,
            j,
        )?;
    }
    let models = [
        ("MTS3", &mts3_test.model),
        (mts3_run::network::ONE_LEVEL_NAME, &rkn_test.model),
        ("hold last", &mts3_test.hold_last),
    ];
    plot_horizon(out, &title, &models)?;
    plot_training(out, &format!("{title} MTS3"), &mts3.report)?;

    let mut md = String::new();
    let _ = writeln!(
        md,
        "# mts3 demo: {simulator}\n\n{} test sequences; observe {} steps, predict {} under the \
         logged actions. RMSE and NLL on normalized values (in the training data's standard \
         deviations; lower is better).\n",
        mts3_test.sequences, mts3_test.context, mts3_test.horizon
    );
    let _ = writeln!(
        md,
        "- MTS3 (two levels): {} epochs in {:.0} s, selected epoch {}\n- {}: {} epochs in {:.0} \
         s, selected epoch {}\n",
        mts3.report.epochs.len(),
        mts3.report.seconds,
        // Epochs from 1, as in the progress lines, eval.md and metrics.csv.
        mts3.report.best_epoch + 1,
        mts3_run::network::ONE_LEVEL_NAME,
        rkn.report.epochs.len(),
        rkn.report.seconds,
        rkn.report.best_epoch + 1
    );
    md.push_str(&bin_table(&models));
    let _ = writeln!(
        md,
        "\nFiles: prediction.png/.svg (test sequence 0), horizon-rmse, horizon-nll, training; \
         checkpoints in mts3/ and one-level/ (`mts3 eval --checkpoint {}/mts3/checkpoint.safetensors`).",
        out.display()
    );
    write_atomic(&out.join("results.md"), md.as_bytes())?;
    Ok(md)
}
