//! `mts3.train` and `mts3.resume`: a run of the library's one training path
//! (`mts3::run::run_training_on`) on trajectories given as arrays, in a run folder (the caller's,
//! or a new temporary one) that holds the same files as `mts3 train`'s. The GIL is released
//! while it trains; each epoch takes it back for the callback (or `logging`) and to see a Ctrl-C,
//! which stops the run after that epoch, resumable.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use mts3::data::{Channel, Metadata, Trajectory, TrajectorySet};
use mts3::data_record::{DataDigest, DataRecord, SourceRecord};
use mts3::progress::{EpochProgress, Progress, ProgressHandle};
use mts3::run::{RunMode, RunOptions, RunOutcome};
use mts3::{RunConfig, config::DataConfig};
use pyo3::exceptions::PyKeyboardInterrupt;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{check_finite, count, f32_array, shape3, slice};
use crate::config::Config;
use crate::error::{IntoPy, value_error};
use crate::model::Model;

/// What a run reports, to a Python callable (epochs) and the `mts3` logger (notes, and epochs
/// without a callable). An exception of either, or a Ctrl-C, stops the run after the epoch.
pub(crate) struct PyProgress {
    callback: Option<Py<PyAny>>,
    logger: Py<PyAny>,
    stop: AtomicBool,
    error: Mutex<Option<PyErr>>,
}

impl std::fmt::Debug for PyProgress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("PyProgress")
    }
}

impl PyProgress {
    /// Epochs to `callback` (or the `mts3` logger), notes to the logger.
    pub(crate) fn new(py: Python<'_>, callback: Option<Py<PyAny>>) -> PyResult<Self> {
        Ok(Self {
            callback,
            logger: py
                .import("logging")?
                .call_method1("getLogger", ("mts3",))?
                .unbind(),
            stop: AtomicBool::new(false),
            error: Mutex::new(None),
        })
    }

    pub(crate) fn keep(&self, r: PyResult<()>) {
        if let Err(e) = r {
            self.stop.store(true, Ordering::SeqCst);
            let mut slot = self.error.lock().unwrap_or_else(|p| p.into_inner());
            slot.get_or_insert(e);
        }
    }

    pub(crate) fn take_error(&self) -> Option<PyErr> {
        self.error.lock().unwrap_or_else(|p| p.into_inner()).take()
    }
}

fn epoch_dict<'py>(py: Python<'py>, e: &EpochProgress<'_>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("epoch", e.log.epoch + 1)?;
    d.set_item("epochs_done", e.epochs_done)?;
    d.set_item("epoch_limit", e.epoch_limit)?;
    d.set_item("train_nll", e.log.train_nll)?;
    d.set_item("val_nll", e.log.val_nll)?;
    d.set_item("val_coverage_90", e.log.val_coverage_90)?;
    d.set_item("elapsed_s", e.log.elapsed_s)?;
    d.set_item("grad_norm_mean", e.log.grad_norm_mean)?;
    d.set_item("grad_norm_max", e.log.grad_norm_max)?;
    d.set_item("clipped", e.log.clipped)?;
    d.set_item("lr", e.log.lr)?;
    d.set_item("budget_left_s", e.budget_left_s())?;
    d.set_item("is_best", e.is_best)?;
    d.set_item("is_last", e.is_last)?;
    d.set_item("line", e.line())?;
    Ok(d)
}

impl Progress for PyProgress {
    fn note(&self, line: &str) {
        Python::attach(|py| {
            let (level, text) = match line.strip_prefix("warning: ") {
                Some(w) => ("warning", w),
                None => ("info", line),
            };
            let r = self.logger.bind(py).call_method1(level, ("%s", text));
            self.keep(r.map(|_| ()));
        });
    }

    fn epoch(&self, e: &EpochProgress<'_>) {
        Python::attach(|py| {
            let r = match &self.callback {
                Some(cb) => epoch_dict(py, e).and_then(|d| cb.bind(py).call1((d,)).map(|_| ())),
                None => self
                    .logger
                    .bind(py)
                    .call_method1("info", ("%s", e.line()))
                    .map(|_| ()),
            };
            self.keep(r);
            // A Ctrl-C while the GIL was released is seen here, between epochs.
            self.keep(py.check_signals());
        });
    }

    fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

/// Trajectories `obs` `(N, L, D)` and `act` `(N, L − 1, A)` (or `(N, L, A)`, the last action
/// unused) as a set, each named by its row; `name` is the argument pair in messages.
fn trajectories(
    obs: &Bound<'_, PyAny>,
    act: &Bound<'_, PyAny>,
    (obs_name, act_name): (&str, &str),
    data: &DataConfig,
    provenance: &str,
    hash: &mut DataDigest,
) -> PyResult<(TrajectorySet, u64)> {
    let o = f32_array(obs, obs_name)?;
    let (n, l, d) = shape3(
        &o,
        obs_name,
        None,
        "trajectories × states × observation channels",
    )?;
    let a = f32_array(act, act_name)?;
    let (na, la, ad) = shape3(&a, act_name, None, "trajectories × steps × action channels")?;
    if na != n {
        return Err(value_error(format!(
            "{act_name}: {na} trajectories, but {obs_name} has {n}"
        )));
    }
    if l < 2 {
        return Err(value_error(format!(
            "{obs_name}: trajectories of {l} state: need at least 2"
        )));
    }
    if la != l && la + 1 != l {
        return Err(value_error(format!(
            "{act_name}: {la} steps of actions for {l} states of {obs_name}: give {} (a_t acts \
             between o_t and o_t+1) or {l} (the last one unused)",
            l - 1
        )));
    }
    let (ov, av) = (slice(&o, obs_name)?, slice(&a, act_name)?);
    check_finite(ov, &[n, l, d], obs_name)?;
    check_finite(av, &[n, la, ad], act_name)?;
    hash.part_f32(ov);
    hash.part_f32(av);
    let rows = (0..n)
        .map(|j| {
            let states = ov[j * l * d..(j + 1) * l * d].to_vec();
            let actions = av[j * la * ad..(j * la + l - 1) * ad].to_vec();
            Trajectory::new(j.to_string(), states, d, actions, ad)
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| crate::error::to_py(e.into()))?;
    let meta = Metadata::new(
        Channel::numbered("state", d, ""),
        Channel::numbered("action", ad, ""),
        data.rate_hz.unwrap_or(1.0),
        provenance,
    );
    let set = TrajectorySet::new(rows, meta).map_err(|e| crate::error::to_py(e.into()))?;
    Ok((set, ((ov.len() + av.len()) * 4) as u64))
}

/// A fresh folder under the system's temporary folder for a run the caller did not place.
fn temporary_run_dir() -> PyResult<PathBuf> {
    let base = std::env::temp_dir();
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    for k in 0..1000u32 {
        let dir = base.join(format!("mts3-run-{}-{stamp}-{k}", std::process::id()));
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(crate::error::to_py(mts3::Error::io(&dir, e))),
        }
    }
    Err(value_error(format!(
        "no new run folder could be made in {}",
        base.display()
    )))
}

/// The window length for whole trajectories of `states` states: the longest multiple of the
/// model's top window that fits (`[data] seq_len = 0` on arrays).
fn whole_seq_len(cfg: &RunConfig, states: usize) -> usize {
    let steps = states.saturating_sub(1);
    match cfg.model.top_window() {
        Some(h) if h > 0 => steps / h * h,
        _ => steps,
    }
}

struct Arrays<'a, 'py> {
    obs: &'a Bound<'py, PyAny>,
    act: &'a Bound<'py, PyAny>,
    val: Option<&'a Bound<'py, PyAny>>,
}

fn run(
    py: Python<'_>,
    cfg: RunConfig,
    config_file: Option<PathBuf>,
    data: Arrays<'_, '_>,
    dir: PathBuf,
    mode: RunMode,
    callback: Option<Py<PyAny>>,
) -> PyResult<Model> {
    let mut hash = DataDigest::default();
    let (train, mut bytes) = trajectories(
        data.obs,
        data.act,
        ("obs", "act"),
        &cfg.data,
        "the arrays obs, act",
        &mut hash,
    )?;
    let validation = match validation_arrays(data.val, &cfg, &train, &mut hash)? {
        Some((set, b)) => {
            bytes += b;
            Some(set)
        }
        None => None,
    };
    let record = DataRecord {
        sources: vec![SourceRecord {
            key: "the arrays obs, act (and val)".into(),
            path: PathBuf::from("memory"),
            files: 0,
            bytes,
            sha256: hash.hex(),
        }],
    };
    let states = train
        .trajectories()
        .iter()
        .map(|t| t.len())
        .min()
        .unwrap_or(0);
    let default_seq_len = whole_seq_len(&cfg, states);
    let progress = std::sync::Arc::new(PyProgress::new(py, callback)?);
    let opts = RunOptions {
        progress: ProgressHandle(progress.clone()),
        no_plots: true,
        config_file,
        ..RunOptions::default()
    };
    let run_dir = dir.clone();
    let outcome = py.detach(move || {
        let splits = mts3::splits::from_trajectories(
            &cfg.data,
            train,
            "the arrays obs, act",
            validation.map(|v| (v, "the arrays of val")),
            default_seq_len,
        )?;
        mts3::run::run_training_on(cfg, splits, record, &run_dir, mode, &opts)
    });
    let outcome = outcome.py()?;
    // A Ctrl-C whose signal reached another thread may not have run Python's handler yet (it
    // runs on this, the main, thread): see it now, not after `train` has returned.
    progress.keep(py.check_signals());
    trained_model(py, outcome, &progress, dir)
}

/// What `train` / `resume` return for a run's outcome: the model, or the error a callback
/// raised or the interruption, with where the run is and how it goes on.
fn trained_model(
    py: Python<'_>,
    outcome: RunOutcome,
    progress: &PyProgress,
    dir: PathBuf,
) -> PyResult<Model> {
    match outcome {
        RunOutcome::Finished(summary) => match progress.take_error() {
            None => Ok(Model::trained(*summary, dir)),
            // The last epoch's callback raised, or the Ctrl-C came with the last epoch: the run
            // is finished and saved, and the caller still hears of it.
            Some(err) if err.is_instance_of::<PyKeyboardInterrupt>(py) => {
                Err(PyKeyboardInterrupt::new_err(format!(
                    "training was interrupted after its last epoch; the finished run is in {} \
                     (mts3.Model.load({:?}))",
                    dir.display(),
                    dir.display().to_string()
                )))
            }
            Some(err) => Err(err),
        },
        RunOutcome::Stopped { epochs } => {
            let err = progress
                .take_error()
                .unwrap_or_else(|| PyKeyboardInterrupt::new_err(""));
            if err.is_instance_of::<PyKeyboardInterrupt>(py) && epochs == 0 {
                // A new run stopped before its first checkpoint leaves nothing of itself.
                return Err(PyKeyboardInterrupt::new_err(format!(
                    "training stopped before its first epoch ended; nothing of the run was kept \
                     in {} (start it again)",
                    dir.display()
                )));
            }
            if err.is_instance_of::<PyKeyboardInterrupt>(py) {
                return Err(PyKeyboardInterrupt::new_err(format!(
                    "training stopped after {epochs} epochs; the run in {} continues with \
                     mts3.resume({:?}, obs, act)",
                    dir.display(),
                    dir.display().to_string()
                )));
            }
            Err(err)
        }
    }
}

/// The validation pair `val = (obs, act)`, if given, with its size in bytes: channels as the
/// training arrays have.
fn validation_arrays(
    val: Option<&Bound<'_, PyAny>>,
    cfg: &RunConfig,
    train: &TrajectorySet,
    hash: &mut DataDigest,
) -> PyResult<Option<(TrajectorySet, u64)>> {
    let Some(v) = val else {
        return Ok(None);
    };
    let (vo, va): (Bound<'_, PyAny>, Bound<'_, PyAny>) = v
        .extract()
        .map_err(|_| value_error("val: expected a pair (obs, act) of validation trajectories"))?;
    let (set, b) = trajectories(
        &vo,
        &va,
        ("val[0]", "val[1]"),
        &cfg.data,
        "the validation arrays",
        hash,
    )?;
    if set.metadata().obs_dim() != train.metadata().obs_dim()
        || set.metadata().act_dim() != train.metadata().act_dim()
    {
        return Err(value_error(format!(
            "val: {} observation and {} action channels, obs and act {} and {}",
            set.metadata().obs_dim(),
            set.metadata().act_dim(),
            train.metadata().obs_dim(),
            train.metadata().act_dim()
        )));
    }
    Ok(Some((set, b)))
}

/// Trains a model on trajectories `obs` `(N, L, D)` under actions `act` `(N, L − 1, A)`, or,
/// without them, on the data the config's `[data]` names (a simulator or a path), as
/// `mts3 train --config` does.
#[pyfunction]
#[pyo3(signature = (config, obs=None, act=None, *, val=None, out_dir=None, replace=false, epochs=None, time_budget_s=None, callback=None))]
#[allow(clippy::too_many_arguments)]
pub fn train(
    py: Python<'_>,
    config: PyRef<'_, Config>,
    obs: Option<&Bound<'_, PyAny>>,
    act: Option<&Bound<'_, PyAny>>,
    val: Option<&Bound<'_, PyAny>>,
    out_dir: Option<PathBuf>,
    replace: bool,
    epochs: Option<&Bound<'_, PyAny>>,
    time_budget_s: Option<f64>,
    callback: Option<Py<PyAny>>,
) -> PyResult<Model> {
    let epochs = epochs.map(|e| count(e, "epochs")).transpose()?;
    let mut cfg = config.cfg.clone();
    // As `mts3 train --epochs / --minutes`: a budget alone trains until it is spent.
    if let Some(e) = epochs {
        if e == 0 {
            return Err(value_error("epochs: must be positive"));
        }
        cfg.train.epochs = e;
    }
    if let Some(b) = time_budget_s {
        if !(b.is_finite() && b > 0.0) {
            return Err(value_error(format!(
                "time_budget_s = {b}: must be positive"
            )));
        }
        cfg.train.time_budget_s = b;
        if epochs.is_none() {
            cfg.train.epochs = 0;
        }
    }
    if let Some(cb) = &callback
        && !cb.bind(py).is_callable()
    {
        return Err(value_error(
            "callback: must be callable (it receives each epoch's dict)",
        ));
    }
    let config_file = (!config.path.as_os_str().is_empty()).then(|| config.path.clone());
    let dir = match out_dir.or_else(|| cfg.run.out.clone()) {
        Some(d) => d,
        None => temporary_run_dir()?,
    };
    let mode = if replace {
        RunMode::Replace
    } else {
        RunMode::New
    };
    match (obs, act) {
        (Some(obs), Some(act)) => {
            let data = Arrays { obs, act, val };
            run(py, cfg, config_file, data, dir, mode, callback)
        }
        (None, None) => {
            if cfg.data.simulator.is_none() && cfg.data.path.is_none() {
                return Err(value_error(
                    "train: give the trajectories obs and act, or a config whose [data] names \
                     a simulator or a path",
                ));
            }
            if val.is_some() {
                return Err(value_error(
                    "val: only with obs and act (the config's data is split by its [data] keys)",
                ));
            }
            run_config(py, cfg, config_file, dir, mode, callback)
        }
        _ => Err(value_error("obs and act: give both, or neither")),
    }
}

/// A run of `cfg` on the data its `[data]` names (the `mts3 train --config` path).
fn run_config(
    py: Python<'_>,
    cfg: RunConfig,
    config_file: Option<PathBuf>,
    dir: PathBuf,
    mode: RunMode,
    callback: Option<Py<PyAny>>,
) -> PyResult<Model> {
    let progress = std::sync::Arc::new(PyProgress::new(py, callback)?);
    let opts = RunOptions {
        progress: ProgressHandle(progress.clone()),
        config_file,
        ..RunOptions::default()
    };
    let run_dir = dir.clone();
    let outcome = py
        .detach(move || mts3::run::run_training(cfg, &run_dir, mode, &opts))
        .py()?;
    progress.keep(py.check_signals());
    trained_model(py, outcome, &progress, dir)
}

/// Continues the stopped run in `run_dir` on the same arrays it was trained on.
#[pyfunction]
#[pyo3(signature = (run_dir, obs, act, *, val=None, callback=None))]
pub fn resume(
    py: Python<'_>,
    run_dir: PathBuf,
    obs: &Bound<'_, PyAny>,
    act: &Bound<'_, PyAny>,
    val: Option<&Bound<'_, PyAny>>,
    callback: Option<Py<PyAny>>,
) -> PyResult<Model> {
    // An interrupted replacement first: its config is the run's.
    mts3::run_folder::recover(&run_dir).py()?;
    let file = run_dir.join(mts3::run::CONFIG_FILE);
    let text = std::fs::read_to_string(&file)
        .map_err(|e| crate::error::to_py(mts3::Error::io(&file, e)))?;
    let cfg = RunConfig::from_run_folder_toml_given_data(&text, &file).py()?;
    let data = Arrays { obs, act, val };
    run(
        py,
        cfg,
        Some(file),
        data,
        run_dir,
        RunMode::Resume,
        callback,
    )
}
