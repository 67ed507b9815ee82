//! The `mts3` program end to end: a tiny run through `train`, `eval`, `predict`, `resume`, and
//! bad input of every kind giving one readable line on stderr and a non-zero exit, never a panic.

use std::path::Path;

use crate::program;
use program::{TINY, assert_error, bin, run, stderr, tmp};

/// The header (as JSON, key order ignored) and the tensor bytes of a safetensors file.
fn safetensors_parts(path: &Path) -> (serde_json::Value, Vec<u8>) {
    let b = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let header = serde_json::from_slice(&b[8..8 + n]).unwrap();
    (header, b[8 + n..].to_vec())
}

fn write(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap();
}

#[test]
fn train_eval_predict_and_resume_equals_an_uninterrupted_run() {
    let dir = tmp("flow");
    let cfg = dir.join("tiny.toml");
    write(&cfg, TINY);

    // Uninterrupted: 4 epochs.
    let full = dir.join("full");
    let o = run(bin()
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&full)
        .arg("--quiet"));
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [
        "config.toml",
        "metrics.csv",
        "checkpoint.safetensors",
        "train-state.safetensors",
        "eval.md",
        "eval.json",
        "prediction.png",
        "prediction.svg",
        "training.png",
    ] {
        assert!(full.join(f).is_file(), "{f} missing");
    }
    let metrics = std::fs::read_to_string(full.join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 5, "{metrics}");
    assert!(metrics.starts_with("epoch,train_nll,val_nll,val_coverage_90,elapsed_s"));

    // Interrupted after 2 epochs, then resumed.
    let part = dir.join("part");
    let o = run(bin()
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&part)
        .args(["--quiet", "--stop-after", "2"]));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("mts3 resume"));
    assert!(
        !part.join("eval.md").exists(),
        "a stopped run is not scored"
    );
    let o = run(bin().arg("resume").arg(&part).arg("--quiet"));
    assert!(o.status.success(), "{}", stderr(&o));
    let (ha, ta) = safetensors_parts(&full.join("checkpoint.safetensors"));
    let (hb, tb) = safetensors_parts(&part.join("checkpoint.safetensors"));
    assert!(
        ta == tb,
        "resumed weights differ from the uninterrupted run's"
    );
    assert_eq!(ha, hb, "resumed checkpoint header differs");
    assert!(
        std::fs::read(full.join("checkpoint.safetensors")).unwrap()
            == std::fs::read(part.join("checkpoint.safetensors")).unwrap(),
        "the same model gives the same checkpoint bytes"
    );
    // Every column but the seconds (`elapsed_s`, the fifth).
    let strip = |s: String| -> Vec<String> {
        s.lines()
            .map(|l| {
                let mut f: Vec<&str> = l.split(',').collect();
                f.remove(4);
                f.join(",")
            })
            .collect()
    };
    assert_eq!(
        strip(metrics),
        strip(std::fs::read_to_string(part.join("metrics.csv")).unwrap()),
        "losses per epoch"
    );
    assert_eq!(
        std::fs::read_to_string(full.join("eval.md"))
            .unwrap()
            .lines()
            .skip(3)
            .collect::<Vec<_>>(),
        std::fs::read_to_string(part.join("eval.md"))
            .unwrap()
            .lines()
            .skip(3)
            .collect::<Vec<_>>(),
        "test scores"
    );

    // Eval prints the tables.
    let ckpt = full.join("checkpoint.safetensors");
    let o = run(bin().args(["eval", "--checkpoint"]).arg(&ckpt));
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("| horizon steps |") && out.contains("hold the last observation"),
        "{out}"
    );

    // Predict from CSV context and actions: 15 observed steps, 30 planned actions.
    let ctx: String = (0..15)
        .map(|t| format!("{},{}\n", t as f32 * 0.01, 0.5))
        .collect();
    let act: String = (0..30)
        .map(|t| format!("{},{}\n", (t as f32 * 0.3).sin(), 0.0))
        .collect();
    write(&dir.join("ctx.csv"), &ctx);
    write(&dir.join("act.csv"), &act);
    let npz = dir.join("pred.npz");
    let o = run(bin()
        .args(["predict", "--checkpoint"])
        .arg(&ckpt)
        .arg("--context")
        .arg(dir.join("ctx.csv"))
        .arg("--actions")
        .arg(dir.join("act.csv"))
        .arg("--out")
        .arg(&npz));
    assert!(o.status.success(), "{}", stderr(&o));
    let mut z = mts3::data::Npz::open(&npz).unwrap();
    let mean = z.array("mean").unwrap();
    let var = z.array("var").unwrap();
    assert_eq!(mean.shape, vec![1, 16, 2]);
    assert_eq!(var.shape, vec![1, 16, 2]);
    assert!(var.data.iter().all(|v| *v > 0.0 && v.is_finite()));

    // Errors of use: a predict whose actions do not cover whole windows, a mismatched checkpoint.
    write(
        &dir.join("act-short.csv"),
        &act.lines()
            .take(20)
            .map(|l| format!("{l}\n"))
            .collect::<String>(),
    );
    let o = run(bin()
        .args(["predict", "--checkpoint"])
        .arg(&ckpt)
        .arg("--context")
        .arg(dir.join("ctx.csv"))
        .arg("--actions")
        .arg(dir.join("act-short.csv"))
        .arg("--out")
        .arg(&npz));
    assert_error(&o, &["multiple of the model's top window 15"]);
    let wrong = "0.1,0.2,0.3\n".repeat(15);
    write(&dir.join("ctx3.csv"), &wrong);
    let o = run(bin()
        .args(["predict", "--checkpoint"])
        .arg(&ckpt)
        .arg("--context")
        .arg(dir.join("ctx3.csv"))
        .arg("--actions")
        .arg(dir.join("act.csv"))
        .arg("--out")
        .arg(&npz));
    assert_error(&o, &["ctx3.csv", "3 channels", "expects 2"]);

    // The output never overwrites an input, and its name says its format: NPZ only.
    let predict_from = |context: &std::path::Path, out: &std::path::Path| {
        run(bin()
            .args(["predict", "--checkpoint"])
            .arg(&ckpt)
            .arg("--context")
            .arg(context)
            .arg("--actions")
            .arg(dir.join("act.csv"))
            .arg("--out")
            .arg(out))
    };
    let predict_to = |out: &std::path::Path| predict_from(&dir.join("ctx.csv"), out);
    let o = predict_to(&dir.join("ctx.csv"));
    assert_error(&o, &["--out", "ctx.csv", ".npz"]);
    assert_eq!(std::fs::read_to_string(dir.join("ctx.csv")).unwrap(), ctx);
    let o = predict_to(&dir.join("pred.csv"));
    assert_error(&o, &["--out", "pred.csv", ".npz"]);
    assert!(!dir.join("pred.csv").exists());
    // An input value far beyond the training data is refused at the input, by file and value.
    let huge: String = (0..15)
        .map(|t| {
            if t == 7 {
                "1e30,0.5\n".to_string()
            } else {
                format!("{},0.5\n", t as f32 * 0.01)
            }
        })
        .collect();
    write(&dir.join("ctx-huge.csv"), &huge);
    let o = predict_from(&dir.join("ctx-huge.csv"), &npz);
    assert_error(
        &o,
        &["ctx-huge.csv", "step 7", "channel 0", "standard deviations"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_config_names_the_key_and_the_file() {
    let dir = tmp("badcfg");
    let cfg = dir.join("run.toml");
    write(&cfg, &TINY.replace("latent = 4", "latnt = 4"));
    let o = run(bin().args(["train", "--config"]).arg(&cfg).arg("--quiet"));
    assert_error(&o, &["run.toml", "latnt"]);
    write(&cfg, &TINY.replace("seq_len = 60", "seq_len = 50"));
    let o = run(bin().args(["train", "--config"]).arg(&cfg).arg("--quiet"));
    assert_error(&o, &["seq_len", "15"]);
    write(&cfg, "[data\nsimulator = 1");
    let o = run(bin().args(["train", "--config"]).arg(&cfg).arg("--quiet"));
    assert_error(&o, &["run.toml"]);
    let o = run(bin()
        .args(["train", "--config"])
        .arg(dir.join("missing.toml")));
    assert_error(&o, &["missing.toml"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_data_is_named() {
    let dir = tmp("nodata");
    let o = run(bin()
        .args(["train", "--preset", "schunk", "--data"])
        .arg(dir.join("no-such-folder"))
        .args(["--quiet", "--out"])
        .arg(dir.join("run")));
    assert_error(&o, &["no-such-folder"]);
    let o = run(bin().args(["train", "--preset", "schunk", "--quiet"]));
    assert_error(&o, &["--data"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn nan_in_data_is_named_with_its_place() {
    let dir = tmp("nan");
    let data = dir.join("logs");
    for k in 0..4 {
        let sub = data.join(format!("run_{k}"));
        std::fs::create_dir_all(&sub).unwrap();
        let mut states = String::new();
        let mut inputs = String::new();
        for t in 0..40 {
            let v = if k == 2 && t == 17 {
                "NaN".to_string()
            } else {
                format!("{}", (t as f32 * 0.1).sin())
            };
            states.push_str(&format!("{v},0.5\n"));
            if t < 39 {
                inputs.push_str("0.1\n");
            }
        }
        write(&sub.join("trajectory.csv"), &states);
        write(&sub.join("input.csv"), &inputs);
    }
    let cfg = dir.join("run.toml");
    write(
        &cfg,
        "[data]\npath = \"logs\"\nseq_len = 20\nrate_hz = 100.0\ntime_file = \"\"\n",
    );
    // `time_file` belongs in [data.csv]: an unknown key first.
    let o = run(bin().args(["train", "--config"]).arg(&cfg).arg("--quiet"));
    assert_error(&o, &["time_file"]);
    write(
        &cfg,
        "[data]\npath = \"logs\"\nseq_len = 20\nrate_hz = 100.0\n[data.csv]\ntime_file = \"\"\n[model]\nstrides = [10]\n[train]\ncontext_windows = 1\n",
    );
    let o = run(bin()
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--quiet")
        .arg("--out")
        .arg(dir.join("run")));
    assert_error(&o, &["run_2", "trajectory.csv"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_file_that_is_no_checkpoint_is_refused() {
    let dir = tmp("notckpt");
    let f = dir.join("weights.safetensors");
    write(&f, "this is not a safetensors file");
    let o = run(bin().args(["eval", "--checkpoint"]).arg(&f));
    assert_error(&o, &["weights.safetensors"]);
    let o = run(bin()
        .args(["eval", "--checkpoint"])
        .arg(dir.join("none.safetensors")));
    assert_error(&o, &["none.safetensors"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_subcommand_has_help() {
    for sub in ["train", "resume", "eval", "predict", "demo", "reproduce"] {
        let o = run(bin().args([sub, "--help"]));
        assert!(o.status.success(), "{sub} --help");
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(out.contains("Usage: mts3 "), "{sub}: {out}");
    }
    let o = run(bin().arg("no-such-command"));
    assert_eq!(o.status.code(), Some(2));
}

/// The README's main command, with a budget of seconds (the README's default is 3 minutes).
#[test]
fn the_demo_writes_its_plots_checkpoints_and_table() {
    let dir = tmp("demo");
    let out = dir.join("mts3-demo");
    let o = run(bin()
        .args(["demo", "--minutes", "0.05", "--quiet", "--out"])
        .arg(&out));
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [
        "prediction.png",
        "prediction.svg",
        "horizon-rmse.png",
        "horizon-nll.svg",
        "training.png",
        "results.md",
        "mts3/checkpoint.safetensors",
        "one-level/checkpoint.safetensors",
        "mts3/metrics.csv",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(
        md.contains("MTS3 RMSE") && md.contains("hold last RMSE"),
        "{md}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `cargo xtask reproduce --quick` runs `mts3 reproduce --quick`; here on one dataset (the
/// wheeled robot: the models, the ablations, the H sweep and the long open loop run on it), two
/// seeds, two epochs a run. A second call finds every run finished and trains nothing.
#[test]
fn reproduce_quick_writes_every_table_and_figure_and_resumes() {
    let dir = tmp("reproduce");
    let docs = dir.join("docs");
    std::fs::create_dir_all(&docs).unwrap();
    write(
        &docs.join("RESULTS.md"),
        "# Results\n\nHand-written text stays.\n",
    );
    let reproduce = || {
        let o = run(bin()
            .args(["reproduce", "--quick", "--only", "wheeled-terrain"])
            .args(["--out"])
            .arg(dir.join("runs"))
            .arg("--docs")
            .arg(&docs));
        assert!(o.status.success(), "{}", stderr(&o));
        stderr(&o)
    };
    let first = reproduce();
    assert!(first.contains("trained 2 epochs"), "{first}");
    let md = std::fs::read_to_string(docs.join("RESULTS.md")).unwrap();
    assert!(md.contains("Hand-written text stays."), "{md}");
    for part in [
        "as the paper's Table 1",
        "### wheeled-terrain",
        "| MTS3 |",
        "| HiP-RSSM",
        "| Multi-Transformer",
        "### Ablations",
        "| no memory",
        "| no action abstraction",
        "| no imputation",
        "### The time scale",
        "| H = 75",
        "### Long open loops",
        " ± ",
    ] {
        assert!(md.contains(part), "{part} missing:\n{md}");
    }
    for fig in ["rmse", "prediction", "ablation", "hsweep", "long"] {
        let png = docs.join(format!("img/reproduce-wheeled-terrain-{fig}.png"));
        assert!(png.is_file(), "{} missing", png.display());
    }
    // The second call trains nothing (every run is scored from its checkpoint) and replaces
    // the generated part instead of appending another.
    let second = reproduce();
    assert!(
        !second.contains("trained") && second.contains("finished before"),
        "{second}"
    );
    let again = std::fs::read_to_string(docs.join("RESULTS.md")).unwrap();
    assert_eq!(again.matches("### wheeled-terrain").count(), 1, "{again}");
    // A run recorded as diverged is shown as such and not trained again.
    let gru = std::fs::read_dir(dir.join("runs/wheeled-terrain"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("gru-seed1-")
        })
        .expect("the GRU's seed-1 run folder");
    std::fs::remove_file(gru.join("checkpoint.safetensors")).unwrap();
    write(
        &gru.join("diverged.txt"),
        "custom operation gru: forward produced NaN or infinity\n",
    );
    let third = reproduce();
    assert!(!third.contains("trained"), "{third}");
    let md = std::fs::read_to_string(docs.join("RESULTS.md")).unwrap();
    assert!(md.contains("| GRU (1 of 2 diverged) |"), "{md}");
    assert!(md.contains("forward produced NaN or infinity"), "{md}");
    let _ = std::fs::remove_dir_all(&dir);
}
