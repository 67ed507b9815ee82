//! From a `[data]` section to train / validation / test datasets in raw units.
//!
//! Trajectories (a simulator's, or a CSV folder's) are split whole — no window of a test
//! trajectory is ever seen in training — and then cut into windows of `seq_len` steps.
//! `.npz` datasets already hold windows: they are split by sequence. An `.npz` in the original
//! MTS3 layout brings its own test part; validation is drawn from its training part.
//!
//! The parts are made one of four ways, exactly one per config ([`crate::config`] refuses
//! mixtures): drawn with `split_seed` by the sizes `validation` and `test` (a fraction, a ratio
//! `"1/12"` or a count; `test = 0` for no test part), listed in a split file (`split`), the
//! Schunk arm's fixed split (`schunk_split`), or a folder per part (`train_path`,
//! `validation_path`, `test_path`; a part without its folder is drawn from `train_path`). The
//! result names the trajectories of each part ([`ResolvedSplit`]): the run folder keeps it as
//! `split.json`, in the split-file format, so it can be given back as `split = …`.

use std::path::{Path, PathBuf};

use mts3_data::{
    CsvLayout, Dataset, Loaded, Normalizer, PartSize, Split, SplitFile, TrajectorySet, load_path,
    load_schunk_split, part_counts, skipped_subfolders, skipped_warning, split_sizes,
};

use crate::config::DataConfig;
use crate::error::{Error, Result};

mod arrays;
mod folders;
mod plausible;

pub use arrays::from_trajectories;

use folders::{load_folders, load_mts3_layout};

/// The run folder's record of the split ([`ResolvedSplit::to_split_file`]).
pub const SPLIT_FILE: &str = "split.json";

/// The three parts of a run's data, raw (not normalized).
#[derive(Debug, Clone)]
pub struct Splits {
    /// Training windows.
    pub train: Dataset,
    /// Validation windows (model selection, early stopping).
    pub validation: Dataset,
    /// Test windows (scored once, at the end); `None` for a run without a test part
    /// (`[data] test = 0`, a split file without `test`).
    pub test: Option<Dataset>,
    /// Where the data came from, for the checkpoint and the results.
    pub source: String,
    /// The normalization to use, where the data prescribes one: fitted on the training
    /// trajectories (every logged step once), or the Schunk split's. `None`: fit on the training
    /// windows.
    pub normalizer: Option<Normalizer>,
    /// How the parts were made and what each holds.
    pub resolved: ResolvedSplit,
}

/// The split a run used: how it was made, and the trajectories (subfolder names, simulated
/// trajectory ids, or sequence numbers of an `.npz`) of each part.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedSplit {
    /// How the parts were made, in words (the split file's `about`).
    pub how: String,
    /// The names of each part's trajectories.
    pub names: Split<Vec<String>>,
}

impl ResolvedSplit {
    /// The split as a split file, to be given back as `[data] split`.
    pub fn to_split_file(&self) -> SplitFile {
        SplitFile::of_names(&self.how, &self.names)
    }

    /// A few lines for the start of training: how, and each part's count and first names.
    pub fn summary(&self) -> String {
        const NAMED: usize = 4;
        let part = |what: &str, names: &[String]| {
            let more = names.len().saturating_sub(NAMED);
            let list = if names.is_empty() {
                "none".to_string()
            } else {
                format!(
                    "{}{}",
                    names[..names.len().min(NAMED)].join(", "),
                    if more > 0 {
                        format!(" and {more} more")
                    } else {
                        String::new()
                    }
                )
            };
            format!("\n  {what:<10} {:>4}: {list}", names.len())
        };
        format!(
            "split: {}{}{}{}",
            self.how,
            part("train", &self.names.train),
            part("validation", &self.names.validation),
            part("test", &self.names.test)
        )
    }
}

/// The error of a caller that needs a test part where the run has none (`[data] test = 0`).
pub fn no_test_part(what: &str) -> Error {
    Error::Usage(format!(
        "{what} has no test part ([data] test = 0, or a split without `test`): score data \
         with `mts3 eval --data FOLDER`"
    ))
}

pub(super) fn data_error(reason: impl Into<String>) -> Error {
    Error::Config {
        path: Default::default(),
        reason: format!("[data] {}", reason.into()),
    }
}

/// Data as loaded, before windowing: whole trajectories, or the fixed windows of an `.npz`.
#[derive(Debug, Clone)]
pub(crate) enum Part {
    /// Trajectories, cut into windows later.
    Trajectories(TrajectorySet),
    /// Sequences that are windows already.
    Windows(Dataset),
}

