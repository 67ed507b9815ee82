//! Training on a built-in simulator: the loss falls, the result is reproducible from the seed,
//! and predictions over an unobserved horizon stay finite.

use mts3_data::{Normalizer, SplitFractions};
use mts3_sim::preset;
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::{TrainConfig, predict, train};

fn data() -> (mts3_data::Dataset, mts3_data::Dataset) {
    let p = preset("switching-lds").unwrap();
    let traj = p
        .simulator
        .simulate(12, 400, 3)
        .unwrap()
        .to_trajectory_set()
        .unwrap();
    let split = traj
        .split_random(
            SplitFractions {
                validation: 0.2,
                test: 0.1,
            },
            1,
        )
        .unwrap();
    let tr = split.train.windows(60, 30).unwrap();
    let va = split.validation.windows(60, 60).unwrap();
    let norm = Normalizer::fit(&tr).unwrap();
    (norm.normalize(&tr).unwrap(), norm.normalize(&va).unwrap())
}

fn run(seed: u64, strides: Vec<usize>) -> (mts3_train::TrainReport, Mts3<f32>) {
    let (tr, va) = data();
    let cfg = ModelConfig {
        obs_dim: tr.obs_dim(),
        act_dim: tr.act_dim(),
        latent: 4,
        strides,
        tbptt: 15,
        encoder_hidden: 16,
        control_hidden: 16,
        abstract_hidden: 16,
        decoder_hidden: 16,
        ..ModelConfig::default()
    }
    .check()
    .unwrap();
    let mut model = Mts3::<f32>::new(cfg, seed).unwrap();
    let tc = TrainConfig {
        epochs: 6,
        batch_size: 16,
        seed,
        ..TrainConfig::default()
    };
    let report = train(&mut model, &tr, &va, &tc, |_| {}).unwrap();
    (report, model)
}

#[test]
fn training_reduces_the_loss_and_is_reproducible() {
    for strides in [vec![], vec![15]] {
        let (a, model) = run(11, strides.clone());
        let first = a.epochs[0].train_nll;
        let last = a.epochs.last().unwrap().train_nll;
        assert!(
            last < first - 0.5,
            "{strides:?}: training NLL {first} → {last}"
        );
        assert!(a.best_val_nll.is_finite());
        let (b, _) = run(11, strides.clone());
        let la: Vec<f64> = a.epochs.iter().map(|e| e.train_nll).collect();
        let lb: Vec<f64> = b.epochs.iter().map(|e| e.train_nll).collect();
        assert_eq!(la, lb, "{strides:?}: same seed, same numbers");
        let (_, va) = data();
        let p = predict(&model, &va, 2, 2).unwrap();
        assert!(p.mean.iter().chain(&p.var).all(|v| v.is_finite()));
        assert!(p.var.iter().all(|&v| v > 0.0));
    }
}
