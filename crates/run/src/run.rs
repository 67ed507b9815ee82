//! A training run in a folder: what `mts3 train` and `mts3 resume` do.
//!
//! | file | what |
//! |---|---|
//! | `config.toml` | the run's configuration, with the data's channel counts filled in and its paths canonical |
//! | `data.json` | the data's canonical paths and SHA-256 ([`crate::data_record`]): `resume` and `eval` refuse changed data |
//! | `metrics.csv` | one row per epoch: `epoch,train_nll,val_nll,val_coverage_90,elapsed_s,grad_norm_mean,grad_norm_max,clipped,lr` (the gradient's global norm before the clip, mean and largest over the epoch's steps, the share of steps clipped, and the epoch's learning rate; rewritten atomically every epoch) |
//! | `train-state.safetensors` | everything `mts3 resume` needs, after the last finished epoch |
//! | `checkpoint.safetensors` | the best model so far (best validation NLL), written at each improvement; the selected one when training ends |
//! | `.mts3.lock` | the lock of the folder's one writer ([`crate::run_folder`]) |
//! | `eval.md`, `eval.json` | test-split scores per horizon bin, and "hold the last observation" |
//! | `prediction.{png,svg}`, `horizon.{png,svg}`, `training.{png,svg}` | plots |
//!
//! Every file is written atomically, so a run killed at any moment can be resumed from its last
//! finished epoch, and `mts3 resume` then gives the same numbers as an uninterrupted run. A folder
//! that holds a run is never replaced unless asked ([`RunMode`], [`crate::run_folder`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use mts3_data::{Dataset, Normalizer};
use mts3_train::{TrainState, Training};

use mts3_train::{EpochLog, TrainReport};

use crate::atomic::write_atomic;
use crate::checkpoint::{Checkpoint, DataDescription, load_train_state, save_train_state};
use crate::config::RunConfig;
use crate::data_record::{DATA_RECORD_FILE, DataRecord};
use crate::error::{Error, Result};
use crate::eval::{Evaluation, evaluate_model};
use crate::model::Model;
use crate::network::Network;
use crate::progress::{EpochProgress, ProgressHandle};
use crate::run_folder::{RunFiles, RunLock, RunState};
use crate::splits::Splits;

pub use crate::run_folder::RunMode;

pub use crate::curve::CURVE_HEADER;
pub use crate::run_folder::{CHECKPOINT_FILE, CONFIG_FILE, CURVE_FILE, METRICS_FILE, STATE_FILE};

/// How a run reports and when it stops early.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Where notes, warnings and epochs are reported (default: notes and warnings on standard
    /// error, no epoch lines; [`crate::progress`]).
    pub progress: ProgressHandle,
    /// Stop after this many epochs of this session, leaving a resumable run.
    pub stop_after: Option<usize>,
    /// Skip the plots (tests). Without the `plots` feature there are none.
    pub no_plots: bool,
    /// The user's config file, named in errors about its keys (`None` for a preset or a config
    /// built in code; a resumed run's is its folder's `config.toml`).
    pub config_file: Option<PathBuf>,
    /// A learning curve: the training seconds at which the best model so far is scored on the
    /// test split, as a run with that time budget would select and score it (calibrated where
    /// `[eval] calibrate` is on), one line each in `curve.csv`. The scoring's time is taken
    /// off the training clock, so the budget and `metrics.csv` count training only. Empty: no
    /// curve.
    pub curve_s: Vec<f64>,
}

/// What a finished run produced.
#[derive(Debug)]
pub struct RunSummary {
    /// The selected model.
    pub model: Model,
    /// Training record.
    pub report: TrainReport,
    /// Test-split scores (`None`: the run has no test part).
    pub test: Option<Evaluation>,
    /// The tables, as printed.
    pub markdown: String,
    /// The raw test split (for plots by callers; `None`: no test part).
    pub test_data: Option<Dataset>,
}

impl RunSummary {
    /// The test scores and the raw test split, for a caller that needs them.
    ///
    /// # Errors
    /// [`Error::Usage`] for a run without a test part (`[data] test = 0`).
    pub fn tested(&self) -> Result<(&Evaluation, &Dataset)> {
        match (&self.test, &self.test_data) {
            (Some(e), Some(d)) => Ok((e, d)),
            _ => Err(crate::splits::no_test_part("the run")),
        }
    }
}

