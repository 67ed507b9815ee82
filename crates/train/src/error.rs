//! The error of a model and of its training: one type for MTS3 and every baseline, so the
//! trainer, the prediction protocol and the program match on it alike.

/// Why a model (any [`Forecaster`](crate::Forecaster)) or its training refused a
/// configuration, data, or weights, or diverged.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// A configuration value out of its valid range.
    #[error("invalid config `{field}`: {reason}")]
    Config {
        /// The config field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// Input data whose shape does not fit the model.
    #[error("shape mismatch in {what}: {detail}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// Expected versus given.
        detail: String,
    },
    /// NaN or infinity in input data.
    #[error("non-finite value in {what} at index {index}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Flat index.
        index: usize,
    },
    /// Weights that do not fit the model (missing or extra names, wrong shapes).
    #[error("weights: {0}")]
    Weights(String),
    /// An error of the belief algebra (a model's transition or belief refused).
    #[error(transparent)]
    Belief(#[from] mts3_belief::BeliefError),
    /// An error of the neural building blocks.
    #[error(transparent)]
    Nn(#[from] mts3_nn::NnError),
    /// An error of the data pipeline.
    #[error(transparent)]
    Data(#[from] mts3_data::DataError),
    /// A forecast or a scored set the metrics refused (e.g. a context that leaves nothing to
    /// score).
    #[error(transparent)]
    Metrics(#[from] mts3_metrics::MetricsError),
    /// Training diverged.
    #[error("training diverged: {0}")]
    Diverged(String),
    /// A size whose buffers would not fit: more bytes than the process has available (free
    /// memory, cgroup and address-space limits) or than the hard cap ([`crate::bounds`]),
    /// counted before anything is allocated.
    #[error(
        "{field} = {value}: {what} would need {}, more than {limit}",
        bytes.map_or_else(|| "more than 2^64 bytes".to_string(), |b| format!("{} ({b} bytes)", human_bytes(b)))
    )]
    TooLarge {
        /// The key as the user writes it (`latent`, `encoder_hidden`, `trajectories`).
        field: &'static str,
        /// Its value.
        value: String,
        /// What would be allocated (`"the model's parameters"`).
        what: String,
        /// The bytes it would need; `None` when the count overflows a `u64`.
        bytes: Option<u64>,
        /// What it was compared with, in words (`"the 12 GB (…) this process has available"`).
        limit: String,
    },
    /// The system refused an allocation of a large buffer.
    #[error(
        "out of memory allocating {what}{}",
        bytes.map_or_else(String::new, |b| format!(" ({}, {b} bytes)", human_bytes(b)))
    )]
    OutOfMemory {
        /// The buffer.
        what: &'static str,
        /// Its size in bytes, when it fits a `u64`.
        bytes: Option<u64>,
    },
    /// An open-loop prediction left the finite or plausible range (docs/math.md (M50)): the step,
    /// the level whose belief diverged first, and the value. "Plausible" is
    /// [`ROLLOUT_MEAN_BOUND`](crate::predict::ROLLOUT_MEAN_BOUND) for a mean and
    /// [`ROLLOUT_VAR_BOUND`](crate::predict::ROLLOUT_VAR_BOUND) for a variance, in normalized
    /// units (the same bounds for a level's latent belief).
    #[error(
        "open-loop prediction diverged at step {step} of {steps} (sequence {sequence}) in {level}: \
         {value}; the model's open-loop dynamics are unstable over this horizon"
    )]
    RolloutDiverged {
        /// Where it diverged: `"the fast level"`, `"slow level 1 (H = 75)"`, `"the model's output"`.
        level: String,
        /// The step (row `t` of the trace: the prediction of the observation after step `t`).
        step: usize,
        /// Steps of the sequence.
        steps: usize,
        /// Index of the sequence in its batch or dataset.
        sequence: usize,
        /// The value and the bound it broke (`"mean 7.1e32 beyond ±1e6"`, `"NaN or infinity"`).
        value: String,
    },
}

impl ModelError {
    /// A model configuration that cannot be written as JSON (`serde_json`'s reason).
    pub fn config_json(e: serde_json::Error) -> Self {
        Self::Config {
            field: "model",
            reason: format!("the configuration cannot be written as JSON: {e}"),
        }
    }

    /// Whether this is a numeric overflow of the model (its open-loop prediction or a layer
    /// produced NaN or infinity), as opposed to bad input or misuse.
    pub fn is_overflow(&self) -> bool {
        match self {
            Self::Diverged(_) | Self::RolloutDiverged { .. } => true,
            Self::Nn(e) => e.is_non_finite(),
            _ => false,
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = ModelError> = std::result::Result<T, E>;

/// `n` bytes for people: `"1.6 GB"`, `"340 MB"`, `"12 kB"` (powers of 1000, as `free -h`
/// does not, but as disk and memory vendors do; the exact count is printed beside it).
pub fn human_bytes(n: u64) -> String {
    const UNITS: [&str; 6] = ["B", "kB", "MB", "GB", "TB", "PB"];
    let mut v = n as f64;
    let mut u = 0;
    while v >= 1000.0 && u + 1 < UNITS.len() {
        v /= 1000.0;
        u += 1;
    }
    if u == 0 {
        format!("{n} B")
    } else if v >= 100.0 {
        format!("{v:.0} {}", UNITS[u])
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}
