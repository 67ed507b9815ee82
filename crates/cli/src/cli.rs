//! The subcommands of the `mts3` program, as library functions (so tests and `cargo xtask` call
//! the same code the program runs).

use std::path::{Path, PathBuf};

use mts3_run::atomic::write_atomic;
use mts3_run::config::{EvalConfig, RunConfig};
use mts3_run::error::{Error, Result};
use mts3_run::eval::{evaluate_model, scoring_data};
use mts3_run::model::Model;
use mts3_run::progress::{EpochLines, EpochProgress, NotesOnly, Progress, ProgressHandle};
use mts3_run::run::{RunMode, RunOptions, RunOutcome, run_training};

/// Command-line overrides of a config's training settings.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct Overrides {
    /// Epochs (overrides `[train] epochs`; with --minutes, whichever ends first).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Training time budget in minutes (overrides `[train] time_budget_s`); alone, training runs
    /// until the budget is spent (or early stopping), whatever the config's epochs.
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Seed of initialisation, shuffling and masks (overrides `[train] seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Worker threads splitting each batch (overrides `[train] threads`).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Stop after this many epochs of this session, leaving a run that `mts3 resume` continues
    /// (for job schedulers with time limits).
    #[arg(long)]
    pub stop_after: Option<usize>,
    /// Window length T in steps (overrides `[data] seq_len`; a multiple of the model's top
    /// stride).
    #[arg(long, value_name = "STEPS")]
    pub seq_len: Option<usize>,
    /// A learning curve: at these training minutes (comma-separated, e.g. 1,5,25), score the
    /// best model so far on the test split into the run's curve.csv, as a run with that
    /// budget would be scored; the scoring's time is not counted as training.
    #[arg(long, value_name = "MINUTES", value_delimiter = ',')]
    pub curve: Vec<f64>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

impl Overrides {
    /// Applies the training overrides to `cfg`.
    pub fn apply(&self, cfg: &mut RunConfig) -> Result<()> {
        if let Some(e) = self.epochs {
            if e == 0 {
                return Err(Error::Usage("--epochs must be positive".into()));
            }
            cfg.train.epochs = e;
        }
        if let Some(m) = self.minutes {
            if !(m.is_finite() && m > 0.0) {
                return Err(Error::Usage(format!("--minutes {m}: must be positive")));
            }
            cfg.train.time_budget_s = m * 60.0;
            // A budget alone: train until it is spent (or early stopping), whatever the
            // config's or the preset's epoch count.
            if self.epochs.is_none() {
                cfg.train.epochs = 0;
            }
        }
        if let Some(s) = self.seed {
            cfg.train.seed = s;
        }
        if let Some(t) = self.threads {
            if t == 0 {
                return Err(Error::Usage("--threads must be positive".into()));
            }
            cfg.train.threads = t;
        }
        if let Some(n) = self.seq_len {
            set_seq_len(cfg, n)?;
        }
        Ok(())
    }

    /// The `--curve` points in training seconds, sorted; refuses a point that is not a
    /// positive number of minutes, and more than 1 000 points.
    pub fn curve_s(&self) -> Result<Vec<f64>> {
        if self.curve.len() > 1000 {
            return Err(Error::Usage(format!(
                "--curve: {} points, at most 1000",
                self.curve.len()
            )));
        }
        let mut s = Vec::with_capacity(self.curve.len());
        for &m in &self.curve {
            if !(m.is_finite() && m > 0.0) {
                return Err(Error::Usage(format!(
                    "--curve {m}: every point must be a positive number of minutes"
                )));
            }
            s.push(m * 60.0);
        }
        s.sort_by(f64::total_cmp);
        s.dedup();
        Ok(s)
    }
}

/// `--seq-len N`: sets `[data] seq_len` and checks the result as the config's keys are checked.
pub fn set_seq_len(cfg: &mut RunConfig, n: usize) -> Result<()> {
    if n == 0 {
        return Err(Error::Usage(
            "--seq-len 0: must be at least 1 (leave it out for the config's or preset's)".into(),
        ));
    }
    cfg.data.seq_len = n;
    cfg.validate(Path::new("")).map_err(|e| match e {
        Error::Config { reason, .. } => Error::Usage(format!("--seq-len {n}: {reason}")),
        e => e,
    })
}

/// `mts3 config`: the configuration `mts3 train` would use for the preset (with `kind`, `data`
/// and `seq_len`), printed as TOML, without training; a file to edit and give to
/// `mts3 train --config`.
pub fn print_config(
    preset: &str,
    data: Option<PathBuf>,
    kind: Option<&str>,
    seq_len: Option<usize>,
) -> Result<()> {
    let mut cfg = load_config(None, Some(preset), data, kind)?;
    if let Some(n) = seq_len {
        set_seq_len(&mut cfg, n)?;
    }
    say!("{}", cfg.to_toml()?);
    Ok(())
}

/// Command-line choices of how `mts3 train` splits its data (override `[data]`'s keys).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct SplitOptions {
    /// A split file (JSON `train`, `validation`, `test` lists of subfolder names); overrides
    /// `[data] split`.
    #[arg(long, value_name = "FILE")]
    pub split: Option<PathBuf>,
    /// Validation part: a fraction (0.15), a ratio (1/12) or a count of trajectories (3);
    /// overrides `[data] validation`.
    #[arg(long, value_name = "SIZE", conflicts_with = "split")]
    pub validation: Option<mts3_data::PartSize>,
    /// Test part, as --validation (0: no test part); overrides `[data] test`.
    #[arg(long, value_name = "SIZE", conflicts_with = "split")]
    pub test: Option<mts3_data::PartSize>,
}

impl SplitOptions {
    /// Applies the options to `cfg` and checks the result as the config's keys are checked.
    pub fn apply(&self, cfg: &mut RunConfig) -> Result<()> {
        if self.split.is_none() && self.validation.is_none() && self.test.is_none() {
            return Ok(());
        }
        let d = &mut cfg.data;
        if let Some(f) = &self.split {
            d.split = Some(f.clone());
            d.schunk_split = None;
            // The split file gives every part: the config's sizes no longer apply (clap
            // refuses --validation and --test beside --split).
            let defaults = mts3_run::config::DataConfig::default();
            d.validation = defaults.validation;
            d.test = defaults.test;
        }
        if let Some(v) = self.validation {
            d.validation = v;
        }
        if let Some(t) = self.test {
            d.test = t;
        }
        cfg.validate(Path::new("")).map_err(|e| match e {
            Error::Config { reason, .. } => Error::Usage(format!(
                "--split / --validation / --test: {}",
                reason.trim_start_matches("[data] ")
            )),
            e => e,
        })
    }
}

/// The run configuration of `mts3 train`: a TOML file, or a preset (with its data) for a model
/// of `kind` (default MTS3).
pub fn load_config(
    config: Option<&Path>,
    preset: Option<&str>,
    data: Option<PathBuf>,
    kind: Option<&str>,
) -> Result<RunConfig> {
    match (config, preset) {
        (Some(path), _) => RunConfig::load(path),
        (None, Some(name)) => RunConfig::from_preset_kind(name, data, kind.unwrap_or("mts3")),
        (None, None) => Err(Error::Usage(
            "give --config FILE.toml or --preset NAME (see `mts3 train --help`)".into(),
        )),
    }
}

/// `mts3 train`: trains `cfg` (read from `config`, if from a file) into `out` (default
/// `runs/NAME`); a folder that holds a run is refused unless `force`.
pub fn train(
    mut cfg: RunConfig,
    config: Option<&Path>,
    out: Option<PathBuf>,
    force: bool,
    o: &Overrides,
) -> Result<()> {
    o.apply(&mut cfg)?;
    let dir = match out.or_else(|| cfg.run.out.clone()) {
        Some(d) => d,
        None => mts3_run::run_folder::default_run_dir(&cfg)?,
    };
    if let Some(config) = config {
        refuse_config_inside(config, &dir)?;
    }
    let opts = RunOptions {
        progress: terminal_progress(o.quiet),
        stop_after: o.stop_after,
        config_file: config.map(Path::to_path_buf),
        curve_s: o.curve_s()?,
        ..RunOptions::default()
    };
    let mode = if force {
        RunMode::Replace
    } else {
        RunMode::New
    };
    report(run_training(cfg, &dir, mode, &opts)?, &dir);
    Ok(())
}

/// The run writes its own `config.toml`: the user's file must not be that one.
fn refuse_config_inside(config: &Path, dir: &Path) -> Result<()> {
    let own = dir.join(mts3_run::run::CONFIG_FILE);
    let same = match (config.canonicalize(), own.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same {
        return Err(Error::Usage(format!(
            "--config {} is the run folder's own config.toml, which training rewrites: copy it \
             elsewhere, or continue that run with `mts3 resume {}`",
            config.display(),
            dir.display()
        )));
    }
    Ok(())
}

/// `mts3 resume`.
pub fn resume(dir: &Path, stop_after: Option<usize>, quiet: bool) -> Result<()> {
    // An interrupted replacement first: its config is the run's.
    mts3_run::run_folder::recover(dir)?;
    let cfg = RunConfig::load_run_folder(&dir.join(mts3_run::run::CONFIG_FILE))?;
    let opts = RunOptions {
        progress: terminal_progress(quiet),
        stop_after,
        ..RunOptions::default()
    };
    report(run_training(cfg, dir, RunMode::Resume, &opts)?, dir);
    Ok(())
}

fn report(outcome: RunOutcome, dir: &Path) {
    match outcome {
        // Stopped before its first epoch ended: a new run leaves nothing of itself behind.
        RunOutcome::Stopped { epochs: 0 } => say!(
            "stopped before the first epoch ended: nothing of the run was kept in {} (start \
             it again with the same command)",
            dir.display()
        ),
        RunOutcome::Stopped { epochs } => say!(
            "stopped after epoch {epochs}; continue with `mts3 resume {}`",
            dir.display()
        ),
        RunOutcome::Finished(s) => {
            say!("{}", s.markdown);
            say!("run folder: {}", dir.display());
        }
    }
}

/// `mts3 eval`: scores `checkpoint` on `data` (default: the run's test split) and prints the
/// tables.
pub fn eval(
    checkpoint: &Path,
    data: Option<&Path>,
    context_windows: Option<usize>,
    context_steps: Option<usize>,
    bin_width: usize,
    json: Option<&Path>,
) -> Result<()> {
    positive_option("--context-windows", context_windows)?;
    positive_option("--context-steps", context_steps)?;
    positive_option("--bin-width", Some(bin_width))?;
    let checkpoint = &checkpoint_of(checkpoint)?;
    let model = Model::load(checkpoint)?;
    let (raw, run_cfg) = scoring_data(checkpoint, &model, data)?;
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get().min(8));
    // The scored windows' length makes the prediction's size (quadratic for a Transformer).
    mts3_train::check_prediction_memory(
        model.forecaster(),
        raw.n_sequences(),
        raw.seq_len(),
        threads,
        "[data] seq_len",
        raw.seq_len(),
    )?;
    let context = match (context_steps, context_windows) {
        (Some(c), _) => c,
        (None, Some(w)) => w * model.forecaster().window(raw.seq_len()),
        (None, None) => model.context_steps(raw.seq_len()),
    };
    let eval_cfg = EvalConfig {
        bin_width,
        ..run_cfg.map(|c| c.eval).unwrap_or_default()
    };
    let e = evaluate_model(
        model.forecaster(),
        model.normalizer(),
        &raw,
        context,
        &eval_cfg,
        threads,
        model.calibration().filter(|_| eval_cfg.calibrate),
    )?;
    say!("{}", e.to_markdown(&checkpoint.display().to_string()));
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&e).map_err(|err| Error::Usage(err.to_string()))?;
        write_atomic(path, text.as_bytes())?;
    }
    Ok(())
}

/// Refuses an option given as 0, by the option's name as the user typed it (the check inside
/// would name an internal field).
fn positive_option(flag: &str, value: Option<usize>) -> Result<()> {
    if value == Some(0) {
        return Err(Error::Usage(format!("{flag} 0: must be at least 1")));
    }
    Ok(())
}

/// `mts3 eval --long-horizon`: [`mts3_run::long_horizon::evaluate_long_horizon`] of the checkpoint
/// on its simulator, `context_windows` (default 2) observed and `windows` predicted; prints the
/// tables and the diagnostics, and writes both as JSON to `json`.
pub fn eval_long_horizon(
    checkpoint: &Path,
    context_windows: Option<usize>,
    windows: usize,
    json: Option<&Path>,
) -> Result<()> {
    use mts3_run::long_horizon::{LongHorizon, diagnose, evaluate_long_horizon, simulator_of};
    positive_option("--context-windows", context_windows)?;
    positive_option("--windows", Some(windows))?;
    let checkpoint = &checkpoint_of(checkpoint)?;
    let model = Model::load(checkpoint)?;
    let sim = simulator_of(&model).ok_or_else(|| {
        Error::Usage(format!(
            "--long-horizon: {} was not trained on a built-in simulator (its data: {})",
            checkpoint.display(),
            model.data().source
        ))
    })?;
    let setting = LongHorizon {
        context_windows: context_windows.unwrap_or(2),
        horizon_windows: windows,
        threads: std::thread::available_parallelism().map_or(2, |n| n.get().min(8)),
        ..LongHorizon::default()
    };
    // `--windows` makes the length, and the length the prediction's size.
    let shape = setting.check(&model, &sim)?;
    mts3_train::check_prediction_memory(
        model.forecaster(),
        setting.sequences,
        shape.steps(),
        setting.threads,
        "--windows",
        windows,
    )?;
    let e = evaluate_long_horizon(&model, &sim, &setting)?;
    let d = diagnose(&model, &e)?;
    say!(
        "{}\ndiagnostics\n\n{}",
        e.to_markdown(&format!(
            "{} on {sim}, long open loop",
            checkpoint.display()
        )),
        pretty(&d)?
    );
    if let Some(path) = json {
        let both = serde_json::json!({ "setting": setting, "evaluation": e, "diagnostics": d });
        write_atomic(path, pretty(&both)?.as_bytes())?;
    }
    Ok(())
}

/// The checkpoint file `--checkpoint PATH` names: `PATH`, or `PATH/checkpoint.safetensors` for a
/// run folder. A run still training (or stopped) is named as such: without a checkpoint yet the
/// error says so and points to `mts3 resume`; with one, a note on stderr says it is the best so
/// far.
pub fn checkpoint_of(path: &Path) -> Result<PathBuf> {
    use mts3_run::run::CHECKPOINT_FILE;
    use mts3_run::run_folder::RunState;
    let (file, dir) = if path.is_dir() {
        (path.join(CHECKPOINT_FILE), path.to_path_buf())
    } else {
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        (path.to_path_buf(), dir)
    };
    let in_run = file.file_name().is_some_and(|n| n == CHECKPOINT_FILE);
    if in_run {
        // A replacement that crashed while swapping the new run in is completed first, as the
        // next writer would (docs/run-folders.md).
        mts3_run::run_folder::recover(&dir)?;
    }
    let state = if in_run {
        RunState::of(&dir).unwrap_or(RunState::Empty)
    } else {
        RunState::Empty
    };
    let resume = format!("`mts3 resume {}`", dir.display());
    match (file.is_file(), state) {
        (false, RunState::Stopped { epochs }) => Err(Error::Usage(format!(
            "{} does not exist yet: the run in {} is unfinished ({epochs} epoch(s) so far, \
             still training or stopped); continue a stopped run with {resume}",
            file.display(),
            dir.display()
        ))),
        (false, RunState::Partial) => Err(Error::Usage(format!(
            "{} does not exist: {} holds files of a run without its training state; train \
             it again (with --force)",
            file.display(),
            dir.display()
        ))),
        (false, RunState::Empty) if mts3_run::run_folder::staging::is_starting(&dir) => {
            Err(Error::Usage(format!(
                "{} does not exist yet: the run in {} has not finished its first epoch (still \
                 training, or killed in it: then train it again)",
                file.display(),
                dir.display()
            )))
        }
        (false, _) if path.is_dir() => Err(Error::Usage(format!(
            "{} is not a run folder of `mts3 train`: it has no {CHECKPOINT_FILE}",
            path.display()
        ))),
        (true, RunState::Stopped { epochs }) => {
            eprintln!(
                "note: the run in {} is unfinished ({epochs} epoch(s) so far): this is its best \
                 checkpoint so far; {resume} continues a stopped run",
                dir.display()
            );
            Ok(file)
        }
        _ => Ok(file),
    }
}

fn pretty<T: serde::Serialize>(v: &T) -> Result<String> {
    serde_json::to_string_pretty(v).map_err(|e| Error::Usage(e.to_string()))
}

/// `mts3 demo`.
pub fn demo(
    out: &Path,
    minutes: f64,
    simulator: &str,
    seed: u64,
    quiet: bool,
    force: bool,
) -> Result<()> {
    let mode = if force {
        RunMode::Replace
    } else {
        RunMode::New
    };
    let summary = mts3_reproduce::demo::run(
        out,
        minutes,
        simulator,
        seed,
        terminal_progress(quiet),
        mode,
    )?;
    say!("{summary}");
    Ok(())
}

/// The program's progress: a bar on a terminal, a line every 10 epochs elsewhere (logs, pipes),
/// notes and warnings only under `--quiet`.
pub fn terminal_progress(quiet: bool) -> ProgressHandle {
    if quiet {
        ProgressHandle::new(NotesOnly)
    } else if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        ProgressHandle::new(Bar::default())
    } else {
        ProgressHandle::new(EpochLines::default())
    }
}

/// A progress bar of epochs; under a time budget its length follows the expected epoch count.
#[derive(Debug)]
struct Bar(indicatif::ProgressBar);

impl Default for Bar {
    fn default() -> Self {
        Self(indicatif::ProgressBar::hidden())
    }
}

impl Progress for Bar {
    fn note(&self, line: &str) {
        self.0.suspend(|| eprintln!("{line}"));
    }

    fn start(&self, epochs_done: usize, epoch_limit: Option<usize>) {
        let bar = &self.0;
        bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
        let template = match epoch_limit {
            Some(_) => {
                "{spinner} epoch {pos}/{len} {wide_bar} {msg} [{elapsed_precise}, left {eta}]"
            }
            None => "{spinner} epoch {pos} {wide_bar} {msg} [{elapsed_precise}]",
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(template)
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_length(epoch_limit.unwrap_or(0) as u64);
        bar.set_position(epochs_done as u64);
    }

    fn epoch(&self, e: &EpochProgress<'_>) {
        let bar = &self.0;
        bar.set_position(e.epochs_done as u64);
        if let Some(n) = e.expected_epochs() {
            bar.set_length(n.max(e.epochs_done) as u64);
        }
        let left = match (e.budget_left_s(), e.time_budget_s) {
            (Some(left), Some(b)) => format!(
                ", {} left of {}",
                mts3_train::duration_words(left),
                mts3_train::duration_words(b)
            ),
            _ => String::new(),
        };
        bar.set_message(format!(
            "loss {:.3} val NLL {:.3}{left}",
            e.log.train_nll, e.log.val_nll
        ));
    }

    fn finish(&self) {
        self.0.finish_and_clear();
    }
}

/// One model of `mts3 curves` or `mts3 training-curves`: `LABEL=RUN,RUN,…`.
fn model_runs(m: &str) -> Result<(&str, Vec<PathBuf>)> {
    let (label, runs) = m.split_once('=').ok_or_else(|| {
        Error::Usage(format!(
            "`{m}`: give a model as LABEL=RUN,RUN,… (its run folders)"
        ))
    })?;
    let runs = runs
        .split(',')
        .filter(|r| !r.is_empty())
        .map(PathBuf::from)
        .collect();
    Ok((label, runs))
}

/// `mts3 training-curves`: the training loss, validation NLL, gradient norm and share of
/// steps clipped of `models` (`LABEL=RUN,RUN,…`) against epochs, up to `epochs` when given,
/// into `OUT.png` / `OUT.svg`.
pub fn training_curves(
    models: &[String],
    out: &Path,
    title: &str,
    epochs: Option<usize>,
) -> Result<()> {
    use mts3_reproduce::training_curves::{TrainingGroup, plot_training_curves};
    let groups = models
        .iter()
        .map(|m| {
            let (label, runs) = model_runs(m)?;
            TrainingGroup::read(label, &runs)
        })
        .collect::<Result<Vec<_>>>()?;
    let [png, svg] = plot_training_curves(title, &groups, epochs, out)?;
    say!("written to {} and {}", png.display(), svg.display());
    Ok(())
}

/// `mts3 curves`: the learning curves of `models` (`LABEL=RUN,RUN,…`), the table at `at`
/// minutes into `OUT.md` (and standard output) and the figure, up to `until` minutes when
/// given, into `OUT.png` / `OUT.svg`.
pub fn curves(
    models: &[String],
    out: &Path,
    title: &str,
    at: &[f64],
    unit: &str,
    until: Option<f64>,
) -> Result<()> {
    use mts3_reproduce::curves::END;
    use mts3_reproduce::curves::{CurveGroup, curve_table, plot_learning_curves};
    if let Some(m) = at
        .iter()
        .find(|m| !(**m == END || (m.is_finite() && **m > 0.0)))
    {
        return Err(Error::Usage(format!(
            "--at {m}: every point must be a positive number of minutes"
        )));
    }
    if let Some(u) = until.filter(|u| !(u.is_finite() && *u > 0.0)) {
        return Err(Error::Usage(format!(
            "--until {u}: must be a positive number of minutes"
        )));
    }
    let groups = models
        .iter()
        .map(|m| {
            let (label, runs) = model_runs(m)?;
            CurveGroup::read(label, runs)
        })
        .collect::<Result<Vec<_>>>()?;
    let (unit_cell, axis) = if unit.is_empty() {
        (String::new(), "test RMSE".to_string())
    } else {
        (format!(" [{unit}]"), format!("test RMSE [{unit}]"))
    };
    let table = curve_table(&groups, at, &unit_cell);
    let md = PathBuf::from(format!("{}.md", out.display()));
    write_atomic(&md, table.as_bytes())?;
    let mut drawn = groups;
    if let Some(u) = until {
        for g in &mut drawn {
            for c in &mut g.curves {
                c.retain(|p| p.training_s <= u * 60.0 + 1e-6);
            }
        }
    }
    let [png, svg] = plot_learning_curves(title, &drawn, &axis, out)?;
    say!(
        "{table}\nwritten to {}, {} and {}",
        md.display(),
        png.display(),
        svg.display()
    );
    Ok(())
}
