//! A run folder as a transaction: what it holds, who may write it, and what `mts3 train` may do
//! to one that already holds a run. docs/run-folders.md states it once, as states and the
//! command that finishes each.
//!
//! - **One writer.** [`RunLock`] holds an advisory lock on `.mts3.lock` in the folder for as long
//!   as a `train` or `resume` writes there. The operating system releases it when the process
//!   ends, however it ends, so a crash never leaves a folder locked; a second writer is refused
//!   with the first one's process id.
//! - **No clobbering.** [`RunState::of`] tells an empty folder from a stopped, a finished or a
//!   foreign one; `train` refuses every folder that holds a run unless told to replace it
//!   ([`RunMode::Replace`], `--force`).
//! - **Replaced only by a run that has begun.** A new run is staged beside the old one and
//!   swapped in once it has its first checkpoint ([`staging`]); the swap removes only the old
//!   run's own files ([`is_run_file`]).
//! - **No leftovers.** A write killed between its temporary file and its rename
//!   ([`crate::atomic::write_atomic`]) leaves `.mts3-tmp-PID-NAME`, a run killed before it
//!   committed leaves `.mts3-new-PID-NAME`; the next writer, holding the lock, removes them
//!   ([`remove_stale_temps`]), and only those.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Component, Path, PathBuf};

use mts3_data::atomic::fault::FileOp;

use crate::config::RunConfig;
use crate::error::{Error, Result};

pub mod staging;

pub use staging::{JOURNAL_FILE, RunFiles, recover};

/// The run's configuration file.
pub const CONFIG_FILE: &str = "config.toml";
/// Per-epoch metrics.
pub const METRICS_FILE: &str = "metrics.csv";
/// The learning curve of a run given curve points (`mts3 train --curve`).
pub const CURVE_FILE: &str = "curve.csv";
/// State for `mts3 resume`.
pub const STATE_FILE: &str = "train-state.safetensors";
/// The selected model.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";

/// The lock file of a run folder.
pub const LOCK_FILE: &str = ".mts3.lock";
/// The test-split scores, written last: a run with them (and a checkpoint) has finished.
pub const EVAL_JSON: &str = "eval.json";

/// Files a run writes besides the figures (`prediction*`, `horizon`, `training`, as `.png` and
/// `.svg`). `diverged.txt` and `long-horizon.json` are `cargo xtask reproduce`'s.
/// The files of a run besides its figures ([`FIGURE_STEMS`]).
pub const RUN_FILES: [&str; 11] = [
    CONFIG_FILE,
    CURVE_FILE,
    crate::data_record::DATA_RECORD_FILE,
    crate::splits::SPLIT_FILE,
    METRICS_FILE,
    STATE_FILE,
    CHECKPOINT_FILE,
    "eval.md",
    EVAL_JSON,
    "diverged.txt",
    "long-horizon.json",
];

/// What `mts3 train` does with a folder that already holds a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RunMode {
    /// Start a run; refuse a folder that holds one.
    #[default]
    New,
    /// Start a run, replacing the run in the folder (`--force`).
    Replace,
    /// Continue the stopped run in the folder (`mts3 resume`).
    Resume,
}

/// What a folder holds, read from the names of its files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunState {
    /// No folder, or one without any file of a run.
    Empty,
    /// A run stopped (or killed) after this many finished epochs; `mts3 resume` continues it.
    Stopped {
        /// Epochs in its `metrics.csv`.
        epochs: usize,
    },
    /// A run that trained to the end and was scored.
    Finished,
    /// Some of a run's files without its training state or its scores: files of something
    /// else, or of a run of a program older than the staging of new runs.
    Partial,
    /// A replacement (`--force`) that crashed while swapping the new run in: the journal
    /// [`JOURNAL_FILE`] is there, and the next command that takes the lock completes it
    /// ([`staging::recover`]).
    Replacing,
}

impl RunState {
    /// The state of the run folder `dir`.
    pub fn of(dir: &Path) -> Result<Self> {
        if !dir.exists() {
            return Ok(Self::Empty);
        }
        if !dir.is_dir() {
            return Err(run_folder(dir, "exists and is not a folder"));
        }
        let has = |name: &str| dir.join(name).is_file();
        if has(JOURNAL_FILE) {
            return Ok(Self::Replacing);
        }
        if has(CHECKPOINT_FILE) && has(EVAL_JSON) {
            return Ok(Self::Finished);
        }
        if has(STATE_FILE) {
            return Ok(Self::Stopped {
                epochs: epochs_in_metrics(&dir.join(METRICS_FILE)),
            });
        }
        let any = RUN_FILES.iter().any(|f| has(f));
        Ok(if any { Self::Partial } else { Self::Empty })
    }