/// How [`run_training`] ended.
#[derive(Debug)]
pub enum RunOutcome {
    /// Stopped by [`RunOptions::stop_after`] after this many epochs in all.
    Stopped {
        /// Epochs finished so far.
        epochs: usize,
    },
    /// Trained to the end, scored and plotted.
    Finished(Box<RunSummary>),
}

fn run_folder_error(dir: &Path, reason: impl Into<String>) -> Error {
    Error::RunFolder {
        path: dir.to_path_buf(),
        reason: reason.into(),
    }
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    write_atomic(path, text.as_bytes())
}

/// The header of `metrics.csv` (the module docs' table says what each column holds).
pub const METRICS_HEADER: &str =
    "epoch,train_nll,val_nll,val_coverage_90,elapsed_s,grad_norm_mean,grad_norm_max,clipped,lr";

fn metrics_csv(logs: &[EpochLog]) -> String {
    let mut s = format!("{METRICS_HEADER}\n");
    for e in logs {
        s.push_str(&format!(
            "{},{},{},{},{:.3},{},{},{},{}\n",
            e.epoch + 1,
            e.train_nll,
            e.val_nll,
            e.val_coverage_90,
            e.elapsed_s,
            e.grad_norm_mean,
            e.grad_norm_max,
            e.clipped,
            e.lr
        ));
    }
    s
}

/// Trains the run of `cfg` in `dir` (a fresh run, a replacement of the run there, or the
/// continuation of the stopped one there, as `mode` says), then scores the selected model on the
/// test split and draws the plots.
///
/// Everything is checked before anything is written: the data, the model and the training
/// settings, then the folder ([`RunState`]: [`RunMode::New`] refuses a folder that holds a run,
/// [`RunMode::Resume`] one that holds no stopped run) under its lock ([`RunLock`]). While it
/// trains, `checkpoint.safetensors` always holds the best model so far (written at each
/// improvement), loadable by `mts3 eval`.
pub fn run_training(
    mut cfg: RunConfig,
    dir: &Path,
    mode: RunMode,
    opts: &RunOptions,
) -> Result<RunOutcome> {
    // The data's warnings reach the user through the run's progress, with its other notes.
    let (splits, warnings) =
        crate::warnings::collect(|| crate::splits::load(&cfg.data, cfg.data.seq_len));
    for w in &warnings {
        opts.progress.note(&format!("warning: {w}"));
    }
    let splits = splits?;
    // The run folder's config means the same files from any directory, and its data record
    // lets `resume` and `eval` refuse data changed since (read after the loaders, whose
    // messages name a missing path better).
    crate::data_record::canonicalize_paths(&mut cfg)?;
    let data_record = crate::data_record::record(&cfg)?;
    run_training_on(cfg, splits, data_record, dir, mode, opts)
}

