//! Messages in the user's words: an error about a key names the user's own config file (not the
//! run folder's copy), and data that is read but not used is said, not silently dropped.

use crate::program;
use program::{bin, tmp};

#[test]
fn a_key_that_does_not_fit_the_data_names_the_users_file() {
    let dir = tmp("dims");
    let cfg = dir.join("mine.toml");
    std::fs::write(
        &cfg,
        "[data]\nsimulator = \"switching-lds\"\ntrajectories = 8\ntrajectory_steps = 100\n\
         seq_len = 60\n\n[model]\nobs_dim = 3\nstrides = [15]\n",
    )
    .unwrap();
    let out = dir.join("run");
    let o = bin()
        .args(["train", "--quiet", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("mine.toml") && err.contains("[model] obs_dim = 3") && !err.contains("run/"),
        "{err}"
    );
    assert!(!out.exists(), "a refused config created the run folder");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn trajectories_too_short_for_a_window_are_named() {
    let dir = tmp("short");
    let data = dir.join("logs");
    for (name, steps) in [
        ("m_1", 130),
        ("m_2", 130),
        ("m_3", 130),
        ("m_4", 130),
        ("tiny", 20),
    ] {
        let d = data.join(name);
        std::fs::create_dir_all(&d).unwrap();
        let states: String = (0..steps)
            .map(|t| format!("{},{}\n", (t as f32 * 0.1).sin(), (t as f32 * 0.1).cos()))
            .collect();
        let inputs: String = (0..steps - 1).map(|t| format!("{}\n", t % 3)).collect();
        std::fs::write(d.join("trajectory.csv"), states).unwrap();
        std::fs::write(d.join("input.csv"), inputs).unwrap();
    }
    let cfg = dir.join("run.toml");
    std::fs::write(
        &cfg,
        "[data]\npath = \"logs\"\nrate_hz = 10.0\nseq_len = 60\n\
         validation = 0.25\ntest = 0.25\n\n[data.csv]\ntime_file = \"\"\n\n[model]\nlatent = 4\nstrides = [15]\n\
         encoder_hidden = 8\ncontrol_hidden = 8\nabstract_hidden = 8\ndecoder_hidden = 8\n\n\
         [train]\nepochs = 1\nbatch_size = 4\nthreads = 1\n\n[eval]\nplot_sequences = 0\n",
    )
    .unwrap();
    let o = bin()
        .args(["train", "--quiet", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(dir.join("run"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("warning:") && err.contains("tiny (20 states)") && err.contains("not used"),
        "the short trajectory was dropped without a word: {err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
