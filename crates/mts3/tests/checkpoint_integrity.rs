//! Integrity of checkpoints and training states end to end: the checksum covers the metadata
//! as well as the tensors, a file without it is refused unless it is of format version 1 (read
//! as before, the committed files of that version included), and the sizes a file's
//! `model_config` claims are checked against its tensors before a model is built.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use mts3::checkpoint::{Checkpoint, DataDescription, load_train_state, save_train_state};
use mts3::data::{Dataset, Normalizer};
use mts3::nn::TensorFile;
use mts3::ssm::{ModelConfig, Mts3};
use mts3::train::Training;
use mts3::train::{TrainConfig, predict};
use mts3::{Error, ModelSpec};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

fn raw_data() -> Dataset {
    let sim = mts3::sim::preset("switching-lds").unwrap().simulator;
    sim.simulate(4, 30, 1).unwrap().to_dataset().unwrap()
}

fn small_config(d: &Dataset) -> ModelConfig {
    ModelConfig {
        obs_dim: d.obs_dim(),
        act_dim: d.act_dim(),
        latent: 3,
        strides: vec![10],
        encoder_hidden: 8,
        control_hidden: 8,
        abstract_hidden: 8,
        decoder_hidden: 8,
        ..ModelConfig::default()
    }
}

/// A small checkpoint of `spec` (an untrained network) and the normalized data.
fn checkpoint_of(spec: ModelSpec) -> (Checkpoint, Dataset) {
    let raw = raw_data();
    let normalizer = Normalizer::fit(&raw).unwrap();
    let data = normalizer.normalize(&raw).unwrap();
    let description = DataDescription::of("switching-lds, 4 × 30 steps, seed 1", &raw, &raw);
    let train = TrainConfig::default();
    let net = spec.build(7).unwrap();
    (
        Checkpoint::new(net, normalizer, description, Some(train)),
        data,
    )
}

fn mts3_checkpoint() -> (Checkpoint, Dataset) {
    checkpoint_of(ModelSpec::Mts3(small_config(&raw_data())))
}

type Tensors = Vec<(String, Dtype, Vec<usize>, Vec<u8>)>;

fn parts(bytes: &[u8]) -> (Tensors, HashMap<String, String>) {
    let st = SafeTensors::deserialize(bytes).unwrap();
    let (_, header) = SafeTensors::read_metadata(bytes).unwrap();
    let tensors = st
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
    (tensors, header.metadata().clone().unwrap())
}

