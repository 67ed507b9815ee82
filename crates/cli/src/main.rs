//! The `mts3` program: train, evaluate and use MTS3 world models from the command line.
//!
//! Every error ends the program with one line on stderr (`error: …`, naming the file, key or
//! value at fault) and exit code 1; usage errors exit with 2 (clap's convention).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

/// `println!` that does not panic on a closed standard output: `mts3 eval … | head` ends
/// quietly with exit 0 when `head` has read its lines, as Unix tools do ([`stdout_closed`]).
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let mut out = std::io::stdout().lock();
        if let Err(e) = writeln!(out, $($arg)*).and_then(|()| out.flush()) {
            $crate::stdout_closed(e);
        }
    }};
}

mod cli;
mod control;
mod predict;

/// Ends the program after a failed write to standard output: quietly with exit 0 for a closed
/// pipe (the reader has what it wanted), else with one `error:` line and exit 1.
fn stdout_closed(e: std::io::Error) -> ! {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        std::process::exit(0);
    }
    eprintln!("error: writing to standard output: {e}");
    std::process::exit(1);
}

/// MTS3: a multi time scale world model that predicts a robot's future observations under
/// planned actions, with calibrated uncertainty (Shaj et al., NeurIPS 2023).
#[derive(Debug, Parser)]
#[command(name = "mts3", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train a model; writes a run folder (config, metrics.csv, checkpoint, evaluation, plots).
    Train(TrainArgs),
    /// Continue a stopped `mts3 train` run where it stopped, with the same results as an
    /// uninterrupted run.
    Resume(ResumeArgs),
    /// Score a checkpoint's long-horizon predictions on a dataset, per horizon bin.
    Eval(EvalArgs),
    /// Predict future observations from an observed context under planned actions.
    Predict(PredictArgs),
    /// Score several trained runs (MTS3 and baselines) on the same data in one table, and draw
    /// prediction figures that overlay every model.
    Compare(CompareArgs),
    /// Print the configuration `mts3 train --preset` would use, as TOML, without training (a
    /// file to edit and give to `mts3 train --config`).
    Config(ConfigArgs),
    /// Learning curves of runs trained with `mts3 train --curve`: one table (mean ± std over
    /// seeds at chosen training minutes) and one figure against minutes and epochs.
    Curves(CurvesArgs),
    /// Training curves of runs against epochs, from their metrics.csv: the training loss, the
    /// validation NLL, the gradient norm before the clip and the share of steps clipped (mean ±
    /// std over seeds), in one figure.
    TrainingCurves(TrainingCurvesArgs),
    /// Train MTS3 and the one-level model on a built-in simulator, compare them with "hold the
    /// last observation", and write plots, checkpoints and metrics.
    Demo(DemoArgs),
    /// Run the experiments behind docs/RESULTS.md: MTS3 and the one-level model on every built-in
    /// simulator (and the Schunk arm where MTS3_SCHUNK_DIR is set), seeds repeated.
    Reproduce(ReproduceArgs),
    /// Model-predictive control with a trained checkpoint on a built-in task (maze2d-goal,
    /// payload-arm-reach): episodes in closed loop, against the same planner on the true
    /// simulator, doing nothing and random actions; success rate, cost, control-step latency.
    Control(ControlArgs),
}

