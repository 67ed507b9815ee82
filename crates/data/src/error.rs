//! The crate's one error type.
//!
//! Every variant names where the problem is (file and line, npz key, sequence and step), because
//! the data comes from users and "invalid input" alone does not help them fix it.

use std::path::PathBuf;

/// Everything that can go wrong when building, loading or slicing a dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// A buffer does not have the length its declared shape implies.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        /// Which buffer or array.
        what: String,
        /// Length implied by the declared shape.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// A NaN or infinite value in user data.
    #[error("{what}: non-finite value {value} at {location}")]
    NonFinite {
        /// Which buffer, file or key.
        what: String,
        /// Human-readable position (sequence/step/channel or line/column).
        location: String,
        /// The offending value.
        value: f64,
    },
    /// A parameter outside its valid range (hyperparameter structs, constructor arguments).
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParam {
        /// Parameter name.
        name: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// A sequence or trajectory too short for what was asked of it.
    #[error("{what}: length {len} is shorter than the required {required}")]
    TooShort {
        /// Which trajectory or dataset.
        what: String,
        /// Its length.
        len: usize,
        /// The length required.
        required: usize,
    },
    /// Observations and actions (or states and inputs) of one trajectory disagree in length.
    #[error(
        "{what}: {obs} observation rows but {act} action rows (expected {expected} action rows)"
    )]
    LengthMismatch {
        /// Which trajectory or file pair.
        what: String,
        /// Number of observation (state) rows.
        obs: usize,
        /// Number of action rows.
        act: usize,
        /// Number of action rows that would be consistent.
        expected: usize,
    },
    /// A split (train, validation or test) or a dataset ended up with nothing in it.
    #[error("empty {what}")]
    Empty {
        /// What is empty.
        what: String,
    },
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A value far outside what its channel holds in the training split
    /// ([`crate::outliers`]); the reason names the file and place.
    #[error("{reason}")]
    Implausible {
        /// Where, what, and which setting to change.
        reason: String,
    },
    /// A CSV file is malformed: a ragged row, a wrong column count or an unparsable number.
    #[error("{}:{line}: {reason}", path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// What is wrong.
        reason: String,
    },
    /// An `.npy` / `.npz` file is malformed or lacks a key, or a key has the wrong shape or dtype.
    #[error("{}: {}{reason}", path.display(), if key.is_empty() { String::new() } else { format!("key `{key}`: ") })]
    Npy {
        /// The file.
        path: PathBuf,
        /// The array name inside the archive (empty for a lone `.npy`).
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A JSON file (split description, metadata) is malformed.
    #[error("{}: {reason}", path.display())]
    Json {
        /// The file (or `<memory>`).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// No dataset path was given by flag nor by environment variable.
    #[error("no dataset path: pass {flag} or set the environment variable {env}")]
    NoPath {
        /// The command-line flag that could have given it.
        flag: String,
        /// The environment variable that could have given it.
        env: String,
    },
    /// The system refused the allocation of a buffer sized by the data (a copy of a dataset, its
    /// windows) under a memory or address-space limit.
    #[error(
        "out of memory allocating {what} ({bytes} bytes): the data does not fit this process's memory limit"
    )]
    OutOfMemory {
        /// The buffer.
        what: String,
        /// Its size in bytes (saturated at `u64::MAX`).
        bytes: u64,
    },
}

/// `Result` with [`DataError`].
pub type Result<T, E = DataError> = std::result::Result<T, E>;

pub(crate) fn invalid(name: &'static str, reason: impl Into<String>) -> DataError {
    DataError::InvalidParam {
        name,
        reason: reason.into(),
    }
}

/// An empty buffer with room for `len` values, reserved fallibly: sizes that come from the data
/// fail as [`DataError::OutOfMemory`] naming `what` instead of aborting the process.
pub(crate) fn try_with_capacity<T>(len: usize, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len)
        .map_err(|_| DataError::OutOfMemory {
            what: what.to_string(),
            bytes: (len as u64).saturating_mul(std::mem::size_of::<T>() as u64),
        })?;
    Ok(v)
}

/// A copy of `buf`, allocated as [`try_with_capacity`].
pub(crate) fn try_copy<T: Copy>(buf: &[T], what: &str) -> Result<Vec<T>> {
    let mut v = try_with_capacity(buf.len(), what)?;
    v.extend_from_slice(buf);
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_buffer_the_system_refuses_is_an_error_naming_it() {
        // Half the address space: no allocator grants it, and `Vec::with_capacity` would abort.
        let e = try_with_capacity::<f32>(usize::MAX / 8, "the windows' observations").unwrap_err();
        assert!(matches!(e, DataError::OutOfMemory { .. }), "{e}");
        assert!(e.to_string().contains("the windows' observations"), "{e}");
        assert_eq!(try_copy(&[1.0f32, 2.0], "x").unwrap(), vec![1.0, 2.0]);
    }
}
