//! Every flag either applies or is refused naming the conflict, an empty path is no path, and a
//! closed standard output ends the program quietly.

use std::io::Read as _;
use std::process::Stdio;

use crate::program;
use program::{TINY, assert_error, bin, run, tmp};

#[test]
fn kind_and_data_beside_a_config_are_refused_not_ignored() {
    let dir = tmp("flags-config");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    for extra in [["--kind", "lstm"], ["--data", "elsewhere"]] {
        let out = dir.join("run");
        let o = run(bin()
            .args(["train", "--quiet", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .args(extra));
        let err = program::stderr(&o);
        // clap's usage error: exit 2, naming both flags.
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains(extra[0]) && err.contains("--config"), "{err}");
        assert!(!out.exists(), "{extra:?}: a refused command wrote the run");
    }
}

#[test]
fn an_empty_path_is_refused_by_its_key() {
    let dir = tmp("flags-empty");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, format!("{TINY}\n[run]\nout = \"\"\n")).unwrap();
    let o = run(bin().args(["train", "--quiet", "--config"]).arg(&cfg));
    assert_error(&o, &["[run] out = \"\"", "empty path"]);
    // Nothing but the config in its folder: the run did not land beside it.
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["tiny.toml"], "{names:?}");
    let with_split = TINY.replace("[data]\n", "[data]\nsplit = \"\"\n");
    std::fs::write(&cfg, with_split).unwrap();
    let o = run(bin().args(["train", "--quiet", "--config"]).arg(&cfg));
    assert_error(&o, &["[data] split = \"\"", "empty path"]);
}

#[test]
fn a_closed_standard_output_ends_quietly() {
    let dir = tmp("flags-pipe");
    let plan = dir.join("plan");
    let mut child = bin()
        .args(["reproduce", "--only", "switching-lds", "--only", "mts3"])
        .args(["--only", "models", "--plan-only"])
        .arg(&plan)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The reader goes away before the program prints, as `head` does after its lines.
    drop(child.stdout.take());
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    let status = child.wait().unwrap();
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(status.code(), Some(0), "{err}");
    assert!(
        plan.join("plan.json").is_file(),
        "the work was done before the print"
    );
}

#[test]
fn a_diverging_first_epoch_names_the_learning_rate_and_leaves_no_run() {
    let dir = tmp("flags-lr");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, TINY.replace("epochs = 4\n", "epochs = 4\nlr = 1e6\n")).unwrap();
    let out = dir.join("run");
    let o = program::train_quiet(&cfg, &out, &[]);
    let err = program::stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let last = err.lines().rfind(|l| !l.trim().is_empty()).unwrap_or("");
    assert!(last.starts_with("error: training diverged"), "{err}");
    assert!(
        last.contains("in epoch 1") && last.contains("[train] lr = 1000000"),
        "{err}"
    );
    assert!(
        !last.contains("custom operation"),
        "an internal name: {err}"
    );
    // Nothing of the failed run is left: the same command, mended, needs no --force.
    assert_eq!(
        mts3::run_folder::RunState::of(&out).unwrap(),
        mts3::run_folder::RunState::Empty
    );
}

#[test]
fn zero_context_windows_is_refused_and_says_what_zero_would_mean() {
    let dir = tmp("flags-zero");
    let cfg = dir.join("tiny.toml");
    std::fs::write(
        &cfg,
        TINY.replace("epochs = 4\n", "epochs = 4\ncontext_windows = 0\n"),
    )
    .unwrap();
    let o = program::train_quiet(&cfg, &dir.join("run"), &[]);
    assert_error(
        &o,
        &["context_windows", "observe nothing", "leave the key out"],
    );
}

#[test]
fn a_size_error_names_the_key_that_makes_the_size() {
    let dir = tmp("flags-size");
    let cfg = dir.join("tiny.toml");
    // A multiple of the stride 15, so that only its size is wrong.
    std::fs::write(&cfg, TINY.replace("seq_len = 60", "seq_len = 999999999990")).unwrap();
    let o = program::train_quiet(&cfg, &dir.join("run"), &[]);
    assert_error(&o, &["[data] seq_len = 999999999990", "would need"]);
    assert!(!program::stderr(&o).contains("abstract_hidden"));
}

#[test]
fn eval_options_of_zero_are_refused_by_the_option_as_typed() {
    // Refused before the checkpoint is read: no trained run needed.
    for (flags, named) in [
        (&["--context-windows", "0"][..], "--context-windows 0"),
        (&["--context-steps", "0"][..], "--context-steps 0"),
        (&["--bin-width", "0"][..], "--bin-width 0"),
        (&["--long-horizon", "--windows", "0"][..], "--windows 0"),
    ] {
        let o = run(bin()
            .args(["eval", "--checkpoint", "/nonexistent/run"])
            .args(flags));
        assert_error(&o, &[named, "at least 1"]);
    }
}

#[test]
fn compare_notes_an_unfinished_run_as_eval_does() {
    let dir = tmp("flags-compare");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let out = dir.join("run");
    let o = program::train_quiet(&cfg, &out, &["--stop-after", "1"]);
    assert!(o.status.success(), "{}", program::stderr(&o));
    let o = run(bin()
        .arg("compare")
        .arg(&out)
        .arg("--out")
        .arg(dir.join("cmp"))
        .arg("--no-plots"));
    let err = program::stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("unfinished (1 epoch(s) so far)"), "{err}");
}

