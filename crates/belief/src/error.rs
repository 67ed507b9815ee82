//! The crate's one error type.

/// Why a belief operation refused its inputs.
///
/// Shapes are checked on every call (a handful of comparisons); values are checked where beliefs
/// and Gaussians are constructed or explicitly validated, never inside the hot loops.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum BeliefError {
    /// A buffer does not have the length its shape requires.
    #[error("{what}: expected {expected} elements, got {got}")]
    Shape {
        /// Which argument.
        what: &'static str,
        /// Length implied by the other arguments.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A buffer's length is not a whole number of rows.
    #[error("{what}: length {len} is not a multiple of the row length {row}")]
    Ragged {
        /// Which argument.
        what: &'static str,
        /// Length given.
        len: usize,
        /// Row length implied by the latent size.
        row: usize,
    },
    /// A latent size, batch or set size of zero where a positive one is needed.
    #[error("{what} must be positive")]
    Empty {
        /// Which size.
        what: &'static str,
    },
    /// NaN or infinity in an input.
    #[error("{what}: non-finite value {value} at index {index}")]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// Flat index of the offending element.
        index: usize,
        /// The value, widened to f64.
        value: f64,
    },
    /// A bound that must be positive and finite.
    #[error("{what} must be positive and finite, got {value}")]
    NotPositive {
        /// Which argument.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A variance that is zero or negative.
    #[error("{what}: variance must be positive, got {value} at index {index}")]
    NonPositiveVariance {
        /// Which argument.
        what: &'static str,
        /// Flat index of the offending element.
        index: usize,
        /// The value, widened to f64.
        value: f64,
    },
    /// A 2 × 2 covariance block `[[σu, σs], [σs, σl]]` that is not positive definite.
    #[error(
        "covariance not positive definite at row {row}, latent dim {dim}: σu·σl − σs² = {det} (σu = {su}, σl = {sl}, σs = {ss})"
    )]
    NotPositiveDefinite {
        /// Batch row.
        row: usize,
        /// Latent dimension.
        dim: usize,
        /// The determinant `σu σl − σs²`.
        det: f64,
        /// Upper variance.
        su: f64,
        /// Lower variance.
        sl: f64,
        /// Covariance of the two halves.
        ss: f64,
    },
}

/// Result alias of this crate.
pub type Result<T, E = BeliefError> = std::result::Result<T, E>;

pub(crate) fn check_len(what: &'static str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(BeliefError::Shape {
            what,
            expected,
            got,
        })
    }
}

pub(crate) fn check_positive(what: &'static str, n: usize) -> Result<()> {
    if n == 0 {
        Err(BeliefError::Empty { what })
    } else {
        Ok(())
    }
}
