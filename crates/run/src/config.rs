//! Run configurations in TOML: where the data comes from, the model, training and evaluation.
//!
//! Every section and key is optional except `[data]`'s source; a missing key takes the paper's
//! value (docs/math.md §7–§16), and an unknown key is an error naming it. A run folder keeps the config it
//! was started with (`config.toml`), so `mts3 resume` and readers of the results know exactly
//! what ran.
//!
//! ```toml
//! name = "my-robot"
//!
//! [data]
//! path = "logs/"            # a folder of CSV trajectories, or an .npz (ours or the MTS3 layout)
//! seq_len = 300             # training windows of T steps, cut every `window_stride` steps
//! rate_hz = 100.0           # needed when the CSV folders have no time.csv
//!
//! [model]                   # kind = "mts3" (default) or a baseline: crate::network
//! latent = 30               # mts3_ssm::ModelConfig; obs_dim / act_dim come from the data
//! strides = [30]            # H: two levels; [] = one level; [15, 75] = three levels
//!
//! [train]                   # mts3_train::TrainConfig
//! epochs = 200
//! time_budget_s = 600.0
//! ```
//!
//! Fields of `[model]` and `[train]` are documented on [`ModelSpec`] (each kind's config, MTS3's
//! is [`ModelConfig`]) and [`TrainConfig`].

use std::path::{Path, PathBuf};

use mts3_data::PartSize;
use mts3_ssm::ModelConfig;
use mts3_train::TrainConfig;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::network::ModelSpec;

mod channel_name;
mod checks;
mod footprint;
mod keys;
mod parts;
mod words;

pub use channel_name::ChannelName;
pub use keys::section_keys;

/// A whole run: data, model, training, evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Name of the run, used in titles of plots and tables (default: the data source's name).
    #[serde(default)]
    pub name: String,
    /// Where the data comes from and how it is cut and split.
    pub data: DataConfig,
    /// The model: its `kind` and that kind's configuration (`obs_dim` and `act_dim` may be left
    /// out: they come from the data).
    #[serde(default)]
    pub model: ModelSpec,
    /// Training.
    #[serde(default)]
    pub train: TrainConfig,
    /// Evaluation of the long-horizon predictions.
    #[serde(default)]
    pub eval: EvalConfig,
    /// Where the run is written. Written to a run's config only when set, so that older run
    /// folders' configs stay as they were.
    #[serde(default, skip_serializing_if = "RunSection::is_default")]
    pub run: RunSection,
}

/// The `[run]` section: where a run is written.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// The run folder, relative to the config file's folder like every path of a config
    /// (default: `runs/NAME` in the current folder; `mts3 train --out` overrides it).
    pub out: Option<PathBuf>,
}

