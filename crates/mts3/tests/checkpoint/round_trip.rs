//! Round trips: the same predictions bit for bit, a paper-size model and its training state,
//! and Python's `safetensors` package reading the file.

use mts3::checkpoint::{Checkpoint, DataDescription, load_train_state, save_train_state};
use mts3::data::{Dataset, Normalizer};
use mts3::ssm::{ModelConfig, Mts3};
use mts3::train::Training;
use mts3::train::{Forecaster, TrainConfig, predict};

use super::support::*;

#[test]
fn a_round_trip_gives_bit_identical_predictions() {
    let dir = Folder::new("roundtrip");
    let (ck, data) = checkpoint(3, 7);
    let path = dir.join("checkpoint.safetensors");
    ck.save(&path).unwrap();
    let back = Checkpoint::load(&path).unwrap();

    let (a, b) = (&ck.model.store(), &back.model.store());
    assert_eq!(a.len(), b.len());
    for (i, j) in a.ids().zip(b.ids()) {
        assert_eq!(a.name(i).unwrap(), b.name(j).unwrap());
        assert_eq!(a.value(i).unwrap().shape(), b.value(j).unwrap().shape());
        assert_eq!(
            bits(a.value(i).unwrap().as_slice()),
            bits(b.value(j).unwrap().as_slice())
        );
    }
    assert_eq!(
        back.model.as_mts3().unwrap().config(),
        ck.model.as_mts3().unwrap().config()
    );
    assert_eq!(back.normalizer, ck.normalizer);
    assert_eq!(back.data, ck.data);
    assert_eq!(back.train, ck.train);
    assert_eq!(back.crate_version, env!("CARGO_PKG_VERSION"));

    let (p, q) = (
        predict(&ck.model, &data, 1, 1).unwrap(),
        predict(&back.model, &data, 1, 1).unwrap(),
    );
    assert_eq!(bits(&p.mean), bits(&q.mean));
    assert_eq!(bits(&p.var), bits(&q.var));

    // The same checkpoint is the same bytes (the header's keys in order), and loading and
    // saving again changes nothing.
    let bytes = std::fs::read(&path).unwrap();
    for _ in 0..5 {
        assert!(ck.to_bytes(&path).unwrap() == bytes);
    }
    assert!(back.to_bytes(&path).unwrap() == bytes);

    // Without a training configuration too.
    let ck = Checkpoint { train: None, ..ck };
    ck.save(&path).unwrap();
    assert_eq!(Checkpoint::load(&path).unwrap().train, None);
    assert_eq!(dir.files(), ["checkpoint.safetensors"]);
}

