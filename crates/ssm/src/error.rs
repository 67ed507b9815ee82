//! The crate's error type.

/// Why the model refused a configuration, data, or weights.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SsmError {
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
    /// An error of the belief algebra.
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
}

impl SsmError {
    /// Whether this is a numeric overflow of the model (its open-loop prediction or a layer
    /// produced NaN or infinity), as opposed to bad input or misuse.
    pub fn is_overflow(&self) -> bool {
        match self {
            Self::Diverged(_) => true,
            Self::Nn(e) => e.is_non_finite(),
            _ => false,
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = SsmError> = std::result::Result<T, E>;
