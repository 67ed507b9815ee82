//! An unstable model's open-loop prediction overflows over a long horizon. Scoring it is not a
//! failure: the validation NLL is +∞ (so model selection passes over it), while `predict` itself
//! says that the prediction overflowed.

use mts3_data::Normalizer;
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::{evaluate_nll, predict};

#[test]
fn an_overflowing_prediction_scores_infinity() {
    let sim = mts3_sim::preset("switching-lds").unwrap().simulator;
    let data = sim.simulate(4, 600, 0).unwrap().to_dataset().unwrap();
    let data = Normalizer::fit(&data).unwrap().normalize(&data).unwrap();
    let cfg = ModelConfig {
        obs_dim: data.obs_dim(),
        act_dim: data.act_dim(),
        latent: 4,
        strides: vec![15],
        encoder_hidden: 8,
        control_hidden: 8,
        abstract_hidden: 8,
        decoder_hidden: 8,
        ..ModelConfig::default()
    }
    .check()
    .unwrap();
    let mut model = Mts3::<f32>::new(cfg, 0).unwrap();
    // A fast transition with spectral radius 3: over 570 unobserved steps the state overflows.
    let a = model.fast.a;
    for v in model.store.value_mut(a).unwrap().as_mut_slice() {
        *v *= 3.0;
    }
    let err = predict(&model, &data, 2, 2).unwrap_err();
    assert!(err.is_overflow(), "{err}");
    assert_eq!(
        evaluate_nll(&model, &data, 2 * 15, 2).unwrap(),
        f64::INFINITY
    );
    // Misuse is still an error, not +∞: a context of 40 windows (600 steps) covers the whole sequence.
    let e = evaluate_nll(&model, &data, 40 * 15, 2).unwrap_err();
    assert!(!e.is_overflow(), "{e}");
}
