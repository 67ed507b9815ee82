//! `mts3 control`: model-predictive control with trained checkpoints on a built-in task,
//! against the same planner on the true simulator, doing nothing and random actions
//! (`mts3_run::control`, docs/planning.md). With `--train MINUTES` it first trains what it
//! compares — MTS3, the one-level model and the GRU on each task's simulator — so that one
//! command goes from nothing to the tables of every task.

use std::path::{Path, PathBuf};

use mts3_run::atomic::write_atomic;
use mts3_run::control::{
    ControlReport, ControlSettings, Controller, PlannerKind, PlannerSettings, control_table,
    run_episodes,
};
use mts3_run::{Error, Model, Result};
use mts3_sim::Task;

/// What `mts3 control` was asked.
#[derive(Debug)]
pub struct ControlOptions {
    /// The checkpoint to plan with (`None` with `train`).
    pub checkpoint: Option<PathBuf>,
    /// Train the compared models first, for this many minutes each.
    pub train: Option<f64>,
    /// More checkpoints, compared with the same planner.
    pub compare: Vec<PathBuf>,
    /// The task's name (with `train`, several comma-separated).
    pub task: String,
    /// Episodes per controller.
    pub episodes: usize,
    /// `cem` or `mppi`.
    pub planner: String,
    /// Candidates per iteration.
    pub candidates: usize,
    /// Iterations per control step.
    pub iterations: usize,
    /// Planned windows.
    pub horizon_windows: usize,
    /// Steps per window (default: the checkpoint's top window, else 15).
    pub window: Option<usize>,
    /// Episodes' and planner's seed.
    pub seed: u64,
    /// Rollout threads.
    pub threads: usize,
    /// Where to write the table and the episodes, if anywhere.
    pub out: Option<PathBuf>,
}

fn positive(flag: &str, v: usize) -> Result<()> {
    if v == 0 {
        return Err(Error::Usage(format!("{flag} 0: must be at least 1")));
    }
    Ok(())
}

/// A checkpoint for `task`, refused when trained on another simulator.
fn load_for(path: &Path, task: &Task) -> Result<Model> {
    let file = crate::cli::checkpoint_of(path)?;
    let model = Model::load(&file)?;
    match mts3_run::long_horizon::simulator_of(&model) {
        Some(sim) if sim == task.simulator() => Ok(model),
        found => Err(Error::Usage(format!(
            "{}: trained on {}, but {} runs the {} simulator: train on it (`mts3 train \
             --preset {}`)",
            file.display(),
            found.map_or_else(
                || model.data().source.clone(),
                |s| format!("the {s} simulator")
            ),
            task.name(),
            task.simulator(),
            task.simulator()
        ))),
    }
}

/// The label of a checkpoint in the table: its kind and folder.
fn label(model: &Model, path: &Path) -> String {
    let kind = match model.mts3() {
        Some(m) if m.config().strides.is_empty() => mts3_run::network::ONE_LEVEL_NAME.to_string(),
        Some(_) => "MTS3".to_string(),
        None => mts3_run::network::display_name(model.forecaster().kind()).to_string(),
    };
    format!("{kind} ({})", path.display())
}

/// Runs the comparison and prints (and writes) its table; with `--train`, for every task, after
/// training the models it compares.
pub fn control(o: &ControlOptions) -> Result<()> {
    positive("--episodes", o.episodes)?;
    positive("--candidates", o.candidates)?;
    positive("--iterations", o.iterations)?;
    positive("--horizon-windows", o.horizon_windows)?;
    positive("--threads", o.threads)?;
    if let Some(w) = o.window {
        positive("--window", w)?;
    }
    let kind = match o.planner.as_str() {
        "cem" => PlannerKind::Cem,
        "mppi" => PlannerKind::Mppi,
        other => {
            return Err(Error::Usage(format!(
                "--planner {other}: not a planner (cem, mppi)"
            )));
        }
    };
    let tasks = o
        .task
        .split(',')
        .map(|t| Task::by_name(t.trim()).map_err(|e| Error::Usage(format!("--task: {e}"))))
        .collect::<Result<Vec<_>>>()?;
    match (&o.checkpoint, o.train) {
        (Some(checkpoint), None) => {
            let [task] = &tasks[..] else {
                return Err(Error::Usage(format!(
                    "--task {}: a checkpoint is trained for one task's simulator; give one task \
                     (or --train MINUTES instead of --checkpoint for several)",
                    o.task
                )));
            };
            compare(o, kind, task, checkpoint, &o.compare, o.out.as_deref())
        }
        (None, Some(minutes)) => {
            if !(minutes.is_finite() && minutes > 0.0) {
                return Err(Error::Usage(format!(
                    "--train {minutes}: must be a positive number of minutes"
                )));
            }
            if !o.compare.is_empty() {
                return Err(Error::Usage(
                    "--compare: --train trains what it compares (MTS3, the one-level model, \
                     the GRU); give checkpoints with --checkpoint instead"
                        .into(),
                ));
            }
            let root = o.out.clone().unwrap_or_else(|| PathBuf::from("control"));
            for task in &tasks {
                let dir = root.join(task.name());
                let [main, rest @ ..] = train_for(task, minutes, o, &dir)?;
                compare(o, kind, task, &main, &rest, Some(&dir))?;
            }
            Ok(())
        }
        (Some(_), Some(_)) => Err(Error::Usage(
            "--checkpoint and --train: give one (a checkpoint to plan with, or minutes to train \
             the compared models for)"
                .into(),
        )),
        (None, None) => Err(Error::Usage(
            "give --checkpoint RUN (a model trained on the task's simulator), or --train \
             MINUTES to train MTS3, the one-level model and the GRU first"
                .into(),
        )),
    }
}