impl RunSection {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// The `[data]` section. Exactly one of `simulator` and `path` is given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// A built-in simulator of `mts3-sim`: `switching-lds`, `maze2d`, `wheeled-terrain`,
    /// `hydraulic-arm`, `payload-arm`.
    pub simulator: Option<String>,
    /// A folder of CSV trajectories, or an `.npz` file (our layout or the original MTS3 one).
    /// Relative paths are relative to the config file's folder.
    pub path: Option<PathBuf>,
    /// Simulator: trajectories to draw (default 60).
    pub trajectories: usize,
    /// Simulator: steps per trajectory (default 1000).
    pub trajectory_steps: usize,
    /// Simulator: seed of the drawn trajectories.
    pub seed: u64,
    /// Length `T` of the training / evaluation windows in steps; must be a multiple of the top
    /// stride. 0 = the whole sequence of an `.npz` dataset (required for trajectories).
    pub seq_len: usize,
    /// Steps between the starts of consecutive windows cut from a trajectory (0 = `seq_len / 2`).
    pub window_stride: usize,
    /// Trajectories (or sequences) held out for validation (model selection), drawn with
    /// `split_seed`: a fraction (`0.15`), a ratio (`"1/12"`) or a count (`3`).
    pub validation: PartSize,
    /// Held out for the final test, as `validation`; `0`: no test part.
    pub test: PartSize,
    /// Seed of the split.
    pub split_seed: u64,
    /// Sampling rate in Hz, for CSV folders without time files and `.npz` files in the MTS3
    /// layout.
    pub rate_hz: Option<f64>,
    /// The Schunk arm's split file (`shared/data/schunk-split.json`): with `path` the Schunk
    /// folder, the run uses exactly that file's trajectories, windows and normalization.
    pub schunk_split: Option<PathBuf>,
    /// Layout of CSV trajectory folders.
    pub csv: CsvConfig,
    /// A value of a data file farther than this many robust spreads (`1.4826 · MAD`) from its
    /// channel's median in the training split is implausible ([`mts3_data::outliers`]); 0: no
    /// check. Written to a run's config only when not the default, so that older run folders'
    /// configs stay as they were.
    #[serde(skip_serializing_if = "is_default_outlier_spreads")]
    pub outlier_spreads: f64,
    /// What an implausible value does: refuse the data (naming the file, line and column), or
    /// warn and train on it.
    #[serde(skip_serializing_if = "OutlierAction::is_refuse")]
    pub outliers: OutlierAction,
    /// A split file (JSON: `train`, `validation` and `test` lists of subfolder names of `path`,
    /// or numbers; [`mts3_data::SplitFile`]) instead of the seeded `validation` / `test` sizes.
    /// Relative to the config file's folder.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub split: Option<PathBuf>,
    /// The training data, a CSV folder or an `.npz`, instead of `path`: each part in its own
    /// folder. Relative to the config file's folder.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub train_path: Option<PathBuf>,
    /// With `train_path`: the validation data (default: drawn from `train_path` by `validation`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub validation_path: Option<PathBuf>,
    /// With `train_path`: the test data (default: drawn from `train_path` by `test`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_path: Option<PathBuf>,
    /// Names (and units) of the observation channels, in the data's order (after
    /// `[data.csv] state_columns`): `["shoulder", { name = "force", unit = "N" }]`
    /// ([`crate::channels`]). Default: the data's own names (CSV headers, an `.npz`'s metadata,
    /// a simulator's), else `state_0`, …. Written to a run's config only when given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub channels: Option<Vec<ChannelName>>,
    /// Names (and units) of the action channels, like [`channels`](Self::channels) (after
    /// `[data.csv] input_columns`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub action_channels: Option<Vec<ChannelName>>,
}

/// The default of [`DataConfig::outlier_spreads`]: far beyond anything a physical signal does
/// between its training and test logs, near enough to catch a `1e30` or an int64 sentinel.
pub const DEFAULT_OUTLIER_SPREADS: f64 = 1000.0;

fn is_default_outlier_spreads(x: &f64) -> bool {
    *x == DEFAULT_OUTLIER_SPREADS
}

/// What an implausible value of a data file does (`[data] outliers`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OutlierAction {
    /// Refuse the data, naming the file, line and column.
    #[default]
    Refuse,
    /// Print one warning line (the first value and how many there are) and train on the data.
    Warn,
}

impl OutlierAction {
    fn is_refuse(&self) -> bool {
        *self == Self::Refuse
    }
}

impl Default for DataConfig {
    fn default() -> Self {
        Self {
            simulator: None,
            path: None,
            trajectories: 60,
            trajectory_steps: 1000,
            seed: 0,
            seq_len: 0,
            window_stride: 0,
            validation: PartSize::Fraction(0.15),
            test: PartSize::Fraction(0.15),
            split_seed: 0,
            rate_hz: None,
            schunk_split: None,
            csv: CsvConfig::default(),
            outlier_spreads: DEFAULT_OUTLIER_SPREADS,
            outliers: OutlierAction::Refuse,
            split: None,
            train_path: None,
            validation_path: None,
            test_path: None,
            channels: None,
            action_channels: None,
        }
    }
}

