//! The Schunk arm result (`docs/RESULTS.md`): trains MTS3 (two levels, H = 75)
//! or the one-level model on the project's split of the real Schunk 6-DoF arm data and scores
//! the long-horizon predictions on the test split.
//!
//! Protocol (docs/math.md (M49), `shared/data/schunk-split.json`): windows of T = 450 steps at 250
//! Hz; the 6 joint angles observed (velocities hidden), the 6 motor torques as actions; observe the
//! first 2 windows (150 steps), predict the remaining 300 open loop under the true torques. Scored
//! are the targets `t = 150 … 449` (horizon steps 1–300, `Scored::horizon(layout, 2H..T)`), RMSE in
//! rad (denormalized), NLL on normalized values, coverage of the 50/90/95 % central intervals and
//! CRPS (rad). Model selection on the validation split's long-horizon NLL; the test split is only
//! scored once at the end. "Hold the last observation" is scored on the same steps.
//!
//! ```text
//! MTS3_SCHUNK_DIR=/work/shared/data/schunk-arm \
//!   cargo run --release -p mts3-ssm --example schunk -- --minutes 25 --out target/schunk
//! ```
//!
//! Flags: `--minutes F` training budget (checked between epochs; default 25), `--out DIR` where
//! `<model>.json` (metrics, training log, settings) goes (default `target/schunk`), `--levels 1|2`
//! (default 2; 1 = one-level MTS3, i.e. MTS3 without the slow scale, with truncation every 75 steps), `--seed N`,
//! `--threads N` (default 2), `--batch N` (default 64), `--epochs N` (cap, default 100000),
//! `--patience N` (default 0 = none), `--schunk-dir DIR` (else `MTS3_SCHUNK_DIR`, else
//! `/work/shared/data/schunk-arm`).

use std::path::PathBuf;
use std::time::Instant;

use mts3_baselines::hold_last_observation;
use mts3_data::{Dataset, SchunkSplit, load_schunk_split, schunk_split_file};
use mts3_metrics::{Bin, DataUnits, MetricsParams, Report, evaluate, evaluate_point};
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::{EpochLog, TrainConfig, TrainReport, predict, train};
use serde::Serialize;

/// Window length `H` (250 Hz · 0.3 s) and observed windows of the protocol.
const H: usize = 75;
const CONTEXT_WINDOWS: usize = 2;

struct Args {
    minutes: f64,
    out: PathBuf,
    levels: usize,
    seed: u64,
    threads: usize,
    batch: usize,
    epochs: usize,
    patience: usize,
    schunk_dir: Option<PathBuf>,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        minutes: 25.0,
        out: PathBuf::from("target/schunk"),
        levels: 2,
        seed: 0,
        threads: 2,
        batch: 64,
        epochs: 100_000,
        patience: 0,
        schunk_dir: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        let num = |v: String| -> Result<usize, String> {
            v.parse().map_err(|e| format!("{flag} {v}: {e}"))
        };
        match flag.as_str() {
            "--minutes" => {
                let v = value()?;
                a.minutes = v.parse().map_err(|e| format!("--minutes {v}: {e}"))?;
                if !(a.minutes.is_finite() && a.minutes > 0.0) {
                    return Err(format!("--minutes must be positive, got {v}"));
                }
            }
            "--out" => a.out = PathBuf::from(value()?),
            "--levels" => {
                a.levels = num(value()?)?;
                if !(1..=2).contains(&a.levels) {
                    return Err(format!("--levels must be 1 or 2, got {}", a.levels));
                }
            }
            "--seed" => a.seed = num(value()?)? as u64,
            "--threads" => a.threads = num(value()?)?,
            "--batch" => a.batch = num(value()?)?,
            "--epochs" => a.epochs = num(value()?)?,
            "--patience" => a.patience = num(value()?)?,
            "--schunk-dir" => a.schunk_dir = Some(PathBuf::from(value()?)),
            "-h" | "--help" => {
                return Err(
                    "usage: schunk [--minutes F] [--out DIR] [--levels 1|2] [--seed N] \
                     [--threads N] [--batch N] [--epochs N] [--patience N] [--schunk-dir DIR]"
                        .into(),
                );
            }
            other => return Err(format!("unknown argument `{other}` (try --help)")),
        }
    }
    Ok(a)
}