/// [`run_training`] on data already loaded and split: the one training path, for data that
/// comes from no `[data]` source (the Python package's arrays, [`crate::splits::from_trajectories`]).
/// `data_record` is what `data.json` keeps, and what a resumed run's data must equal.
pub fn run_training_on(
    mut cfg: RunConfig,
    splits: Splits,
    data_record: DataRecord,
    dir: &Path,
    mode: RunMode,
    opts: &RunOptions,
) -> Result<RunOutcome> {
    let Splits {
        train,
        validation,
        test,
        source,
        normalizer,
        resolved,
    } = splits;
    fit_dims(&mut cfg, &train, dir, mode, opts)?;
    // Built before anything is written: a configuration the model refuses writes nothing.
    let mut net = cfg.model.build(cfg.train.seed)?;
    net.forecaster().check_steps(train.seq_len())?;
    let normalizer = match normalizer {
        Some(n) => n,
        None => Normalizer::fit(&train)?,
    };
    let (tr, va) = (
        normalizer.normalize(&train)?,
        normalizer.normalize(&validation)?,
    );
    // Training's own buffers against the memory the loaded data has left.
    cfg.check_training_sizes(Path::new(""), mts3_train::bounds::available_memory())?;
    let description = DataDescription {
        source,
        obs_channels: train.obs_channels().to_vec(),
        act_channels: train.act_channels().to_vec(),
        rate_hz: train.rate_hz(),
        seq_len: train.seq_len(),
        n_train: train.n_sequences(),
        n_val: validation.n_sequences(),
    };
    // The training settings too (a refused `lr` must not touch the folder).
    let fresh = match mode {
        RunMode::Resume => None,
        RunMode::New | RunMode::Replace => {
            Some(Training::new(net.forecaster(), &tr, &va, &cfg.train)?)
        }
    };

    // A resumed run continues on the data it started on: checked before the lock (whose file
    // records the writer) touches the folder.
    if mode == RunMode::Resume
        && let Some(saved) = DataRecord::read(dir)?
    {
        saved.check_same(&data_record, dir)?;
    }
    let _lock = RunLock::acquire(dir)?;
    // A new run is staged beside what the folder holds until its first checkpoint
    // (`run_folder::staging`), so that a failure or a kill before then leaves the folder as it
    // was; a resumed run writes the folder's own files.
    let files = match mode {
        RunMode::Resume => RunFiles::direct(dir),
        RunMode::New | RunMode::Replace => RunFiles::staged(dir),
    };
    // `fresh` is built exactly when the mode starts a run.
    let mut training = match fresh {
        Some(fresh) => {
            start_folder(&files, mode, &cfg, &data_record, &resolved)?;
            fresh
        }
        None => {
            check_resumable(dir)?;
            let state: TrainState = load_train_state(&dir.join(STATE_FILE), net.forecaster())?;
            Training::resume(net.forecaster_mut(), &tr, &va, &cfg.train, state)?
        }
    };

    let progress = &opts.progress;
    progress.note(&format!(
        "{}\n  every part's names: {}",
        resolved.summary(),
        dir.join(crate::splits::SPLIT_FILE).display()
    ));
    progress.note(&protocol_note(
        &cfg,
        net.forecaster().window(va.seq_len()),
        va.seq_len(),
    ));
    progress.note(&format!("training until {}", cfg.train.stop_rule()));
    let saved = Saved {
        dir,
        files: &files,
        normalizer: &normalizer,
        description: &description,
        cfg: &cfg,
        validation: &va,
        test: test.as_ref(),
    };
    let (mut net, stopped) = match run_epochs(&mut training, net, &saved, opts) {
        Ok(done) => done,
        Err(e) => {
            // A new run that failed before its first checkpoint (diverged, out of memory) has
            // nothing worth keeping: its staged files go, so the folder is as it was (the old
            // run, under --force) and the same command, mended, needs no --force. A run past
            // it keeps what it had.
            let _ = files.discard();
            return Err(e);
        }
    };
    if let Some(epochs) = stopped {
        // Stopped before its first checkpoint: a run with epochs is resumable from its state,
        // one without any is nothing.
        if epochs > 0 {
            files.commit()?;
        } else {
            files.discard()?;
        }
        return Ok(RunOutcome::Stopped { epochs });
    }
    files.commit()?;
    let report = training.finish(net.forecaster_mut())?;
    let mut model = Model::new(net, normalizer, description, Some(cfg.train.clone()));
    if cfg.eval.calibrate {
        calibrate(&mut model, &va, &cfg)?;
    }
    model.save(&dir.join(CHECKPOINT_FILE))?;
    // Its warnings (a forecast that left the rollout bounds) reach the user with the run's
    // other notes: standard error in the program, the `mts3` logger in Python.
    let (scored, warnings) =
        crate::warnings::collect(|| score_test(&model, test.as_ref(), &report, &cfg, dir));
    for w in &warnings {
        opts.progress.note(&format!("warning: {w}"));
    }
    let (test_eval, markdown, json) = scored?;
    // The figures need the `plots` feature (on in the program); a library build writes none.
    #[cfg(feature = "plots")]
    if !opts.no_plots
        && let (Some(test), Some(test_eval)) = (&test, &test_eval)
    {
        crate::report::plot_run(dir, &cfg.title(), &model, test, test_eval, &report, &cfg)?;
    }
    write_scores(dir, &markdown, &json)?;
    Ok(RunOutcome::Finished(Box::new(RunSummary {
        model,
        report,
        test: test_eval,
        markdown,
        test_data: test,
    })))
}

/// Fits the variance calibration of the selected `model` on the validation split `va`
/// (normalized), under the protocol it is scored with, and keeps it in the model
/// (`[eval] calibrate`, docs/math.md (M55a)).
pub(crate) fn calibrate(model: &mut Model, va: &Dataset, cfg: &RunConfig) -> Result<()> {
    let context = model.context_steps(va.seq_len());
    let fitted = crate::eval::fit_calibration(
        model.forecaster(),
        va,
        context,
        &cfg.eval.coverage_levels,
        cfg.train.threads,
    )?;
    model.set_calibration(fitted)
}