/// The `[data.csv]` section: one subfolder per trajectory (see [`mts3_data::load_csv_folder`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CsvConfig {
    /// File of observations in each subfolder, `L` rows.
    pub states_file: String,
    /// File of actions in each subfolder, `L − 1` (or `L`) rows; empty for none.
    pub inputs_file: String,
    /// File of time stamps in seconds, `L` rows; empty to use `rate_hz`.
    pub time_file: String,
    /// Whether every file starts with a header row.
    pub has_headers: bool,
    /// Observation columns to keep (default all).
    pub state_columns: Option<Vec<usize>>,
    /// Action columns to keep (default all).
    pub input_columns: Option<Vec<usize>>,
}

impl Default for CsvConfig {
    fn default() -> Self {
        Self {
            states_file: "trajectory.csv".into(),
            inputs_file: "input.csv".into(),
            time_file: "time.csv".into(),
            has_headers: false,
            state_columns: None,
            input_columns: None,
        }
    }
}

/// The `[eval]` section: how long-horizon predictions are scored (docs/math.md §15).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Width of the horizon bins of the tables, in steps (paper figures: 50).
    pub bin_width: usize,
    /// Central-interval levels whose coverage is reported.
    pub coverage_levels: Vec<f64>,
    /// Sequences drawn in the prediction plot.
    pub plot_sequences: usize,
    /// After training, fit one scale per channel on the predicted variances to the validation
    /// split's long-horizon forecast (maximum likelihood, docs/math.md (M55a)), keep it in the
    /// checkpoint and apply it wherever the model predicts; `false` leaves the variances as the
    /// model gives them.
    pub calibrate: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            bin_width: 50,
            coverage_levels: vec![0.5, 0.9, 0.95],
            plot_sequences: 1,
            calibrate: true,
        }
    }
}

/// Whether the TOML `text` (already parsed once without error) sets `key` in `[section]`.
fn has_key(text: &str, section: &str, key: &str) -> bool {
    toml::from_str::<toml::Table>(text).is_ok_and(|t| {
        t.get(section)
            .and_then(toml::Value::as_table)
            .is_some_and(|s| s.contains_key(key))
    })
}

/// `text` with an empty `[data]` table appended where it has none (its default section; a text
/// that does not parse is left for `parse_toml` to report on its own lines).
fn with_data_section(text: &str) -> String {
    let has_data = toml::from_str::<toml::Table>(text).is_ok_and(|t| t.contains_key("data"));
    if has_data {
        text.to_string()
    } else {
        format!("{text}\n[data]\n")
    }
}

fn bad(path: &Path, reason: impl Into<String>) -> Error {
    Error::Config {
        path: path.to_owned(),
        reason: reason.into(),
    }
}

/// Who wrote a config file, which decides what a key left out means.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Writer {
    /// A user: a key left out takes today's user-facing default (`stable_transitions = true`
    /// for MTS3, the RKN and HiP-RSSM).
    User,
    /// The program, into a run folder (`config.toml`): read as it was written. Every key is
    /// written since `stable_transitions` is; a folder of an older version left it out only
    /// when it was off, so there it means off.
    RunFolder,
}