/// The three numbers of `/proc/loadavg` (the machine is shared; the load goes into the report).
fn load_average() -> Option<[f64; 3]> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = text.split_whitespace().map(|s| s.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

/// `N × T × D` (the dataset's layout) to time-major `T × N × D` (the metrics' layout).
fn time_major(data: &Dataset, per_sequence: impl Fn(&Dataset, usize) -> &[f32]) -> Vec<f32> {
    let (n, t_len, d) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    let mut out = vec![0.0f32; t_len * n * d];
    for j in 0..n {
        let seq = per_sequence(data, j);
        for t in 0..t_len {
            out[(t * n + j) * d..(t * n + j + 1) * d].copy_from_slice(&seq[t * d..(t + 1) * d]);
        }
    }
    out
}

/// Largest change of the predicted means when every observation and target at steps
/// `t ≥ context` is replaced by 0: a model that reads no masked observation gives exactly 0.
fn future_leak(
    model: &Mts3<f32>,
    data: &Dataset,
    context: usize,
    threads: usize,
    mean: &[f32],
) -> Result<f32, Box<dyn std::error::Error>> {
    let (n, t_len, d) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    let (mut obs, act, mut targets, meta) = data.clone().into_parts();
    for j in 0..n {
        for buf in [&mut obs, &mut targets] {
            buf[(j * t_len + context) * d..(j + 1) * t_len * d].fill(0.0);
        }
    }
    let blanked = Dataset::new(n, t_len, obs, act, targets, meta)?;
    let again = predict(model, &blanked, CONTEXT_WINDOWS, threads)?;
    Ok(mean
        .iter()
        .zip(&again.mean)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max))
}

#[derive(Serialize)]
struct EpochRecord {
    #[serde(flatten)]
    log: EpochLog,
    load_average: Option<[f64; 3]>,
}

#[derive(Serialize)]
struct Output<'a> {
    model: &'a str,
    command: String,
    data: String,
    windows: [usize; 3],
    model_config: &'a ModelConfig,
    train_config: &'a TrainConfig,
    training: TrainingSummary,
    epochs: Vec<EpochRecord>,
    future_leak_max_abs: f32,
    test: &'a Report,
    hold_last_observation: &'a Report,
}

#[derive(Serialize)]
struct TrainingSummary {
    wall_minutes: f64,
    epochs: usize,
    steps: usize,
    best_epoch: usize,
    best_val_nll: f64,
}

type AnyResult<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> AnyResult<()> {
    let args = parse_args()?;
    let (dir, split) = load_data(&args)?;
    let (tr, va, te) = (
        &split.normalized.train,
        &split.normalized.validation,
        &split.normalized.test,
    );
    let (name, model_config, train_config) = configs(&args, tr);
    let mut model = Mts3::<f32>::new(model_config.clone().check()?, args.seed)?;
    let (epochs, report, wall) = run_training(&mut model, &split, &args, name, &train_config)?;
    let scores = score_test(&model, &split, &args, name)?;
    std::fs::create_dir_all(&args.out)?;
    let path = args.out.join(format!("{name}.json"));
    let output = Output {
        model: name,
        command: std::env::args().collect::<Vec<_>>().join(" "),
        data: dir.display().to_string(),
        windows: [tr.n_sequences(), va.n_sequences(), te.n_sequences()],
        model_config: &model_config,
        train_config: &train_config,
        training: TrainingSummary {
            wall_minutes: wall / 60.0,
            epochs: report.epochs.len(),
            steps: report.steps,
            best_epoch: report.best_epoch,
            best_val_nll: report.best_val_nll,
        },
        epochs,
        future_leak_max_abs: scores.leak,
        test: &scores.test,
        hold_last_observation: &scores.baseline,
    };
    std::fs::write(&path, serde_json::to_string_pretty(&output)?)?;
    println!("\nwrote {}", path.display());
    Ok(())
}

/// The project's split of the Schunk data from `--schunk-dir`, else `MTS3_SCHUNK_DIR`, else the
/// default folder; the folder it came from.
fn load_data(args: &Args) -> AnyResult<(PathBuf, SchunkSplit)> {
    let dir = match args.schunk_dir.clone() {
        Some(d) => d,
        None => mts3_data::schunk_dir(None)
            .unwrap_or_else(|_| PathBuf::from("/work/shared/data/schunk-arm")),
    };
    let split = load_schunk_split(&dir, schunk_split_file(&dir))?;
    let (tr, va, te) = (
        &split.normalized.train,
        &split.normalized.validation,
        &split.normalized.test,
    );
    println!(
        "Schunk arm from {}: train {} / validation {} / test {} windows of T = {} steps, \
         {} observed and {} action channels",
        dir.display(),
        tr.n_sequences(),
        va.n_sequences(),
        te.n_sequences(),
        tr.seq_len(),
        tr.obs_dim(),
        tr.act_dim()
    );
    Ok((dir, split))
}