/// Sets the model's channel counts from the data, refusing counts the config gave that differ
/// (naming the config file), and the sequence length where the config left it 0.
fn fit_dims(
    cfg: &mut RunConfig,
    train: &Dataset,
    dir: &Path,
    mode: RunMode,
    opts: &RunOptions,
) -> Result<()> {
    let (d, a) = (train.obs_dim(), train.act_dim());
    let (given_d, given_a) = cfg.model.dims();
    for (key, given, found) in [("obs_dim", given_d, d), ("act_dim", given_a, a)] {
        if given != 0 && given != found {
            let path = match (mode, &opts.config_file) {
                (RunMode::Resume, _) => dir.join(CONFIG_FILE),
                (_, Some(file)) => file.clone(),
                (_, None) => PathBuf::new(),
            };
            return Err(Error::Config {
                path,
                reason: format!("[model] {key} = {given}, but the data has {found} channels"),
            });
        }
    }
    cfg.model.set_dims(d, a);
    if cfg.data.seq_len == 0 {
        cfg.data.seq_len = train.seq_len();
    }
    Ok(())
}

/// A new or replacing run's first writes, under the lock: refuses a folder that holds a run
/// (unless replacing), then writes the config, the data record and the split, staged beside
/// the old run's files (which the commit after the first checkpoint replaces).
fn start_folder(
    files: &RunFiles,
    mode: RunMode,
    cfg: &RunConfig,
    data_record: &DataRecord,
    resolved: &crate::splits::ResolvedSplit,
) -> Result<()> {
    let dir = files.dir();
    if mode == RunMode::New
        && let Some(why) = RunState::of(dir)?.refusal(dir)
    {
        return Err(run_folder_error(dir, why));
    }
    write_text(&files.path(CONFIG_FILE), &cfg.to_toml()?)?;
    write_text(&files.path(DATA_RECORD_FILE), &data_record.to_json())?;
    write_text(
        &files.path(crate::splits::SPLIT_FILE),
        &resolved.to_split_file().to_json(),
    )
}

/// Refuses to resume a folder that holds no stopped run, saying why.
fn check_resumable(dir: &Path) -> Result<()> {
    match RunState::of(dir)? {
        RunState::Stopped { .. } => Ok(()),
        RunState::Finished => Err(run_folder_error(
            dir,
            "holds a finished run: nothing to resume (its scores are in eval.md)",
        )),
        RunState::Empty | RunState::Partial | RunState::Replacing => Err(run_folder_error(
            dir,
            format!(
                "has no {STATE_FILE}: not a run folder of `mts3 train`, or one killed before its \
                 first epoch ended: train it again"
            ),
        )),
    }
}

/// What every epoch's checkpoint is written with.
pub(crate) struct Saved<'a> {
    pub(crate) dir: &'a Path,
    /// Where the epochs write (staged until the first checkpoint).
    files: &'a RunFiles,
    normalizer: &'a Normalizer,
    description: &'a DataDescription,
    pub(crate) cfg: &'a RunConfig,
    /// The normalized validation split (a curve point's calibration).
    pub(crate) validation: &'a Dataset,
    /// The raw test split (a curve point's scores).
    pub(crate) test: Option<&'a Dataset>,
}