fn python_has_safetensors() -> bool {
    std::process::Command::new("python3")
        .args(["-c", "import safetensors, numpy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

#[test]
fn python_reads_the_checkpoint() {
    if !python_has_safetensors() {
        // A missing reader is a visible skip, and an error where CI says it installed one.
        let why = "python3 with safetensors and numpy not found (pip install safetensors numpy)";
        assert!(
            std::env::var_os("MTS3_REQUIRE_PYTHON").is_none(),
            "MTS3_REQUIRE_PYTHON is set but {why}"
        );
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED python_reads_the_checkpoint: {why}"
        );
        return;
    }
    let dir = Folder::new("python");
    let (ck, _) = checkpoint(3, 7);
    let path = dir.join("checkpoint.safetensors");
    ck.save(&path).unwrap();
    let script = r#"
import json, sys
from safetensors import safe_open
with safe_open(sys.argv[1], framework="np") as f:
    meta = f.metadata()
    config = json.loads(meta["model_config"])
    a = f.get_tensor("fast.A")
    print(json.dumps({"keys": sorted(meta), "latent": config["latent"],
                      "shape": list(a.shape), "dtype": str(a.dtype),
                      "a00": float(a[0, 0]), "n": len(list(f.keys()))}))
"#;
    let out = std::process::Command::new("python3")
        .args(["-c", script])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let keys: Vec<&str> = v["keys"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k.as_str().unwrap())
        .collect();
    assert_eq!(
        keys,
        [
            "checksum",
            "crate_version",
            "data",
            "format",
            "format_version",
            "model_config",
            "normalizer",
            "train_config"
        ]
    );
    assert_eq!(v["latent"], 3);
    assert_eq!(v["shape"], serde_json::json!([6, 6]));
    assert_eq!(v["dtype"], "float32");
    assert_eq!(v["n"], ck.model.store().len());
    let store = &ck.model.store();
    let a00 = store.value(store.id("fast.A").unwrap()).unwrap().as_slice()[0];
    assert_eq!(v["a00"].as_f64().unwrap(), f64::from(a00));
}

#[test]
fn a_paper_size_model_and_its_training_state_round_trip() {
    // The paper's sizes (latent 30, hidden 120 / 240, H = 75) on the Schunk arm's channel counts
    // (4 joint angles, 4 torques): the time and size are printed with `--nocapture`.
    let dir = Folder::new("paper");
    let raw = raw_data();
    let cfg = ModelConfig {
        obs_dim: 4,
        act_dim: 4,
        ..ModelConfig::default()
    };
    let model = Mts3::<f32>::new(cfg.check().unwrap(), 3).unwrap();
    let scalars = model.store.num_scalars();
    let stats = |d| mts3::data::ChannelStats::identity(d);
    let normalizer = Normalizer {
        obs: stats(4),
        act: stats(4),
        targets: stats(4),
    };
    let mut data = DataDescription::of("Schunk arm (sizes only)", &raw, &raw);
    data.obs_channels = mts3::data::Channel::numbered("q", 4, "rad");
    data.act_channels = mts3::data::Channel::numbered("tau", 4, "N m");
    let ck = Checkpoint::new(model.into(), normalizer, data, Some(TrainConfig::default()));
    let path = dir.join("checkpoint.safetensors");
    let t = std::time::Instant::now();
    ck.save(&path).unwrap();
    let saved = t.elapsed();
    let t = std::time::Instant::now();
    let back = Checkpoint::load(&path).unwrap();
    let loaded = t.elapsed();
    let size = std::fs::metadata(&path).unwrap().len() as usize;
    // 4 bytes a scalar and a header of a few kilobytes.
    assert!(
        size > 4 * scalars && size < 4 * scalars + 64 * 1024,
        "{size}"
    );
    for (i, j) in ck.model.store().ids().zip(back.model.store().ids()) {
        assert_eq!(
            bits(ck.model.store().value(i).unwrap().as_slice()),
            bits(back.model.store().value(j).unwrap().as_slice())
        );
    }
    println!(
        "paper-size checkpoint: {scalars} parameters, {size} bytes, save {saved:?}, load {loaded:?}"
    );

    // Its training state after one step (two sequences of 225 steps, smooth signals).
    let (n, t) = (2, 225);
    let wave = |k: usize, f: f32| {
        (0..n * t * 4)
            .map(|i| (i as f32 * f + k as f32).sin())
            .collect()
    };
    let meta = mts3::data::Metadata::new(
        mts3::data::Channel::numbered("q", 4, "rad"),
        mts3::data::Channel::numbered("tau", 4, "N m"),
        250.0,
        "sines",
    );
    let seqs = Dataset::new(n, t, wave(0, 0.01), wave(1, 0.03), wave(2, 0.01), meta).unwrap();
    let mut m = back.model;
    let tc = TrainConfig {
        epochs: 1,
        batch_size: 2,
        ..TrainConfig::default()
    };
    let mut run = Training::new(&m, &seqs, &seqs, &tc).unwrap();
    run.run_epoch(&mut m).unwrap();
    let state = run.state(&m).unwrap();
    let state_path = dir.join("train-state.safetensors");
    let t0 = std::time::Instant::now();
    save_train_state(&state_path, &state).unwrap();
    let saved = t0.elapsed();
    let t0 = std::time::Instant::now();
    assert_eq!(load_train_state(&state_path, &m).unwrap(), state);
    let loaded = t0.elapsed();
    let size = std::fs::metadata(&state_path).unwrap().len() as usize;
    assert!(
        size > 16 * scalars && size < 16 * scalars + 256 * 1024,
        "{size}"
    );
    println!("paper-size training state: {size} bytes, save {saved:?}, load {loaded:?}");
}
