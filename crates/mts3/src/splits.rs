//! From a `[data]` section to train / validation / test datasets in raw units.
//!
//! Trajectories (a simulator's, or a CSV folder's) are split whole — no window of a test
//! trajectory is ever seen in training — and then cut into windows of `seq_len` steps.
//! `.npz` datasets already hold windows: they are split by sequence. An `.npz` in the original
//! MTS3 layout brings its own test part; validation is drawn from its training part.

use std::path::Path;

use mts3_data::{
    CsvLayout, Dataset, Loaded, Normalizer, SplitFractions, TrajectorySet, find_outliers,
    load_path, load_schunk_split, robust_scales, split_indices,
};

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::config::{DataConfig, OutlierAction};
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
        return split_trajectories(&traj, cfg, fractions, default_seq_len, source, None);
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
            split_trajectories(&traj, cfg, fractions, default_seq_len, source, Some(path))
        }
        Loaded::Dataset(ds) => {
            check_seq_len(cfg, &ds, path)?;
            let idx = split_indices(ds.n_sequences(), fractions, cfg.split_seed)?;
            let (train, validation, test) = (
                ds.subset(&idx.train)?,
                ds.subset(&idx.validation)?,
                ds.subset(&idx.test)?,
            );
            check_plausible_datasets(cfg, path, &train, &[&validation, &test])?;
            Ok(Splits {
                train,
                validation,
                test,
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
            let (train, validation) = (npz.train.subset(&train)?, npz.train.subset(&val)?);
            check_plausible_datasets(cfg, path, &train, &[&validation, &npz.test])?;
            Ok(Splits {
                train,
                validation,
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
    file: Option<&Path>,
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
    if let Some(path) = file {
        check_plausible_trajectories(cfg, path, &split)?;
    }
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

/// The robust scales of the training part's observations and actions, and the check of a
/// limit (`[data] outlier_spreads`); `None` when the check is off.
fn outlier_limit(cfg: &DataConfig) -> Result<Option<f64>> {
    let limit = cfg.outlier_spreads;
    if !(limit.is_finite() && limit >= 0.0) {
        return Err(data_error(format!(
            "outlier_spreads = {limit}: must be a number ≥ 0 (0: no check)"
        )));
    }
    Ok((limit > 0.0).then_some(limit))
}

/// Refuses (or warns about) an implausible value ([`mts3_data::outliers`]) anywhere in the
/// trajectories of a file's split, with the file, line and column where it was read.
fn check_plausible_trajectories(
    cfg: &DataConfig,
    path: &Path,
    split: &mts3_data::Split<TrajectorySet>,
) -> Result<()> {
    let Some(limit) = outlier_limit(cfg)? else {
        return Ok(());
    };
    let parts = [&split.train, &split.validation, &split.test];
    let meta = split.train.metadata();
    for actions in [false, true] {
        let channels = if actions {
            &meta.act_channels
        } else {
            &meta.obs_channels
        };
        let scales = robust_scales(trajectory_rows(&split.train, actions), channels.len());
        let all: Vec<&mts3_data::Trajectory> =
            parts.iter().flat_map(|p| p.trajectories()).collect();
        let chunks: Vec<&[f32]> = all
            .iter()
            .map(|t| if actions { t.actions() } else { t.states() })
            .collect();
        let (Some(o), count) = find_outliers(chunks, &scales, limit) else {
            continue;
        };
        let id = all[o.chunk].id();
        let (file, selection) = if actions {
            (&cfg.csv.inputs_file, &cfg.csv.input_columns)
        } else {
            (&cfg.csv.states_file, &cfg.csv.state_columns)
        };
        let column = selection
            .as_ref()
            .and_then(|s| s.get(o.channel).copied())
            .unwrap_or(o.channel)
            + 1;
        let place = if path.is_dir() {
            let line = o.row + 1 + usize::from(cfg.csv.has_headers);
            format!(
                "{}:{line}: column {column}",
                path.join(id).join(file).display()
            )
        } else {
            format!(
                "{}: trajectory {id}, step {}, {} channel {}",
                path.display(),
                o.row,
                if actions { "action" } else { "observation" },
                o.channel + 1
            )
        };
        implausible(cfg, &place, &o, &scales, channels, count, limit)?;
    }
    Ok(())
}

/// [`check_plausible_trajectories`] for an `.npz` of windows: scales from `train`, every part
/// checked, places as sequence and step of the part.
fn check_plausible_datasets(
    cfg: &DataConfig,
    path: &Path,
    train: &Dataset,
    others: &[&Dataset],
) -> Result<()> {
    let Some(limit) = outlier_limit(cfg)? else {
        return Ok(());
    };
    let parts: Vec<(&str, &Dataset)> = [("training", train)]
        .into_iter()
        .chain(
            ["validation", "test"]
                .into_iter()
                .zip(others.iter().copied()),
        )
        .collect();
    for actions in [false, true] {
        let (dim, channels) = if actions {
            (train.act_dim(), &train.metadata().act_channels)
        } else {
            (train.obs_dim(), &train.metadata().obs_channels)
        };
        let scales = robust_scales(sequence_rows(train, actions), dim);
        for (what, part) in &parts {
            let (Some(o), count) = find_outliers(sequence_rows(part, actions), &scales, limit)
            else {
                continue;
            };
            let place = format!(
                "{}: {what} sequence {}, step {}, {} channel {}",
                path.display(),
                o.chunk,
                o.row,
                if actions { "action" } else { "observation" },
                o.channel + 1
            );
            implausible(cfg, &place, &o, &scales, channels, count, limit)?;
        }
    }
    Ok(())
}

/// The states (or the actions) of every trajectory of `set`.
fn trajectory_rows(set: &TrajectorySet, actions: bool) -> Vec<&[f32]> {
    set.trajectories()
        .iter()
        .map(|t| if actions { t.actions() } else { t.states() })
        .collect()
}

/// The observations (or the actions) of every sequence of `d`.
fn sequence_rows(d: &Dataset, actions: bool) -> Vec<&[f32]> {
    let (v, dim) = if actions {
        (d.act(), d.act_dim())
    } else {
        (d.obs(), d.obs_dim())
    };
    v.chunks((d.seq_len() * dim).max(1)).collect()
}

/// The error (or, with `outliers = "warn"`, the warning line) for the implausible value `o`.
fn implausible(
    cfg: &DataConfig,
    place: &str,
    o: &mts3_data::Outlier,
    scales: &[mts3_data::RobustScale],
    channels: &[mts3_data::Channel],
    count: usize,
    limit: f64,
) -> Result<()> {
    let s = scales[o.channel];
    let name = channels
        .get(o.channel)
        .map_or(String::new(), |c| format!(" ({})", c.name));
    let others = match count {
        0 | 1 => String::new(),
        n => format!(", and {} more such values", n - 1),
    };
    let what = format!(
        "{place}: the value {} is implausible for its channel{name}: {:.3e} robust spreads from \
         its median {:.4} in the training split (spread {:.4}; the limit is [data] \
         outlier_spreads = {limit}){others}",
        o.value, o.spreads, s.median, s.spread
    );
    match cfg.outliers {
        OutlierAction::Refuse => Err(Error::Data(mts3_data::DataError::Implausible {
            reason: format!(
                "{what}; fix the file, or set [data] outliers = \"warn\" to train on it"
            ),
        })),
        OutlierAction::Warn => {
            eprintln!("warning: {what}");
            Ok(())
        }
    }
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
