//! Where datasets live: a path given by a command-line flag wins over an environment variable.

use std::path::{Path, PathBuf};

use crate::error::{DataError, Result};

/// Environment variable naming the Schunk arm folder (`…/schunk-arm`).
pub const SCHUNK_DIR_ENV: &str = "MTS3_SCHUNK_DIR";
/// Environment variable naming the Schunk split file (default: `schunk-split.json` beside the
/// Schunk folder).
pub const SCHUNK_SPLIT_ENV: &str = "MTS3_SCHUNK_SPLIT";
/// Environment variable that, set to `1`, turns a missing Schunk folder from a skipped test into
/// a failed one (CI sets it).
pub const REQUIRE_SCHUNK_ENV: &str = "MTS3_REQUIRE_SCHUNK";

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

/// For tests that need the Schunk data: the folder if [`SCHUNK_DIR_ENV`] names an existing one;
/// otherwise prints why `test` is skipped and returns `None` — unless [`REQUIRE_SCHUNK_ENV`] is
/// `1`, where a missing folder panics so that CI cannot silently skip.
pub fn schunk_dir_for_test(test: &str) -> Option<PathBuf> {
    let required = std::env::var(REQUIRE_SCHUNK_ENV).is_ok_and(|v| v == "1");
    match schunk_dir(None) {
        Ok(p) => Some(p),
        Err(e) if required => {
            panic!("{test}: {REQUIRE_SCHUNK_ENV}=1 but the Schunk data is unavailable: {e}")
        }
        Err(e) => {
            // Past the test harness's capture (which hides `eprintln!` of a passing test), so
            // that `cargo test` shows the skip.
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "SKIPPED {test}: {e}");
            None
        }
    }
}
