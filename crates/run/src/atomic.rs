//! Atomic file writes (`mts3_data::atomic`) with this crate's errors: results and checkpoints
//! are written to a temporary file in the same folder and renamed over the target, so a crash
//! leaves either the old file or the new one, never half.

use std::path::Path;

use crate::error::{Error, Result};

/// Writes `bytes` to `path` atomically ([`mts3_data::atomic::write_atomic`]). Errors name
/// `path`, never the temporary file; a path without a file name is [`Error::Usage`].
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    mts3_data::atomic::write_atomic(path, bytes).map_err(|e| match e.kind() {
        std::io::ErrorKind::InvalidInput if path.file_name().is_none() => {
            Error::Usage(format!("{}: not a file name", path.display()))
        }
        _ => Error::io(path, e),
    })
}

/// `fsync` of the folder `dir` ([`mts3_data::atomic::sync_dir`]).
pub fn sync_dir(dir: &Path) -> Result<()> {
    mts3_data::atomic::sync_dir(dir).map_err(|e| Error::io(dir, e))
}
