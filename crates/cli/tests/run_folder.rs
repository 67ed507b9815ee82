//! A run folder is a transaction: `mts3 train` never replaces a run unless told, a refused
//! command changes nothing on disk, one writer at a time (and a killed writer's lock and
//! temporary files do not outlive it), a loadable checkpoint while training runs, and a run name
//! cannot move the folder out of `runs/`.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Output, Stdio};
use std::time::{Duration, Instant};

use mts3::run_folder::{RunLock, RunState};

use crate::program;
use program::{TINY, assert_error, bin, run, stderr, tmp};

/// Every file in `dir` with its bytes, but the lock file (whose content is the last holder's
/// process id).
pub(crate) fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if p.is_file() && name != ".mts3.lock" {
            out.insert(name, std::fs::read(&p).unwrap());
        }
    }
    out
}

/// Asserts that `dir` holds exactly the files of `before`, byte for byte.
fn assert_unchanged(dir: &Path, before: &BTreeMap<String, Vec<u8>>, what: &str) {
    let now = snapshot(dir);
    let changed: Vec<&String> = before
        .keys()
        .chain(now.keys())
        .filter(|k| before.get(*k) != now.get(*k))
        .collect();
    assert!(changed.is_empty(), "{what}: {changed:?} changed");
}

/// [`TINY`] with `epochs` and `lr`, on one thread, without prediction figures.
pub(crate) fn tiny(epochs: usize, lr: f64) -> String {
    TINY.replace("epochs = 4\n", &format!("epochs = {epochs}\nlr = {lr}\n"))
        .replace("threads = 2", "threads = 1")
        .replace("bin_width = 10\n", "bin_width = 10\nplot_sequences = 0\n")
}