/// The epoch loop: after each epoch the training state, the metrics and (when the epoch is the
/// best so far) the checkpoint; reports progress. Returns the network and, when the caller's
/// epoch limit or a stop request ended the session before training did, the epochs done.
fn run_epochs(
    training: &mut Training,
    mut net: Network,
    saved: &Saved<'_>,
    opts: &RunOptions,
) -> Result<(Network, Option<usize>)> {
    let (cfg, progress) = (saved.cfg, &opts.progress);
    let epoch_limit = (cfg.train.epochs > 0).then_some(cfg.train.epochs);
    let time_budget_s = (cfg.train.time_budget_s > 0.0).then_some(cfg.train.time_budget_s);
    progress.start(training.epochs_done(), epoch_limit);
    let session_start = Instant::now();
    let mut session_epochs = 0usize;
    while !training.is_done() {
        if opts.stop_after.is_some_and(|n| session_epochs >= n) || progress.stop_requested() {
            progress.finish();
            return Ok((net, Some(training.epochs_done())));
        }
        let log = training.run_epoch(net.forecaster_mut())?;
        session_epochs += 1;
        // The state first: a crash between the two writes leaves metrics one epoch behind the
        // state, which resume rewrites.
        let files = saved.files;
        save_train_state(&files.path(STATE_FILE), &training.state(net.forecaster())?)?;
        write_text(&files.path(METRICS_FILE), &metrics_csv(training.logs()))?;
        let is_best = training.best_epoch() == log.epoch;
        if is_best {
            // The best model so far, so that a kill leaves a loadable checkpoint; the bytes
            // are those `finish` selects, should no later epoch improve.
            let ck = Checkpoint::new(
                net,
                saved.normalizer.clone(),
                saved.description.clone(),
                Some(cfg.train.clone()),
            );
            ck.save(&files.path(CHECKPOINT_FILE))?;
            net = ck.model;
        }
        // The new run has its first checkpoint: it replaces what the folder held.
        if files.is_staged() && files.path(CHECKPOINT_FILE).is_file() {
            files.commit()?;
        }
        if !opts.curve_s.is_empty() {
            crate::curve::score_curve_points(training, saved, &opts.curve_s)?;
        }
        progress.epoch(&EpochProgress {
            log: &log,
            epochs_done: training.epochs_done(),
            epoch_limit,
            time_budget_s,
            session_s: session_start.elapsed().as_secs_f64(),
            session_epochs,
            is_best,
            is_last: training.is_done(),
            lr_decays: cfg.train.lr_decay > 0.0,
        });
    }
    progress.finish();
    Ok((net, None))
}

/// The scores of `model` on the raw `test` split under the run's protocol and `[eval]` settings:
/// what the end of a run and each of its curve points report.
pub(crate) fn score_on(model: &Model, test: &Dataset, cfg: &RunConfig) -> Result<Evaluation> {
    evaluate_model(
        model.forecaster(),
        model.normalizer(),
        test,
        model.context_steps(test.seq_len()),
        &cfg.eval,
        cfg.train.threads,
        model.calibration(),
    )
}

/// Scores the selected model on the test part (if there is one); returns the evaluation, the
/// markdown of `eval.md` and the text of `eval.json` ([`write_scores`] writes them).
fn score_test(
    model: &Model,
    test: Option<&Dataset>,
    report: &TrainReport,
    cfg: &RunConfig,
    dir: &Path,
) -> Result<(Option<Evaluation>, String, String)> {
    let title = cfg.title();
    let selected = format!(
        "selected epoch {} of {} (validation NLL {:.4}), {:.1} s of training, ended by {}",
        report.best_epoch + 1,
        report.epochs.len(),
        report.best_val_nll,
        report.seconds,
        report.stopped_by,
    );
    // Without a test part (`[data] test = 0`) nothing is scored: said once, in eval.md too.
    let test_eval = test.map(|test| score_on(model, test, cfg)).transpose()?;
    let markdown = match &test_eval {
        Some(e) => format!(
            "## {title}: test split\n\n{selected}\n\n{}",
            e.to_markdown(&format!("{title} ({})", cfg.model.describe()))
        ),
        None => format!(
            "## {title}: no test part\n\n{selected}\n\nno test part ([data] test = {}): nothing \
             was scored; score data with `mts3 eval --checkpoint {} --data FOLDER`\n",
            cfg.data.test,
            dir.display()
        ),
    };
    let json = serde_json::json!({
        "name": title,
        "training": report,
        "test": &test_eval,
    });
    let json = serde_json::to_string_pretty(&json).map_err(|e| Error::Usage(e.to_string()))?;
    Ok((test_eval, markdown, json))
}

/// Writes `eval.md` and then `eval.json`, which with the checkpoint marks a finished run: the
/// last write of a run, after its figures, so that a run killed or failed before it (a full
/// disk while plotting) is still a stopped one that `mts3 resume` scores and draws.
fn write_scores(dir: &Path, markdown: &str, json: &str) -> Result<()> {
    write_text(&dir.join("eval.md"), markdown)?;
    write_text(&dir.join(crate::run_folder::EVAL_JSON), json)
}

