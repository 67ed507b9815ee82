//! `mts3 control`: model-predictive control with trained checkpoints on a built-in task,
//! against the same planner on the true simulator, doing nothing and random actions
//! (`mts3_run::control`, docs/planning.md).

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
    /// The checkpoint to plan with.
    pub checkpoint: PathBuf,
    /// More checkpoints, compared with the same planner.
    pub compare: Vec<PathBuf>,
    /// The task's name.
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

/// Runs the comparison and prints (and writes) its table.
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
    let task = Task::by_name(&o.task).map_err(|e| Error::Usage(format!("--task: {e}")))?;
    let main = load_for(&o.checkpoint, &task)?;
    let others = o
        .compare
        .iter()
        .map(|p| load_for(p, &task))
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
        label: label(&main, &o.checkpoint),
        model: &main,
    }];
    for (m, p) in others.iter().zip(&o.compare) {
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
        eprintln!("{}: {} episodes …", c.label(), o.episodes);
        reports.push(run_episodes(&task, c, &settings)?);
    }
    let md = control_table(&task, &settings, &reports);
    say!("{md}");
    if let Some(out) = &o.out {
        mts3_data::atomic::create_dir_all(out).map_err(|e| Error::io(out, e))?;
        write_atomic(&out.join("control.md"), md.as_bytes())?;
        let json = serde_json::to_string_pretty(&reports)
            .map_err(|e| Error::Usage(format!("control.json: {e}")))?;
        write_atomic(&out.join("control.json"), json.as_bytes())?;
        mts3_run::report::plot_control(&task, &reports, &out.join("control-trajectories"))?;
        say!("written to {}", out.display());
    }
    Ok(())
}
