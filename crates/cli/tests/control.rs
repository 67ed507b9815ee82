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
