//! From a `[data]` section to train / validation / test datasets in raw units.
//!
//! Trajectories (a simulator's, or a CSV folder's) are split whole — no window of a test
//! trajectory is ever seen in training — and then cut into windows of `seq_len` steps.
//! `.npz` datasets already hold windows: they are split by sequence. An `.npz` in the original
//! MTS3 layout brings its own test part; validation is drawn from its training part.

use std::path::Path;

use mts3_data::{
    CsvLayout, Dataset, Loaded, Normalizer, SplitFractions, TrajectorySet, load_path,
    load_schunk_split, split_indices,
};

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::config::DataConfig;
use crate::error::{Error, Result};

/// The three parts of a run's data, raw (not normalized).
#[derive(Debug, Clone)]
pub struct Splits {
    /// Training windows.
    pub train: Dataset,
    /// Validation windows (model selection, early stopping).
    pub validation: Dataset,
    /// Test windows (scored once, at the end).
    pub test: Dataset,
    /// Where the data came from, for the checkpoint and the results.
    pub source: String,
    /// The normalization to use, where the data prescribes one: fitted on the training
    /// trajectories (every logged step once), or the Schunk split's. `None`: fit on the training
    /// windows.
    pub normalizer: Option<Normalizer>,
}

fn data_error(reason: impl Into<String>) -> Error {
    Error::Config {
        path: Default::default(),
        reason: format!("[data] {}", reason.into()),
    }
}

/// Loads and splits the data of `cfg`; `default_seq_len` is used when `cfg.seq_len` is 0 for
/// trajectory data (the preset's `T`).
pub fn load(cfg: &DataConfig, default_seq_len: usize) -> Result<Splits> {
    let fractions = SplitFractions {
        validation: cfg.validation,
        test: cfg.test,
    };
    if let Some(name) = &cfg.simulator {
        let p = mts3_sim::preset(name)?;
        let traj = p
            .simulator
            .simulate(cfg.trajectories, cfg.trajectory_steps, cfg.seed)?
            .to_trajectory_set()?;
        let source = format!(
            "simulator {name}: {} trajectories × {} steps, seed {}",
            cfg.trajectories, cfg.trajectory_steps, cfg.seed
        );
        return split_trajectories(&traj, cfg, fractions, default_seq_len, source);
    }
    let path = existing_path(cfg)?;
    let layout = csv_layout(cfg);
    let source = path.display().to_string();
    if let Some(split_file) = &cfg.schunk_split {
        let s = load_schunk_split(path, split_file)?;
        if cfg.seq_len != 0 && cfg.seq_len != s.raw.train.seq_len() {
            return Err(data_error(format!(
                "the Schunk split has windows of {} steps but seq_len = {}",
                s.raw.train.seq_len(),
                cfg.seq_len
            )));
        }
        return Ok(Splits {
            train: s.raw.train,
            validation: s.raw.validation,
            test: s.raw.test,
            source: format!("{source} (split {})", split_file.display()),
            normalizer: Some(s.normalizer),
        });
    }
    match load_path(path, &layout, cfg.rate_hz)? {
        Loaded::Trajectories(traj) => {
            split_trajectories(&traj, cfg, fractions, default_seq_len, source)
        }
        Loaded::Dataset(ds) => {
            check_seq_len(cfg, &ds, path)?;
            let idx = split_indices(ds.n_sequences(), fractions, cfg.split_seed)?;
            Ok(Splits {
                train: ds.subset(&idx.train)?,
                validation: ds.subset(&idx.validation)?,
                test: ds.subset(&idx.test)?,
                source,
                normalizer: None,
            })
        }
        Loaded::Mts3(npz) => {
            check_seq_len(cfg, &npz.train, path)?;
            // The file's own test part is the test split; validation comes out of training.
            let n = npz.train.n_sequences();
            let n_val = ((cfg.validation * n as f64).round() as usize).max(1);
            if n_val >= n {
                return Err(data_error(format!(
                    "{}: {n} training sequences leave none after a validation fraction of {}",
                    path.display(),
                    cfg.validation
                )));
            }
            let mut order: Vec<usize> = (0..n).collect();
            order.shuffle(&mut ChaCha8Rng::seed_from_u64(cfg.split_seed));
            let (mut val, mut train) = (order[..n_val].to_vec(), order[n_val..].to_vec());
            val.sort_unstable();
            train.sort_unstable();
            let idx = (train, val);
            Ok(Splits {
                train: npz.train.subset(&idx.0)?,
                validation: npz.train.subset(&idx.1)?,
                test: npz.test,
                source,
                normalizer: None,
            })
        }
        _ => Err(data_error(format!(
            "{}: unsupported data layout",
            path.display()
        ))),
    }
}

/// The `path` of `cfg`, which must exist.
fn existing_path(cfg: &DataConfig) -> Result<&Path> {
    let path = cfg
        .path
        .as_deref()
        .ok_or_else(|| data_error("missing `simulator` or `path`"))?;
    if !path.exists() {
        return Err(Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
        ));
    }
    Ok(path)
}

