//! A user's own logs through the program: paths relative to the config wherever it is run from,
//! time budgets that mean what they say, and a protocol that fits any level count.

use crate::program;

use std::path::Path;

use program::{TINY, assert_error, bin, run, stderr, tmp, train_quiet};

fn write(path: &Path, text: &str) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

/// `n` trajectories of `steps` steps of 3 observation channels and 1 action, no time files.
fn write_logs(dir: &Path, n: usize, steps: usize) {
    for k in 0..n {
        let sub = dir.join(format!("run_{k}"));
        let (mut states, mut inputs) = (String::new(), String::new());
        for t in 0..steps {
            let x = (t as f32 * 0.1 + k as f32).sin();
            states.push_str(&format!("{x},{},{}\n", 0.5 * x, (t % 7) as f32 * 0.1));
            if t + 1 < steps {
                inputs.push_str(&format!("{}\n", (t as f32 * 0.05).cos()));
            }
        }
        write(&sub.join("trajectory.csv"), &states);
        write(&sub.join("input.csv"), &inputs);
    }
}

const SMALL_MODEL: &str = "[model]\nlatent = 4\nstrides = [10]\nencoder_hidden = 8\n\
    control_hidden = 8\nabstract_hidden = 8\ndecoder_hidden = 8\n";

/// Every path of a config is relative to the config file; the run folder records them
/// canonical with the data's checksum, so `resume` and `eval` work from any directory, and
/// refuse data changed since.
#[test]
fn relative_paths_resume_and_eval_from_another_directory() {
    let root = tmp("relative");
    write_logs(&root.join("project/logs"), 8, 60);
    let cfg = root.join("project/configs/robot.toml");
    write(
        &cfg,
        &format!(
            "[data]\npath = \"../logs\"\nseq_len = 40\nwindow_stride = 20\nrate_hz = 10.0\n\
             validation = 0.25\ntest = 0.25\n[data.csv]\ntime_file = \"\"\n{SMALL_MODEL}\
             [train]\nepochs = 3\nbatch_size = 4\n[run]\nout = \"../runs/first\"\n"
        ),
    );
    // Run from a directory that is neither the config's nor the data's.
    let elsewhere = root.join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let o = run(bin()
        .current_dir(&elsewhere)
        .args(["train", "--quiet", "--stop-after", "1", "--config"])
        .arg(&cfg));
    assert!(o.status.success(), "{}", stderr(&o));
    // `[run] out` is relative to the config too.
    let dir = root.join("project/runs/first");
    assert!(dir.join("train-state.safetensors").is_file());
    assert!(std::fs::read_dir(&elsewhere).unwrap().next().is_none());
    let saved = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    let logs = root.join("project/logs").canonicalize().unwrap();
    assert!(
        saved.contains(&format!("path = \"{}\"", logs.display())),
        "{saved}"
    );
    assert!(!saved.contains("[run]"), "{saved}");
    let record = std::fs::read_to_string(dir.join("data.json")).unwrap();
    assert!(
        record.contains("\"sha256\"") && record.contains("\"files\": 16"),
        "{record}"
    );

    // Resume and eval from yet another directory, naming the run folder relative to it.
    let o = run(bin()
        .current_dir(root.join("project"))
        .args(["resume", "--quiet", "runs/first"]));
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run(bin()
        .current_dir(&root)
        .args(["eval", "--checkpoint", "project/runs/first"]));
    assert!(o.status.success(), "{}", stderr(&o));

    // A changed data file: the run's test split is no longer what it was trained beside.
    let f = root.join("project/logs/run_3/trajectory.csv");
    let text = std::fs::read_to_string(&f).unwrap();
    std::fs::write(&f, text.replacen('0', "1", 1)).unwrap();
    let o = run(bin()
        .current_dir(&root)
        .args(["eval", "--checkpoint", "project/runs/first"]));
    assert_error(&o, &["[data] path", "changed since the run started"]);

    // Nor does a stopped run resume on changed data; its folder stays as it was.
    let second = root.join("project/runs/second");
    std::fs::write(&f, &text).unwrap();
    let o = run(bin()
        .args(["train", "--quiet", "--stop-after", "1", "--out"])
        .arg(&second)
        .arg("--config")
        .arg(&cfg));
    assert!(o.status.success(), "{}", stderr(&o));
    let before = snapshot(&second);
    std::fs::write(&f, text.replacen('0', "1", 1)).unwrap();
    let o = run(bin().args(["resume", "--quiet"]).arg(&second));
    assert_error(&o, &["[data] path", "changed since the run started"]);
    assert!(
        snapshot(&second) == before,
        "a refused resume changed the run folder"
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// Every file of `dir` with its bytes, sorted by name.
fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    files.sort();
    files
}

fn tiny_with(train: &str) -> String {
    TINY.replace("[train]\nepochs = 4\n", &format!("[train]\n{train}"))
}

fn saved_config(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("config.toml")).unwrap()
}

