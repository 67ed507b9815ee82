//! Learning curves: `mts3 train --curve` scores the best model so far at the given training
//! minutes into `curve.csv`, as a run of that budget would be scored; `mts3 curves` tabulates
//! and draws them; bad points and labels are refused in one line.

use std::path::Path;

use crate::program;
use program::{TINY, assert_error, bin, run, tmp, train_quiet};

fn curve_lines(dir: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(mts3::run::CURVE_HEADER));
    lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

fn pooled(dir: &Path) -> (f64, f64) {
    let eval: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("eval.json")).unwrap()).unwrap();
    let p = &eval["test"]["model"]["pooled"];
    (p["rmse"].as_f64().unwrap(), p["nll"].as_f64().unwrap())
}

#[test]
fn a_point_crossed_in_the_only_epoch_scores_what_the_run_scores() {
    let dir = tmp("curve-one");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, TINY.replace("epochs = 4", "epochs = 1")).unwrap();
    let out = dir.join("run");
    // 1e-6 minutes is crossed by the first epoch; 1000 minutes never, but the run has trained
    // all its epochs by then, so a 1000-minute budget would select and score the same model.
    let o = train_quiet(&cfg, &out, &["--curve", "1000,0.000001"]);
    assert!(o.status.success(), "{}", program::stderr(&o));
    let lines = curve_lines(&out);
    assert_eq!(lines.len(), 2, "{lines:?}");
    let l = &lines[0];
    assert!((l[0].parse::<f64>().unwrap() - 6e-5).abs() < 1e-15, "{l:?}");
    assert_eq!(lines[1][0], "60000", "{lines:?}");
    assert_eq!(lines[1][1..], l[1..]);
    // Epochs from 1, as metrics.csv numbers them.
    assert_eq!((l[1].as_str(), l[2].as_str()), ("1", "1"));
    // The one model the run selects and scores (calibrated, as `[eval] calibrate` says).
    let (rmse, nll) = pooled(&out);
    assert_eq!(l[3].parse::<f64>().unwrap(), rmse);
    assert_eq!(l[5].parse::<f64>().unwrap(), nll);
}

#[test]
fn a_run_its_time_budget_ended_writes_no_point_past_the_budget() {
    let dir = tmp("curve-budget");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let out = dir.join("run");
    // The budget ends the 4-epoch run after its first epoch: what a longer budget would have
    // trained is not known, so the 1000-minute point stays unwritten.
    let o = train_quiet(
        &cfg,
        &out,
        &["--minutes", "0.000001", "--curve", "1000,0.000001"],
    );
    assert!(o.status.success(), "{}", program::stderr(&o));
    let lines = curve_lines(&out);
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert_eq!(lines[0][1], "1", "{lines:?}");
}

#[test]
fn every_point_gets_a_line_and_curves_tabulates_and_draws_them() {
    let dir = tmp("curve-many");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, TINY.replace("epochs = 4", "epochs = 3")).unwrap();
    let mut runs = Vec::new();
    for seed in ["0", "1"] {
        let out = dir.join(format!("run-{seed}"));
        let o = train_quiet(&cfg, &out, &["--seed", seed, "--curve", "1e-7,2e-7,1e3"]);
        assert!(o.status.success(), "{}", program::stderr(&o));
        let lines = curve_lines(&out);
        // Both small points fall in the first epoch: two lines, the same scores; the run ends
        // with its epochs, so its final model is the 1000-minute point.
        assert_eq!(lines.len(), 3, "{lines:?}");
        assert_eq!(lines[0][1..], lines[1][1..]);
        assert_eq!((lines[2][0].as_str(), lines[2][1].as_str()), ("60000", "3"));
        // The metrics count training only: the curve's scoring is not in the clock, and the
        // epochs' seconds still rise.
        let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
        let secs: Vec<f64> = metrics
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(4).unwrap().parse().unwrap())
            .collect();
        assert_eq!(secs.len(), 3);
        assert!(secs.windows(2).all(|w| w[0] <= w[1]), "{secs:?}");
        runs.push(out.display().to_string());
    }
    let stem = dir.join("curves");
    let o = run(bin()
        .args([
            "curves",
            &format!("tiny={}", runs.join(",")),
            "--at",
            "2e-7,1000,end",
            "--until",
            "1",
            "--out",
        ])
        .arg(&stem));
    assert!(o.status.success(), "{}", program::stderr(&o));
    let md = std::fs::read_to_string(dir.join("curves.md")).unwrap();
    assert!(md.contains("| tiny | 2.00e-7 | 2 | 1 |"), "{md}");
    assert!(md.contains("| tiny | 1000 | 2 | 3 |"), "{md}");
    assert!(md.contains("| tiny | end | 2 | 3 |"), "{md}");
    assert!(dir.join("curves.png").is_file() && dir.join("curves.svg").is_file());
}

