//! The error of a run: every lower crate's error, plus files, configs, checkpoints and figures.

use std::path::PathBuf;

/// Why an `mts3` operation failed. Every variant's message names the file, key or value at fault,
/// so the command-line program can print it as one line.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An error of the model, its training or evaluation.
    #[error(transparent)]
    Model(#[from] mts3_train::ModelError),
    /// An error of the scoring of predictions.
    #[error(transparent)]
    Metrics(#[from] mts3_metrics::MetricsError),
    /// An error of the data pipeline (loading, shapes, NaN in data).
    #[error(transparent)]
    Data(#[from] mts3_data::DataError),
    /// An error of the neural building blocks.
    #[error(transparent)]
    Nn(#[from] mts3_nn::NnError),
    /// A long-horizon setting that cannot be evaluated ([`crate::long_horizon`]).
    #[error(transparent)]
    LongHorizon(#[from] LongHorizonError),
    /// An error of a built-in simulator.
    #[error(transparent)]
    Sim(#[from] mts3_sim::SimError),
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's reason.
        source: std::io::Error,
    },
    /// A run configuration that cannot be used.
    #[error("{}{reason}", place("config", path))]
    Config {
        /// The config file (empty for a config built in code).
        path: PathBuf,
        /// What is wrong, naming the key.
        reason: String,
    },
    /// A checkpoint that cannot be used: corrupt, of another format version, or of another model.
    #[error("checkpoint {}: {reason}", path.display())]
    Checkpoint {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A run folder that cannot be written: it holds a run, or another process writes it.
    #[error("run folder {}: {reason}", path.display())]
    RunFolder {
        /// The folder.
        path: PathBuf,
        /// What is wrong, and what to do.
        reason: String,
    },
    /// A plot could not be drawn or written.
    #[error("plot {}: {reason}", path.display())]
    Plot {
        /// The image file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// Arguments that do not fit together (e.g. neither a config nor a preset).
    #[error("{0}")]
    Usage(String),
}

/// `"what path: "`, or `"what: "` when there is no path.
fn place(what: &str, path: &std::path::Path) -> String {
    if path.as_os_str().is_empty() {
        format!("{what}: ")
    } else {
        format!("{what} {}: ", path.display())
    }
}

/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

/// A figure that could not be drawn or written (`mts3-plots`) is [`Error::Plot`], with the same
/// file and reason.
#[cfg(feature = "plots")]
impl From<mts3_plots::PlotError> for Error {
    fn from(e: mts3_plots::PlotError) -> Self {
        Self::Plot {
            path: e.path,
            reason: e.reason,
        }
    }
}

/// Why a long-horizon setting cannot be evaluated. Returned inside
/// [`Error::LongHorizon`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LongHorizonError {
    /// The setting does not fit the model or the simulator (a zero count, another simulator, the
    /// training data's seed, …).
    #[error("long-horizon setting: {0}")]
    Setting(String),
    /// The setting would draw more than [`MAX_VALUES`](crate::long_horizon::MAX_VALUES) values (`None`: the count overflows).
    #[error(
        "long-horizon setting too large: {steps} steps × {sequences} sequences × {channels} \
         channels = {} values, over the limit of {limit}",
        values.map_or("more than usize::MAX".to_string(), |v| v.to_string())
    )]
    TooLarge {
        /// Steps per sequence.
        steps: usize,
        /// Sequences.
        sequences: usize,
        /// Observation, action and condition channels together.
        channels: usize,
        /// Their product.
        values: Option<usize>,
        /// [`MAX_VALUES`](crate::long_horizon::MAX_VALUES).
        limit: usize,
    },
    /// The model's open-loop prediction overflowed (NaN or infinity) over the horizon; for MTS3
    /// the reason names the growth of its transitions ([`transition_growth`](crate::long_horizon::transition_growth)).
    #[error("the {kind} model's open loop overflowed over {horizon} predicted steps: {reason}")]
    Diverged {
        /// The model's kind (`[model] kind`).
        kind: &'static str,
        /// Predicted steps.
        horizon: usize,
        /// The model's error, and for MTS3 the spectral radii of its transitions.
        reason: String,
    },
    /// The model cannot predict sequences this long.
    #[error("a {kind} model cannot predict {steps} steps: {reason}")]
    ModelLimit {
        /// The model's kind (`[model] kind`).
        kind: &'static str,
        /// Steps per sequence asked for.
        steps: usize,
        /// Why, and what would fit where there is an answer.
        reason: String,
    },
}