/// The model's name and the model and training configurations of the flags.
fn configs(args: &Args, tr: &Dataset) -> (&'static str, ModelConfig, TrainConfig) {
    let (name, strides, tbptt) = match args.levels {
        2 => ("mts3", vec![H], 0),
        _ => ("one-level", vec![], H),
    };
    let model_config = ModelConfig {
        obs_dim: tr.obs_dim(),
        act_dim: tr.act_dim(),
        strides,
        tbptt,
        ..ModelConfig::default()
    };
    let train_config = TrainConfig {
        epochs: args.epochs,
        batch_size: args.batch,
        seed: args.seed,
        context_windows: CONTEXT_WINDOWS,
        patience: args.patience,
        threads: args.threads,
        time_budget_s: args.minutes * 60.0,
        ..TrainConfig::default()
    };
    (name, model_config, train_config)
}

/// Trains on the train split, selecting on the validation split, with a line per epoch; the
/// epochs' records (with the machine's load), the report and the wall time in seconds.
fn run_training(
    model: &mut Mts3<f32>,
    split: &SchunkSplit,
    args: &Args,
    name: &str,
    train_config: &TrainConfig,
) -> AnyResult<(Vec<EpochRecord>, TrainReport, f64)> {
    println!(
        "training {name} ({} level{}, m = {}, lr {}, batch {}, clip {}, {} threads) for at most \
         {} min",
        args.levels,
        if args.levels == 1 { "" } else { "s" },
        model.config().latent,
        train_config.lr,
        train_config.batch_size,
        train_config.clip_norm,
        train_config.threads,
        args.minutes
    );
    let (tr, va) = (&split.normalized.train, &split.normalized.validation);
    let start = Instant::now();
    let mut epochs = Vec::new();
    let mut best = f64::INFINITY;
    let report = train(model, tr, va, train_config, |e| {
        let load = load_average();
        let mark = if e.val_nll < best {
            best = e.val_nll;
            " *"
        } else {
            ""
        };
        println!(
            "epoch {:4}  train NLL {:9.4}  val NLL {:9.4}  {:7.1} s  load {}{mark}",
            e.epoch,
            e.train_nll,
            e.val_nll,
            e.elapsed_s,
            load.map_or("?".into(), |l| format!(
                "{:.2} {:.2} {:.2}",
                l[0], l[1], l[2]
            ))
        );
        epochs.push(EpochRecord {
            log: e.clone(),
            load_average: load,
        });
    })?;
    let wall = start.elapsed().as_secs_f64();
    println!(
        "trained {} epochs, {} steps in {:.1} min; best epoch {} (validation NLL {:.4})",
        report.epochs.len(),
        report.steps,
        wall / 60.0,
        report.best_epoch,
        report.best_val_nll
    );
    Ok((epochs, report, wall))
}

/// What the test split scored: the model, the hold-last-observation baseline on the same steps
/// and the future-leak check.
struct TestScores {
    test: Report,
    baseline: Report,
    leak: f32,
}

/// Scores the test split once with the selected parameters, and prints the tables.
fn score_test(
    model: &Mts3<f32>,
    split: &SchunkSplit,
    args: &Args,
    name: &str,
) -> AnyResult<TestScores> {
    let te = &split.normalized.test;
    let t_len = te.seq_len();
    let pred = predict(model, te, CONTEXT_WINDOWS, args.threads)?;
    let n = te.n_sequences();
    let (layout, context) = (pred.layout, pred.context);
    assert_eq!(context, CONTEXT_WINDOWS * H);
    let scored = pred.horizon()?;
    let horizon = t_len - context;
    let bins = [(1, 50), (101, 150), (251, 300)]
        .into_iter()
        .filter(|&(_, last)| last <= horizon)
        .map(|(first, last)| Bin { first, last })
        .collect();
    let metrics = MetricsParams::paper().with_bins(bins).check()?;
    let targets = time_major(te, Dataset::sequence_targets);
    let stats = Some(DataUnits {
        mean: &split.normalizer.targets.mean,
        std: &split.normalizer.targets.std,
    });
    let test = evaluate(&pred, &targets, &scored, stats, &metrics)?;
    let leak = future_leak(model, te, context, args.threads, &pred.mean)?;
    println!(
        "leak check: future observations and targets of the test windows replaced by 0 change \
         the predicted means by at most {leak:e} (normalized)"
    );
    let obs = time_major(te, Dataset::sequence_obs);
    let observed: Vec<bool> = (0..t_len * n).map(|r| r / n < context).collect();
    let hold = hold_last_observation(layout, &obs, &observed)?;
    let baseline = evaluate_point(layout, &hold, &targets, &scored, stats, &metrics)?;

    println!(
        "\n### {name}, test split ({n} windows; observe {context} steps, predict {horizon})\n"
    );
    print!("{}", test.to_markdown());
    println!("\n### hold the last observation, same steps\n");
    print!("{}", baseline.to_markdown());
    Ok(TestScores {
        test,
        baseline,
        leak,
    })
}