impl Part {
    /// The names of its items: trajectory ids, or sequence numbers.
    fn names(&self) -> Vec<String> {
        match self {
            Self::Trajectories(t) => t.trajectories().iter().map(|t| t.id().to_owned()).collect(),
            Self::Windows(d) => (0..d.n_sequences()).map(|i| i.to_string()).collect(),
        }
    }

    fn items(&self) -> &'static str {
        match self {
            Self::Trajectories(_) => "trajectories",
            Self::Windows(_) => "sequences",
        }
    }

    fn dims(&self) -> (usize, usize) {
        match self {
            Self::Trajectories(t) => (t.metadata().obs_dim(), t.metadata().act_dim()),
            Self::Windows(d) => (d.obs_dim(), d.act_dim()),
        }
    }

    /// The items at `idx` (in that order), or `None` for none.
    fn subset(&self, idx: &[usize], what: &str) -> Result<Option<Self>> {
        if idx.is_empty() {
            return Ok(None);
        }
        Ok(Some(match self {
            Self::Trajectories(t) => Self::Trajectories(t.subset(idx, &format!("{what} split"))?),
            Self::Windows(d) => Self::Windows(d.subset(idx)?),
        }))
    }
}

/// A part with the file or folder it was read from (for messages) and the key that gives it its
/// trajectories (for the advice of a too-short message).
struct Located {
    part: Part,
    file: PathBuf,
    key: String,
}

/// Loads and splits the data of `cfg`; `default_seq_len` is used when `cfg.seq_len` is 0 for
/// trajectory data (the preset's `T`). The channels are named as `[data] channels` says
/// ([`crate::channels`]).
pub fn load(cfg: &DataConfig, default_seq_len: usize) -> Result<Splits> {
    name_splits(cfg, load_unnamed(cfg, default_seq_len)?)
}

fn load_unnamed(cfg: &DataConfig, default_seq_len: usize) -> Result<Splits> {
    if cfg.train_path.is_some() {
        return load_folders(cfg, default_seq_len);
    }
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
        let (parts, how) = draw(cfg, Part::Trajectories(traj), &source)?;
        return finish(cfg, parts, default_seq_len, source, how);
    }
    let path = existing_path(cfg)?;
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
        let file = mts3_data::SchunkSplitFile::read(split_file)?;
        let ids =
            |v: &[u32]| -> Vec<String> { v.iter().map(|n| format!("measurement_{n}")).collect() };
        let resolved = ResolvedSplit {
            how: format!(
                "the Schunk split schunk_split = {} (its windows and normalization)",
                split_file.display()
            ),
            names: Split {
                train: ids(&file.train),
                validation: ids(&file.validation),
                test: ids(&file.test),
            },
        };
        return Ok(Splits {
            train: s.raw.train,
            validation: s.raw.validation,
            test: Some(s.raw.test),
            source: format!("{source} (split {})", split_file.display()),
            normalizer: Some(s.normalizer),
            resolved,
        });
    }
    match load_source(cfg, path, "path")? {
        Loaded::Mts3(npz) => load_mts3_layout(cfg, npz, path, source),
        loaded => {
            let part = into_part(loaded, path, "path")?;
            let (parts, how) = draw(cfg, part, &source)?;
            finish(cfg, parts, default_seq_len, source, how)
        }
    }
}

/// Loads `path` (the value of `[data] key`), warning once about stray subfolders of a CSV folder.
fn load_source(cfg: &DataConfig, path: &Path, key: &str) -> Result<Loaded> {
    let layout = csv_layout(cfg);
    if path.is_dir()
        && let Some(w) = skipped_warning(&skipped_subfolders(path, &layout)?, &layout.states_file)
    {
        crate::warnings::warn(format!("[data] {key} = {}: {w}", path.display()));
    }
    Ok(load_path(path, &layout, cfg.rate_hz)?)
}

fn into_part(loaded: Loaded, path: &Path, key: &str) -> Result<Part> {
    match loaded {
        Loaded::Trajectories(t) => Ok(Part::Trajectories(t)),
        Loaded::Dataset(d) => Ok(Part::Windows(d)),
        Loaded::Mts3(_) => Err(data_error(format!(
            "{key} = \"{}\" is an .npz in the original MTS3 layout, which holds its own test \
             part: give it as `path`, without `split` and without a folder per part",
            path.display()
        ))),
        _ => Err(data_error(format!(
            "{}: unsupported data layout",
            path.display()
        ))),
    }
}

/// The parts of `source` (described as `what`) by the split file, or drawn by the seeded sizes
/// of `cfg`.
fn draw(cfg: &DataConfig, source: Part, what: &str) -> Result<(Split<Option<Located>>, String)> {
    draw_sizes(cfg, source, what, cfg.validation, cfg.test)
}