#[test]
fn config_prints_what_train_would_use_and_seq_len_overrides_it() {
    let o = run(bin().args([
        "config",
        "--preset",
        "switching-lds",
        "--kind",
        "gru",
        "--seq-len",
        "120",
    ]));
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{}", program::stderr(&o));
    let cfg: mts3::RunConfig = mts3::RunConfig::from_toml(&text, std::path::Path::new("")).unwrap();
    assert_eq!(cfg.data.seq_len, 120);
    assert!(text.contains("kind = \"gru\""), "{text}");
    // A window length the model cannot take is refused by the flag, before anything runs.
    let o = run(bin().args(["config", "--preset", "switching-lds", "--seq-len", "7"]));
    assert_error(&o, &["--seq-len 7"]);
    let dir = tmp("flags-seq-len");
    let o = run(bin()
        .args([
            "train",
            "--quiet",
            "--preset",
            "switching-lds",
            "--seq-len",
            "0",
            "--out",
        ])
        .arg(dir.join("run")));
    assert_error(&o, &["--seq-len 0", "at least 1"]);
}

/// `mts3 train --quiet --config CFG --out OUT`.
fn train(cfg: &std::path::Path, out: &std::path::Path) -> std::process::Output {
    run(bin()
        .args(["train", "--quiet", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out))
}

/// Each `(keys, needles)` of `cases`, written into section `section` of the tiny config, is
/// refused in one line holding every needle, and the refused run writes no folder.
fn refused_by_key(name: &str, section: &str, cases: &[(&str, &[&str])]) {
    let dir = tmp(name);
    let cfg = dir.join("tiny.toml");
    for (keys, needles) in cases {
        std::fs::write(&cfg, TINY.replace(section, &format!("{section}{keys}"))).unwrap();
        let out = dir.join("run");
        assert_error(&train(&cfg, &out), needles);
        assert!(!out.exists(), "{keys}: a refused config wrote the run");
    }
}

#[test]
fn a_stable_projection_without_stable_transitions_or_of_no_kind_is_refused_by_its_key() {
    refused_by_key(
        "flags-projection",
        "[model]\n",
        &[
            (
                "stable_transitions = false\nstable_projection = \"clip_eigenvalues\"\n",
                &["stable_projection", "needs stable_transitions = true"],
            ),
            (
                "stable_projection = \"clip\"\n",
                &["unknown variant `clip`", "stable_projection"],
            ),
        ],
    );
}

/// `patience_fraction` outside `[0, 1)`, or without a patience to grow, is refused in one line
/// naming the key, before the run folder is written.
#[test]
fn a_patience_fraction_out_of_range_or_without_patience_is_refused_by_its_key() {
    refused_by_key(
        "flags-patience-fraction",
        "[train]\n",
        &[
            (
                "patience = 20\npatience_fraction = 1.0\n",
                &["patience_fraction", "must be in [0, 1)"],
            ),
            (
                "patience_fraction = 0.5\n",
                &["patience_fraction", "needs patience ≥ 1"],
            ),
        ],
    );
}

/// The learning-rate decay's keys come together or not at all, each refusal in one line naming
/// the key before the run folder is written; a run with them logs each epoch's rate in
/// `metrics.csv`, `[train] lr` first and never below `lr_min`.
#[test]
fn a_learning_rate_decay_is_refused_by_its_key_unless_whole_and_logged_per_epoch() {
    refused_by_key(
        "flags-lr-decay",
        "[train]\n",
        &[
            (
                "lr_decay = 1.0\nlr_decay_patience = 5\nlr_min = 1e-4\n",
                &["lr_decay", "must be in [0, 1)"],
            ),
            (
                "lr_decay = 0.5\nlr_min = 1e-4\n",
                &["lr_decay_patience", "must be at least 1"],
            ),
            (
                "lr_decay = 0.5\nlr_decay_patience = 5\n",
                &["lr_min", "below lr = 0.003"],
            ),
            ("lr_min = 1e-4\n", &["lr_min", "needs lr_decay"]),
        ],
    );
    let dir = tmp("flags-lr-decay-run");
    let cfg = dir.join("tiny.toml");
    let keys = "lr = 0.01\nlr_decay = 0.5\nlr_decay_patience = 1\nlr_min = 0.0025\n";
    std::fs::write(&cfg, TINY.replace("[train]\n", &format!("[train]\n{keys}"))).unwrap();
    let out = dir.join("run");
    let o = train(&cfg, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let mut lines = metrics.lines();
    assert!(lines.next().unwrap().ends_with(",clipped,lr"), "{metrics}");
    let lrs: Vec<f64> = lines
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(lrs.len(), 4, "{metrics}");
    assert_eq!(lrs[0], 0.01);
    assert!(
        lrs.windows(2).all(|w| w[1] <= w[0]) && lrs.iter().all(|&v| v >= 0.0025),
        "{lrs:?}"
    );
}
