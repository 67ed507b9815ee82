//! Fault injection at every file operation of a run folder, for the tests that prove a run
//! folder is a transaction (`crates/cli/tests/faults.rs`, docs/run-folders.md "Fault
//! injection").
//!
//! Every operation the program makes on a run folder (create, write, fsync, rename, remove,
//! folder sync, folder creation) passes [`point`] first. With the environment variable
//! [`ENV_VAR`] unset — always, outside those tests — it is one relaxed atomic load. Set, it
//! counts the operations of the process and
//!
//! - `log=PATH` appends `N OP PATH` for each one to `PATH` (how the tests enumerate them);
//! - `at=N,kind=io|full|crash` makes the `N`-th one (from 1) fail instead: `io` with an I/O
//!   error, `full` with "No space left on device" (ENOSPC), `crash` by ending the process on the
//!   spot (`abort`: no destructor, no flush, as `kill -9` leaves it).
//!
//! A runtime switch rather than a build feature, as Git's `GIT_TEST_*` variables are: the tests
//! then exercise the very binary users run, and no second build of the workspace is needed. An
//! unreadable value injects nothing.

use std::io::Write;
use std::path::Path;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

/// The environment variable that switches fault injection on (see the module's doc).
pub const ENV_VAR: &str = "MTS3_FAULT_INJECTION";

/// A file operation on a run folder: where a fault can be injected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileOp {
    /// A file is created or opened for writing.
    Create,
    /// Bytes are written to a file.
    Write,
    /// A file's bytes are synced to the disk.
    Fsync,
    /// A file is renamed (over its target).
    Rename,
    /// A file is removed.
    Remove,
    /// A folder is synced, so that renames and removals in it survive a power loss.
    SyncDir,
    /// A folder is created.
    CreateDir,
}

impl FileOp {
    /// The operation's name in the log.
    pub fn name(self) -> &'static str {
        match self {
            Self::Create => "create",
            Self::Write => "write",
            Self::Fsync => "fsync",
            Self::Rename => "rename",
            Self::Remove => "remove",
            Self::SyncDir => "syncdir",
            Self::CreateDir => "createdir",
        }
    }
}

/// How the chosen operation fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// An I/O error.
    Io,
    /// The disk is full (ENOSPC).
    Full,
    /// The process ends on the spot.
    Crash,
}

#[derive(Debug, Default)]
struct Plan {
    log: Option<std::path::PathBuf>,
    at: Option<(u64, Fault)>,
}

/// The plan read from [`ENV_VAR`]: `None` when it is unset or injects nothing.
fn plan() -> Option<&'static Plan> {
    static PLAN: OnceLock<Option<Plan>> = OnceLock::new();
    PLAN.get_or_init(|| parse(&std::env::var(ENV_VAR).ok()?))
        .as_ref()
}

/// `log=PATH`, `at=N`, `kind=KIND`, comma-separated; `None` when malformed or empty.
fn parse(value: &str) -> Option<Plan> {
    let mut plan = Plan::default();
    let (mut at, mut kind) = (None, None);
    for part in value.split(',').filter(|p| !p.is_empty()) {
        match part.split_once('=')? {
            ("log", path) if !path.is_empty() => plan.log = Some(path.into()),
            ("at", n) => at = Some(n.parse::<u64>().ok().filter(|&n| n > 0)?),
            ("kind", "io") => kind = Some(Fault::Io),
            ("kind", "full") => kind = Some(Fault::Full),
            ("kind", "crash") => kind = Some(Fault::Crash),
            _ => return None,
        }
    }
    match (at, kind) {
        (Some(n), Some(k)) => plan.at = Some((n, k)),
        (None, None) => {}
        _ => return None,
    }
    (plan.log.is_some() || plan.at.is_some()).then_some(plan)
}

/// Counts the file operation `op` on `path`, and fails it where [`ENV_VAR`] says so.
///
/// # Errors
/// The injected fault: an I/O error, or ENOSPC (a `crash` never returns).
pub fn point(op: FileOp, path: &Path) -> std::io::Result<()> {
    let Some(plan) = plan() else {
        return Ok(());
    };
    static COUNT: AtomicU64 = AtomicU64::new(0);
    let n = COUNT.fetch_add(1, Ordering::Relaxed) + 1;
    if let Some(log) = &plan.log {
        // Appended without a sync: a crash ends the process, not the kernel, so the line stays.
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
        {
            let _ = writeln!(f, "{n} {} {}", op.name(), path.display());
        }
    }
    match plan.at {
        Some((at, fault)) if at == n => match fault {
            Fault::Io => Err(std::io::Error::other(format!(
                "injected I/O error at file operation {n} ({})",
                op.name()
            ))),
            // ENOSPC, so that the message is the operating system's own.
            Fault::Full => Err(std::io::Error::from_raw_os_error(28)),
            Fault::Crash => std::process::abort(),
        },
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_are_read_and_malformed_ones_inject_nothing() {
        let p = parse("at=3,kind=full,log=/tmp/x").unwrap();
        assert_eq!(p.at, Some((3, Fault::Full)));
        assert_eq!(p.log.as_deref(), Some(Path::new("/tmp/x")));
        assert!(parse("log=/tmp/y").unwrap().at.is_none());
        for bad in [
            "",
            "at=0,kind=io",
            "at=3",
            "kind=io",
            "at=x,kind=io",
            "at=1,kind=boom",
            "x",
        ] {
            assert!(parse(bad).is_none(), "{bad}");
        }
    }
}