fn train(cfg: &Path, out: &Path, extra: &[&str]) -> Output {
    run(bin()
        .args(["train", "--quiet", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .args(extra))
}

#[test]
fn a_folder_that_holds_a_run_is_replaced_only_when_told_and_a_refusal_changes_nothing() {
    let dir = tmp("clobber");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, tiny(2, 0.003)).unwrap();
    let out = dir.join("run");

    let o = train(&cfg, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(RunState::of(&out).unwrap(), RunState::Finished);
    std::fs::write(out.join("notes.txt"), "the user's own file").unwrap();
    let before = snapshot(&out);

    // A finished run: refused, naming the folder and the option.
    let o = train(&cfg, &out, &[]);
    assert_error(&o, &["run folder", "holds a finished run", "--force"]);
    assert_unchanged(&out, &before, "a refused train");

    // A configuration refused by training: nothing written, even with --force.
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, tiny(2, -0.003)).unwrap();
    let o = train(&bad, &out, &["--force"]);
    assert!(!o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("lr"), "{}", stderr(&o));
    assert_unchanged(&out, &before, "a refused configuration");

    // The user's config file as the run's own: refused.
    let own = out.join("config.toml");
    let o = train(&own, &out, &["--force"]);
    assert_error(&o, &["config.toml", "rewrites"]);
    assert_unchanged(&out, &before, "a refused --config");

    // With --force: the run's files replaced, the user's file kept.
    let three = dir.join("three.toml");
    std::fs::write(&three, tiny(3, 0.003)).unwrap();
    let o = train(&three, &out, &["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let after = snapshot(&out);
    assert_eq!(after["notes.txt"], b"the user's own file");
    let metrics = String::from_utf8_lossy(&after["metrics.csv"]).into_owned();
    assert_eq!(
        metrics.lines().count(),
        4,
        "3 epochs of the new run: {metrics}"
    );
    assert!(String::from_utf8_lossy(&after["config.toml"]).contains("epochs = 3"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_stopped_run_keeps_a_loadable_checkpoint_and_is_resumed_not_replaced() {
    let dir = tmp("stopped");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, tiny(4, 0.003)).unwrap();
    let out = dir.join("run");
    let o = train(&cfg, &out, &["--stop-after", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(RunState::of(&out).unwrap(), RunState::Stopped { epochs: 2 });

    // The best model so far is on disk and scores; eval says the run is unfinished.
    let o = run(bin().args(["eval", "--checkpoint"]).arg(&out));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("unfinished") && stderr(&o).contains("mts3 resume"),
        "{}",
        stderr(&o)
    );
    mts3::Model::load(&out.join("checkpoint.safetensors")).expect("a loadable checkpoint");

    // `train` again is refused with the way to continue.
    let before = snapshot(&out);
    let o = train(&cfg, &out, &[]);
    assert_error(&o, &["stopped after 2 epochs", "mts3 resume"]);
    assert_unchanged(&out, &before, "a refused train");

    // Without a checkpoint (say, deleted), eval points to resume instead of "no such file".
    std::fs::remove_file(out.join("checkpoint.safetensors")).unwrap();
    let o = run(bin().args(["eval", "--checkpoint"]).arg(&out));
    assert_error(&o, &["does not exist yet", "unfinished", "mts3 resume"]);
    let o = run(bin().arg("resume").arg(&out).arg("--quiet"));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(RunState::of(&out).unwrap(), RunState::Finished);
    let o = run(bin().arg("resume").arg(&out).arg("--quiet"));
    assert_error(&o, &["finished run", "nothing to resume"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn one_writer_at_a_time_and_a_killed_writer_leaves_no_lock_nor_temp_files() {
    let dir = tmp("lock");
    let cfg = dir.join("long.toml");
    std::fs::write(&cfg, tiny(100_000, 0.003)).unwrap();
    let out = dir.join("run");
    let mut first = bin()
        .args(["train", "--quiet", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The lock file holds the writer's process id once the lock is taken; wait for its first
    // epoch too, so that the kill below leaves a resumable run.
    let pid = first.id().to_string();
    let start = Instant::now();
    while !(std::fs::read_to_string(out.join(".mts3.lock")).is_ok_and(|s| s == pid)
        && out.join("train-state.safetensors").is_file())
    {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "the first writer did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = run(bin().arg("resume").arg(&out).arg("--quiet"));
    assert_error(&o, &["in use by another mts3", &format!("process {pid}")]);
    let o = train(&cfg, &out, &["--force"]);
    assert_error(&o, &["in use by another mts3"]);

    first.kill().unwrap();
    first.wait().unwrap();
    // What a write killed before its rename leaves behind, and a user's hidden file of a
    // similar name, which is not the program's to remove.
    std::fs::write(out.join(".mts3-tmp-4242-metrics.csv"), "half a file").unwrap();
    std::fs::write(out.join(".notes.tmp42"), "mine").unwrap();
    let short = dir.join("short.toml");
    std::fs::write(&short, tiny(1, 0.003)).unwrap();
    let o = train(&short, &out, &["--force"]);
    assert!(
        o.status.success(),
        "the lock outlived its writer: {}",
        stderr(&o)
    );
    assert!(
        !out.join(".mts3-tmp-4242-metrics.csv").exists(),
        "a stale temporary file was kept"
    );
    assert_eq!(
        std::fs::read_to_string(out.join(".notes.tmp42")).unwrap(),
        "mine",
        "the clean-up removed a user's file"
    );

    // In one process too: a second lock of the same folder is refused while the first lives.
    let held = RunLock::acquire(&out).unwrap();
    let again = RunLock::acquire(&out).unwrap_err().to_string();
    assert!(again.contains("in use"), "{again}");
    drop(held);
    RunLock::acquire(&out).expect("released when dropped");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_name_cannot_move_the_folder_out_of_runs() {
    let dir = tmp("name");
    let work = dir.join("work");
    std::fs::create_dir_all(&work).unwrap();
    for name in ["../escaped", "/tmp/mts3-escaped-abs", "a/b", ".hidden"] {
        let text = tiny(1, 0.003).replace("name = \"tiny\"", &format!("name = {name:?}"));
        std::fs::write(work.join("cfg.toml"), text).unwrap();
        let o = run(bin()
            .current_dir(&work)
            .args(["train", "--quiet", "--config", "cfg.toml"]));
        assert_error(&o, &["name", "plain folder name", "--out"]);
    }
    assert!(!dir.join("escaped").exists());
    assert!(!Path::new("/tmp/mts3-escaped-abs").exists());
    assert!(
        !work.join("runs").exists(),
        "a refused name created a folder"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_whose_figures_failed_is_not_finished_and_resume_finishes_it() {
    let dir = tmp("figures-failed");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, tiny(2, 0.003)).unwrap();
    let out = dir.join("run");
    // A folder where the training figure must go: its write fails after the scoring, as a
    // full disk while plotting would.
    std::fs::create_dir_all(out.join("training.png")).unwrap();
    let failed_at_the_figure = |o: &Output| {
        let err = stderr(o);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        let last = err.lines().rfind(|l| !l.trim().is_empty()).unwrap_or("");
        assert!(
            last.starts_with("error: ") && last.contains("training"),
            "{err}"
        );
    };
    let o = train(&cfg, &out, &[]);
    failed_at_the_figure(&o);
    assert!(out.join("checkpoint.safetensors").is_file());
    assert!(
        !out.join("eval.json").exists(),
        "scores were written before the figures: the folder would count as finished"
    );
    assert!(matches!(
        RunState::of(&out).unwrap(),
        RunState::Stopped { epochs: 2 }
    ));
    let o = run(bin().arg("resume").arg(&out).arg("--quiet"));
    failed_at_the_figure(&o);
    // The obstacle gone, `resume` scores and draws it without training again.
    std::fs::remove_dir(out.join("training.png")).unwrap();
    let metrics = std::fs::read(out.join("metrics.csv")).unwrap();
    let o = run(bin().arg("resume").arg(&out).arg("--quiet"));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(RunState::of(&out).unwrap(), RunState::Finished);
    assert!(out.join("training.png").is_file() && out.join("eval.json").is_file());
    assert_eq!(std::fs::read(out.join("metrics.csv")).unwrap(), metrics);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_journal_that_is_not_the_programs_is_refused_and_nothing_changes() {
    let dir = tmp("foreign-journal");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, tiny(2, 0.003)).unwrap();
    let out = dir.join("run");
    let o = train(&cfg, &out, &["--stop-after", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::write(out.join(".mts3-commit"), "something of the user's\n").unwrap();
    let before = snapshot(&out);
    let o = run(bin().arg("resume").arg(&out).arg("--quiet"));
    assert_error(&o, &[".mts3-commit", "not a journal of this program's"]);
    assert_unchanged(&out, &before, "a refused resume");
    let o = run(bin().args(["eval", "--checkpoint"]).arg(&out));
    assert_error(&o, &[".mts3-commit"]);
    assert_unchanged(&out, &before, "a refused eval");
    let _ = std::fs::remove_dir_all(&dir);
}
