//! Writes the seed files of the `checkpoint` fuzz target (`fuzz/corpus/checkpoint/`): a
//! checkpoint of the smallest MTS3 ([`mts3::checkpoint::fuzz_model_config`]) in format versions
//! 2 and 1, and its training state after one epoch.
//!
//! ```sh
//! cargo run -p mts3 --example fuzz_seeds
//! ```

use std::path::PathBuf;

use mts3::ModelSpec;
use mts3::checkpoint::{Checkpoint, DataDescription, fuzz_model_config, save_train_state};
use mts3::data::Normalizer;
use mts3::nn::TensorFile;
use mts3::ssm::Mts3;
use mts3::train::TrainConfig;
use mts3::train::Training;

fn corpus() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/checkpoint")
}

fn main() {
    let raw = mts3::sim::preset("switching-lds")
        .unwrap()
        .simulator
        .simulate(4, 30, 1)
        .unwrap()
        .to_dataset()
        .unwrap();
    let cfg = fuzz_model_config();
    let normalizer = Normalizer::fit(&raw).unwrap();
    let data = normalizer.normalize(&raw).unwrap();
    let description = DataDescription::of("switching-lds", &raw, &raw);
    let net = ModelSpec::Mts3(cfg.clone()).build(0).unwrap();
    let ck = Checkpoint::new(net, normalizer, description, None);
    let dir = corpus();
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("checkpoint_v2.safetensors");
    ck.save(&path).unwrap();

    // The same as format version 1, with its tensor-only checksum.
    let bytes = std::fs::read(&path).unwrap();
    let file = TensorFile::parse(&bytes).unwrap();
    let mut meta = file.metadata().unwrap().clone();
    meta.remove("checksum");
    meta.insert("format_version".into(), "1".into());
    meta.insert("tensor_checksum".into(), file.checksum());
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let v1 = safetensors::serialize(st.iter(), Some(meta)).unwrap();
    std::fs::write(dir.join("checkpoint_v1.safetensors"), v1).unwrap();

    let mut m = Mts3::<f32>::new(cfg.check().unwrap(), 1).unwrap();
    let tc = TrainConfig {
        epochs: 1,
        batch_size: 2,
        threads: 1,
        ..TrainConfig::default()
    };
    let mut run = Training::new(&m, &data, &data, &tc).unwrap();
    run.run_epoch(&mut m).unwrap();
    save_train_state(
        &dir.join("train_state.safetensors"),
        &run.state(&m).unwrap(),
    )
    .unwrap();
    println!("wrote {}", dir.display());
}
