//! The `mts3` program as the tests drive it: the binary, a fresh folder per test, its output, and
//! the check of a failure (one `error:` line, exit 1, no panic). Shared by the test files that run
//! the program; each uses what it needs.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

/// The `mts3` binary of this build.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mts3"))
}

/// A fresh, empty folder for the test `name` (unique per test process).
pub fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mts3-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `cmd` to its end.
pub fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("the mts3 binary runs")
}

/// `mts3 train --quiet --config CFG --out OUT EXTRA…`, run to its end.
pub fn train_quiet(cfg: &std::path::Path, out: &std::path::Path, extra: &[&str]) -> Output {
    run(bin()
        .args(["train", "--quiet", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .args(extra))
}

/// What the program wrote to stderr.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts a failure with exactly one `error:` line that contains every `needle`.
pub fn assert_error(o: &Output, needles: &[&str]) {
    let err = stderr(o);
    assert!(
        !o.status.success(),
        "expected failure, got success; stderr: {err}"
    );
    assert_eq!(o.status.code(), Some(1), "exit code; stderr: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one line expected: {err}");
    assert!(lines[0].starts_with("error: "), "{err}");
    for n in needles {
        assert!(lines[0].contains(n), "`{n}` missing in: {err}");
    }
}

/// A tiny two-level config on the switching linear system (seconds in the dev profile).
pub const TINY: &str = r#"
name = "tiny"

[data]
simulator = "switching-lds"
trajectories = 12
trajectory_steps = 200
seq_len = 60
window_stride = 30
validation = 0.2
test = 0.2

[model]
latent = 4
strides = [15]
encoder_hidden = 8
control_hidden = 8
abstract_hidden = 8
decoder_hidden = 8

[train]
epochs = 4
batch_size = 8
threads = 2

[eval]
bin_width = 10
"#;
