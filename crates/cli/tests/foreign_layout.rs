//! What a new user does with their own robot's logs, through the program: a CSV folder in a
//! layout of its own (other file names, headers with units, 5 observation channels and 2
//! actions, time stamps at 10 Hz, a stray `plots/` folder and a note file), a split file, paths
//! relative to the config; trained, stopped, resumed, evaluated on held-out logs and used for a
//! prediction, each from another working directory.

use crate::program;

use std::path::Path;

use program::{bin, run, stderr, tmp};

fn write(path: &Path, text: &str) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

const OBS_HEADER: &str = "shoulder [deg],elbow [deg],wrist [deg],grip force [N],speed [m/s]";

/// Trajectory `k` of `steps` steps: a header row in every file, time stamps in seconds.
fn write_robot_log(dir: &Path, k: usize, steps: usize) {
    let (mut obs, mut cmd, mut time) = (
        format!("{OBS_HEADER}\n"),
        String::from("torque 1 [N m],torque 2 [N m]\n"),
        String::from("t [s]\n"),
    );
    for t in 0..steps {
        let x = (t as f64 + 13.0 * k as f64) * 0.1;
        obs.push_str(&format!(
            "{:.4},{:.4},{:.4},{:.3},{:.4}\n",
            40.0 * x.sin(),
            25.0 * (0.7 * x).cos(),
            10.0 * (1.3 * x).sin(),
            5.0 + 2.0 * x.cos(),
            0.2 * (0.5 * x).sin()
        ));
        time.push_str(&format!("{:.1}\n", t as f64 / 10.0));
        if t + 1 < steps {
            cmd.push_str(&format!(
                "{:.3},{:.3}\n",
                (0.3 * x).sin(),
                ((t / 9) % 2) as f64
            ));
        }
    }
    let sub = dir.join(format!("episode-{k:02}"));
    write(&sub.join("obs.csv"), &obs);
    write(&sub.join("cmd.csv"), &cmd);
    write(&sub.join("t.csv"), &time);
}

#[test]
fn a_foreign_robot_folder_through_train_resume_eval_and_predict() {
    let root = tmp("foreign");
    let data = root.join("lab/data/arm");
    for k in 0..9 {
        write_robot_log(&data, k, 80);
    }
    // What people keep beside their logs.
    write(&data.join("plots/loss.png"), "not a trajectory");
    write(&data.join("NOTES.txt"), "recorded on the bench");
    let held_out = root.join("lab/data/arm-heldout");
    for k in 20..22 {
        write_robot_log(&held_out, k, 80);
    }
    write(
        &root.join("lab/configs/split.json"),
        r#"{"train": ["episode-00", "episode-01", "episode-02", "episode-03", "episode-04", "episode-05"],
            "validation": ["episode-06", "episode-07"],
            "test": ["episode-08"]}"#,
    );
    let cfg = root.join("lab/configs/arm.toml");
    write(
        &cfg,
        "name = \"arm\"\n\
         [data]\npath = \"../data/arm\"\nsplit = \"split.json\"\nseq_len = 40\nwindow_stride = 20\n\
         [data.csv]\nstates_file = \"obs.csv\"\ninputs_file = \"cmd.csv\"\ntime_file = \"t.csv\"\n\
         has_headers = true\n\
         [model]\nlatent = 4\nstrides = [10]\nencoder_hidden = 8\ncontrol_hidden = 8\n\
         abstract_hidden = 8\ndecoder_hidden = 8\n\
         [train]\nepochs = 3\nbatch_size = 4\n\
         [eval]\nbin_width = 10\nplot_sequences = 1\n\
         [run]\nout = \"../runs/arm\"\n",
    );

    // Train one epoch from the home folder, then stop (a job scheduler's time limit).
    let home = root.join("home");
    std::fs::create_dir_all(&home).unwrap();
    let o = run(bin()
        .current_dir(&home)
        .args(["train", "--quiet", "--stop-after", "1", "--config"])
        .arg(&cfg));
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("skipped 1 subfolder without obs.csv: plots"),
        "{err}"
    );
    assert!(err.contains("train         6: episode-00"), "{err}");
    assert!(err.contains("protocol: observe 20 steps"), "{err}");
    let dir = root.join("lab/runs/arm");
    assert!(dir.join("train-state.safetensors").is_file());
    assert!(dir.join("split.json").is_file() && dir.join("data.json").is_file());

    // Resume from elsewhere, by a relative path to the run.
    let o = run(bin()
        .current_dir(root.join("lab"))
        .args(["resume", "--quiet", "runs/arm"]));
    assert!(o.status.success(), "{}", stderr(&o));
    let md = std::fs::read_to_string(dir.join("eval.md")).unwrap();
    for needle in [
        "| grip force | N |",
        "| speed | m/s |",
        "(0–1 s)",
        "normalized",
        "observe 20 steps",
    ] {
        assert!(md.contains(needle), "`{needle}` missing in eval.md:\n{md}");
    }
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 4, "{metrics}");
    assert!(dir.join("prediction.png").is_file());

    // Score held-out logs the run never split, from a third directory.
    let o = run(bin().current_dir(&root).args([
        "eval",
        "--checkpoint",
        "lab/runs/arm",
        "--data",
        "lab/data/arm-heldout",
    ]));
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.contains("| shoulder | deg |"), "{out}");

    // A prediction: 20 observed steps of an episode, 40 planned actions (headerless CSVs).
    let obs = std::fs::read_to_string(held_out.join("episode-20/obs.csv")).unwrap();
    let cmd = std::fs::read_to_string(held_out.join("episode-20/cmd.csv")).unwrap();
    let context: Vec<&str> = obs.lines().skip(1).take(20).collect();
    let actions: Vec<&str> = cmd.lines().skip(1).take(40).collect();
    write(&home.join("context.csv"), &(context.join("\n") + "\n"));
    write(&home.join("plan.csv"), &(actions.join("\n") + "\n"));
    let o = run(bin().current_dir(&home).args([
        "predict",
        "--checkpoint",
        "../lab/runs/arm",
        "--context",
        "context.csv",
        "--actions",
        "plan.csv",
        "--out",
        "forecast.npz",
    ]));
    assert!(o.status.success(), "{}", stderr(&o));
    let mut npz = mts3::data::Npz::open(home.join("forecast.npz")).unwrap();
    let mean = npz.array("mean").unwrap();
    assert_eq!(mean.shape, [1, 21, 5]);
    assert!(mean.data.iter().all(|v| v.is_finite()));
    let _ = std::fs::remove_dir_all(&root);
}
