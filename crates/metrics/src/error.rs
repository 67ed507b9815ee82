//! The crate's error type and the argument checks shared by its rooms.

/// Why a metric refused its inputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MetricsError {
    /// A buffer does not have the length its layout requires.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        /// Which argument.
        what: &'static str,
        /// Length implied by the layout.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// NaN or infinity where a value is read.
    #[error(
        "{what}: non-finite value {value} at step {step}, sequence {sequence}, channel {channel}"
    )]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// Step `t`.
        step: usize,
        /// Sequence `n`.
        sequence: usize,
        /// Channel `d`.
        channel: usize,
        /// The offending value.
        value: f64,
    },
    /// A predicted variance that is zero or negative.
    #[error(
        "variance {value} at step {step}, sequence {sequence}, channel {channel} is not positive"
    )]
    NonPositiveVariance {
        /// Step `t`.
        step: usize,
        /// Sequence `n`.
        sequence: usize,
        /// Channel `d`.
        channel: usize,
        /// The offending value.
        value: f64,
    },
    /// Nothing to score (an empty layout, range or mask).
    #[error("nothing to score: {what}")]
    Empty {
        /// What was empty.
        what: String,
    },
    /// The hold-last-observation baseline met a step before the sequence's first observation.
    #[error("sequence {sequence} has no observed step at or before step {step}")]
    NoObservation {
        /// Sequence `n`.
        sequence: usize,
        /// The first step without an earlier observation.
        step: usize,
    },
    /// A parameter outside its valid range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParam {
        /// Parameter name.
        name: &'static str,
        /// Why it is invalid.
        reason: String,
    },
}

/// `Result` with a [`MetricsError`].
pub type Result<T> = std::result::Result<T, MetricsError>;

pub(crate) fn invalid(name: &'static str, reason: impl Into<String>) -> MetricsError {
    MetricsError::InvalidParam {
        name,
        reason: reason.into(),
    }
}

pub(crate) fn check_len(what: &'static str, buf_len: usize, expected: usize) -> Result<()> {
    if buf_len == expected {
        Ok(())
    } else {
        Err(MetricsError::Shape {
            what,
            expected,
            got: buf_len,
        })
    }
}
