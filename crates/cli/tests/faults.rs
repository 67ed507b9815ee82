//! Fault injection at every file operation of a run folder (docs/run-folders.md, "Fault
//! injection"): a training into a new folder, a `--force` over a finished run, a `resume` of a
//! stopped one and an `eval --json`, each made to fail at each of its file operations in turn
//! (`MTS3_FAULT_INJECTION`, `mts3_data::atomic::fault`): with an I/O error, with a full disk
//! (where a disk can be full: create, write, fsync, rename, folder creation), and by a crash of
//! the process on the spot. After each, the folder must be in a documented state, the user's
//! file untouched, and the documented next command must finish the run, with the checkpoint
//! bytes of an uninterrupted run. `--force` must leave the old run or the new one, never neither.
//!
//! The test prints the number of injection points it ran (`cargo test -- --nocapture`).

use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mts3::run_folder::RunState;

use crate::program::{bin, run, stderr, tmp};
use crate::run_folder::{snapshot, tiny};

const NOTES: &[u8] = b"the user's own notes";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fault {
    Io,
    Full,
    Crash,
}

impl Fault {
    fn name(self) -> &'static str {
        match self {
            Self::Io => "io",
            Self::Full => "full",
            Self::Crash => "crash",
        }
    }
}

/// What the scenarios share: the configs, the reference run's checkpoint and the templates.
struct Bench {
    root: PathBuf,
    /// The run every scenario makes (2 epochs).
    cfg: PathBuf,
    /// The checkpoint of `cfg`'s run, uninterrupted.
    reference: Vec<u8>,
}

impl Bench {
    fn new(name: &str) -> Self {
        let root = tmp(name);
        let cfg = root.join("tiny.toml");
        std::fs::write(&cfg, tiny(2, 0.003)).unwrap();
        let reference_dir = root.join("reference");
        let o = train(&cfg, &reference_dir, &[]);
        assert!(o.status.success(), "{}", stderr(&o));
        let reference = std::fs::read(reference_dir.join("checkpoint.safetensors")).unwrap();
        Self {
            root,
            cfg,
            reference,
        }
    }

    /// A fresh copy of the folder `template` (absent when `None`) for case `case`.
    fn case(&self, template: Option<&Path>, case: &str) -> PathBuf {
        let dir = self.root.join(case);
        let _ = std::fs::remove_dir_all(&dir);
        if let Some(t) = template {
            std::fs::create_dir_all(&dir).unwrap();
            for e in std::fs::read_dir(t).unwrap() {
                let p = e.unwrap().path();
                std::fs::copy(&p, dir.join(p.file_name().unwrap())).unwrap();
            }
        }
        dir
    }
}

fn train(cfg: &Path, out: &Path, extra: &[&str]) -> Output {
    run(bin()
        .args(["train", "--quiet", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .args(extra))
}

fn resume(dir: &Path) -> Output {
    run(bin().arg("resume").arg(dir).arg("--quiet"))
}

/// The file operations `cmd` makes, as `(op, path)`, from a run with the log on.
fn operations(cmd: &mut Command, log: &Path) -> Vec<(String, String)> {
    let _ = std::fs::remove_file(log);
    let o = run(cmd.env("MTS3_FAULT_INJECTION", format!("log={}", log.display())));
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(log).unwrap_or_default();
    text.lines()
        .map(|l| {
            let mut parts = l.splitn(3, ' ');
            let _n = parts.next();
            let op = parts.next().unwrap_or_default().to_string();
            (op, parts.next().unwrap_or_default().to_string())
        })
        .collect()
}

/// The faults to inject at an operation: a full disk only where a disk can be full.
fn faults_at(op: &str) -> &'static [Fault] {
    match op {
        "create" | "write" | "fsync" | "rename" | "createdir" => {
            &[Fault::Io, Fault::Full, Fault::Crash]
        }
        _ => &[Fault::Io, Fault::Crash],
    }
}

/// Runs `cmd` with `fault` at operation `at`, and checks how it ended: a crash by its signal;
/// an injected error as exit 1 with one `error:` line (naming the full disk for `full`), or as
/// a success where the program could go on without the operation. Returns whether it failed.
fn inject(cmd: &mut Command, at: usize, fault: Fault, what: &str) -> bool {
    let o = run(cmd.env(
        "MTS3_FAULT_INJECTION",
        format!("at={at},kind={}", fault.name()),
    ));
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "{what}: panic: {err}");
    match fault {
        Fault::Crash => {
            assert_eq!(o.status.signal(), Some(6), "{what}: not the crash: {err}");
            true
        }
        Fault::Io | Fault::Full if o.status.success() => false,
        Fault::Io | Fault::Full => {
            assert_eq!(o.status.code(), Some(1), "{what}: exit code: {err}");
            let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error: ")).collect();
            assert_eq!(errors.len(), 1, "{what}: one error line: {err}");
            if fault == Fault::Full {
                assert!(
                    errors[0].contains("No space left on device"),
                    "{what}: {err}"
                );
            }
            true
        }
    }
}

