//! The crate's one error type.

/// Everything that can go wrong in `mts3-nn`: bad shapes, non-finite numbers, misuse of the tape,
/// bad hyperparameters and file problems. Nothing in the crate panics on bad input.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NnError {
    /// Operand shapes do not fit the operation.
    #[error("shape mismatch in {op}: {detail}")]
    Shape {
        /// Operation that rejected its operands.
        op: &'static str,
        /// Human-readable description of the shapes involved.
        detail: String,
    },
    /// A value that must be finite is NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Where the value was found.
        what: &'static str,
    },
    /// A tensor was built from a buffer whose length is not `rows * cols`.
    #[error("buffer of length {len} cannot hold a {rows}x{cols} tensor")]
    BufferLength {
        /// Rows requested.
        rows: usize,
        /// Columns requested.
        cols: usize,
        /// Buffer length given.
        len: usize,
    },
    /// A [`crate::Var`] from an earlier recording (before [`crate::Tape::reset`]) or another tape.
    #[error("variable {id} does not belong to the current recording of this tape")]
    StaleVar {
        /// Index of the offending variable.
        id: u32,
    },
    /// `backward` was called on something that is not a 1x1 loss.
    #[error("backward needs a 1x1 loss, got {rows}x{cols}")]
    NotScalar {
        /// Rows of the value.
        rows: usize,
        /// Columns of the value.
        cols: usize,
    },
    /// `backward` was called a second time on the same recording.
    #[error("backward was already run on this recording; reset the tape and record again")]
    BackwardTwice,
    /// An empty input (no rows, no time steps, no parameters) where one is required.
    #[error("empty input: {what}")]
    Empty {
        /// What was empty.
        what: &'static str,
    },
    /// A parameter handle or name that the store does not know.
    #[error("unknown parameter {0}")]
    UnknownParam(String),
    /// A parameter name used twice.
    #[error("duplicate parameter name {0}")]
    DuplicateParam(String),
    /// A hyperparameter outside its valid range.
    #[error("invalid hyperparameter {name}: {reason}")]
    InvalidHyper {
        /// Name of the hyperparameter.
        name: &'static str,
        /// Why it was rejected.
        reason: String,
    },
    /// A custom operation reported a failure.
    #[error("custom operation {op}: {detail}")]
    CustomOp {
        /// Name of the operation.
        op: &'static str,
        /// What went wrong.
        detail: String,
    },
    /// Reading or writing a safetensors file failed (see [`crate::TensorFile`]).
    #[error(transparent)]
    TensorFile(#[from] crate::tensor_file::TensorFileError),
    /// A parameter file holds a tensor that the store has no parameter for: a file of another
    /// architecture.
    #[error(
        "the file holds tensor `{name}`, not a parameter of this store ({found} tensors in the file, {expected} parameters)"
    )]
    UnexpectedTensor {
        /// The first such tensor, in name order.
        name: String,
        /// Tensors in the file.
        found: usize,
        /// Parameters of the store.
        expected: usize,
    },
    /// File-system error.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// The detail of a [`NnError::CustomOp`] raised when an operation's outputs are not finite.
pub const FORWARD_NON_FINITE: &str = "forward produced NaN or infinity";

impl NnError {
    /// Whether this is a numeric overflow (a NaN or infinity produced or met), as opposed to
    /// misuse: callers that score predictions treat it as an infinitely bad prediction.
    pub fn is_non_finite(&self) -> bool {
        match self {
            Self::NonFinite { .. } => true,
            Self::CustomOp { detail, .. } => detail == FORWARD_NON_FINITE,
            _ => false,
        }
    }
}

/// `Result` with [`NnError`].
pub type Result<T, E = NnError> = std::result::Result<T, E>;

pub(crate) fn shape_err(op: &'static str, detail: String) -> NnError {
    NnError::Shape { op, detail }
}