impl RunConfig {
    /// Parses a TOML config; `path` names it in errors and anchors relative data paths.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self> {
        let cfg = Self::parse_toml(text, path, Writer::User)?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Parses a run folder's `config.toml` (what [`to_toml`](Self::to_toml) wrote, in this
    /// version or an older one) as it was written: a key an older version left out keeps the
    /// meaning it had (an MTS3 without `stable_transitions` is the paper's model), where
    /// [`from_toml`](Self::from_toml) gives a user's file today's defaults.
    pub fn from_run_folder_toml(text: &str, path: &Path) -> Result<Self> {
        let cfg = Self::parse_toml(text, path, Writer::RunFolder)?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// [`from_run_folder_toml`](Self::from_run_folder_toml) for a run whose data the caller
    /// gives as arrays (the Python package's `resume`).
    pub fn from_run_folder_toml_given_data(text: &str, path: &Path) -> Result<Self> {
        let cfg = Self::parse_toml(&with_data_section(text), path, Writer::RunFolder)?;
        cfg.validate_given_data(path)?;
        Ok(cfg)
    }

    /// Reads a run folder's `config.toml` ([`from_run_folder_toml`](Self::from_run_folder_toml)).
    pub fn load_run_folder(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_run_folder_toml(&text, path)
    }

    /// [`from_toml`](Self::from_toml) for a run whose data the caller gives as arrays (the
    /// Python package): the `[data]` section and its source may be left out
    /// ([`validate_given_data`](Self::validate_given_data)); every other key is checked alike.
    pub fn from_toml_given_data(text: &str, path: &Path) -> Result<Self> {
        let cfg = Self::parse_toml(&with_data_section(text), path, Writer::User)?;
        cfg.validate_given_data(path)?;
        Ok(cfg)
    }

    fn parse_toml(text: &str, path: &Path, writer: Writer) -> Result<Self> {
        let mut cfg: RunConfig = toml::from_str(text).map_err(|e| {
            // toml's message spans several lines with a source excerpt; keep its first line
            // and the key it names.
            let msg = e.message().trim().to_string();
            let at = e
                .span()
                .map(|s| {
                    let line = text[..s.start.min(text.len())].lines().count().max(1);
                    format!(" (line {line})")
                })
                .unwrap_or_default();
            bad(path, format!("{msg}{at}"))
        })?;
        // Before the paths are resolved: "" would become the config's own folder.
        if let Some(key) = cfg.empty_path_key() {
            return Err(bad(
                path,
                format!("{key} = \"\": an empty path; give a file or folder, or leave the key out"),
            ));
        }
        if let Some(dir) = path.parent()
            && !dir.as_os_str().is_empty()
        {
            for p in cfg.paths_mut() {
                if p.is_relative() {
                    *p = dir.join(&*p);
                }
            }
        }
        // A time budget alone means "train until the budget" (or early stopping), not the
        // default epoch count: epochs = 0 is no epoch limit.
        if cfg.train.time_budget_s > 0.0 && !has_key(text, "train", "epochs") {
            cfg.train.epochs = 0;
        }
        // MTS3, the RKN and HiP-RSSM are stable unless the config says otherwise (or an older
        // run folder's left the key out, which meant the paper's model).
        if writer == Writer::User
            && !has_key(text, "model", "stable_transitions")
            && let Some(stable) = cfg.model.stable_transitions_mut()
        {
            *stable = true;
        }
        Ok(cfg)
    }

    /// Every path of the config, to resolve against its file's folder or to make canonical:
    /// `[data] path`, `schunk_split`, `split`, `train_path`, `validation_path`, `test_path`,
    /// and `[run] out`.
    pub fn paths_mut(&mut self) -> impl Iterator<Item = &mut PathBuf> {
        let d = &mut self.data;
        [
            &mut d.path,
            &mut d.schunk_split,
            &mut d.split,
            &mut d.train_path,
            &mut d.validation_path,
            &mut d.test_path,
            &mut self.run.out,
        ]
        .into_iter()
        .flatten()
    }

    /// The first path key set to an empty string, which resolved against the config's folder
    /// would silently mean that folder (`[run] out = ""` wrote the run beside the config).
    fn empty_path_key(&self) -> Option<&'static str> {
        let d = &self.data;
        [
            ("[data] path", &d.path),
            ("[data] schunk_split", &d.schunk_split),
            ("[data] split", &d.split),
            ("[data] train_path", &d.train_path),
            ("[data] validation_path", &d.validation_path),
            ("[data] test_path", &d.test_path),
            ("[run] out", &self.run.out),
        ]
        .into_iter()
        .find(|(_, p)| p.as_ref().is_some_and(|p| p.as_os_str().is_empty()))
        .map(|(key, _)| key)
    }