/// Files of this program's own making that the next writer removes.
fn leftovers(dir: &Path) -> Vec<String> {
    snapshot(dir)
        .into_keys()
        .filter(|n| {
            n.starts_with(".mts3-tmp-") || n.starts_with(".mts3-new-") || n == ".mts3-commit"
        })
        .collect()
}

/// Finishes the run in `dir` with the command docs/run-folders.md names for its state, and
/// checks that it ends as the uninterrupted run did, the user's notes (where given) kept.
/// `again` is the command that started it, for a folder left as it was before it (`as_before`)
/// or without a run.
fn finish(
    bench: &Bench,
    dir: &Path,
    again: &mut Command,
    as_before: bool,
    notes: bool,
    what: &str,
) {
    let state = RunState::of(dir).unwrap();
    let o = match state {
        _ if as_before => Some(run(again)),
        RunState::Finished => None,
        RunState::Stopped { .. } | RunState::Replacing => Some(resume(dir)),
        RunState::Empty => Some(run(again)),
        RunState::Partial => panic!("{what}: an undocumented state: {:?}", snapshot(dir).keys()),
    };
    if let Some(o) = o {
        assert!(
            o.status.success(),
            "{what}: finishing {state:?}: {}",
            stderr(&o)
        );
    }
    assert_eq!(RunState::of(dir).unwrap(), RunState::Finished, "{what}");
    let files = snapshot(dir);
    assert!(
        files["checkpoint.safetensors"] == bench.reference,
        "{what}: finished from {state:?}, not the uninterrupted run's checkpoint"
    );
    if notes {
        assert_eq!(
            files.get("notes.txt").map(Vec::as_slice),
            Some(NOTES),
            "{what}"
        );
    }
    if as_before || state != RunState::Finished {
        assert!(leftovers(dir).is_empty(), "{what}: {:?}", leftovers(dir));
    }
}

/// Every operation of `make()`'s command, every fault: `check` judges the folder after the
/// fault (the documented states; true where the folder is as it was before the command), then
/// `finish` completes it. Returns the injection points run.
fn every_point(
    bench: &Bench,
    name: &str,
    template: Option<&Path>,
    make: &dyn Fn(&Path) -> Command,
    check: &dyn Fn(&Path, &str) -> bool,
    notes: bool,
) -> usize {
    let probe = bench.case(template, &format!("{name}-log"));
    let ops = operations(&mut make(&probe), &bench.root.join(format!("{name}.log")));
    assert!(ops.len() > 5, "{name}: {} operations logged", ops.len());
    let mut points = 0;
    for (i, (op, path)) in ops.iter().enumerate() {
        for &fault in faults_at(op) {
            let at = i + 1;
            let what = format!("{name}: {} at operation {at} ({op} {path})", fault.name());
            let dir = bench.case(template, &format!("{name}-case"));
            inject(&mut make(&dir), at, fault, &what);
            if notes {
                assert_eq!(
                    std::fs::read(dir.join("notes.txt")).unwrap(),
                    NOTES,
                    "{what}"
                );
            }
            let as_before = check(&dir, &what);
            finish(bench, &dir, &mut make(&dir), as_before, notes, &what);
            points += 1;
        }
    }
    eprintln!(
        "{name}: {} file operations, {points} injection points",
        ops.len()
    );
    points
}

#[test]
fn a_new_run_under_a_fault_at_every_file_operation_is_finished_by_the_documented_command() {
    let bench = Bench::new("faults-train");
    let make = |dir: &Path| {
        let mut c = bin();
        c.args(["train", "--quiet", "--config"])
            .arg(&bench.cfg)
            .arg("--out")
            .arg(dir);
        c
    };
    // Killed before its first checkpoint, a new run leaves nothing of itself but the lock and
    // staged leftovers: the folder counts as empty, and the same command starts it again.
    let check = |dir: &Path, what: &str| {
        let state = RunState::of(dir).unwrap();
        assert!(
            matches!(
                state,
                RunState::Empty
                    | RunState::Stopped { .. }
                    | RunState::Replacing
                    | RunState::Finished
            ),
            "{what}: {state:?}"
        );
        false
    };
    let points = every_point(&bench, "train", None, &make, &check, false);
    assert!(points > 100, "{points}");
    let _ = std::fs::remove_dir_all(&bench.root);
}

