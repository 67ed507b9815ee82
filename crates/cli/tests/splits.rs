//! Splits the user chooses: a split file of folder names or numbers,
//! a folder per part, sizes as fractions, ratios or counts, no test part, the resolved split
//! kept in the run folder and given back, `mts3 eval --data FOLDER`, stray subfolders skipped
//! with one warning, and messages that name the part and the key to change.

use std::path::{Path, PathBuf};
use std::process::Output;

use mts3::RunConfig;
use mts3::data::PartSize;

use crate::program;
use program::{assert_error, bin, run, stderr, tmp};

/// A foreign CSV folder: `lens.len()` trajectories `log_1 …` of `lens[k]` states, 3 state
/// channels and 1 input, at 10 Hz without time files, and a stray `plots/` subfolder.
fn logs(dir: &Path, lens: &[usize]) {
    for (k, &len) in lens.iter().enumerate() {
        let d = dir.join(format!("log_{}", k + 1));
        std::fs::create_dir_all(&d).unwrap();
        let states: String = (0..len)
            .map(|t| {
                let x = (t + 5 * k) as f32 * 0.1;
                format!("{},{},{}\n", x.sin(), x.cos(), 0.5 * (0.3 * x).sin())
            })
            .collect();
        let inputs: String = (0..len - 1)
            .map(|t| format!("{}\n", ((t / 7) % 3) as f32 - 1.0))
            .collect();
        std::fs::write(d.join("trajectory.csv"), states).unwrap();
        std::fs::write(d.join("input.csv"), inputs).unwrap();
    }
    std::fs::create_dir_all(dir.join("plots")).unwrap();
    std::fs::write(dir.join("plots").join("loss.png"), b"not a trajectory").unwrap();
}

/// A tiny config on `data` (relative to the config) with `extra` lines in `[data]`.
fn config(dir: &Path, name: &str, extra: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(
        &p,
        format!(
            "name = \"foreign\"\n[data]\n{extra}\nrate_hz = 10.0\nseq_len = 60\nwindow_stride = 30\n\
             [data.csv]\ntime_file = \"\"\n\n[model]\nlatent = 4\nstrides = [15]\n\
             encoder_hidden = 8\ncontrol_hidden = 8\nabstract_hidden = 8\ndecoder_hidden = 8\n\n\
             [train]\nepochs = 1\nbatch_size = 8\nthreads = 1\n\n[eval]\nbin_width = 10\n\
             plot_sequences = 0\n"
        ),
    )
    .unwrap();
    p
}

