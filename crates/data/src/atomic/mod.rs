//! Atomic file writes: results, checkpoints and figures are written to a temporary file in the
//! same folder and renamed over the target, so a crash leaves either the old file or the new one,
//! never half; the folder is synced after the rename, so that the new name survives a power loss
//! too.
//!
//! The temporary file is `.mts3-tmp-PID-NAME` beside the target ([`temp_name`]): a prefix no
//! user's file has, with the writer's process id, so that a run folder's clean-up
//! ([`temp_target`]) removes only what a killed writer of this program left.
//!
//! Every file operation here ([`write_atomic`]'s create, write, fsync, rename and folder sync,
//! [`rename`], [`remove_file`], [`create_dir_all`]) passes a [`fault::point`], where the
//! fault-injection tests make it fail.

use std::io::Write;
use std::path::{Path, PathBuf};

pub mod fault;

use fault::{FileOp, point};

/// Writes `bytes` to `path` atomically (temp file in the same folder, `fsync`, rename, `fsync` of
/// the folder). A `path` without a file name is [`std::io::ErrorKind::InvalidInput`]; on any
/// failure the temporary file is removed. The caller names `path` in its error, never the
/// temporary file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file name"))?;
    let mut tmp_name = std::ffi::OsString::from(format!("{TEMP_PREFIX}{}-", std::process::id()));
    tmp_name.push(name);
    let tmp = dir.join(tmp_name);
    let result = (|| -> std::io::Result<()> {
        point(FileOp::Create, &tmp)?;
        let mut f = std::fs::File::create(&tmp)?;
        point(FileOp::Write, &tmp)?;
        f.write_all(bytes)?;
        point(FileOp::Fsync, &tmp)?;
        f.sync_all()?;
        drop(f);
        rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    sync_dir(&dir)
}

/// The prefix of [`write_atomic`]'s temporary files.
pub const TEMP_PREFIX: &str = ".mts3-tmp-";

/// The temporary file name [`write_atomic`] uses for target `name` in process `pid`.
pub fn temp_name(name: &str, pid: u32) -> String {
    format!("{TEMP_PREFIX}{pid}-{name}")
}

/// The target's name if `name` is one of [`write_atomic`]'s temporary files
/// (`.mts3-tmp-DIGITS-TARGET`), else `None`.
pub fn temp_target(name: &str) -> Option<&str> {
    let rest = name.strip_prefix(TEMP_PREFIX)?;
    let (pid, target) = rest.split_once('-')?;
    (!pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()) && !target.is_empty())
        .then_some(target)
}

/// `fsync` of a folder, so that a rename or removal in it survives a power loss (a no-op where
/// the platform has no such call).
pub fn sync_dir(dir: &Path) -> std::io::Result<()> {
    point(FileOp::SyncDir, dir)?;
    #[cfg(unix)]
    std::fs::File::open(dir)?.sync_all()?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Renames `from` over `to` (a [`fault::point`]).
pub fn rename(from: &Path, to: &Path) -> std::io::Result<()> {
    point(FileOp::Rename, to)?;
    std::fs::rename(from, to)
}

/// Removes the file `path` (a [`fault::point`]).
pub fn remove_file(path: &Path) -> std::io::Result<()> {
    point(FileOp::Remove, path)?;
    std::fs::remove_file(path)
}

/// Creates the folder `dir` and its parents where missing (a [`fault::point`] when it is
/// missing).
pub fn create_dir_all(dir: &Path) -> std::io::Result<()> {
    if dir.is_dir() {
        return Ok(());
    }
    point(FileOp::CreateDir, dir)?;
    std::fs::create_dir_all(dir)
}
