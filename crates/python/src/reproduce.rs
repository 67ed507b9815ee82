//! What the Ray executor (`mts3.ray`) calls: the plan of `cargo xtask reproduce` as data, one
//! planned run executed exactly as the local loop executes it, the tables of a folder of
//! finished runs, and the training of one config into a run folder (a Tune trial). The GIL is
//! released while a run trains; each epoch takes it back for the callback.
//!
//! Arguments and results cross as JSON text (the manifest's lines and what `reproduce` writes),
//! so that the Python side reads the same records as a plan's files.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use mts3::progress::ProgressHandle;
use mts3::reproduce::{Budget, PlannedRun, ReproduceOptions};
use mts3::run::{RunMode, RunOptions, RunOutcome};
use mts3::run_folder::{CHECKPOINT_FILE, STATE_FILE};
use pyo3::prelude::*;

use crate::error::{IntoPy, value_error};
use crate::train::PyProgress;

fn options(out: &Path) -> ReproduceOptions {
    ReproduceOptions {
        budget: Budget::Default,
        seeds: 3,
        out: out.to_path_buf(),
        docs: None,
        schunk_dir: mts3::data::schunk_dir(None).ok(),
        only: Vec::new(),
        progress: false,
        report_only: false,
        commit: None,
        plan: None,
    }
}

fn json<T: serde::Serialize>(v: &T) -> PyResult<String> {
    serde_json::to_string(v).map_err(|e| value_error(e.to_string()))
}

/// Writes the plan of `budget`, `seeds` and `only` into `plan_dir` (`mts3 reproduce
/// --plan-only`); returns its header (`plan.json`) as JSON. `runs_dir` holds earlier runs whose
/// epoch times count as measured costs.
#[pyfunction]
#[pyo3(signature = (plan_dir, *, budget="default", seeds=None, only=Vec::new(), runs_dir=None))]
pub fn reproduce_plan(
    py: Python<'_>,
    plan_dir: PathBuf,
    budget: &str,
    seeds: Option<usize>,
    only: Vec<String>,
    runs_dir: Option<PathBuf>,
) -> PyResult<String> {
    let budget = Budget::parse(budget).py()?;
    let mut opts = options(runs_dir.as_deref().unwrap_or(Path::new("target/reproduce")));
    opts.budget = budget;
    opts.seeds = seeds.unwrap_or(if budget == Budget::Quick { 2 } else { 3 });
    opts.only = only;
    let header = py
        .detach(|| mts3::reproduce::write_plan_only(&opts, &plan_dir))
        .py()?;
    json(&header)
}

/// Executes the planned run `run` (a line of `manifest.jsonl`) with its config text
/// `config_toml` (read from `config_file`) in its folder under `out`, as `mts3 reproduce` does:
/// trains, resumes a stopped run, or scores a finished one; a divergence is recorded in the
/// folder as a result. Returns `{"dir", "status": "trained" | "finished" | "diverged",
/// "epochs", "line"}` as JSON.
#[pyfunction]
#[pyo3(signature = (run, config_toml, config_file, out, *, callback=None))]
pub fn reproduce_run(
    py: Python<'_>,
    run: &str,
    config_toml: &str,
    config_file: PathBuf,
    out: PathBuf,
    callback: Option<Py<PyAny>>,
) -> PyResult<String> {
    let planned: PlannedRun = serde_json::from_str(run)
        .map_err(|e| value_error(format!("a planned run (a manifest line): {e}")))?;
    let progress = Arc::new(PyProgress::new(py, callback)?);
    let handle = ProgressHandle(progress.clone());
    let t0 = std::time::Instant::now();
    let outcome = py
        .detach(|| {
            mts3::reproduce::execute_planned(&planned, config_toml, &config_file, &out, &handle)
        })
        .py();
    if let Some(e) = progress.take_error() {
        return Err(e);
    }
    let outcome = outcome?;
    let (status, epochs) = match &outcome.result {
        Ok(t) if t.trained_now => ("trained", Some(t.epochs)),
        Ok(t) => ("finished", Some(t.epochs)),
        Err(_) => ("diverged", None),
    };
    json(&serde_json::json!({
        "dir": planned.dir,
        "status": status,
        "epochs": epochs,
        "line": mts3::reproduce::outcome_line(&outcome.result, t0.elapsed().as_secs_f64()),
    }))
}

/// The tables of the plan in `plan_dir` from the finished runs under `out` (`mts3 reproduce
/// --report --plan`): writes `out/results.md`, `out/results.json` and, with `docs`, the
/// generated part of `docs/RESULTS.md` and its figures; returns the markdown.
#[pyfunction]
#[pyo3(signature = (plan_dir, out, *, docs=None, commit=None))]
pub fn reproduce_report(
    py: Python<'_>,
    plan_dir: PathBuf,
    out: PathBuf,
    docs: Option<PathBuf>,
    commit: Option<String>,
) -> PyResult<String> {
    let mut opts = options(&out);
    opts.plan = Some(plan_dir);
    opts.report_only = true;
    opts.docs = docs;
    opts.commit = commit;
    py.detach(|| mts3::reproduce::run(&opts)).py()
}

/// Trains the run config `config_toml` (read from `config_file`: its relative paths are
/// relative to that file's folder) in `run_dir`: a new run, or the continuation of the stopped
/// run there (its training state); a finished run there is left as it is. Each epoch goes to
/// `callback` (a dict, as for `mts3.train`); an exception of it stops the run after that epoch,
/// resumable. Returns `{"finished": bool, "epochs": n}` as JSON, with `"diverged": message`
/// where training diverged (NaN or infinity: a result, not an error). This is a Tune trial's body.
#[pyfunction]
#[pyo3(signature = (config_toml, config_file, run_dir, *, callback=None))]
pub fn train_config(
    py: Python<'_>,
    config_toml: &str,
    config_file: PathBuf,
    run_dir: PathBuf,
    callback: Option<Py<PyAny>>,
) -> PyResult<String> {
    let cfg = mts3::RunConfig::from_toml(config_toml, &config_file).py()?;
    // An interrupted replacement first, so that the files below are one run's.
    mts3::run_folder::recover(&run_dir).py()?;
    if run_dir.join(CHECKPOINT_FILE).is_file() && run_dir.join("eval.json").is_file() {
        return json(&serde_json::json!({"finished": true, "epochs": null}));
    }
    let mode = if run_dir.join(STATE_FILE).is_file() {
        RunMode::Resume
    } else {
        RunMode::Replace
    };
    let progress = Arc::new(PyProgress::new(py, callback)?);
    let opts = RunOptions {
        progress: ProgressHandle(progress.clone()),
        config_file: Some(config_file),
        ..RunOptions::default()
    };
    let outcome = py.detach(|| mts3::run::run_training(cfg, &run_dir, mode, &opts));
    if let Some(e) = progress.take_error() {
        return Err(e);
    }
    // A run that diverges (NaN or infinity) is a result of its hyperparameters, for a sweep
    // to rank, not a failure of the trial.
    let outcome = match outcome {
        Err(e) if mts3::reproduce::is_divergence(&e) => {
            return json(&serde_json::json!({
                "finished": false,
                "epochs": null,
                "diverged": crate::error::one_line(&e.to_string()),
            }));
        }
        other => other,
    };
    match outcome.py()? {
        RunOutcome::Finished(s) => json(&serde_json::json!({
            "finished": true,
            "epochs": s.report.epochs.len(),
        })),
        RunOutcome::Stopped { epochs } => json(&serde_json::json!({
            "finished": false,
            "epochs": epochs,
        })),
    }
}
