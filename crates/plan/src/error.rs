//! The planners' one error type.

/// What a planner refuses, or what its model reported.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A planner's settings or bounds that cannot work.
    #[error("planner: {0}")]
    Config(String),
    /// The model's rollout failed, or returned predictions of the wrong shape.
    #[error("rollout: {0}")]
    Model(String),
}

/// The planners' result.
pub type Result<T> = std::result::Result<T, Error>;
