//! What the checkpoint tests share: a fresh folder per test, a small checkpoint, and a file's
//! parts to rewrite it the way another tool (or corruption) would.

use std::collections::HashMap;
use std::path::PathBuf;

use mts3::Error;
use mts3::checkpoint::{Checkpoint, DataDescription};
use mts3::data::{Dataset, Normalizer};
use mts3::ssm::{ModelConfig, Mts3};
use mts3::train::TrainConfig;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};

/// A fresh folder for one test (removed by [`Folder::drop`]).
pub(crate) struct Folder(pub(crate) PathBuf);

impl Folder {
    pub(crate) fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("mts3-ckpt-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Self(p)
    }
    pub(crate) fn join(&self, f: &str) -> PathBuf {
        self.0.join(f)
    }
    pub(crate) fn files(&self) -> Vec<String> {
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

pub(crate) fn raw_data() -> Dataset {
    let sim = mts3::sim::preset("switching-lds").unwrap().simulator;
    sim.simulate(4, 30, 1).unwrap().to_dataset().unwrap()
}

pub(crate) fn model_config(d: &Dataset, latent: usize) -> ModelConfig {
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

pub(crate) fn checkpoint(latent: usize, seed: u64) -> (Checkpoint, Dataset) {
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
        Checkpoint::new(model.into(), normalizer, description, Some(train)),
        data,
    )
}

pub(crate) fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

pub(crate) fn reason(r: mts3::Result<Checkpoint>) -> String {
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
pub(crate) struct Parts {
    pub(crate) tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
    pub(crate) meta: HashMap<String, String>,
}

impl Parts {
    pub(crate) fn of(bytes: &[u8]) -> Self {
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
    pub(crate) fn bytes(&self, with_meta: bool) -> Vec<u8> {
        let views: Vec<(&str, TensorView<'_>)> = self
            .tensors
            .iter()
            .map(|(n, d, s, b)| (n.as_str(), TensorView::new(*d, s.clone(), b).unwrap()))
            .collect();
        safetensors::serialize(views, with_meta.then(|| self.meta.clone())).unwrap()
    }
    /// The bytes with the `checksum` recomputed: a file whose content is wrong but intact, as
    /// a writer with a bug, or someone editing it on purpose, would leave it.
    pub(crate) fn sealed(&self) -> Vec<u8> {
        let mut meta = self.meta.clone();
        meta.remove("checksum");
        let unsealed = Self {
            tensors: self.tensors.clone(),
            meta,
        };
        let bytes = unsealed.bytes(true);
        let sum = mts3::nn::TensorFile::parse(&bytes)
            .unwrap()
            .content_checksum("checksum");
        let mut sealed = unsealed;
        sealed.meta.insert("checksum".into(), sum);
        sealed.bytes(true)
    }
    pub(crate) fn tensor(&mut self, name: &str) -> &mut (String, Dtype, Vec<usize>, Vec<u8>) {
        self.tensors.iter_mut().find(|t| t.0 == name).unwrap()
    }
}
