//! The checkpoint file: a round trip gives the same predictions bit for bit; every kind of
//! corruption is an `Error::Checkpoint` naming what is wrong; writes are atomic; Python's
//! `safetensors` package reads the file.

use std::collections::HashMap;
use std::path::PathBuf;

use mts3::Error;
use mts3::checkpoint::{Checkpoint, DataDescription, load_train_state, save_train_state};
use mts3::data::{Dataset, Normalizer};
use mts3::ssm::train::Training;
use mts3::ssm::{ModelConfig, Mts3, TrainConfig, predict};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};

/// A fresh folder for one test (removed by [`Folder::drop`]).
struct Folder(PathBuf);

impl Folder {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("mts3-ckpt-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Self(p)
    }
    fn join(&self, f: &str) -> PathBuf {
        self.0.join(f)
    }
    fn files(&self) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(&self.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }
}

impl Drop for Folder {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn raw_data() -> Dataset {
    let sim = mts3::sim::preset("switching-lds").unwrap().simulator;
    sim.simulate(4, 30, 1).unwrap().to_dataset().unwrap()
}

fn model_config(d: &Dataset, latent: usize) -> ModelConfig {
    ModelConfig {
        obs_dim: d.obs_dim(),
        act_dim: d.act_dim(),
        latent,
        strides: vec![10],
        encoder_hidden: 8,
        control_hidden: 8,
        abstract_hidden: 8,
        decoder_hidden: 8,
        ..ModelConfig::default()
    }
}

fn checkpoint(latent: usize, seed: u64) -> (Checkpoint, Dataset) {
    let raw = raw_data();
    let normalizer = Normalizer::fit(&raw).unwrap();
    let data = normalizer.normalize(&raw).unwrap();
    let model = Mts3::<f32>::new(model_config(&raw, latent).check().unwrap(), seed).unwrap();
    let description = DataDescription::of("switching-lds, 4 × 30 steps, seed 1", &raw, &raw);
    let train = TrainConfig {
        lr: 1.0 / 3.0 * 1e-2,
        ..TrainConfig::default()
    };
    (
        Checkpoint::new(model, normalizer, description, Some(train)),
        data,
    )
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn reason(r: mts3::Result<Checkpoint>) -> String {
    match r {
        Err(Error::Checkpoint { path, reason }) => {
            assert!(path.to_string_lossy().ends_with(".safetensors"), "{path:?}");
            reason
        }
        Err(e) => panic!("expected Error::Checkpoint, got {e}"),
        Ok(_) => panic!("expected Error::Checkpoint, the file loaded"),
    }
}

/// The tensors and metadata of a file, to rewrite it.
struct Parts {
    tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
    meta: HashMap<String, String>,
}

impl Parts {
    fn of(bytes: &[u8]) -> Self {
        let st = SafeTensors::deserialize(bytes).unwrap();
        let (_, header) = SafeTensors::read_metadata(bytes).unwrap();
        let mut tensors: Vec<_> = st
            .iter()
            .map(|(n, t)| {
                (
                    n.to_string(),
                    t.dtype(),
                    t.shape().to_vec(),
                    t.data().to_vec(),
                )
            })
            .collect();
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        Self {
            tensors,
            meta: header.metadata().clone().unwrap(),
        }
    }
    fn bytes(&self, with_meta: bool) -> Vec<u8> {
        let views: Vec<(&str, TensorView<'_>)> = self
            .tensors
            .iter()
            .map(|(n, d, s, b)| (n.as_str(), TensorView::new(*d, s.clone(), b).unwrap()))
            .collect();
        safetensors::serialize(views, with_meta.then(|| self.meta.clone())).unwrap()
    }
    fn tensor(&mut self, name: &str) -> &mut (String, Dtype, Vec<usize>, Vec<u8>) {
        self.tensors.iter_mut().find(|t| t.0 == name).unwrap()
    }
}

#[test]
fn a_round_trip_gives_bit_identical_predictions() {
    let dir = Folder::new("roundtrip");
    let (ck, data) = checkpoint(3, 7);
    let path = dir.join("checkpoint.safetensors");
    ck.save(&path).unwrap();
    let back = Checkpoint::load(&path).unwrap();

    let (a, b) = (&ck.model.store, &back.model.store);
    assert_eq!(a.len(), b.len());
    for (i, j) in a.ids().zip(b.ids()) {
        assert_eq!(a.name(i).unwrap(), b.name(j).unwrap());
        assert_eq!(a.value(i).unwrap().shape(), b.value(j).unwrap().shape());
        assert_eq!(
            bits(a.value(i).unwrap().as_slice()),
            bits(b.value(j).unwrap().as_slice())
        );
    }
    assert_eq!(back.model.config(), ck.model.config());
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

#[test]
fn every_corruption_is_a_checkpoint_error_that_says_what() {
    let dir = Folder::new("corrupt");
    let (ck, _) = checkpoint(3, 7);
    let path = dir.join("checkpoint.safetensors");
    let good = ck.to_bytes(&path).unwrap();
    let load = |bytes: &[u8]| Checkpoint::from_bytes(bytes, &path);
    load(&good).unwrap();

    // Truncated anywhere, or empty.
    for len in [0, 4, 8, 20, good.len() / 2, good.len() - 1] {
        let r = reason(load(&good[..len]));
        assert!(r.contains("not a readable safetensors file"), "{len}: {r}");
    }
    // Garbage appended.
    let mut longer = good.clone();
    longer.extend_from_slice(b"garbage");
    assert!(reason(load(&longer)).contains("not a readable safetensors file"));

    // Any byte of the header flipped: it is ASCII JSON, so a flipped byte is invalid UTF-8.
    let n = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    for at in (8..8 + n).step_by(13) {
        let mut b = good.clone();
        b[at] ^= 0xff;
        reason(load(&b));
    }
    // The header's length field changed.
    let mut b = good.clone();
    b[0] ^= 0x01;
    assert!(reason(load(&b)).contains("not a readable safetensors file"));

    // A flipped byte of tensor data: the checksum.
    let mut b = good.clone();
    let last = b.len() - 3;
    b[last] ^= 0x10;
    let r = reason(load(&b));
    assert!(r.contains("tensor_checksum"), "{r}");

    // A tensor removed, added, or of another dtype or shape.
    let mut p = Parts::of(&good);
    p.tensors.retain(|t| t.0 != "fast.A");
    let r = reason(load(&p.bytes(true)));
    assert!(r.contains("tensor `fast.A` (F32 [6, 6]) missing"), "{r}");

    let mut p = Parts::of(&good);
    p.tensors
        .push(("extra.weight".into(), Dtype::F32, vec![1, 2], vec![0; 8]));
    let r = reason(load(&p.bytes(true)));
    assert!(
        r.contains("unexpected tensor(s), e.g. `extra.weight`"),
        "{r}"
    );

    let mut p = Parts::of(&good);
    let t = p.tensor("fast.A");
    t.1 = Dtype::F64;
    t.2 = vec![6, 3];
    let r = reason(load(&p.bytes(true)));
    assert!(
        r.contains("tensor `fast.A`: dtype F64, expected F32"),
        "{r}"
    );

    let mut p = Parts::of(&good);
    p.tensor("fast.A").2 = vec![4, 9];
    let r = reason(load(&p.bytes(true)));
    assert!(
        r.contains("tensor `fast.A`: shape [4, 9], expected [6, 6]"),
        "{r}"
    );

    // A non-finite value (the checksum is removed, as another tool would write it).
    let mut p = Parts::of(&good);
    p.meta.remove("tensor_checksum");
    p.tensor("fast.A").3[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
    let r = reason(load(&p.bytes(true)));
    assert!(r.contains("tensor `fast.A`: value 1 is NaN"), "{r}");

    // The tensors of a model with latent size 3 under a config that says 4.
    let (other, _) = checkpoint(4, 7);
    let mut p = Parts::of(&good);
    p.meta.insert(
        "model_config".into(),
        serde_json::to_string(other.model.config().as_config()).unwrap(),
    );
    let r = reason(load(&p.bytes(true)));
    assert!(r.contains("shape [") && r.contains("expected ["), "{r}");

    // Metadata: none at all, a key missing, unparsable JSON, another format, a newer version.
    let r = reason(load(&Parts::of(&good).bytes(false)));
    assert!(r.contains("no `__metadata__`"), "{r}");
    let mut p = Parts::of(&good);
    p.meta.remove("data");
    let r = reason(load(&p.bytes(true)));
    assert!(r.contains("metadata key `data` missing"), "{r}");
    let mut p = Parts::of(&good);
    p.meta.insert("normalizer".into(), "{\"obs\": [1, 2".into());
    let r = reason(load(&p.bytes(true)));
    assert!(
        r.contains("metadata `normalizer` is not a normalizer in JSON"),
        "{r}"
    );
    let mut p = Parts::of(&good);
    p.meta.insert("format".into(), "pytorch".into());
    let r = reason(load(&p.bytes(true)));
    assert!(
        r.contains("`format` is \"pytorch\", expected \"mts3-checkpoint\""),
        "{r}"
    );
    for v in ["2", "x", "0"] {
        let mut p = Parts::of(&good);
        p.meta.insert("format_version".into(), v.into());
        let r = reason(load(&p.bytes(true)));
        assert!(r.contains("format_version"), "{v}: {r}");
    }
    let mut p = Parts::of(&good);
    p.meta.insert("format_version".into(), "2".into());
    assert!(reason(load(&p.bytes(true))).contains("upgrade mts3"));

    // A normalizer of other channel counts than the model.
    let mut p = Parts::of(&good);
    let mut norm = ck.normalizer.clone();
    norm.obs.mean.pop();
    p.meta
        .insert("normalizer".into(), serde_json::to_string(&norm).unwrap());
    let r = reason(load(&p.bytes(true)));
    assert!(r.contains("normalizer.obs"), "{r}");

    // Another crate version of the same format version loads, and says so.
    let mut p = Parts::of(&good);
    p.meta.insert("crate_version".into(), "0.0.1".into());
    assert_eq!(load(&p.bytes(true)).unwrap().crate_version, "0.0.1");

    // A training state is not a checkpoint, and the other way round.
    let (mut m, data) = (
        Mts3::<f32>::new(ck.model.config().clone(), 1).unwrap(),
        checkpoint(3, 7).1,
    );
    let tc = TrainConfig {
        epochs: 1,
        batch_size: 2,
        threads: 1,
        ..TrainConfig::default()
    };
    let mut run = Training::new(&m, &data, &data, &tc).unwrap();
    run.run_epoch(&mut m).unwrap();
    let state_path = dir.join("train-state.safetensors");
    save_train_state(&state_path, &run.state(&m).unwrap()).unwrap();
    let r = reason(Checkpoint::load(&state_path));
    assert!(
        r.contains("a training state: load it with `load_train_state`"),
        "{r}"
    );
    std::fs::write(&path, &good).unwrap();
    match load_train_state(&path, &m) {
        Err(Error::Checkpoint { reason, .. }) => {
            assert!(reason.contains("expected \"mts3-train-state\""), "{reason}")
        }
        other => panic!("{other:?}"),
    }
    // A file that does not exist is an I/O error naming it.
    match Checkpoint::load(&dir.join("missing.safetensors")) {
        Err(Error::Io { path, .. }) => assert!(path.ends_with("missing.safetensors")),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_training_state_of_another_model_is_refused() {
    let dir = Folder::new("state");
    let (ck, data) = checkpoint(3, 7);
    let mut m = ck.model;
    let tc = TrainConfig {
        epochs: 2,
        batch_size: 2,
        threads: 2,
        ..TrainConfig::default()
    };
    let mut run = Training::new(&m, &data, &data, &tc).unwrap();
    run.run_epoch(&mut m).unwrap();
    let state = run.state(&m).unwrap();
    let path = dir.join("train-state.safetensors");
    save_train_state(&path, &state).unwrap();
    assert_eq!(load_train_state(&path, &m).unwrap(), state);

    // Latent 4 where latent 3 was trained.
    let (other, _) = checkpoint(4, 7);
    match load_train_state(&path, &other.model) {
        Err(Error::Checkpoint { reason, .. }) => {
            assert!(
                reason.contains("tensor `params/") && reason.contains("shape"),
                "{reason}"
            )
        }
        other => panic!("{other:?}"),
    }
    // A moment tensor removed.
    let good = std::fs::read(&path).unwrap();
    let mut p = Parts::of(&good);
    p.tensors.retain(|t| t.0 != "adam_v/fast.A");
    std::fs::write(&path, p.bytes(true)).unwrap();
    match load_train_state(&path, &m) {
        Err(Error::Checkpoint { reason, .. }) => {
            assert!(
                reason.contains("tensor `adam_v/fast.A` (F32 [6, 6]) missing"),
                "{reason}"
            )
        }
        other => panic!("{other:?}"),
    }
    // Progress that does not fit the tensors.
    let mut p = Parts::of(&good);
    let mut progress = state.progress.clone();
    progress.epoch = 5;
    p.meta.insert(
        "train_progress".into(),
        serde_json::to_string(&progress).unwrap(),
    );
    std::fs::write(&path, p.bytes(true)).unwrap();
    assert!(matches!(
        load_train_state(&path, &m),
        Err(Error::Checkpoint { .. })
    ));
}

#[test]
fn a_failed_write_leaves_the_old_file_and_no_temporary_file() {
    let dir = Folder::new("atomic");
    let (ck, _) = checkpoint(3, 7);
    let path = dir.join("checkpoint.safetensors");
    ck.save(&path).unwrap();
    let old = std::fs::read(&path).unwrap();
    let (newer, _) = checkpoint(3, 8);

    // Into a folder that does not exist, or below a file.
    for bad in [
        dir.join("missing/checkpoint.safetensors"),
        path.join("x.safetensors"),
    ] {
        assert!(matches!(newer.save(&bad), Err(Error::Io { .. })), "{bad:?}");
    }
    // Over a folder: the temporary file is written, the rename fails, the temporary file goes.
    std::fs::create_dir(dir.join("taken")).unwrap();
    assert!(matches!(
        newer.save(&dir.join("taken")),
        Err(Error::Io { .. })
    ));
    // A checkpoint that must not be written (a non-finite parameter) fails before writing.
    let mut broken = checkpoint(3, 9).0;
    let id = broken.model.store.ids().next().unwrap();
    broken.model.store.value_mut(id).unwrap().as_mut_slice()[0] = f32::INFINITY;
    match broken.save(&path) {
        Err(Error::Checkpoint { reason, .. }) => assert!(reason.contains("refusing"), "{reason}"),
        other => panic!("{other:?}"),
    }
    assert_eq!(std::fs::read(&path).unwrap(), old);
    assert_eq!(dir.files(), ["checkpoint.safetensors", "taken"]);

    // A read-only folder (not for root, whom permissions do not stop).
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let ro = Folder::new("readonly");
        let p = ro.join("checkpoint.safetensors");
        ck.save(&p).unwrap();
        std::fs::set_permissions(&ro.0, std::fs::Permissions::from_mode(0o555)).unwrap();
        if std::fs::File::create(ro.join("probe")).is_ok() {
            println!("note: running as root, the read-only folder case is skipped");
            let _ = std::fs::remove_file(ro.join("probe"));
        } else {
            assert!(matches!(newer.save(&p), Err(Error::Io { .. })));
            assert_eq!(std::fs::read(&p).unwrap(), old);
            assert_eq!(ro.files(), ["checkpoint.safetensors"]);
        }
        std::fs::set_permissions(&ro.0, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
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
        println!(
            "note: python3 with safetensors and numpy not found; skipped (pip install safetensors numpy)"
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
            "crate_version",
            "data",
            "format",
            "format_version",
            "model_config",
            "normalizer",
            "tensor_checksum",
            "train_config"
        ]
    );
    assert_eq!(v["latent"], 3);
    assert_eq!(v["shape"], serde_json::json!([6, 6]));
    assert_eq!(v["dtype"], "float32");
    assert_eq!(v["n"], ck.model.store.len());
    let store = &ck.model.store;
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
    let ck = Checkpoint::new(model, normalizer, data, Some(TrainConfig::default()));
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
    for (i, j) in ck.model.store.ids().zip(back.model.store.ids()) {
        assert_eq!(
            bits(ck.model.store.value(i).unwrap().as_slice()),
            bits(back.model.store.value(j).unwrap().as_slice())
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