#[derive(Debug, Args)]
struct ControlArgs {
    /// A checkpoint trained on the task's simulator (`RUN/checkpoint.safetensors`, or the run
    /// folder RUN)
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Instead of --checkpoint: first train MTS3, the one-level model and the GRU on each
    /// task's simulator for this many minutes each (into OUT/TASK/…; finished runs there are
    /// reused), then compare them
    #[arg(long, value_name = "MINUTES")]
    train: Option<f64>,
    /// The task: maze2d-goal (the maze2d simulator) or payload-arm-reach (payload-arm); with
    /// --train, several comma-separated
    #[arg(long)]
    task: String,
    /// More checkpoints to compare with the same planner (e.g. the one-level model, the GRU),
    /// comma-separated
    #[arg(long, value_delimiter = ',')]
    compare: Vec<PathBuf>,
    /// Episodes per controller
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// The planner: cem or mppi
    #[arg(long, default_value = "cem")]
    planner: String,
    /// Candidate plans per planner iteration
    #[arg(long, default_value_t = 200)]
    candidates: usize,
    /// Planner iterations per control step
    #[arg(long, default_value_t = 4)]
    iterations: usize,
    /// Planned windows per control step
    #[arg(long, default_value_t = 2)]
    horizon_windows: usize,
    /// Steps per window, replanned at each window's start (default: the checkpoint's top
    /// window, else 15)
    #[arg(long)]
    window: Option<usize>,
    /// The seed of the episodes and the planner's draws
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Rollout threads of an MTS3 model
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Also write control.md, control.json (every episode's observations) and the figure
    /// control-trajectories.png/svg (the first episodes' trajectories) to this folder (with
    /// --train: the runs and OUT/TASK/control.*, default `control`)
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct TrainArgs {
    /// Run configuration (TOML; see `docs/configs.md`).
    #[arg(long, conflicts_with = "preset")]
    config: Option<PathBuf>,
    /// A named preset (docs/math.md §16: half-cheetah, maze2d, schunk, switching-lds, …) instead of
    /// a config file.
    #[arg(long)]
    preset: Option<String>,
    /// Data for a preset: a folder of CSV trajectories or an `.npz` (built-in simulators need
    /// none).
    #[arg(long, requires = "preset", conflicts_with = "config")]
    data: Option<PathBuf>,
    /// The kind of model for a preset: mts3 (default), multi-transformer, ar-transformer,
    /// lstm, gru, rkn, hip-rssm (with the paper's settings for the preset's dataset).
    #[arg(long, requires = "preset", conflicts_with = "config")]
    kind: Option<String>,
    /// Run folder (created; default the config's `[run] out`, else `runs/<name>`). A folder that holds a run is refused.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the run in the folder, if it holds one (its files only; other files stay).
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    split: cli::SplitOptions,
    #[command(flatten)]
    overrides: cli::Overrides,
}

#[derive(Debug, Args)]
struct ResumeArgs {
    /// The run folder of a stopped `mts3 train`.
    run_dir: PathBuf,
    /// Stop again after this many more epochs (leaves a resumable run).
    #[arg(long)]
    stop_after: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Debug, Args)]
struct EvalArgs {
    /// A checkpoint written by `mts3 train` (`RUN/checkpoint.safetensors`, or the run folder RUN).
    #[arg(long)]
    checkpoint: PathBuf,
    /// The data to score: a CSV trajectory folder or `.npz`; default: the run's own test split
    /// (`RUN/config.toml` next to the checkpoint).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Observed windows at the start of every sequence (default: as in training).
    #[arg(long)]
    context_windows: Option<usize>,
    /// Observed steps at the start of every sequence instead (default: as in training).
    #[arg(long, conflicts_with = "context_windows")]
    context_steps: Option<usize>,
    /// Width of the horizon bins in steps.
    #[arg(long, default_value_t = 50)]
    bin_width: usize,
    /// Also write the tables as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Score a long open loop instead, on 32 fresh trajectories of the simulator the model was
    /// trained on: the context windows observed (default 2), `--windows` predicted, in 10 bins;
    /// prints the diagnostics (transition growth, calibration per bin) too.
    #[arg(long, conflicts_with_all = ["data", "bin_width"])]
    long_horizon: bool,
    /// With --long-horizon: predicted windows.
    #[arg(long, requires = "long_horizon", default_value_t = 100)]
    windows: usize,
}

#[derive(Debug, Args)]
struct CompareArgs {
    /// Run folders of `mts3 train` (or their checkpoint files); the first one's test split is
    /// scored and its mean ± 2σ drawn as the band.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Output folder of compare.md, compare.json and the figures.
    #[arg(long, default_value = "compare")]
    out: PathBuf,
    /// The data to score whole instead of the first run's test split.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Observed windows at the start of every sequence (default: the first run's setting).
    #[arg(long)]
    context_windows: Option<usize>,
    /// Width of the horizon bins in steps.
    #[arg(long, default_value_t = 50)]
    bin_width: usize,
    /// Test sequences drawn (one prediction figure each).
    #[arg(long, default_value_t = 1)]
    plot_sequences: usize,
    /// No figures, only the tables.
    #[arg(long)]
    no_plots: bool,
}

#[derive(Debug, Args)]
struct ConfigArgs {
    /// A named preset (docs/math.md §16: half-cheetah, maze2d, schunk, switching-lds, …).
    #[arg(long)]
    preset: String,
    /// Data for the preset: a folder of CSV trajectories or an `.npz`.
    #[arg(long)]
    data: Option<PathBuf>,
    /// The kind of model: mts3 (default), multi-transformer, ar-transformer, lstm, gru, rkn,
    /// hip-rssm.
    #[arg(long)]
    kind: Option<String>,
    /// Window length T in steps (overrides `[data] seq_len`).
    #[arg(long, value_name = "STEPS")]
    seq_len: Option<usize>,
}

/// A point of `mts3 curves --at`: minutes, or `end`.
fn curve_minutes(s: &str) -> std::result::Result<f64, String> {
    if s == "end" {
        return Ok(mts3_reproduce::curves::END);
    }
    s.parse::<f64>()
        .map_err(|_| format!("`{s}` is neither a number of minutes nor `end`"))
}

#[derive(Debug, Args)]
struct CurvesArgs {
    /// One model each: `LABEL=RUN,RUN,…`, its run folders (one per seed) trained with
    /// `mts3 train --curve`.
    #[arg(required = true, value_name = "LABEL=RUNS")]
    models: Vec<String>,
    /// Output stem: writes STEM.md, STEM.png and STEM.svg.
    #[arg(long, default_value = "curves")]
    out: PathBuf,
    /// The figure's title.
    #[arg(long, default_value = "Learning curves")]
    title: String,
    /// The training minutes of the table (comma-separated); `end`: where each run's training
    /// ended (its converged model where it converged: a run that converged writes its final
    /// model at every later `--curve` point).
    #[arg(long, value_delimiter = ',', default_values = ["1", "5", "25"], value_parser = curve_minutes)]
    at: Vec<f64>,
    /// The RMSE's unit, for the table and the axis (e.g. rad).
    #[arg(long, default_value = "")]
    unit: String,
    /// Draw the figure up to this training minute only (the table keeps every point): runs
    /// that converged early write their final model at later `--curve` points, which would
    /// stretch the time axis.
    #[arg(long, value_name = "MINUTES")]
    until: Option<f64>,
}

#[derive(Debug, Args)]
struct TrainingCurvesArgs {
    /// One model each: `LABEL=RUN,RUN,…`, its run folders (one per seed).
    #[arg(required = true, value_name = "LABEL=RUNS")]
    models: Vec<String>,
    /// Output stem: writes STEM.png and STEM.svg.
    #[arg(long, default_value = "training-curves")]
    out: PathBuf,
    /// The figure's title.
    #[arg(long, default_value = "Training")]
    title: String,
    /// Draw epochs 1 to this one only (default: as far as every seed of a model trained).
    #[arg(long, value_name = "EPOCHS")]
    epochs: Option<usize>,
}

#[derive(Debug, Args)]
struct PredictArgs {
    /// A checkpoint written by `mts3 train` (or its run folder).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Observed context: `.npy` or `.csv`, `C × D` (one sequence) or `N × C × D` (`.npy`).
    #[arg(long)]
    context: PathBuf,
    /// Planned actions: `.npy` or `.csv`, `T × A` or `N × T × A`, `T ≥ C`, `a_t` after `o_t`.
    #[arg(long)]
    actions: PathBuf,
    /// Output `.npz` with `mean` and `var` (`N × (T − C + 1) × D`, predictions of `o_C … o_T`).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "mts3-demo")]
    out: PathBuf,
    /// Training minutes in all, half for each model.
    #[arg(long, default_value_t = 3.0)]
    minutes: f64,
    /// The built-in simulator (default: the switching linear system with rare mode switches).
    #[arg(long, default_value = mts3_reproduce::demo::DEFAULT_SIMULATOR)]
    simulator: String,
    /// Seed of data, initialisation and training.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
    /// Replace the demo's runs in the output folder, if it holds them.
    #[arg(long)]
    force: bool,
}

#[derive(Debug, Args)]
struct ReproduceArgs {
    /// A check of the pipeline in minutes: small models, 2 epochs per run, 2 seeds.
    #[arg(long, conflicts_with_all = ["full", "budget"])]
    quick: bool,
    /// The paper's epoch counts (for a bigger machine; the default fits about two hours on 2 cores).
    #[arg(long, conflicts_with = "budget")]
    full: bool,
    /// The budget by name: quick, default, full, or converge (each run until its validation
    /// NLL has not improved for 20 epochs, at most the paper's epochs).
    #[arg(long, value_name = "NAME")]
    budget: Option<String>,
    /// Train nothing: write the plan into DIR (a config.toml per distinct run under its key,
    /// manifest.jsonl, plan.json) for another executor (`python -m mts3.ray reproduce`).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["report", "plan"])]
    plan_only: Option<PathBuf>,
    /// The runs of a plan written by --plan-only (its budget, seeds and --only with it).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["quick", "full", "budget", "seeds", "only"])]
    plan: Option<PathBuf>,
    /// Seeds per configuration (default 3; 2 with --quick).
    #[arg(long)]
    seeds: Option<usize>,
    /// Folder of the run folders (a finished run there is not trained again).
    #[arg(long, default_value = "target/reproduce")]
    out: PathBuf,
    /// Docs folder: writes the tables into DOCS/RESULTS.md and the figures into DOCS/img/.
    #[arg(long)]
    docs: Option<PathBuf>,
    /// Only these datasets, model kinds or experiments (models, ablations, h-sweep, levels,
    /// long-horizon); repeatable or comma-separated.
    #[arg(long)]
    only: Vec<String>,
    /// The commit the code came from, named in the tables.
    #[arg(long)]
    commit: Option<String>,
    /// Train nothing: write the tables and figures from the runs already finished.
    #[arg(long)]
    report: bool,
    /// No progress lines.
    #[arg(long)]
    quiet: bool,
}

fn run(cli: Cli) -> mts3_run::Result<()> {
    match cli.command {
        Command::Train(a) => {
            let cfg = cli::load_config(
                a.config.as_deref(),
                a.preset.as_deref(),
                a.data,
                a.kind.as_deref(),
            )?;
            let mut cfg = cfg;
            a.split.apply(&mut cfg)?;
            cli::train(cfg, a.config.as_deref(), a.out, a.force, &a.overrides)
        }
        Command::Resume(a) => cli::resume(&a.run_dir, a.stop_after, a.quiet),
        Command::Eval(a) if a.long_horizon => cli::eval_long_horizon(
            &a.checkpoint,
            a.context_windows,
            a.windows,
            a.json.as_deref(),
        ),
        Command::Eval(a) => cli::eval(
            &a.checkpoint,
            a.data.as_deref(),
            a.context_windows,
            a.context_steps,
            a.bin_width,
            a.json.as_deref(),
        ),
        Command::Predict(a) => predict::predict(&a.checkpoint, &a.context, &a.actions, &a.out),
        Command::Compare(a) => {
            // Each run as `eval` reads it: an unfinished one is scored with the same note.
            for run in &a.runs {
                cli::checkpoint_of(run)?;
            }
            let (md, _) =
                mts3_reproduce::compare::compare(&mts3_reproduce::compare::CompareOptions {
                    runs: a.runs,
                    out: a.out.clone(),
                    data: a.data,
                    context_windows: a.context_windows,
                    bin_width: a.bin_width,
                    plot_sequences: a.plot_sequences,
                    plots: !a.no_plots,
                })?;
            say!("{md}\nwritten to {}", a.out.display());
            Ok(())
        }
        Command::Config(a) => cli::print_config(&a.preset, a.data, a.kind.as_deref(), a.seq_len),
        Command::Curves(a) => cli::curves(&a.models, &a.out, &a.title, &a.at, &a.unit, a.until),
        Command::TrainingCurves(a) => cli::training_curves(&a.models, &a.out, &a.title, a.epochs),
        Command::Control(a) => control::control(&control::ControlOptions {
            checkpoint: a.checkpoint,
            train: a.train,
            compare: a.compare,
            task: a.task,
            episodes: a.episodes,
            planner: a.planner,
            candidates: a.candidates,
            iterations: a.iterations,
            horizon_windows: a.horizon_windows,
            window: a.window,
            seed: a.seed,
            threads: a.threads,
            out: a.out,
        }),
        Command::Demo(a) => cli::demo(&a.out, a.minutes, &a.simulator, a.seed, a.quiet, a.force),
        Command::Reproduce(a) => {
            use mts3_reproduce::{Budget, ReproduceOptions};
            let budget = match (a.quick, a.full, &a.budget) {
                (true, _, _) => Budget::Quick,
                (false, true, _) => Budget::Full,
                (false, false, Some(name)) => Budget::parse(name)?,
                (false, false, None) => Budget::Default,
            };
            let opts = ReproduceOptions {
                budget,
                seeds: a
                    .seeds
                    .unwrap_or(if budget == Budget::Quick { 2 } else { 3 }),
                out: a.out,
                docs: a.docs,
                schunk_dir: mts3_data::schunk_dir(None).ok(),
                only: a.only,
                progress: !a.quiet,
                commit: a.commit,
                report_only: a.report,
                plan: a.plan,
            };
            if let Some(dir) = &a.plan_only {
                let h = mts3_reproduce::write_plan_only(&opts, dir)?;
                say!(
                    "wrote a plan of {} runs ({} budget, {} seeds) to {}: about {:.2} hours of \
                     training in all, each run on its own threads (manifest.jsonl has each run's)",
                    h.runs,
                    h.budget,
                    h.seeds,
                    dir.display(),
                    h.expected_cost_s / 3600.0
                );
                return Ok(());
            }
            let md = mts3_reproduce::run(&opts)?;
            say!("{md}");
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&e.to_string()));
            ExitCode::FAILURE
        }
    }
}

/// Messages of lower layers may span lines (e.g. TOML excerpts): keep them on one.
fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}