fn train(cfg: &Path, out: &Path, extra: &[&str]) -> Output {
    run(bin()
        .args(["train", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .args(extra))
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn parts(split_json: &Path) -> serde_json::Value {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(split_json).unwrap()).unwrap();
    serde_json::json!({ "train": v["train"], "validation": v["validation"], "test": v["test"] })
}

#[test]
fn a_split_file_of_names_trains_and_its_resolved_split_is_kept_and_given_back() {
    let dir = tmp("split-file");
    logs(&dir.join("logs"), &[100; 7]);
    std::fs::write(
        dir.join("split.json"),
        r#"{"train": ["log_1", "log_2", "log_3", "log_4"], "validation": ["log_5"],
            "test": ["log_6"]}"#,
    )
    .unwrap();
    let cfg = config(&dir, "run.toml", "path = \"logs\"\nsplit = \"split.json\"");
    let o = train(&cfg, &dir.join("run"), &[]);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("skipped 1 subfolder without trajectory.csv: plots"),
        "one warning names the stray folder: {err}"
    );
    assert_eq!(err.matches("skipped").count(), 1, "{err}");
    assert!(
        err.contains("1 of the 7 trajectories") && err.contains("log_7"),
        "the unlisted trajectory is named: {err}"
    );
    assert!(
        err.contains("split: the split file")
            && err.contains("train         4: log_1, log_2, log_3, log_4")
            && err.contains("test          1: log_6")
            && err.contains(&format!(
                "every part's names: {}",
                dir.join("run").join("split.json").display()
            )),
        "the split is shown at the start (with the other notes, on stderr): {err}"
    );
    let kept = dir.join("run").join("split.json");
    assert_eq!(
        parts(&kept),
        serde_json::json!({
            "train": ["log_1", "log_2", "log_3", "log_4"],
            "validation": ["log_5"],
            "test": ["log_6"],
        })
    );

    // The seeded split of another run, kept and given back: the same parts.
    let seeded = config(
        &dir,
        "seeded.toml",
        "path = \"logs\"\nvalidation = \"1/7\"\ntest = 2",
    );
    let o = train(&seeded, &dir.join("seeded"), &["--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let first = dir.join("seeded").join("split.json");
    let again = config(
        &dir,
        "again.toml",
        "path = \"logs\"\nsplit = \"seeded/split.json\"",
    );
    let o = train(&again, &dir.join("again"), &["--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let p = parts(&first);
    assert_eq!(p["validation"].as_array().unwrap().len(), 1, "1/7 of 7");
    assert_eq!(p["test"].as_array().unwrap().len(), 2, "a count");
    assert_eq!(p, parts(&dir.join("again").join("split.json")));

    // --split overrides the config's sizes, as its help says: the split file gives every part.
    let split_arg = first.display().to_string();
    let o = train(
        &seeded,
        &dir.join("overridden"),
        &["--quiet", "--split", &split_arg],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(p, parts(&dir.join("overridden").join("split.json")));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn split_file_mistakes_name_the_file_the_part_and_the_name() {
    let dir = tmp("split-mistakes");
    logs(&dir.join("logs"), &[100; 4]);
    std::fs::remove_dir_all(dir.join("logs").join("plots")).unwrap();
    let cfg = config(&dir, "run.toml", "path = \"logs\"\nsplit = \"split.json\"");
    let out = dir.join("run");
    for (json, needles) in [
        (
            r#"{"train": ["log_1", "log_2"], "validation": ["log_9"], "test": []}"#,
            &["split.json", "part `validation`", "log_9"][..],
        ),
        (
            r#"{"train": ["log_1", "log_2"], "validation": ["log_3"], "test": ["log_2"]}"#,
            &["split.json", "`log_2` is in both `train` and `test`"][..],
        ),
        (
            r#"{"train": ["log_1", "log_2"], "validation": [], "test": ["log_3"]}"#,
            &["split.json", "`validation` list is empty"][..],
        ),
    ] {
        std::fs::write(dir.join("split.json"), json).unwrap();
        let o = train(&cfg, &out, &["--quiet"]);
        assert_error(&o, needles);
        assert!(!out.exists(), "a refused split wrote a run folder");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn load(dir: &Path, extra: &str) -> mts3::Result<mts3::splits::Splits> {
    let cfg = RunConfig::load(&config(dir, "load.toml", extra))?;
    mts3::splits::load(&cfg.data, cfg.data.seq_len)
}

#[test]
fn numbers_in_a_split_file_name_folders_like_the_schunk_split() {
    let dir = tmp("split-numbers");
    logs(&dir.join("logs"), &[100; 5]);
    std::fs::write(
        dir.join("numbers.json"),
        r#"{"about": "measurement numbers", "train": [1, 2, 3], "validation": [4], "test": [5]}"#,
    )
    .unwrap();
    let s = load(&dir, "path = \"logs\"\nsplit = \"numbers.json\"").unwrap();
    assert_eq!(s.resolved.names.validation, ["log_4"]);
    assert_eq!(s.resolved.names.test, ["log_5"]);
    assert_eq!(
        s.train.n_sequences(),
        3 * 2,
        "two windows of 60 in 100 states"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_folder_per_part_and_sizes_as_ratios_counts_or_none() {
    let dir = tmp("split-folders");
    logs(&dir.join("train"), &[100; 6]);
    logs(&dir.join("held-out"), &[100; 2]);
    let s = load(
        &dir,
        "train_path = \"train\"\nvalidation_path = \"held-out\"\ntest = 0",
    )
    .unwrap();
    assert_eq!(s.resolved.names.train.len(), 6);
    assert_eq!(s.resolved.names.validation, ["log_1", "log_2"]);
    assert!(s.test.is_none(), "test = 0: no test part");
    // Without validation_path the validation part is drawn from train_path.
    let s = load(
        &dir,
        "train_path = \"train\"\nvalidation = 2\ntest = \"1/6\"",
    )
    .unwrap();
    let n = &s.resolved.names;
    assert_eq!((n.train.len(), n.validation.len(), n.test.len()), (3, 2, 1));

    for (extra, needles) in [
        (
            "path = \"train\"\ntrain_path = \"train\"",
            &["train_path", "path", "one way"][..],
        ),
        (
            "path = \"train\"\nvalidation_path = \"held-out\"",
            &["validation_path", "needs train_path"][..],
        ),
        (
            "train_path = \"train\"\nvalidation_path = \"held-out\"\nvalidation = 0.3",
            &["validation = 0.3", "validation_path", "remove one"][..],
        ),
        (
            "path = \"train\"\nvalidation = 0",
            &["validation = 0", "may not be empty"][..],
        ),
        ("path = \"train\"\ntest = 1.0", &["test = 1", "below 1"][..]),
    ] {
        let e = load(&dir, extra).unwrap_err().to_string();
        for n in needles {
            assert!(e.contains(n), "`{n}` missing for {extra:?}: {e}");
        }
    }
    let e = load(&dir, "path = \"train\"\nvalidation = 3\ntest = 3")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("leave none for training") && e.contains("--validation"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sizes_keep_the_config_text_of_run_folders() {
    // Run folders are found by a hash of their config.toml: the default sizes and a fraction
    // are written as before ratios and counts existed, and nothing new is written.
    let cfg = RunConfig::from_preset("switching-lds", None).unwrap();
    let text = cfg.to_toml().unwrap();
    assert!(text.contains("validation = 0.15\ntest = 0.15\n"), "{text}");
    for key in ["split", "train_path", "validation_path", "test_path"] {
        assert!(!text.contains(&format!("{key} =")), "{key} written: {text}");
    }
    let mut c = cfg.clone();
    c.data.validation = PartSize::Ratio(1, 12);
    c.data.test = PartSize::Count(0);
    let text = c.to_toml().unwrap();
    assert!(text.contains("validation = \"1/12\"\ntest = 0\n"), "{text}");
    let back = RunConfig::from_toml(&text, Path::new("")).unwrap();
    assert_eq!(back.data.validation, PartSize::Ratio(1, 12));
    assert_eq!(back.data.test, PartSize::Count(0));
}

#[test]
fn no_test_part_trains_and_eval_scores_any_folder() {
    let dir = tmp("no-test");
    logs(&dir.join("logs"), &[100; 4]);
    logs(&dir.join("other"), &[100; 2]);
    let cfg = config(&dir, "run.toml", "path = \"logs\"\ntest = 0");
    let run_dir = dir.join("run");
    let o = train(&cfg, &run_dir, &["--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let md = std::fs::read_to_string(run_dir.join("eval.md")).unwrap();
    assert!(
        md.contains("no test part") && md.contains("mts3 eval"),
        "{md}"
    );
    assert!(stdout(&o).contains("no test part"), "{}", stdout(&o));

    // Without --data there is nothing to score, and the error says what to give.
    let o = run(bin().args(["eval", "--checkpoint"]).arg(&run_dir));
    assert_last_error(&o, &["no test part", "--data"]);
    // Any folder scores whole, in the checkpoint's windows and at its rate.
    let o = run(bin()
        .args(["eval", "--checkpoint"])
        .arg(&run_dir)
        .arg("--data")
        .arg(dir.join("other")));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("| horizon steps |"), "{}", stdout(&o));
    assert!(stderr(&o).contains("skipped 1 subfolder"), "{}", stderr(&o));
    // Too short for the model's windows: the scored part says so.
    let short = dir.join("short");
    logs(&short, &[40, 30]);
    let o = run(bin()
        .args(["eval", "--checkpoint"])
        .arg(&run_dir)
        .arg("--data")
        .arg(&short));
    let err = stderr(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("scored part")
            && err.contains("longest has 40")
            && err.contains("windows of 60"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_too_short_part_names_the_part_its_lengths_and_the_keys() {
    let dir = tmp("too-short");
    logs(&dir.join("logs"), &[100, 100, 100, 40]);
    std::fs::remove_dir_all(dir.join("logs").join("plots")).unwrap();
    std::fs::write(
        dir.join("split.json"),
        r#"{"train": ["log_1", "log_2"], "validation": ["log_4"], "test": ["log_3"]}"#,
    )
    .unwrap();
    let cfg = config(&dir, "run.toml", "path = \"logs\"\nsplit = \"split.json\"");
    let o = train(&cfg, &dir.join("run"), &["--quiet"]);
    // The warning that names the short trajectory, then the error.
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    let last = err.lines().last().unwrap();
    for n in [
        "validation part",
        "its one trajectory is too short",
        "seq_len + 1 = 61",
        "longest has 40",
        "seq_len (now 60; at most 39",
        "`validation` list of split",
    ] {
        assert!(last.contains(n), "`{n}` missing: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Writes a `time.csv` at `hz` beside every `trajectory.csv` under `dir`.
fn with_times(dir: &Path, hz: f64) {
    for e in std::fs::read_dir(dir).unwrap() {
        let d = e.unwrap().path();
        let Ok(states) = std::fs::read_to_string(d.join("trajectory.csv")) else {
            continue;
        };
        let times: String = (0..states.lines().count())
            .map(|t| format!("{}\n", t as f64 / hz))
            .collect();
        std::fs::write(d.join("time.csv"), times).unwrap();
    }
}

/// The last stderr line of a failure is its one `error:` line with every needle (warnings
/// may come before it).
fn assert_last_error(o: &Output, needles: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(last.starts_with("error: "), "{err}");
    assert_eq!(err.matches("error:").count(), 1, "{err}");
    for n in needles {
        assert!(last.contains(n), "`{n}` missing in: {err}");
    }
}

#[test]
fn a_preset_on_a_small_folder_is_split_from_the_command_line() {
    let dir = tmp("preset-small");
    let data = dir.join("logs");
    logs(&data, &[320; 3]);
    with_times(&data, 100.0);
    let preset = |extra: &[&str], out: &str| {
        run(bin()
            .args(["train", "--quiet", "--preset", "switching-lds", "--data"])
            .arg(&data)
            .args(extra)
            // One epoch: a run stopped before its first checkpoint keeps nothing, split.json
            // included (docs/run-folders.md).
            .args(["--stop-after", "1", "--out"])
            .arg(dir.join(out)))
    };
    // The preset's own sizes give each part one of three trajectories (none rounds to empty).
    let o = preset(&[], "default");
    assert!(o.status.success(), "{}", stderr(&o));
    let p = parts(&dir.join("default").join("split.json"));
    assert_eq!(p["validation"].as_array().unwrap().len(), 1, "{p}");
    let o = preset(&["--validation", "1", "--test", "0"], "counts");
    assert!(o.status.success(), "{}", stderr(&o));
    let p = parts(&dir.join("counts").join("split.json"));
    assert_eq!(p["train"].as_array().unwrap().len(), 2, "{p}");
    assert_eq!(p["test"], serde_json::json!([]), "{p}");
    let o = preset(&["--validation", "2", "--test", "1"], "none-left");
    assert_last_error(&o, &["leave none for training", "--validation 1"]);
    let o = preset(&["--validation", "a third"], "words");
    assert_eq!(o.status.code(), Some(2), "a usage error: {}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}