    /// Why `train` refuses to start a new run in the folder `dir`, in the user's words (after
    /// the folder's name), or `None` when the folder holds no run.
    pub fn refusal(&self, dir: &Path) -> Option<String> {
        match self {
            Self::Empty => None,
            Self::Finished => {
                Some("holds a finished run: give --force to replace it, or another --out".into())
            }
            Self::Stopped { epochs } => Some(format!(
                "holds a run stopped after {} epoch{}: continue it with `mts3 resume {}`, or \
                 give --force to replace it",
                epochs,
                if *epochs == 1 { "" } else { "s" },
                dir.display()
            )),
            Self::Partial => Some(
                "holds files of a run that never finished an epoch: give --force to replace \
                 them, or another --out"
                    .into(),
            ),
            Self::Replacing => Some(format!(
                "holds a run whose replacement (--force) was interrupted: `mts3 resume {}` \
                 completes it",
                dir.display()
            )),
        }
    }
}

/// The finished epochs in a `metrics.csv` (its rows after the header; 0 if unreadable).
fn epochs_in_metrics(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .map(|s| s.lines().skip(1).filter(|l| !l.trim().is_empty()).count())
        .unwrap_or(0)
}

fn run_folder(dir: &Path, reason: impl Into<String>) -> Error {
    Error::RunFolder {
        path: dir.to_path_buf(),
        reason: reason.into(),
    }
}

/// The exclusive right to write a run folder, held until dropped.
#[derive(Debug)]
pub struct RunLock {
    // Kept open: closing the file releases the lock.
    _file: File,
}

impl RunLock {
    /// Locks `dir` (created if missing) for writing, or says which process holds it. Once the
    /// lock is held, an interrupted replacement is completed ([`staging`]) and what a killed
    /// earlier writer left is removed ([`remove_stale_temps`]).
    pub fn acquire(dir: &Path) -> Result<Self> {
        mts3_data::atomic::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join(LOCK_FILE);
        fault_point(FileOp::Create, &path)?;
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                let who = if holder.is_empty() {
                    "another mts3".to_string()
                } else {
                    format!("another mts3 (process {holder})")
                };
                return Err(run_folder(
                    dir,
                    format!("in use by {who}: wait for it to end, or use another folder"),
                ));
            }
            Err(TryLockError::Error(e)) => return Err(Error::io(&path, e)),
        }
        // The holder's process id, for the message of a refused second writer.
        let pid = std::process::id().to_string();
        fault_point(FileOp::Write, &path)?;
        let written = file
            .set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| file.write_all(pid.as_bytes()));
        written.map_err(|e| Error::io(&path, e))?;
        let lock = Self { _file: file };
        // A replacement's journal first: its staged files are the run, not leftovers.
        staging::roll_forward(dir)?;
        remove_stale_temps(dir)?;
        Ok(lock)
    }
}

/// Removes what a killed earlier writer left: the temporary files of
/// [`crate::atomic::write_atomic`] (`.mts3-tmp-PID-NAME`, [`is_temp_name`]) and the staged files
/// of a run that never committed (`.mts3-new-PID-NAME`, [`staging`]). Call only while holding
/// the folder's [`RunLock`], and after rolling a journal forward: no live writer of this folder
/// can then own one.
pub fn remove_stale_temps(dir: &Path) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut removed = false;
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let stale = is_temp_name(&name) || staging::staged_target(&name).is_some();
        if stale && entry.path().is_file() {
            let p = entry.path();
            mts3_data::atomic::remove_file(&p).map_err(|e| Error::io(&p, e))?;
            removed = true;
        }
    }
    if removed {
        crate::atomic::sync_dir(dir)?;
    }
    Ok(())
}

fn fault_point(op: FileOp, path: &Path) -> Result<()> {
    mts3_data::atomic::fault::point(op, path).map_err(|e| Error::io(path, e))
}

/// Whether `name` is a temporary file of [`crate::atomic::write_atomic`] for one of a run's own
/// files ([`is_run_file`]): `.mts3-tmp-DIGITS-NAME`. A user's file of any other name, hidden or
/// not, is never one.
pub fn is_temp_name(name: &str) -> bool {
    mts3_data::atomic::temp_target(name).is_some_and(|target| {
        is_run_file(target) || target == JOURNAL_FILE || staging::staged_target(target).is_some()
    })
}

