//! The crate's one error type.

/// Everything that can go wrong when configuring or running a simulator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// A hyperparameter failed validation in a `*Params::check()`.
    #[error("{simulator}: invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// Simulator whose parameters were checked.
        simulator: &'static str,
        /// Field name in the parameter struct.
        name: &'static str,
        /// Why the value was rejected.
        reason: String,
    },
    /// A request for zero trajectories or zero steps.
    #[error(
        "{simulator}: asked for {trajectories} trajectories of {steps} steps; both must be at least 1"
    )]
    EmptyRequest {
        /// Simulator asked.
        simulator: &'static str,
        /// Requested number of trajectories.
        trajectories: usize,
        /// Requested number of steps per trajectory.
        steps: usize,
    },
    /// The integrator produced a non-finite state (a bug or parameters far outside their range);
    /// reported instead of emitting NaN into a dataset.
    #[error("{simulator}: state became non-finite in trajectory {trajectory} at step {step}")]
    NonFinite {
        /// Simulator that diverged.
        simulator: &'static str,
        /// Index of the trajectory.
        trajectory: usize,
        /// Output step at which the state was first non-finite.
        step: usize,
    },
    /// Building a `mts3_data` dataset from the trajectories failed.
    #[error("{simulator}: {source}")]
    Data {
        /// Simulator whose output was converted.
        simulator: &'static str,
        /// The data crate's error.
        #[source]
        source: mts3_data::DataError,
    },
    /// `by_name` got a name that is not a built-in simulator.
    #[error("unknown simulator `{name}`; available: {}", available.join(", "))]
    UnknownSimulator {
        /// Name asked for.
        name: String,
        /// Names that exist.
        available: Vec<&'static str>,
    },
    /// `Task::by_name` got a name that is not a built-in task.
    #[error("unknown task `{name}`; available: {}", available.join(", "))]
    UnknownTask {
        /// Name asked for.
        name: String,
        /// Names that exist.
        available: Vec<&'static str>,
    },
}

/// `Result` with [`SimError`].
pub type Result<T, E = SimError> = std::result::Result<T, E>;

/// Shorthand for parameter validation failures.
pub(crate) fn invalid(
    simulator: &'static str,
    name: &'static str,
    reason: impl Into<String>,
) -> SimError {
    SimError::InvalidParameter {
        simulator,
        name,
        reason: reason.into(),
    }
}

/// Checks `lo <= value <= hi` and finiteness for a floating-point hyperparameter.
pub(crate) fn check_range(
    simulator: &'static str,
    name: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
) -> Result<()> {
    if !value.is_finite() || value < lo || value > hi {
        return Err(invalid(
            simulator,
            name,
            format!("{value} is not in [{lo}, {hi}]"),
        ));
    }
    Ok(())
}

/// Checks that a floating-point hyperparameter is finite and strictly positive.
pub(crate) fn check_positive(
    simulator: &'static str,
    name: &'static str,
    value: f64,
) -> Result<()> {
    if !value.is_finite() || value <= 0.0 {
        return Err(invalid(
            simulator,
            name,
            format!("{value} must be finite and > 0"),
        ));
    }
    Ok(())
}