fn check_seq_len(cfg: &DataConfig, ds: &Dataset, path: &Path) -> Result<()> {
    if cfg.seq_len != 0 && cfg.seq_len != ds.seq_len() {
        return Err(data_error(format!(
            "{} holds sequences of {} steps but seq_len = {}; set seq_len = {} (or 0)",
            path.display(),
            ds.seq_len(),
            cfg.seq_len,
            ds.seq_len()
        )));
    }
    Ok(())
}

fn csv_layout(cfg: &DataConfig) -> CsvLayout {
    let opt = |s: &str| (!s.is_empty()).then(|| s.to_string());
    CsvLayout {
        states_file: cfg.csv.states_file.clone(),
        inputs_file: opt(&cfg.csv.inputs_file),
        time_file: opt(&cfg.csv.time_file),
        has_headers: cfg.csv.has_headers,
        state_columns: cfg.csv.state_columns.clone(),
        input_columns: cfg.csv.input_columns.clone(),
        state_channels: None,
        input_channels: None,
        rate_hz: cfg.rate_hz,
    }
}

fn split_trajectories(
    traj: &TrajectorySet,
    cfg: &DataConfig,
    fractions: SplitFractions,
    default_seq_len: usize,
    source: String,
) -> Result<Splits> {
    let seq_len = if cfg.seq_len > 0 {
        cfg.seq_len
    } else {
        default_seq_len
    };
    if seq_len == 0 {
        return Err(data_error(
            "seq_len must be given for trajectory data (the window length T in steps)",
        ));
    }
    let stride = if cfg.window_stride > 0 {
        cfg.window_stride
    } else {
        (seq_len / 2).max(1)
    };
    let split = traj.split_random(fractions, cfg.split_seed)?;
    let cut = |set: &TrajectorySet, what: &str| -> Result<Dataset> {
        if let Some(line) = unused_short_trajectories(set, seq_len, what) {
            eprintln!("warning: {line}");
        }
        set.windows(seq_len, stride).map_err(|e| {
            data_error(format!(
                "{what} split: cannot cut windows of {seq_len} steps: {e}"
            ))
        })
    };
    Ok(Splits {
        train: cut(&split.train, "train")?,
        validation: cut(&split.validation, "validation")?,
        test: cut(&split.test, "test")?,
        source,
        normalizer: Some(Normalizer::fit_trajectories(&split.train)?),
    })
}

/// The line that names the trajectories of `set` too short for one window of `seq_len` steps
/// (they give no window, so no data), or `None` when every one is used.
pub fn unused_short_trajectories(
    set: &TrajectorySet,
    seq_len: usize,
    what: &str,
) -> Option<String> {
    let short: Vec<String> = set
        .trajectories()
        .iter()
        .filter(|t| t.len() < seq_len + 1)
        .map(|t| format!("{} ({} states)", t.id(), t.len()))
        .collect();
    if short.is_empty() {
        return None;
    }
    const NAMED: usize = 5;
    let more = short.len().saturating_sub(NAMED);
    Some(format!(
        "{what} split: {} of {} trajectories are shorter than a window of seq_len + 1 = {} \
         states and are not used: {}{}",
        short.len(),
        set.len(),
        seq_len + 1,
        short[..short.len().min(NAMED)].join(", "),
        if more > 0 {
            format!(" and {more} more")
        } else {
            String::new()
        }
    ))
}

/// Loads all of the data of `cfg` as one dataset to score (no split): every window of every
/// trajectory, every sequence of an `.npz`, or the test part of an `.npz` in the MTS3 layout.
pub fn load_all(cfg: &DataConfig, default_seq_len: usize) -> Result<Dataset> {
    let traj = if let Some(name) = &cfg.simulator {
        mts3_sim::preset(name)?
            .simulator
            .simulate(cfg.trajectories, cfg.trajectory_steps, cfg.seed)?
            .to_trajectory_set()?
    } else {
        let path = existing_path(cfg)?;
        match load_path(path, &csv_layout(cfg), cfg.rate_hz)? {
            Loaded::Trajectories(t) => t,
            Loaded::Dataset(ds) => {
                check_seq_len(cfg, &ds, path)?;
                return Ok(ds);
            }
            Loaded::Mts3(npz) => {
                check_seq_len(cfg, &npz.test, path)?;
                return Ok(npz.test);
            }
            _ => {
                return Err(data_error(format!(
                    "{}: unsupported data layout",
                    path.display()
                )));
            }
        }
    };
    let seq_len = if cfg.seq_len > 0 {
        cfg.seq_len
    } else {
        default_seq_len
    };
    let stride = if cfg.window_stride > 0 {
        cfg.window_stride
    } else {
        (seq_len / 2).max(1)
    };
    traj.windows(seq_len, stride)
        .map_err(|e| data_error(format!("cannot cut windows of {seq_len} steps: {e}")))
}