fn write(tensors: &Tensors, meta: &HashMap<String, String>) -> Vec<u8> {
    let views: Vec<(&str, TensorView<'_>)> = tensors
        .iter()
        .map(|(n, d, s, b)| (n.as_str(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(views, Some(meta.clone())).unwrap()
}

/// The file with its `checksum` recomputed: content that is wrong but intact.
fn sealed(tensors: &Tensors, meta: &HashMap<String, String>) -> Vec<u8> {
    let mut meta = meta.clone();
    meta.remove("checksum");
    let sum = TensorFile::parse(&write(tensors, &meta))
        .unwrap()
        .content_checksum("checksum");
    meta.insert("checksum".into(), sum);
    write(tensors, &meta)
}

/// As a file of format version 1 without a checksum (what an older mts3 or another tool wrote).
fn as_version_1(meta: &HashMap<String, String>) -> HashMap<String, String> {
    let mut meta = meta.clone();
    meta.remove("checksum");
    meta.remove("tensor_checksum");
    meta.insert("format_version".into(), "1".into());
    meta
}

fn reason<T: std::fmt::Debug>(r: mts3::Result<T>, file: &Path) -> String {
    match r {
        Err(Error::Checkpoint { path, reason }) => {
            assert_eq!(path, file);
            reason
        }
        Err(e) => panic!("expected Error::Checkpoint naming {file:?}, got {e}"),
        Ok(_) => panic!("expected Error::Checkpoint naming {file:?}, the file loaded"),
    }
}

/// Every position of an ASCII digit in the header of a safetensors file, with the digit
/// replaced by the next one: the JSON stays valid and the header keeps its length.
fn digit_flips(bytes: &[u8]) -> impl Iterator<Item = (usize, Vec<u8>)> + '_ {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (8..8 + n)
        .filter(|&i| bytes[i].is_ascii_digit())
        .map(move |i| {
            let mut b = bytes.to_vec();
            b[i] = b'0' + (bytes[i] - b'0' + 1) % 10;
            (i, b)
        })
}

#[test]
fn a_flipped_digit_anywhere_in_the_header_is_refused_naming_the_file() {
    let (ck, _) = mts3_checkpoint();
    let path = Path::new("runs/x/checkpoint.safetensors");
    let good = ck.to_bytes(path).unwrap();
    Checkpoint::from_bytes(&good, path).unwrap();
    let mut flips = 0;
    // Every third digit keeps the test fast; the digits are spread over every key.
    for (at, bad) in digit_flips(&good).step_by(3) {
        let r = Checkpoint::from_bytes(&bad, path);
        assert!(r.is_err(), "digit at byte {at} flipped: the file loaded");
        reason(r, path);
        flips += 1;
    }
    assert!(flips > 100, "{flips}");

    // The stored normalizer in particular: before, such a file loaded and every prediction
    // moved. Now it is called damaged.
    let (_, meta) = parts(&good);
    let norm = &meta["normalizer"];
    let text = String::from_utf8_lossy(&good);
    let escaped = serde_json::to_string(norm).unwrap();
    let start = text.find(&escaped[1..escaped.len() - 1]).unwrap();
    let digit = (start..start + norm.len())
        .find(|&i| good[i].is_ascii_digit())
        .unwrap();
    let mut bad = good.clone();
    bad[digit] = b'0' + (good[digit] - b'0' + 1) % 10;
    let r = reason(Checkpoint::from_bytes(&bad, path), path);
    assert!(r.contains("file damaged: metadata `checksum`"), "{r}");
}

#[test]
fn a_flipped_digit_in_a_training_state_is_refused() {
    let (ck, data) = mts3_checkpoint();
    let mut m = Mts3::<f32>::new(ck.model.as_mts3().unwrap().config().clone(), 1).unwrap();
    let tc = TrainConfig {
        epochs: 1,
        batch_size: 2,
        threads: 1,
        ..TrainConfig::default()
    };
    let mut run = Training::new(&m, &data, &data, &tc).unwrap();
    run.run_epoch(&mut m).unwrap();
    let dir = std::env::temp_dir().join(format!("mts3-state-integrity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("train-state.safetensors");
    save_train_state(&path, &run.state(&m).unwrap()).unwrap();
    let good = std::fs::read(&path).unwrap();
    load_train_state(&path, &m).unwrap();
    let (_, meta) = parts(&good);
    let progress = serde_json::to_string(&meta["train_progress"]).unwrap();
    let text = String::from_utf8_lossy(&good);
    let start = text.find(&progress[1..progress.len() - 1]).unwrap();
    let mut checked = 0;
    for (at, bad) in digit_flips(&good).filter(|(at, _)| *at >= start).step_by(5) {
        let bad_path = dir.join("flipped.safetensors");
        std::fs::write(&bad_path, &bad).unwrap();
        let r = load_train_state(&bad_path, &m);
        assert!(r.is_err(), "digit at byte {at} flipped: the state loaded");
        reason(r, &bad_path);
        checked += 1;
    }
    assert!(checked > 20, "{checked}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_file_without_its_checksum_is_refused_unless_it_says_format_version_1() {
    let (ck, data) = mts3_checkpoint();
    let path = Path::new("checkpoint.safetensors");
    let good = ck.to_bytes(path).unwrap();
    let (tensors, meta) = parts(&good);

    // Of this build's format, without any checksum: refused.
    let mut stripped = meta.clone();
    stripped.remove("checksum");
    stripped.remove("tensor_checksum");
    let r = reason(
        Checkpoint::from_bytes(&write(&tensors, &stripped), path),
        path,
    );
    assert!(r.contains("metadata key `checksum` missing"), "{r}");

    // Explicitly of format version 1 (no checksum was written before it had one): read as
    // before, the same model.
    let v1 = as_version_1(&meta);
    let back = Checkpoint::from_bytes(&write(&tensors, &v1), path).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let (p, q) = (
        predict(&ck.model, &data, 1, 1).unwrap(),
        predict(&back.model, &data, 1, 1).unwrap(),
    );
    assert_eq!(bits(&p.mean), bits(&q.mean));
    assert_eq!(back.normalizer, ck.normalizer);

    // Version 1's `tensor_checksum`, over the tensors alone, is still checked.
    let mut v1_summed = v1.clone();
    let sum = TensorFile::parse(&good).unwrap().checksum();
    v1_summed.insert("tensor_checksum".into(), sum);
    Checkpoint::from_bytes(&write(&tensors, &v1_summed), path).unwrap();
    let mut bad = write(&tensors, &v1_summed);
    let last = bad.len() - 2;
    bad[last] ^= 0x08;
    let r = reason(Checkpoint::from_bytes(&bad, path), path);
    assert!(r.contains("tensor_checksum"), "{r}");

    // A `checksum` that is there is checked, whatever the version says.
    let mut v1_stale = v1.clone();
    v1_stale.insert("checksum".into(), meta["checksum"].clone());
    let r = reason(
        Checkpoint::from_bytes(&write(&tensors, &v1_stale), path),
        path,
    );
    assert!(r.contains("file damaged"), "{r}");
}

#[test]
fn the_committed_format_version_1_files_still_load() {
    // Written by mts3 0.1.0 at commit 3b88be2 (format version 1, with `tensor_checksum`): the
    // small MTS3 of `small_config` on switching-lds, and its training state after one epoch.
    let path = fixture("checkpoint_v1.safetensors");
    let ck = Checkpoint::load(&path).unwrap();
    let cfg = ck.model.as_mts3().unwrap().config().clone();
    assert_eq!(&*cfg, &small_config(&raw_data()));
    let meta = parts(&std::fs::read(&path).unwrap()).1;
    assert_eq!(meta["format_version"], "1");
    assert!(meta.contains_key("tensor_checksum") && !meta.contains_key("checksum"));
    let state_path = fixture("train_state_v1.safetensors");
    let state = load_train_state(&state_path, ck.model.forecaster()).unwrap();
    assert_eq!(state.progress.epoch, 1);

    // Saved again, it is of this build's format and loads to the same parameters.
    let again = ck.to_bytes(&path).unwrap();
    assert_eq!(parts(&again).1["format_version"], "2");
    let back = Checkpoint::from_bytes(&again, &path).unwrap();
    let (a, b) = (
        ck.model.forecaster().store(),
        back.model.forecaster().store(),
    );
    for (i, j) in a.ids().zip(b.ids()) {
        assert_eq!(
            a.value(i).unwrap().as_slice(),
            b.value(j).unwrap().as_slice()
        );
    }
}

/// `model_config` of `bytes` with `key` set to `value`, as a sealed file of this build's
/// format and as one of format version 1 without a checksum.
fn with_claim(bytes: &[u8], key: &str, value: serde_json::Value) -> [Vec<u8>; 2] {
    let (tensors, mut meta) = parts(bytes);
    let mut cfg: serde_json::Value = serde_json::from_str(&meta["model_config"]).unwrap();
    cfg[key] = value;
    meta.insert("model_config".into(), cfg.to_string());
    [
        sealed(&tensors, &meta),
        write(&tensors, &as_version_1(&meta)),
    ]
}

#[test]
fn sizes_the_metadata_claims_beyond_the_tensors_are_refused_before_building() {
    let path = Path::new("checkpoint.safetensors");
    let (ck, _) = mts3_checkpoint();
    let good = ck.to_bytes(path).unwrap();
    // Before: 160 GB of transitions (an abort), a capacity-overflow panic, memory exhausted.
    for (key, value) in [
        ("latent", serde_json::json!(100_000)),
        ("latent", serde_json::json!(u64::MAX)),
        ("encoder_hidden", serde_json::json!(100_000_000)),
        ("decoder_hidden", serde_json::json!(1u64 << 40)),
        ("obs_dim", serde_json::json!(1u64 << 62)),
    ] {
        for bytes in with_claim(&good, key, value.clone()) {
            let r = reason(Checkpoint::from_bytes(&bytes, path), path);
            assert!(
                r.contains(&format!("metadata `model_config`: `{key}` is {value}")),
                "{key}: {r}"
            );
        }
    }
    // A latent within the file's extents but beyond its stored transition.
    for bytes in with_claim(&good, "latent", serde_json::json!(7)) {
        let r = reason(Checkpoint::from_bytes(&bytes, path), path);
        assert!(
            r.contains("`latent` is 7, so tensor `fast.A` must be [14, 14]"),
            "{r}"
        );
    }

    // Any kind: a baseline's widths and numbers of layers.
    let d = raw_data();
    for (kind, fields, key, value) in [
        (
            "lstm",
            serde_json::json!({"obs_dim": d.obs_dim(), "act_dim": d.act_dim(), "window": 10,
                "encoder_hidden": 8, "latent_obs": 3, "latent_state": 6, "decoder_hidden": 8}),
            "latent_state",
            serde_json::json!(100_000_000),
        ),
        (
            "ar-transformer",
            serde_json::json!({"obs_dim": d.obs_dim(), "act_dim": d.act_dim(), "window": 10,
                "embed": 8, "layers": 1, "heads": 2, "ff_hidden": 16}),
            "layers",
            serde_json::json!(1_000_000),
        ),
    ] {
        let spec = ModelSpec::from_json(kind, fields).unwrap();
        let (ck, _) = checkpoint_of(spec);
        let good = ck.to_bytes(path).unwrap();
        Checkpoint::from_bytes(&good, path).unwrap();
        for bytes in with_claim(&good, key, value.clone()) {
            let r = reason(Checkpoint::from_bytes(&bytes, path), path);
            assert!(r.contains(&format!("`{key}` is {value}")), "{kind}: {r}");
        }
    }
}

#[test]
fn the_size_check_passes_every_kind_at_its_preset_sizes() {
    // The rule (a width at most the largest extent, layers at most the tensors) must hold for
    // every real file: each kind at the sizes of a preset, saved and loaded again.
    let d = raw_data();
    let preset = &mts3::train::presets::TABLE[0];
    for kind in mts3::network::KINDS {
        let mut spec = ModelSpec::for_preset(kind, preset).unwrap();
        spec.set_dims(d.obs_dim(), d.act_dim());
        let (ck, _) = checkpoint_of(spec);
        let path = Path::new("checkpoint.safetensors");
        let bytes = ck.to_bytes(path).unwrap();
        let back = Checkpoint::from_bytes(&bytes, path).unwrap_or_else(|e| panic!("{kind}: {e}"));
        assert_eq!(back.model.forecaster().kind(), *kind);
    }
}