#[test]
fn force_under_a_fault_at_every_file_operation_leaves_the_old_run_or_the_new_never_neither() {
    let bench = Bench::new("faults-force");
    // The old run: another configuration (3 epochs, another rate), finished, with the user's
    // notes beside it.
    let old_cfg = bench.root.join("old.toml");
    std::fs::write(&old_cfg, tiny(3, 0.001)).unwrap();
    let old = bench.root.join("old");
    let o = train(&old_cfg, &old, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::write(old.join("notes.txt"), NOTES).unwrap();
    let old_files: BTreeMap<String, Vec<u8>> = snapshot(&old);
    assert!(old_files["checkpoint.safetensors"] != bench.reference);

    let make = |dir: &Path| {
        let mut c = bin();
        c.args(["train", "--quiet", "--force", "--config"])
            .arg(&bench.cfg)
            .arg("--out")
            .arg(dir);
        c
    };
    let check = |dir: &Path, what: &str| {
        let state = RunState::of(dir).unwrap();
        let now = snapshot(dir);
        // The old run intact: every one of its files, byte for byte (the leftovers aside).
        let old_intact = state == RunState::Finished
            && old_files
                .iter()
                .all(|(name, bytes)| now.get(name) == Some(bytes));
        // The new one: begun (stopped after an epoch, or committed and being swapped in), or
        // finished with the new checkpoint.
        let new = match state {
            RunState::Stopped { epochs } => epochs >= 1,
            RunState::Replacing => true,
            RunState::Finished => now["checkpoint.safetensors"] == bench.reference,
            RunState::Empty | RunState::Partial => false,
        };
        assert!(
            old_intact || new,
            "{what}: neither run: {state:?} {:?}",
            now.keys()
        );
        if old_intact {
            // Loadable as it was: eval scores it.
            let o = run(bin().args(["eval", "--checkpoint"]).arg(dir));
            assert!(o.status.success(), "{what}: the old run: {}", stderr(&o));
        }
        if state == RunState::Replacing {
            // A reader completes the swap (the folder is unlocked), and scores the new run.
            let o = run(bin().args(["eval", "--checkpoint"]).arg(dir));
            assert!(
                o.status.success(),
                "{what}: eval of the swap: {}",
                stderr(&o)
            );
            let after = RunState::of(dir).unwrap();
            assert!(
                matches!(after, RunState::Stopped { epochs } if epochs >= 1),
                "{what}: {after:?}"
            );
        }
        old_intact
    };
    let points = every_point(&bench, "force", Some(&old), &make, &check, true);
    assert!(points > 100, "{points}");
    let _ = std::fs::remove_dir_all(&bench.root);
}

#[test]
fn resume_under_a_fault_at_every_file_operation_is_finished_by_resume() {
    let bench = Bench::new("faults-resume");
    let stopped = bench.root.join("stopped");
    let o = train(&bench.cfg, &stopped, &["--stop-after", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::write(stopped.join("notes.txt"), NOTES).unwrap();
    let make = |dir: &Path| {
        let mut c = bin();
        c.arg("resume").arg(dir).arg("--quiet");
        c
    };
    let check = |dir: &Path, what: &str| {
        let state = RunState::of(dir).unwrap();
        assert!(
            matches!(state, RunState::Stopped { epochs } if epochs >= 1)
                || state == RunState::Finished,
            "{what}: {state:?}"
        );
        false
    };
    let points = every_point(&bench, "resume", Some(&stopped), &make, &check, true);
    assert!(points > 40, "{points}");
    let _ = std::fs::remove_dir_all(&bench.root);
}

#[test]
fn eval_json_under_a_fault_at_every_file_operation_changes_nothing_of_the_run() {
    let bench = Bench::new("faults-eval");
    let finished = bench.root.join("reference");
    let before = snapshot(&finished);
    let out = bench.root.join("scores.json");
    let eval = || {
        let mut c = bin();
        c.args(["eval", "--checkpoint"])
            .arg(&finished)
            .arg("--json")
            .arg(&out);
        c
    };
    let o = run(&mut eval());
    assert!(o.status.success(), "{}", stderr(&o));
    let scores = std::fs::read(&out).unwrap();
    std::fs::write(&out, b"the user's earlier scores").unwrap();
    let ops = operations(&mut eval(), &bench.root.join("eval.log"));
    std::fs::write(&out, b"the user's earlier scores").unwrap();
    let mut points = 0;
    for (i, (op, path)) in ops.iter().enumerate() {
        for &fault in faults_at(op) {
            let what = format!(
                "eval: {} at operation {} ({op} {path})",
                fault.name(),
                i + 1
            );
            inject(&mut eval(), i + 1, fault, &what);
            assert_eq!(
                snapshot(&finished),
                before,
                "{what}: the run folder changed"
            );
            // The scores file is the earlier one or the new one, whole.
            let now = std::fs::read(&out).unwrap();
            assert!(
                now == scores || now == b"the user's earlier scores",
                "{what}"
            );
            std::fs::write(&out, b"the user's earlier scores").unwrap();
            points += 1;
        }
    }
    eprintln!(
        "eval: {} file operations, {points} injection points",
        ops.len()
    );
    assert!(points >= 10, "{points}");
    let _ = std::fs::remove_dir_all(&bench.root);
}
