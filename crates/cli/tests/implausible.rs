//! Implausible values in a data file (a `1e30`, an int64 sentinel read as a number) are refused
//! with the file, line and column, or, with `[data] outliers = "warn"`, named in a warning and
//! trained on; the real Schunk arm logs pass the default limit.

use std::path::{Path, PathBuf};
use std::process::Output;

use crate::program;
use program::{bin, stderr, tmp};

/// Six trajectories of 130 steps, 3 state columns and 1 input column, at 10 Hz.
fn logs(dir: &Path) {
    for k in 0..6 {
        let d = dir.join(format!("m_{k}"));
        std::fs::create_dir_all(&d).unwrap();
        let states: String = (0..130)
            .map(|t| {
                let x = (t + 7 * k) as f32 * 0.1;
                format!("{},{},{}\n", x.sin(), x.cos(), 0.3 * (2.0 * x).sin())
            })
            .collect();
        let inputs: String = (0..129)
            .map(|t| format!("{}\n", ((t / 5) % 3) as f32 - 1.0))
            .collect();
        std::fs::write(d.join("trajectory.csv"), states).unwrap();
        std::fs::write(d.join("input.csv"), inputs).unwrap();
    }
}

fn config(dir: &Path, data: &str, extra: &str) -> PathBuf {
    let p = dir.join("run.toml");
    std::fs::write(
        &p,
        format!(
            "[data]\npath = {data:?}\nrate_hz = 10.0\nseq_len = 60\nvalidation = 0.2\ntest = 0.2\n\
             {extra}\n[data.csv]\ntime_file = \"\"\n\n[model]\nlatent = 4\nstrides = [15]\n\
             encoder_hidden = 8\ncontrol_hidden = 8\nabstract_hidden = 8\ndecoder_hidden = 8\n\n\
             [train]\nepochs = 1\nbatch_size = 4\nthreads = 1\n\n[eval]\nplot_sequences = 0\n"
        ),
    )
    .unwrap();
    p
}

fn train(cfg: &Path, out: &Path) -> Output {
    bin()
        .args(["train", "--quiet", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// Replaces the cell at `line` (1-based), `column` (1-based) of `file`.
fn poke(file: &Path, line: usize, column: usize, value: &str) {
    let text = std::fs::read_to_string(file).unwrap();
    let out: String = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i + 1 == line {
                let mut cells: Vec<&str> = l.split(',').collect();
                cells[column - 1] = value;
                format!("{}\n", cells.join(","))
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    std::fs::write(file, out).unwrap();
}

#[test]
fn a_wild_cell_is_refused_with_its_file_line_and_column_or_warned_about_when_asked() {
    let dir = tmp("wild");
    let data = dir.join("logs");
    logs(&data);
    let states = data.join("m_3").join("trajectory.csv");
    poke(&states, 42, 2, "1e30");
    let cfg = config(&dir, "logs", "");
    let out = dir.join("run");
    let o = train(&cfg, &out);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("m_3/trajectory.csv:42: column 2")
            && err.contains("implausible")
            && err.contains("outlier_spreads")
            && err.contains("outliers = \"warn\""),
        "{err}"
    );
    assert!(!out.exists(), "refused data wrote a run folder");

    // An int64 sentinel in the inputs file, whichever split it falls in.
    poke(&states, 42, 2, "0.5");
    poke(
        &data.join("m_1").join("input.csv"),
        7,
        1,
        "4611686018427387904",
    );
    let o = train(&cfg, &out);
    assert!(
        stderr(&o).contains("m_1/input.csv:7: column 1"),
        "{}",
        stderr(&o)
    );

    // Warned about under the explicit option, and trained on.
    let cfg = config(&dir, "logs", "outliers = \"warn\"\n");
    let o = train(&cfg, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("warning:") && stderr(&o).contains("m_1/input.csv:7"),
        "{}",
        stderr(&o)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_schunk_arm_logs_pass_the_default_limit_under_every_split_seed() {
    let Ok(schunk) = mts3::data::schunk_dir(None) else {
        eprintln!("the Schunk arm data is not here (MTS3_SCHUNK_DIR): nothing to check");
        return;
    };
    let dir = tmp("schunk");
    let cfg = dir.join("schunk.toml");
    std::fs::write(
        &cfg,
        format!(
            "[data]\npath = {:?}\nseq_len = 450\n",
            schunk.display().to_string()
        ),
    )
    .unwrap();
    let mut parsed = mts3::RunConfig::load(&cfg).unwrap();
    // Under every split: each seed puts other trajectories in training, whose robust scales
    // are the reference (a velocity channel at rest in most training steps once made ordinary
    // motion elsewhere count as implausible, under split_seed = 2).
    for seed in 0..100 {
        parsed.data.split_seed = seed;
        if let Err(e) = mts3::splits::load(&parsed.data, 450) {
            panic!("split_seed = {seed}: real logs are plausible, but: {e}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