/// [`draw`] with the sizes given: a part that has a folder of its own is asked for with a size
/// of 0.
fn draw_sizes(
    cfg: &DataConfig,
    source: Part,
    what: &str,
    validation: PartSize,
    test: PartSize,
) -> Result<(Split<Option<Located>>, String)> {
    let names = source.names();
    let n = names.len();
    let items = source.items();
    let (idx, how, keys) = if let Some(file) = &cfg.split {
        let f = SplitFile::read(file)?;
        let (idx, unlisted) = f.positions(file, &names, what)?;
        for (part, list) in [("train", &idx.train), ("validation", &idx.validation)] {
            if list.is_empty() {
                return Err(data_error(format!(
                    "split = {}: its `{part}` list is empty; the {part} part needs at least one \
                     of the {n} {items} of {what}{}",
                    file.display(),
                    if part == "validation" {
                        " (model selection and early stopping use it)"
                    } else {
                        ""
                    }
                )));
            }
        }
        if !unlisted.is_empty() {
            const NAMED: usize = 5;
            let first: Vec<&str> = unlisted
                .iter()
                .take(NAMED)
                .map(|&i| names[i].as_str())
                .collect();
            crate::warnings::warn(format!(
                "[data] split = {}: {} of the {n} {items} of {what} are in no part and are not \
                 used: {}{}",
                file.display(),
                unlisted.len(),
                first.join(", "),
                if unlisted.len() > NAMED { " …" } else { "" }
            ));
        }
        let how = format!("the split file split = {}", file.display());
        let list = |p: &str| format!("the `{p}` list of split = {}", file.display());
        (idx, how, [list("train"), list("validation"), list("test")])
    } else {
        let (n_val, n_test) = part_counts(n, validation, test);
        let counted = |size: PartSize, k: usize| match size {
            PartSize::Count(_) => format!("{size}"),
            _ => format!("{size} ({k})"),
        };
        if n_val.saturating_add(n_test) >= n {
            return Err(data_error(format!(
                "validation = {} and test = {} of the {n} {items} of {what} leave none for \
                 training: give smaller sizes, e.g. a count (validation = 1, test = 0; on the \
                 command line --validation 1 --test 0)",
                counted(validation, n_val),
                counted(test, n_test),
            )));
        }
        let idx = split_sizes(n, validation, test, cfg.split_seed)?;
        let how = format!(
            "drawn with split_seed = {} from the {n} {items} of {what}: validation = {}, \
             test = {}",
            cfg.split_seed,
            counted(validation, n_val),
            counted(test, n_test)
        );
        let seeded = |k: &str| format!("[data] {k} (a size) or split_seed");
        (
            idx,
            how,
            [seeded("validation"), seeded("validation"), seeded("test")],
        )
    };
    let [k_train, k_val, k_test] = keys;
    let file = cfg
        .path
        .clone()
        .or_else(|| cfg.train_path.clone())
        .unwrap_or_default();
    let locate = |idx: &[usize], what: &str, key: String| -> Result<Option<Located>> {
        Ok(source.subset(idx, what)?.map(|part| Located {
            part,
            file: file.clone(),
            key,
        }))
    };
    let parts = Split {
        train: locate(&idx.train, "train", k_train)?,
        validation: locate(&idx.validation, "validation", k_val)?,
        test: locate(&idx.test, "test", k_test)?,
    };
    Ok((parts, how))
}

/// Parts to datasets: checked for implausible values, normalizer fitted on the training
/// trajectories, cut into windows.
fn finish(
    cfg: &DataConfig,
    parts: Split<Option<Located>>,
    default_seq_len: usize,
    source: String,
    how: String,
) -> Result<Splits> {
    let Some(train) = parts.train else {
        return Err(data_error("the train part is empty"));
    };
    let Some(validation) = parts.validation else {
        return Err(data_error(format!(
            "validation = {}: the validation part is empty; it needs at least one trajectory \
             (model selection): give it a size, e.g. a count (validation = 1, --validation 1)",
            cfg.validation
        )));
    };
    let test = parts.test;
    let names = Split {
        train: train.part.names(),
        validation: validation.part.names(),
        test: test.as_ref().map(|t| t.part.names()).unwrap_or_default(),
    };
    // The simulator's draw is plausible by construction; files are checked.
    if cfg.simulator.is_none() {
        let mut checked = vec![
            plausible::Checked {
                what: "train",
                file: &train.file,
                data: &train.part,
            },
            plausible::Checked {
                what: "validation",
                file: &validation.file,
                data: &validation.part,
            },
        ];
        if let Some(t) = &test {
            checked.push(plausible::Checked {
                what: "test",
                file: &t.file,
                data: &t.part,
            });
        }
        plausible::check(cfg, &checked)?;
    }
    let normalizer = match &train.part {
        Part::Trajectories(t) => Some(Normalizer::fit_trajectories(t)?),
        Part::Windows(_) => None,
    };
    let windows_len = match &train.part {
        Part::Windows(d) => Some(d.seq_len()),
        Part::Trajectories(_) => None,
    };
    let seq_len = if cfg.seq_len > 0 {
        cfg.seq_len
    } else {
        windows_len.unwrap_or(default_seq_len)
    };
    let cut = |l: Located, what: &str| cut_part(cfg, l, what, seq_len);
    Ok(Splits {
        train: cut(train, "train")?,
        validation: cut(validation, "validation")?,
        test: test.map(|t| cut(t, "test")).transpose()?,
        source,
        normalizer,
        resolved: ResolvedSplit { how, names },
    })
}

