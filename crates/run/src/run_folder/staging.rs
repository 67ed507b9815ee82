//! A new run is built beside whatever the folder holds, and swapped in only once it has its
//! first checkpoint: `mts3 train --force` under a crash at any point leaves the old run or the
//! new one, never neither (docs/run-folders.md, "Replacing a run").
//!
//! - **Staged.** Until then a new run writes its files under staging names,
//!   `.mts3-new-PID-NAME` ([`staged_name`]); the folder's own files — the old run, if any — are
//!   untouched, and readers (`mts3 eval`) see the old run.
//! - **Committed.** After the first epoch that leaves a staged checkpoint, [`RunFiles::commit`]
//!   writes the journal [`JOURNAL_FILE`] (atomically: it is there whole or not at all), then
//!   rolls forward: removes the old run's scores first (so that the folder no
//!   longer counts as finished), then the old run's other files the new run has none of, then
//!   renames each staged file over its name, and last removes the journal.
//! - **Recovered.** A crash before the journal leaves the old run and staged leftovers, which
//!   the next writer removes ([`super::remove_stale_temps`]). A crash after it leaves a journal:
//!   the next command that takes the folder's lock — any writer, or a reader that finds the
//!   folder unlocked ([`recover`]) — rolls forward again. Each step of the roll-forward is
//!   idempotent, so a crash inside it is recovered the same way.

use std::cell::Cell;
use std::path::{Path, PathBuf};

use super::{EVAL_JSON, RunLock, is_run_file, run_folder};
use crate::error::{Error, Result};

/// The journal of a replacement in progress: its presence means "the staged run is the run".
pub const JOURNAL_FILE: &str = ".mts3-commit";
/// The prefix of staged names.
pub const STAGED_PREFIX: &str = ".mts3-new-";
/// The journal's first line.
const JOURNAL_HEADER: &str = "mts3 run-folder commit 1";

/// The staging name of the run file `name` for the writer with process id `pid`.
pub fn staged_name(name: &str, pid: u32) -> String {
    format!("{STAGED_PREFIX}{pid}-{name}")
}

/// The run file's name if `name` is a staging name (`.mts3-new-DIGITS-NAME`, NAME a run file).
pub fn staged_target(name: &str) -> Option<&str> {
    let rest = name.strip_prefix(STAGED_PREFIX)?;
    let (pid, target) = rest.split_once('-')?;
    (!pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()) && is_run_file(target))
        .then_some(target)
}

/// Where a run writes its files: under staging names until [`RunFiles::commit`], then under
/// their own names.
#[derive(Debug)]
pub struct RunFiles {
    dir: PathBuf,
    /// The writer's process id while the run is staged.
    staged: Cell<Option<u32>>,
}

impl RunFiles {
    /// A run that writes `dir`'s files directly (a resumed run).
    pub fn direct(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            staged: Cell::new(None),
        }
    }

    /// A new run, staged beside what `dir` holds until it commits.
    pub fn staged(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            staged: Cell::new(Some(std::process::id())),
        }
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Whether the run is still staged.
    pub fn is_staged(&self) -> bool {
        self.staged.get().is_some()
    }

    /// The path the run writes its file `name` to now.
    pub fn path(&self, name: &str) -> PathBuf {
        match self.staged.get() {
            Some(pid) => self.dir.join(staged_name(name, pid)),
            None => self.dir.join(name),
        }
    }

    /// Swaps the staged run in for whatever the folder held (a no-op once committed). Call only
    /// while holding the folder's [`RunLock`].
    pub fn commit(&self) -> Result<()> {
        let Some(pid) = self.staged.get() else {
            return Ok(());
        };
        let mut names = Vec::new();
        for name in staged_files(&self.dir, Some(pid))? {
            names.push(name.1);
        }
        let mut journal = format!("{JOURNAL_HEADER}\n{pid}\n");
        for name in &names {
            journal.push_str(name);
            journal.push('\n');
        }
        // Not staged any more, whatever happens next: once the journal is there (even where its
        // write then failed, in the folder's sync after the rename) the staged files are the
        // run, and nothing may discard them.
        self.staged.set(None);
        let path = self.dir.join(JOURNAL_FILE);
        if let Err(e) = crate::atomic::write_atomic(&path, journal.as_bytes()) {
            if !path.is_file() {
                // No journal: the old run stays the run, and the staged files are leftovers.
                for name in &names {
                    let _ = mts3_data::atomic::remove_file(&self.dir.join(staged_name(name, pid)));
                }
            }
            return Err(e);
        }
        roll_forward(&self.dir)
    }

    /// Removes the staged files of a run that ends before it commits, so the folder is as it
    /// was (a no-op once committed).
    pub fn discard(&self) -> Result<()> {
        let Some(pid) = self.staged.take() else {
            return Ok(());
        };
        for (staged, _) in staged_files(&self.dir, Some(pid))? {
            remove(&self.dir.join(staged))?;
        }
        crate::atomic::sync_dir(&self.dir)
    }
}