    /// Reads and parses the TOML file at `path`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml(&text, path)
    }

    /// The config as TOML (what a run folder keeps).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| bad(Path::new(""), e.to_string()))
    }

    /// A run of the named preset (docs/math.md §16, [`mts3_train::PRESETS`]) on `data` (a path), or, for a
    /// simulator preset without a path, on that simulator.
    pub fn from_preset(name: &str, data: Option<PathBuf>) -> Result<Self> {
        let p = mts3_train::preset(name)?;
        let simulator = match &data {
            Some(_) => None,
            None if mts3_sim::SIMULATORS.contains(&name) => Some(name.to_string()),
            None => {
                return Err(Error::Usage(format!(
                    "preset `{name}` is not a built-in simulator: give the data with --data PATH"
                )));
            }
        };
        // A simulator's preset fixes how much data it draws (enough steps for its windows).
        let (trajectories, trajectory_steps) = match &simulator {
            Some(s) => {
                let sp = mts3_sim::preset(s)?;
                (sp.trajectories, sp.steps)
            }
            None => {
                let d = DataConfig::default();
                (d.trajectories, d.trajectory_steps)
            }
        };
        let mut cfg = RunConfig {
            name: name.to_string(),
            data: DataConfig {
                simulator,
                path: data,
                trajectories,
                trajectory_steps,
                seq_len: p.seq_len,
                rate_hz: Some(p.rate_hz),
                ..DataConfig::default()
            },
            model: ModelSpec::Mts3(crate::network::user_mts3(
                mts3_ssm::ModelConfig::from_preset(&p, 0, 0),
            )),
            train: p.train_config(),
            eval: EvalConfig::default(),
            run: RunSection::default(),
        };
        // The Schunk arm's runs use the project's fixed split (trajectories, windows and
        // normalization) when its file is where `shared/data` keeps it.
        if name == "schunk"
            && let Some(dir) = &cfg.data.path
        {
            let split = mts3_data::schunk_split_file(dir);
            if split.is_file() {
                cfg.data.schunk_split = Some(split);
                cfg.data.rate_hz = None;
            }
        }
        cfg.validate(Path::new(""))?;
        Ok(cfg)
    }

    /// A run of the named preset like [`from_preset`](Self::from_preset), training a model of
    /// `kind` (`[model] kind`): MTS3's preset, or the baseline's appendix-E settings for the
    /// preset's dataset (learning rate included where the paper gives one, else where a sweep
    /// chose one: `network::SWEPT_LR`) with the preset's window, data and training protocol.
    ///
    /// # Errors
    /// [`Error::Usage`] for an unknown kind (with the known ones), and those of
    /// [`from_preset`](Self::from_preset).
    pub fn from_preset_kind(name: &str, data: Option<PathBuf>, kind: &str) -> Result<Self> {
        let mut cfg = Self::from_preset(name, data)?;
        let p = mts3_train::preset(name)?;
        cfg.model =
            ModelSpec::for_preset(kind, &p).map_err(|e| Error::Usage(format!("--kind: {e}")))?;
        // Appendix E's rate, else the one a sweep chose (`network::SWEPT_LR`), else the
        // preset's (MTS3's).
        if let Some(lr) = cfg
            .model
            .paper_lr(name)
            .or_else(|| cfg.model.swept_lr(name))
        {
            cfg.train.lr = lr;
        }
        if kind != "mts3" {
            cfg.name = format!("{name}-{kind}");
        }
        cfg.validate(Path::new(""))?;
        Ok(cfg)
    }

    /// The MTS3 configuration of a run of kind `mts3`, to change (presets, the demo).
    ///
    /// # Errors
    /// [`Error::Usage`] for a run of another kind.
    pub fn mts3_mut(&mut self) -> Result<&mut ModelConfig> {
        let kind = self.model.kind();
        self.model.as_mts3_mut().ok_or_else(|| {
            Error::Usage(format!(
                "[model] kind = \"{kind}\": this needs an MTS3 model (kind = \"mts3\")"
            ))
        })
    }

    /// The title used in plots and tables.
    pub fn title(&self) -> String {
        if !self.name.is_empty() {
            return self.name.clone();
        }
        match (&self.data.simulator, &self.data.path) {
            (Some(s), _) => s.clone(),
            (_, Some(p)) => p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            _ => String::from("mts3"),
        }
    }
}