#[test]
fn bad_points_and_models_are_refused_in_one_line() {
    let dir = tmp("curve-bad");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let out = dir.join("run");
    let o = train_quiet(&cfg, &out, &["--curve", "1,0"]);
    assert_error(&o, &["--curve 0", "positive"]);
    assert!(!out.exists(), "a refused --curve wrote the run folder");
    let o = run(bin().args(["curves", "no-label"]));
    assert_error(&o, &["`no-label`", "LABEL=RUN"]);
    let o = run(bin().args(["curves", "x=/nonexistent/run"]));
    assert_error(&o, &["curve.csv"]);
    // A value the parser refuses: clap's usage error (exit 2), naming the value and `end`.
    let o = run(bin().args(["curves", "x=/nonexistent/run", "--at", "5,later"]));
    let err = program::stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("`later`") && err.contains("`end`"), "{err}");
    let o = run(bin().args(["curves", "x=/nonexistent/run", "--until", "0"]));
    assert_error(&o, &["--until 0", "positive"]);
}

#[test]
fn training_curves_draw_the_runs_metrics_and_refuse_bad_input_in_one_line() {
    let dir = tmp("training-curves");
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let mut runs = Vec::new();
    for seed in ["0", "1"] {
        let out = dir.join(format!("run-{seed}"));
        let o = train_quiet(&cfg, &out, &["--seed", seed]);
        assert!(o.status.success(), "{}", program::stderr(&o));
        runs.push(out.display().to_string());
    }
    let stem = dir.join("training");
    let o = run(bin()
        .args([
            "training-curves",
            &format!("tiny={}", runs.join(",")),
            "--epochs",
            "3",
            "--out",
        ])
        .arg(&stem));
    assert!(o.status.success(), "{}", program::stderr(&o));
    let svg = std::fs::read_to_string(dir.join("training.svg")).unwrap();
    assert!(dir.join("training.png").is_file());
    // The four charts and the config's clip (the paper's 5).
    for words in [
        "validation NLL",
        "gradient norm",
        "share of steps clipped",
        "clip (5)",
    ] {
        assert!(svg.contains(words), "{words}");
    }
    let o = run(bin().args(["training-curves", "no-label"]));
    assert_error(&o, &["`no-label`", "LABEL=RUN"]);
    let o = run(bin().args(["training-curves", "x=/nonexistent/run"]));
    assert_error(&o, &["metrics.csv"]);
    let o = run(bin().args([
        "training-curves",
        &format!("x={}", runs[0]),
        "--epochs",
        "0",
    ]));
    assert_error(&o, &["--epochs 0"]);
    // A metrics.csv that is not `mts3 train`'s: the file and line.
    let bad = dir.join("run-1").join("metrics.csv");
    let text = std::fs::read_to_string(&bad).unwrap();
    std::fs::write(&bad, text.replacen("\n1,", "\n1,oops,", 1)).unwrap();
    let o = run(bin().args(["training-curves", &format!("x={}", runs[1])]));
    assert_error(&o, &["metrics.csv", "line 2"]);
}
