//! `mts3 control`: a checkpoint trained on the task's simulator plans in closed loop and the
//! table compares it with the true simulator's planner, doing nothing and random actions; a
//! checkpoint of another simulator, an unknown task or planner is refused in one line.

use crate::program::{TINY, assert_error, bin, run, stderr, tmp, train_quiet};

#[test]
fn control_runs_episodes_and_compares_with_the_baselines() {
    let dir = tmp("control");
    let cfg = dir.join("maze.toml");
    let maze = TINY
        .replace("simulator = \"switching-lds\"", "simulator = \"maze2d\"")
        .replace("epochs = 4", "epochs = 1");
    std::fs::write(&cfg, &maze).unwrap();
    let run_dir = dir.join("maze");
    let o = train_quiet(&cfg, &run_dir, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.join("control");
    let args = [
        "--task",
        "maze2d-goal",
        "--episodes",
        "1",
        "--candidates",
        "16",
        "--iterations",
        "1",
        "--threads",
        "1",
    ];
    let o = run(bin()
        .arg("control")
        .arg("--checkpoint")
        .arg(&run_dir)
        .args(args)
        .arg("--out")
        .arg(&out));
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout).into_owned();
    for row in [
        "| MTS3 (",
        "| planner on the true simulator |",
        "| do nothing |",
        "| random actions |",
        "replanned every 15 steps",
    ] {
        assert!(table.contains(row), "`{row}` missing: {table}");
    }
    for f in [
        "control.md",
        "control.json",
        "control-trajectories.png",
        "control-trajectories.svg",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("control.json")).unwrap()).unwrap();
    assert_eq!(json.as_array().unwrap().len(), 4);

    // A checkpoint of another simulator, an unknown task, an unknown planner.
    let lds = dir.join("lds.toml");
    std::fs::write(&lds, TINY.replace("epochs = 4", "epochs = 1")).unwrap();
    let lds_run = dir.join("lds");
    assert!(train_quiet(&lds, &lds_run, &[]).status.success());
    let o = run(bin()
        .args(["control", "--task", "maze2d-goal", "--checkpoint"])
        .arg(&lds_run));
    assert_error(&o, &["switching-lds", "maze2d"]);
    let o = run(bin()
        .args(["control", "--task", "fly", "--checkpoint"])
        .arg(&run_dir));
    assert_error(&o, &["--task", "unknown task `fly`", "maze2d-goal"]);
    let o = run(bin()
        .args([
            "control",
            "--task",
            "maze2d-goal",
            "--planner",
            "pso",
            "--checkpoint",
        ])
        .arg(&run_dir));
    assert_error(&o, &["--planner pso", "cem, mppi"]);
    let o = run(bin()
        .args([
            "control",
            "--task",
            "maze2d-goal",
            "--episodes",
            "0",
            "--checkpoint",
        ])
        .arg(&run_dir));
    assert_error(&o, &["--episodes 0"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// One command from nothing to the tables of both tasks: `--train` trains MTS3, the one-level
/// model and the GRU on each task's simulator (one epoch each here), compares them, and reuses
/// the finished runs when run again.
#[test]
fn control_train_goes_from_nothing_to_both_tasks_tables() {
    let dir = tmp("control-train");
    let out = dir.join("control");
    let cmd = || {
        let mut c = bin();
        c.args([
            "control",
            "--train",
            "0.005",
            "--task",
            "maze2d-goal,payload-arm-reach",
            "--episodes",
            "1",
            "--candidates",
            "8",
            "--iterations",
            "1",
            "--threads",
            "1",
            "--out",
        ])
        .arg(&out);
        c
    };
    let o = run(&mut cmd());
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout).into_owned();
    for task in ["maze2d-goal", "payload-arm-reach"] {
        assert!(table.contains(&format!("## {task}:")), "{table}");
        for f in ["control.md", "control.json", "control-trajectories.png"] {
            assert!(out.join(task).join(f).is_file(), "{task}/{f}");
        }
        for run in ["mts3", "one-level", "gru"] {
            assert!(
                out.join(task).join(run).join("eval.json").is_file(),
                "{task}/{run}"
            );
        }
    }
    for row in ["| MTS3 (", "| MTS3 without the slow scale (", "| GRU ("] {
        assert!(table.contains(row), "`{row}` missing: {table}");
    }
    // Again: the runs are reused, not trained again.
    let o = run(&mut cmd());
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        stderr(&o).matches("finished, reused").count(),
        6,
        "{}",
        stderr(&o)
    );
    // Refusals: both or neither of --checkpoint and --train, --compare with --train.
    let o = run(bin().args(["control", "--task", "maze2d-goal"]));
    assert_error(&o, &["--checkpoint", "--train"]);
    let o = run(bin().args([
        "control",
        "--task",
        "maze2d-goal",
        "--train",
        "1",
        "--compare",
        "x",
    ]));
    assert_error(&o, &["--compare", "--train"]);
    let _ = std::fs::remove_dir_all(&dir);
}