fn epochs_trained(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("metrics.csv"))
        .unwrap()
        .lines()
        .count()
        - 1
}

/// A time budget alone trains until the budget is spent, not for the default 100 epochs;
/// epochs alone mean that many; both, whichever ends first. The progress says which.
#[test]
fn a_time_budget_alone_trains_until_it_is_spent() {
    let root = tmp("budget");
    let cfg = root.join("budget.toml");
    write(&cfg, &tiny_with("time_budget_s = 1.5\n"));
    let dir = root.join("run");
    let o = train_quiet(&cfg, &dir, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("training until a time budget of 1.5 s"),
        "{}",
        stderr(&o)
    );
    assert!(saved_config(&dir).contains("epochs = 0"));
    let last = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let elapsed: f64 = last
        .lines()
        .last()
        .unwrap()
        .split(',')
        .nth(4)
        .unwrap()
        .parse()
        .unwrap();
    // (The log's time is its training; the budget also counts validation.)
    assert!(elapsed >= 1.0, "stopped at {elapsed} s");

    // Both: the epochs end it first.
    write(&cfg, &tiny_with("epochs = 2\ntime_budget_s = 600\n"));
    let o = train_quiet(&cfg, &dir, &["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("2 epochs or 10 min, whichever ends first"),
        "{}",
        stderr(&o)
    );
    assert_eq!(epochs_trained(&dir), 2);

    // `--minutes` alone on the command line overrides the config's epochs the same way.
    write(&cfg, &tiny_with("epochs = 1\n"));
    let o = train_quiet(&cfg, &dir, &["--force", "--minutes", "0.02"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("a time budget of 1.2 s"),
        "{}",
        stderr(&o)
    );

    // No epochs, no budget, no patience: training would never end.
    write(&cfg, &tiny_with("epochs = 0\n"));
    let o = train_quiet(&cfg, &root.join("never"), &[]);
    assert_error(&o, &["epochs", "never end"]);
    assert!(
        !root.join("never").exists(),
        "a refused config wrote a run folder"
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// One level on short sequences: the default window is a sixth of the sequence (at most 75
/// steps), so the context of two windows leaves two thirds to predict, and the protocol is
/// printed with the keys that set it. Before, the one-level window was 75 steps whatever the
/// data, and a 120-step dataset ended after training with "no predicted steps after the
/// context".
#[test]
fn one_level_on_short_sequences_predicts_after_a_printed_context() {
    let root = tmp("onelevel");
    let cfg = root.join("one.toml");
    let text = tiny_with("epochs = 1\n")
        .replace("strides = [15]", "strides = []")
        .replace("seq_len = 60", "seq_len = 120")
        .replace("window_stride = 30", "window_stride = 40");
    write(&cfg, &text);
    let dir = root.join("run");
    let o = train_quiet(&cfg, &dir, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(
            "protocol: observe 40 steps ([train] context_windows = 2 windows of 20), predict 80 \
             of 120; masks in windows of 20 steps (the model's window)"
        ),
        "{}",
        stderr(&o)
    );
    let eval = std::fs::read_to_string(dir.join("eval.json")).unwrap();
    assert!(eval.contains("\"context\": 40"), "{eval}");

    // The context and the masks' window as keys of their own.
    write(
        &cfg,
        &text.replace(
            "[train]\nepochs = 1\n",
            "[train]\nepochs = 1\ncontext_steps = 30\nmask_window = 12\n",
        ),
    );
    let o = train_quiet(&cfg, &dir, &["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(
            "observe 30 steps ([train] context_steps), predict 90 of 120; masks in windows of \
             12 steps ([train] mask_window)"
        ),
        "{}",
        stderr(&o)
    );
    let eval = std::fs::read_to_string(dir.join("eval.json")).unwrap();
    assert!(eval.contains("\"context\": 30"), "{eval}");
    // `mts3 eval` of the checkpoint keeps the run's context.
    let o = run(bin().args(["eval", "--checkpoint"]).arg(&dir));
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("observe 30 steps"), "{out}");

    // A context that covers the sequence is refused before anything is written, by its key.
    write(
        &cfg,
        &text.replace(
            "[train]\nepochs = 1\n",
            "[train]\nepochs = 1\ncontext_steps = 120\n",
        ),
    );
    let o = train_quiet(&cfg, &root.join("refused"), &[]);
    assert_error(
        &o,
        &["[train] context_steps = 120", "nothing is left to predict"],
    );
    assert!(!root.join("refused").exists());
    // A mask window longer than the windows, likewise.
    write(
        &cfg,
        &text.replace(
            "[train]\nepochs = 1\n",
            "[train]\nepochs = 1\nmask_window = 121\n",
        ),
    );
    let o = train_quiet(&cfg, &root.join("refused"), &[]);
    assert_error(&o, &["[train] mask_window = 121", "seq_len = 120"]);
    assert!(!root.join("refused").exists());
    let _ = std::fs::remove_dir_all(&root);
}
