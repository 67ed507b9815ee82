//! The crate's error: a figure that could not be drawn or written.

use std::path::PathBuf;

/// Why a figure could not be drawn or written: the image file, and what went wrong (bad input
/// such as a series without a finite value, or the write's I/O error).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("plot {}: {reason}", path.display())]
pub struct PlotError {
    /// The image file.
    pub path: PathBuf,
    /// What went wrong.
    pub reason: String,
}

/// Result alias of this crate.
pub type Result<T, E = PlotError> = std::result::Result<T, E>;
