//! Where datasets live: a path given by a command-line flag wins over an environment variable.

use std::path::{Path, PathBuf};

use crate::error::{DataError, Result};

/// Environment variable naming the Schunk arm folder (`…/schunk-arm`).
pub const SCHUNK_DIR_ENV: &str = "MTS3_SCHUNK_DIR";
/// Environment variable naming the Schunk split file (default: `schunk-split.json` beside the
/// Schunk folder).
pub const SCHUNK_SPLIT_ENV: &str = "MTS3_SCHUNK_SPLIT";

/// Resolves a dataset path: `flag` if given, else the environment variable `env`; the path must
/// exist. `flag_name` (e.g. `--data`) only serves the error message.
///
/// # Errors
/// [`DataError::NoPath`] when neither is given, [`DataError::Io`] when the path does not exist.
pub fn resolve_path(flag: Option<&Path>, flag_name: &str, env: &str) -> Result<PathBuf> {
    let path = match flag {
        Some(p) => p.to_owned(),
        None => match std::env::var_os(env) {
            Some(v) if !v.is_empty() => PathBuf::from(v),
            _ => {
                return Err(DataError::NoPath {
                    flag: flag_name.to_owned(),
                    env: env.to_owned(),
                });
            }
        },
    };
    if !path.exists() {
        return Err(DataError::Io {
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!(
                    "dataset path does not exist (from {})",
                    if flag.is_some() { flag_name } else { env }
                ),
            ),
            path,
        });
    }
    Ok(path)
}

/// The Schunk folder from `flag` (e.g. `--schunk-dir`) or [`SCHUNK_DIR_ENV`].
pub fn schunk_dir(flag: Option<&Path>) -> Result<PathBuf> {
    resolve_path(flag, "--schunk-dir", SCHUNK_DIR_ENV)
}

/// The Schunk split file: [`SCHUNK_SPLIT_ENV`] if set, else `schunk-split.json` in the parent of
/// the Schunk folder (the layout of `shared/data`).
pub fn schunk_split_file(schunk_dir: &Path) -> PathBuf {
    match std::env::var_os(SCHUNK_SPLIT_ENV) {
        Some(v) if !v.is_empty() => PathBuf::from(v),
        _ => schunk_dir
            .parent()
            .unwrap_or(Path::new("."))
            .join("schunk-split.json"),
    }
}
