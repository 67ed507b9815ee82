//! `mts3::Error` as Python exceptions, with the one-line message the `mts3` program prints after
//! `error: `: `OSError` (or its `FileNotFoundError` / `PermissionError` / `FileExistsError`) for
//! files and folders, `ValueError` for everything the caller can fix in their input or config
//! (a file's content included: text that is not UTF-8, a corrupt checkpoint).

use std::io::ErrorKind;

use pyo3::PyErr;
use pyo3::exceptions::{
    PyFileExistsError, PyFileNotFoundError, PyOSError, PyPermissionError, PyValueError,
};

/// Messages of lower layers may span lines (TOML excerpts): one line, as `mts3` prints them.
pub fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn os_error(kind: ErrorKind, msg: String) -> PyErr {
    match kind {
        // The file was read but what it holds is not what was asked for (a binary file given as
        // a TOML config), or the path itself is malformed (a NUL byte): the caller's input, as
        // Python's own `read_text` (`UnicodeDecodeError`) and `open` say with a `ValueError`.
        ErrorKind::InvalidData | ErrorKind::InvalidInput => PyValueError::new_err(msg),
        ErrorKind::NotFound => PyFileNotFoundError::new_err(msg),
        ErrorKind::PermissionDenied => PyPermissionError::new_err(msg),
        ErrorKind::AlreadyExists => PyFileExistsError::new_err(msg),
        _ => PyOSError::new_err(msg),
    }
}

/// The Python exception of a library error.
pub fn to_py(e: mts3::Error) -> PyErr {
    let msg = one_line(&e.to_string());
    match &e {
        mts3::Error::Io { source, .. } => os_error(source.kind(), msg),
        mts3::Error::Data(mts3::data::DataError::Io { source, .. }) => os_error(source.kind(), msg),
        mts3::Error::Nn(mts3::nn::NnError::Io(source)) => os_error(source.kind(), msg),
        // A folder that holds a run, that another process writes, or with nothing to resume.
        mts3::Error::RunFolder { .. } | mts3::Error::Plot { .. } => PyOSError::new_err(msg),
        _ => PyValueError::new_err(msg),
    }
}

/// `map_err` of a library result.
pub trait IntoPy<T> {
    /// The result with its error as a Python exception.
    fn py(self) -> pyo3::PyResult<T>;
}

impl<T> IntoPy<T> for mts3::Result<T> {
    fn py(self) -> pyo3::PyResult<T> {
        self.map_err(to_py)
    }
}

/// A `ValueError` with `msg`.
pub fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}