/// One part's windows: trajectories cut at `seq_len` (too-short ones named in a warning; all too
/// short, an error naming the part and the keys to change), or an `.npz`'s sequences checked.
fn cut_part(cfg: &DataConfig, l: Located, what: &str, seq_len: usize) -> Result<Dataset> {
    let set = match l.part {
        Part::Windows(ds) => {
            check_seq_len(cfg, &ds, &l.file)?;
            if ds.seq_len() != seq_len {
                return Err(data_error(format!(
                    "the {what} part ({}) holds sequences of {} steps, the train part {seq_len}",
                    l.file.display(),
                    ds.seq_len()
                )));
            }
            return Ok(ds);
        }
        Part::Trajectories(set) => set,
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
    if let Some(line) = unused_short_trajectories(&set, seq_len, what) {
        crate::warnings::warn(line);
    }
    let longest = set
        .trajectories()
        .iter()
        .map(|t| t.len())
        .max()
        .unwrap_or(0);
    if longest < seq_len + 1 {
        let n = set.len();
        let fits = if longest >= 2 {
            format!("at most {} fits them", longest - 1)
        } else {
            "they have no step".to_string()
        };
        let advice = if what == "scored" {
            format!(
                "the model predicts windows of {seq_len} steps: score longer trajectories than \
                 those of {}",
                l.file.display()
            )
        } else {
            format!(
                "lower [data] seq_len (now {seq_len}; {fits}), or give the {what} part longer \
                 trajectories ({})",
                l.key
            )
        };
        return Err(data_error(format!(
            "{what} part: {} too short for one window of seq_len + 1 = {} states (the longest \
             has {longest}): {advice}",
            if n == 1 {
                "its one trajectory is".to_string()
            } else {
                format!("all {n} of its trajectories are")
            },
            seq_len + 1,
        )));
    }
    set.windows(seq_len, stride).map_err(|e| {
        data_error(format!(
            "{what} part: cannot cut windows of {seq_len} steps: {e}"
        ))
    })
}

fn exists(path: &Path) -> Result<()> {
    if !path.exists() {
        return Err(Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
        ));
    }
    Ok(())
}

/// The `path` of `cfg`, which must exist.
fn existing_path(cfg: &DataConfig) -> Result<&Path> {
    let path = cfg
        .path
        .as_deref()
        .ok_or_else(|| data_error("missing `simulator` or `path`"))?;
    exists(path)?;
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
    crate::channels::name_dataset(cfg, load_all_unnamed(cfg, default_seq_len)?)
}

fn load_all_unnamed(cfg: &DataConfig, default_seq_len: usize) -> Result<Dataset> {
    let (traj, file) = if let Some(name) = &cfg.simulator {
        let t = mts3_sim::preset(name)?
            .simulator
            .simulate(cfg.trajectories, cfg.trajectory_steps, cfg.seed)?
            .to_trajectory_set()?;
        (t, PathBuf::from(name))
    } else {
        let path = existing_path(cfg)?;
        match load_source(cfg, path, "path")? {
            Loaded::Trajectories(t) => (t, path.to_owned()),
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
    let located = Located {
        key: String::new(),
        part: Part::Trajectories(traj),
        file,
    };
    cut_part(cfg, located, "scored", seq_len)
}

/// Every part of `s` named by [`name_dataset`](crate::channels::name_dataset).
///
/// # Errors
/// As [`name_dataset`](crate::channels::name_dataset).
pub fn name_splits(data: &DataConfig, s: Splits) -> Result<Splits> {
    Ok(Splits {
        train: crate::channels::name_dataset(data, s.train)?,
        validation: crate::channels::name_dataset(data, s.validation)?,
        test: s
            .test
            .map(|t| crate::channels::name_dataset(data, t))
            .transpose()?,
        ..s
    })
}