/// The staged files in `dir` (of the writer `pid`, or of any): (staging name, run file name),
/// sorted by name.
pub(super) fn staged_files(dir: &Path, pid: Option<u32>) -> Result<Vec<(String, String)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(target) = staged_target(&name) else {
            continue;
        };
        let mine = pid.is_none_or(|pid| name.starts_with(&staged_name("", pid)));
        if mine && entry.path().is_file() {
            out.push((name.clone(), target.to_string()));
        }
    }
    out.sort();
    Ok(out)
}

fn remove(path: &Path) -> Result<()> {
    match mts3_data::atomic::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(path, e)),
        _ => Ok(()),
    }
}

/// The journal's writer and file names, or why it is unreadable.
fn read_journal(path: &Path) -> Result<(u32, Vec<String>)> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let bad = || {
        run_folder(
            path.parent().unwrap_or(Path::new(".")),
            format!(
                "{JOURNAL_FILE} is not a journal of this program's: remove it only if you know \
                 what replaced the run"
            ),
        )
    };
    let mut lines = text.lines();
    if lines.next() != Some(JOURNAL_HEADER) {
        return Err(bad());
    }
    let pid: u32 = lines.next().and_then(|l| l.parse().ok()).ok_or_else(bad)?;
    let names: Vec<String> = lines.map(str::to_string).collect();
    if names.iter().any(|n| !is_run_file(n)) {
        return Err(bad());
    }
    Ok((pid, names))
}

/// Completes the replacement whose journal `dir` holds (nothing when it holds none). Call only
/// while holding the folder's [`RunLock`].
pub(super) fn roll_forward(dir: &Path) -> Result<()> {
    let journal = dir.join(JOURNAL_FILE);
    if !journal.is_file() {
        return Ok(());
    }
    let (pid, names) = read_journal(&journal)?;
    let kept = |n: &str| names.iter().any(|k| k == n);
    // The old scores first: without them the folder no longer counts as a finished run.
    if !kept(EVAL_JSON) {
        remove(&dir.join(EVAL_JSON))?;
    }
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if is_run_file(&name) && !kept(&name) && entry.path().is_file() {
            remove(&entry.path())?;
        }
    }
    for name in &names {
        let staged = dir.join(staged_name(name, pid));
        if staged.is_file() {
            let target = dir.join(name);
            mts3_data::atomic::rename(&staged, &target).map_err(|e| Error::io(&target, e))?;
        }
    }
    crate::atomic::sync_dir(dir)?;
    remove(&journal)?;
    crate::atomic::sync_dir(dir)
}

/// Whether `dir` holds staged files of a new run: one in its first epoch, or killed in it.
pub fn is_starting(dir: &Path) -> bool {
    staged_files(dir, None).is_ok_and(|f| !f.is_empty())
}

/// Completes an interrupted replacement in `dir` for a reader: takes the folder's lock when
/// it is free, which rolls the journal forward ([`RunLock::acquire`]), and lets it go. Nothing
/// when `dir` holds no journal.
///
/// # Errors
/// When a live writer holds the lock in the middle of a replacement (it completes it itself in
/// a moment), or the roll-forward fails.
pub fn recover(dir: &Path) -> Result<()> {
    if !dir.join(JOURNAL_FILE).is_file() {
        return Ok(());
    }
    RunLock::acquire(dir).map(drop)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn staged_names_are_recognised_and_nothing_else() {
        assert_eq!(staged_name("metrics.csv", 7), ".mts3-new-7-metrics.csv");
        assert_eq!(
            staged_target(".mts3-new-12-checkpoint.safetensors"),
            Some("checkpoint.safetensors")
        );
        for name in [
            ".mts3-new-12-notes.txt",
            ".mts3-new--config.toml",
            ".mts3-new-1x-config.toml",
            "config.toml",
            ".mts3-tmp-12-config.toml",
        ] {
            assert_eq!(staged_target(name), None, "{name}");
        }
    }
}