/// The stems of a run's figures (each `STEM.png` and `STEM.svg`; the prediction of test
/// sequence `j > 0` is `prediction-j`): what `crate::report` draws, and `horizon` of runs drawn
/// before it became two figures. The one list of figure names, for the writers and the clean-up.
pub const FIGURE_STEMS: [&str; 5] = [
    "horizon",
    HORIZON_RMSE_FIGURE,
    HORIZON_NLL_FIGURE,
    TRAINING_FIGURE,
    PREDICTION_FIGURE,
];
/// RMSE against the horizon step.
pub const HORIZON_RMSE_FIGURE: &str = "horizon-rmse";
/// NLL against the horizon step.
pub const HORIZON_NLL_FIGURE: &str = "horizon-nll";
/// Training and validation NLL per epoch.
pub const TRAINING_FIGURE: &str = "training";
/// The first test sequence's prediction (`prediction-j` for sequence `j > 0`).
pub const PREDICTION_FIGURE: &str = "prediction";

/// Whether `name` is one of the files a run writes ([`RUN_FILES`], the figures of
/// [`FIGURE_STEMS`]): what `--force` replaces and the clean-up may remove; every other file
/// in a run folder is the user's.
pub fn is_run_file(name: &str) -> bool {
    if RUN_FILES.contains(&name) {
        return true;
    }
    let Some((stem, ext)) = name.rsplit_once('.') else {
        return false;
    };
    let figure = FIGURE_STEMS.contains(&stem)
        || stem
            .strip_prefix("prediction-")
            .is_some_and(|j| !j.is_empty() && j.bytes().all(|b| b.is_ascii_digit()));
    figure && (ext == "png" || ext == "svg")
}

/// The default run folder of `cfg`: `runs/NAME` with the run's `name`, refused when that name
/// would leave `runs/` (an absolute path, `..`, a separator) or hide the folder. Without a name,
/// the data's name, or `runs/mts3` where that is no plain folder name.
pub fn default_run_dir(cfg: &RunConfig) -> Result<PathBuf> {
    if cfg.name.is_empty() {
        let title = cfg.title();
        return Ok(Path::new("runs").join(if is_plain_name(&title) {
            &title
        } else {
            "mts3"
        }));
    }
    if !is_plain_name(&cfg.name) {
        return Err(Error::Config {
            path: PathBuf::new(),
            reason: format!(
                "name = {:?} is not a plain folder name, and the run folder runs/NAME would \
                 leave runs/: give a name without '/', '\\' or a leading '.', or choose the \
                 folder with --out",
                cfg.name
            ),
        });
    }
    Ok(Path::new("runs").join(&cfg.name))
}

/// One normal path component, not hidden, without a separator of any platform.
fn is_plain_name(name: &str) -> bool {
    let mut parts = Path::new(name).components();
    let single = matches!(
        (parts.next(), parts.next()),
        (Some(Component::Normal(_)), None)
    );
    single && !name.starts_with('.') && !name.contains(['/', '\\'])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_are_recognised_and_nothing_else() {
        assert!(is_temp_name(".mts3-tmp-1234-checkpoint.safetensors"));
        assert!(is_temp_name(".mts3-tmp-7-metrics.csv"));
        assert!(is_temp_name(".mts3-tmp-7-horizon-nll.svg"));
        // Of a staged file, and of the journal.
        assert!(is_temp_name(".mts3-tmp-7-.mts3-new-7-config.toml"));
        assert!(is_temp_name(".mts3-tmp-7-.mts3-commit"));
        assert_eq!(
            mts3_data::atomic::temp_name("eval.json", 42),
            ".mts3-tmp-42-eval.json"
        );
        for name in [
            "checkpoint.safetensors",
            ".mts3.lock",
            ".tmp123",
            ".x.tmp",
            ".x.tmp12a",
            "x.tmp12",
            // What the old clean-up took for its own: a user's hidden file.
            ".notes.tmp42",
            ".metrics.csv.tmp4242",
            // The program's prefix, but not one of a run's files, or no process id.
            ".mts3-tmp-42-notes.txt",
            ".mts3-tmp--eval.json",
            ".mts3-tmp-4x-eval.json",
            ".mts3-tmp-42-",
            ".mts3-tmp-42-.mts3-new-42-notes.txt",
        ] {
            assert!(!is_temp_name(name), "{name}");
        }
    }

    #[test]
    fn run_files_are_the_runs_and_not_the_users() {
        for name in [
            "config.toml",
            "prediction-3.svg",
            "horizon.png",
            "horizon-nll.svg",
            "horizon-rmse.png",
            "curve.csv",
            "eval.json",
        ] {
            assert!(is_run_file(name), "{name}");
        }
        for name in [
            "notes.txt",
            "prediction-x.png",
            "horizon.pdf",
            "my-config.toml",
        ] {
            assert!(!is_run_file(name), "{name}");
        }
    }

    #[test]
    fn names_that_leave_runs_are_refused() {
        assert!(is_plain_name("lds-2"));
        for bad in [
            "/abs/path",
            "../../x",
            "a/b",
            "..",
            ".",
            ".hidden",
            "",
            "a\\b",
        ] {
            assert!(!is_plain_name(bad), "{bad:?}");
        }
    }
}