/// Trains (or reuses finished runs of) MTS3, the one-level model and the GRU on `task`'s
/// simulator, `minutes` each, in `dir/mts3`, `dir/one-level`, `dir/gru`; a stopped run there
/// is resumed.
fn train_for(task: &Task, minutes: f64, o: &ControlOptions, dir: &Path) -> Result<[PathBuf; 3]> {
    use mts3_run::run_folder::RunState;
    let sim = task.simulator();
    let mut out = Vec::new();
    for (name, kind, one_level) in [
        ("mts3", None, false),
        ("one-level", None, true),
        ("gru", Some("gru"), false),
    ] {
        let run = dir.join(name);
        match RunState::of(&run)? {
            RunState::Finished => eprintln!("{}: finished, reused", run.display()),
            RunState::Stopped { .. } => {
                eprintln!("{}: stopped, resumed", run.display());
                mts3_run::Trainer::resume(&run)?;
            }
            _ => {
                let mut cfg = match kind {
                    None => mts3_run::RunConfig::from_preset(sim, None)?,
                    Some(k) => mts3_run::RunConfig::from_preset_kind(sim, None, k)?,
                };
                if one_level {
                    cfg.mts3_mut()?.strides = Vec::new();
                }
                cfg.train.time_budget_s = minutes * 60.0;
                cfg.train.epochs = 0;
                cfg.train.threads = o.threads;
                cfg.train.seed = o.seed;
                eprintln!(
                    "training {name} on {sim} for {minutes} min into {}",
                    run.display()
                );
                mts3_run::Trainer::new(cfg).out_dir(&run).train()?;
            }
        }
        out.push(run);
    }
    let [a, b, c]: [PathBuf; 3] = out.try_into().expect("three runs");
    Ok([a, b, c])
}

/// The comparison on one task: `checkpoint` and `others` with the planner, then the true
/// simulator, doing nothing and random actions; the table printed, and written with the
/// episodes and the figure to `out`.
fn compare(
    o: &ControlOptions,
    kind: PlannerKind,
    task: &Task,
    checkpoint: &Path,
    others: &[PathBuf],
    out: Option<&Path>,
) -> Result<()> {
    let main = load_for(checkpoint, task)?;
    let others_m = others
        .iter()
        .map(|p| load_for(p, task))
        .collect::<Result<Vec<_>>>()?;
    let top = main.mts3().and_then(|m| m.config().strides.last().copied());
    let window = o.window.or(top).unwrap_or(15);
    if let Some(h) = top
        && window % h != 0
    {
        return Err(Error::Usage(format!(
            "--window {window}: must be a multiple of the checkpoint's top window {h}"
        )));
    }
    let settings = ControlSettings {
        window,
        horizon: window * o.horizon_windows,
        context: 2 * window,
        episodes: o.episodes,
        seed: o.seed,
        planner: PlannerSettings {
            kind,
            candidates: o.candidates,
            iterations: o.iterations,
            seed: o.seed,
        },
        threads: o.threads,
    };
    let mut controllers = vec![Controller::Model {
        label: label(&main, checkpoint),
        model: &main,
    }];
    for (m, p) in others_m.iter().zip(others) {
        controllers.push(Controller::Model {
            label: label(m, p),
            model: m,
        });
    }
    controllers.extend([
        Controller::TrueModel,
        Controller::DoNothing,
        Controller::Random,
    ]);
    let mut reports: Vec<ControlReport> = Vec::new();
    for c in &controllers {
        eprintln!(
            "{}: {} episodes of {} …",
            c.label(),
            o.episodes,
            task.name()
        );
        reports.push(run_episodes(task, c, &settings)?);
    }
    let md = control_table(task, &settings, &reports);
    say!("{md}");
    if let Some(out) = out {
        mts3_data::atomic::create_dir_all(out).map_err(|e| Error::io(out, e))?;
        write_atomic(&out.join("control.md"), md.as_bytes())?;
        let json = serde_json::to_string_pretty(&reports)
            .map_err(|e| Error::Usage(format!("control.json: {e}")))?;
        write_atomic(&out.join("control.json"), json.as_bytes())?;
        mts3_run::report::plot_control(task, &reports, &out.join("control-trajectories"))?;
        say!("written to {}", out.display());
    }
    Ok(())
}
