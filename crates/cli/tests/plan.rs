//! The plan as data: `mts3 reproduce --plan-only DIR` writes the runs without training them;
//! any one of them is `mts3 train --config`, trained wherever; `mts3 reproduce --report --plan
//! DIR --out RUNS` tabulates the finished ones with the scores the local executor gives.

use std::path::Path;

use crate::program;
use program::{bin, run, stderr, tmp};

fn manifest(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("manifest.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn a_planned_run_trained_by_mts3_train_is_tabulated_as_the_local_executor_scores_it() {
    let dir = tmp("plan");
    let plan = dir.join("plan");
    let args = [
        "reproduce",
        "--quick",
        "--only",
        "maze2d,gru",
        "--only",
        "models",
    ];
    let o = run(bin().args(args).arg("--plan-only").arg(&plan));
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("a plan of 2 runs (quick budget, 2 seeds)"),
        "{out}"
    );
    let runs = manifest(&plan);
    assert_eq!(runs.len(), 2);
    let header: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(plan.join("plan.json")).unwrap()).unwrap();
    assert_eq!(header["budget"], "quick");
    assert_eq!(header["runs"], 2);
    for r in &runs {
        assert_eq!(r["kind"], "gru");
        assert_eq!(r["cost"], "estimated");
        assert!(r["expected_cost_s"].as_f64().unwrap() > 0.0);
    }

    // Every run of the plan trained as a user would, elsewhere: `mts3 train --config`.
    let elsewhere = dir.join("elsewhere");
    for r in &runs {
        let d = r["dir"].as_str().unwrap();
        let o = run(bin()
            .args(["train", "--quiet", "--config"])
            .arg(plan.join(d).join("config.toml"))
            .arg("--out")
            .arg(elsewhere.join(d)));
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let o = run(bin()
        .args(["reproduce", "--quiet", "--report", "--plan"])
        .arg(&plan)
        .arg("--out")
        .arg(&elsewhere));
    assert!(o.status.success(), "{}", stderr(&o));
    let md = String::from_utf8_lossy(&o.stdout);
    assert!(md.contains("### maze2d") && md.contains("| GRU"), "{md}");

    // The local executor of the same selection: the same scores, to the bit.
    let local = dir.join("local");
    let o = run(bin().args(args).arg("--quiet").arg("--out").arg(&local));
    assert!(o.status.success(), "{}", stderr(&o));
    let read = |p: &Path| std::fs::read_to_string(p.join("results.json")).unwrap();
    assert_eq!(read(&elsewhere), read(&local));

    // The plan's budget and selection come with it: naming them again is refused.
    let o = run(bin()
        .args(["reproduce", "--report", "--quick", "--plan"])
        .arg(&plan));
    assert!(!o.status.success());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_convergence_budget_plans_patience_and_the_papers_cap() {
    let dir = tmp("plan-converge");
    let o = run(bin()
        .args([
            "reproduce",
            "--budget",
            "converge",
            "--only",
            "switching-lds,lstm",
        ])
        .arg("--plan-only")
        .arg(&dir));
    assert!(o.status.success(), "{}", stderr(&o));
    let runs = manifest(&dir);
    assert_eq!(runs.len(), 3, "three seeds of the LSTM's models run");
    for r in &runs {
        assert_eq!(r["budget"], "converge");
        assert_eq!(r["patience"], 20);
        assert!(r["epochs"].as_u64().unwrap() >= 100, "{r}");
        let cfg = std::fs::read_to_string(dir.join(r["dir"].as_str().unwrap()).join("config.toml"))
            .unwrap();
        assert!(cfg.contains("patience = 20"), "{cfg}");
        assert!(cfg.contains("patience_fraction = 0.5"), "{cfg}");
    }
    let o = run(bin()
        .args(["reproduce", "--budget", "forever", "--plan-only"])
        .arg(&dir));
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("--budget forever: not a budget"),
        "{}",
        stderr(&o)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