/// The protocol in one line, with the keys that set it: what is observed and predicted of each
/// validation and test sequence, and the masks' window.
fn protocol_note(cfg: &RunConfig, h: usize, steps: usize) -> String {
    let t = &cfg.train;
    let context = t.context(h).min(steps);
    let context_from = if t.context_steps > 0 {
        "[train] context_steps".to_string()
    } else {
        format!(
            "[train] context_windows = {} windows of {h}",
            t.context_windows
        )
    };
    let mask = t.mask_window_or(h);
    let mask_from = if t.mask_window > 0 {
        "[train] mask_window"
    } else {
        "the model's window"
    };
    format!(
        "protocol: observe {context} steps ({context_from}), predict {} of {steps}; masks in \
         windows of {mask} steps ({mask_from})",
        steps - context
    )
}

/// Trains a model from a run configuration: the library form of `mts3 train`.
///
/// ```no_run
/// # fn main() -> mts3_run::Result<()> {
/// let mut cfg = mts3_run::RunConfig::from_preset("switching-lds", None)?;
/// // A minute, however many epochs that is (a config file's `time_budget_s` without `epochs`
/// // means the same; in code the preset's epoch count stays unless set to 0).
/// (cfg.train.epochs, cfg.train.time_budget_s) = (0, 60.0);
/// let run = mts3_run::Trainer::new(cfg).out_dir("runs/lds").train()?;
/// println!("{}", run.markdown);
/// # Ok(()) }
/// ```
#[derive(Debug, Clone)]
pub struct Trainer {
    cfg: RunConfig,
    dir: Option<PathBuf>,
    mode: RunMode,
    opts: RunOptions,
}

impl Trainer {
    /// A trainer of `cfg`, writing into `[run] out` or else `runs/<name>` unless told otherwise,
    /// without progress bar.
    pub fn new(cfg: RunConfig) -> Self {
        Self {
            cfg,
            dir: None,
            mode: RunMode::New,
            opts: RunOptions::default(),
        }
    }

    /// Replace the run in the folder, if there is one (without it, a folder that holds a run is
    /// refused: [`Error::RunFolder`]).
    pub fn replace_existing(mut self) -> Self {
        self.mode = RunMode::Replace;
        self
    }

    /// The run folder.
    pub fn out_dir(mut self, dir: impl Into<PathBuf>) -> Self {
        self.dir = Some(dir.into());
        self
    }

    /// Where notes, warnings and epochs are reported ([`crate::progress`]; default: notes and
    /// warnings on standard error).
    pub fn progress(mut self, progress: impl crate::progress::Progress + 'static) -> Self {
        self.opts.progress = ProgressHandle::new(progress);
        self
    }

    /// Skip the figures.
    pub fn no_plots(mut self) -> Self {
        self.opts.no_plots = true;
        self
    }

    fn dir(&self) -> Result<PathBuf> {
        match self.dir.as_ref().or(self.cfg.run.out.as_ref()) {
            Some(d) => Ok(d.clone()),
            None => crate::run_folder::default_run_dir(&self.cfg),
        }
    }

    /// Trains, selects the epoch with the best validation NLL, scores it on the test split and
    /// writes the run folder.
    ///
    /// # Errors
    /// [`Error::RunFolder`] when the folder holds a run (see [`replace_existing`](Self::replace_existing))
    /// or another process writes it; the errors of the data, the model and training.
    pub fn train(self) -> Result<RunSummary> {
        let dir = self.dir()?;
        match run_training(self.cfg, &dir, self.mode, &self.opts)? {
            RunOutcome::Finished(s) => Ok(*s),
            RunOutcome::Stopped { epochs } => Err(Error::Usage(format!(
                "training stopped after {epochs} epochs"
            ))),
        }
    }

    /// Continues the stopped run in `dir` (its `config.toml` and `train-state.safetensors`).
    pub fn resume(dir: impl AsRef<Path>) -> Result<RunSummary> {
        let dir = dir.as_ref();
        // An interrupted replacement first: its config is the run's.
        crate::run_folder::recover(dir)?;
        let cfg = RunConfig::load_run_folder(&dir.join(CONFIG_FILE))?;
        match run_training(cfg, dir, RunMode::Resume, &RunOptions::default())? {
            RunOutcome::Finished(s) => Ok(*s),
            RunOutcome::Stopped { epochs } => Err(Error::Usage(format!(
                "training stopped after {epochs} epochs"
            ))),
        }
    }
}
