//! Long open-loop rollouts: a prediction of any length either stays finite and
//! plausible or stops with [`ModelError::RolloutDiverged`] naming the step and the level that
//! diverged — before a filter op's anonymous "NaN or infinity", and instead of returning means
//! of 10³²; and `stable_transitions` keeps every rollout finite by construction, the covariance
//! map included.

use mts3_nn::{Tape, Tensor};
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::predict::{ROLLOUT_MEAN_BOUND, ROLLOUT_VAR_BOUND};
use mts3_train::{Forecaster, ModelError, SeqBatch};

const STEPS: usize = 10_000;
const CONTEXT: usize = 20;

fn config(strides: Vec<usize>, stable: bool, memory: bool) -> ModelConfig {
    ModelConfig {
        obs_dim: 2,
        act_dim: 1,
        latent: 2,
        strides,
        encoder_hidden: 8,
        control_hidden: 8,
        abstract_hidden: 8,
        decoder_hidden: 8,
        stable_transitions: stable,
        memory,
        ..ModelConfig::default()
    }
}

fn model(strides: Vec<usize>, stable: bool, memory: bool) -> Mts3<f32> {
    Mts3::<f32>::new(config(strides, stable, memory).check().unwrap(), 0).unwrap()
}

/// Two sequences of `steps` steps, the first `CONTEXT` observed, under a bounded action.
fn batch(steps: usize) -> SeqBatch<f32> {
    let b = 2;
    SeqBatch {
        batch: b,
        steps,
        obs: Tensor::from_fn(steps * b, 2, |r, c| {
            if r / b < CONTEXT {
                ((r + c) as f32 * 0.3).sin()
            } else {
                0.0
            }
        }),
        act: Tensor::from_fn(steps * b, 1, |r, _| ((r / b) as f32 * 0.05).cos()),
        observed: (0..steps * b).map(|r| r / b < CONTEXT).collect(),
    }
}

/// Multiplies the parameter `name` by `k`.
fn scale(m: &mut Mts3<f32>, name: &str, k: f32) {
    let id = m
        .store
        .ids()
        .find(|&id| m.store.name(id).unwrap() == name)
        .unwrap();
    for v in m.store.value_mut(id).unwrap().as_mut_slice() {
        *v *= k;
    }
}

fn predict(m: &Mts3<f32>, steps: usize) -> mts3_train::Result<(Vec<f32>, Vec<f32>)> {
    let mut tape = Tape::new();
    let (mean, var) = Forecaster::predict_with(m, &m.store, &mut tape, &batch(steps))?;
    Ok((
        tape.value(mean)?.as_slice().to_vec(),
        tape.value(var)?.as_slice().to_vec(),
    ))
}

fn diverged(e: ModelError) -> (String, usize, usize) {
    match e {
        ModelError::RolloutDiverged {
            level, step, steps, ..
        } => (level, step, steps),
        other => panic!("expected a typed divergence, got: {other}"),
    }
}

#[test]
fn an_unstable_slow_level_stops_with_its_step_and_level() {
    let mut m = model(vec![5], false, true);
    // X with spectral radius 1.02 · 40: the task belief leaves any plausible range within a few
    // windows and overflows f32 soon after (the demo's 10 000-step failure, compressed).
    scale(&mut m, "level1.X", 40.0);
    let e = predict(&m, STEPS).unwrap_err();
    assert!(e.is_overflow(), "{e}");
    let msg = e.to_string();
    let (level, step, steps) = diverged(e);
    assert_eq!(level, "slow level 1 (H = 5)", "{msg}");
    assert_eq!(steps, STEPS);
    assert!(step % 5 == 0 && step > 0 && step < 200, "{msg}");
    assert!(msg.contains(&format!("step {step} of {STEPS}")), "{msg}");
}

#[test]
fn an_unstable_fast_level_stops_before_its_op_overflows() {
    let mut m = model(vec![], false, true);
    scale(&mut m, "fast.A", 1.5);
    let e = predict(&m, STEPS).unwrap_err();
    let msg = e.to_string();
    let (level, step, _) = diverged(e);
    assert_eq!(level, "the fast level", "{msg}");
    // Variance 10 · 2.25ᵗ passes 10¹² near t = 35 after the context: long before f32 overflows
    // (t ≈ 110), so the error is about a plausible range, not an op's NaN.
    assert!((CONTEXT..CONTEXT + 60).contains(&step), "{msg}");
    assert!(msg.contains("beyond"), "{msg}");
}

#[test]
fn a_finite_but_absurd_rollout_is_an_error_not_a_forecast() {
    // The fast transition grows 1.02 per step (the paper's initial A, never trained): finite in
    // f32 for thousands of steps but soon beyond 10⁶ standard deviations, which the old path
    // returned as a forecast (the demo's "means of 7e32" at 8 010 steps).
    let m = model(vec![], false, true);
    let e = predict(&m, STEPS).unwrap_err();
    let msg = e.to_string();
    let (level, step, _) = diverged(e);
    assert_eq!(level, "the fast level", "{msg}");
    assert!(step < STEPS, "{msg}");
    // Before the step it names, every prediction is within the bounds.
    let (mean, var) = predict(&m, step / 5 * 5).unwrap();
    assert!(mean.iter().all(|v| (v.abs() as f64) <= ROLLOUT_MEAN_BOUND));
    assert!(var.iter().all(|v| (*v as f64) <= ROLLOUT_VAR_BOUND));
}

#[test]
fn the_dataset_protocol_returns_the_typed_error_too() {
    let sim = mts3_sim::preset("switching-lds").unwrap().simulator;
    let data = sim.simulate(3, 3000, 0).unwrap().to_dataset().unwrap();
    let data = mts3_data::Normalizer::fit(&data)
        .unwrap()
        .normalize(&data)
        .unwrap();
    let mut cfg = config(vec![15], false, true);
    (cfg.obs_dim, cfg.act_dim) = (data.obs_dim(), data.act_dim());
    let mut m = Mts3::<f32>::new(cfg.check().unwrap(), 0).unwrap();
    scale(&mut m, "level1.X", 40.0);
    let e = mts3_train::predict(&m, &data, 2, 2).unwrap_err();
    let (level, _, steps) = diverged(e);
    assert_eq!((level.as_str(), steps), ("slow level 1 (H = 15)", 3000));
    assert_eq!(
        mts3_train::evaluate_nll(&m, &data, 2 * 15, 2).unwrap(),
        f64::INFINITY
    );
}

/// `B = [[1, 1], [−1, −0.9]]` over the latent indices 0 and 1 of both the `u` and the `l` block
/// (`M = diag(B, B)`, latent 2): `ρ(M) = ρ(B) ≈ 0.32`, so a limit on the spectral radius alone
/// leaves it as it is. But the factorized belief keeps only the diagonal of each block of
/// `M Σ Mᵀ`, so its variances follow `B ∘ B`, whose radius is ≈ 1.9: the mean forgets while the
/// variance overflows — with memory (the cross-index covariance is dropped) and without.
fn hole(m: &mut Mts3<f32>, name: &str) {
    assert_eq!(m.config().latent, 2);
    let id = m
        .store
        .ids()
        .find(|&id| m.store.name(id).unwrap() == name)
        .unwrap();
    let t = m.store.value_mut(id).unwrap().as_mut_slice();
    t.fill(0.0);
    let b = [[1.0, 1.0], [-1.0, -0.9]];
    for block in [0, 2] {
        for i in 0..2 {
            for j in 0..2 {
                t[(block + i) * 4 + block + j] = b[i][j];
            }
        }
    }
}

#[test]
fn stable_transitions_keep_the_covariance_map_stable_too() {
    for memory in [true, false] {
        let mut m = model(vec![5], true, memory);
        hole(&mut m, "fast.A");
        hole(&mut m, "level1.X");
        let n = 2 * m.config().latent;
        let a = m.store.value(m.fast.a).unwrap().as_slice().to_vec();
        assert!(mts3_belief::spectral_radius(&a, n).unwrap() < 0.5);
        // What an optimiser step may reach, projected as training projects it.
        m.limit_transitions().unwrap();
        let (mean, var) = predict(&m, STEPS).unwrap_or_else(|e| panic!("memory = {memory}: {e}"));
        assert!(mean.iter().all(|v| (v.abs() as f64) <= ROLLOUT_MEAN_BOUND));
        assert!(
            var.iter()
                .all(|v| v.is_finite() && (*v as f64) <= ROLLOUT_VAR_BOUND)
        );
    }
}

#[test]
fn stable_transitions_stay_finite_over_10000_steps_from_any_start() {
    // The paper's initial transitions (radius 1.02) and ones scaled far beyond: projected, every
    // open loop of 10 000 steps stays finite and plausible, and every radius is below 1.
    for k in [1.0f32, 40.0] {
        let mut m = model(vec![5], true, true);
        scale(&mut m, "fast.A", k);
        scale(&mut m, "level1.X", k);
        m.limit_transitions().unwrap();
        let n = 2 * m.config().latent;
        for id in [m.fast.a, m.slow[0].x] {
            let r = mts3_belief::spectral_radius(m.store.value(id).unwrap().as_slice(), n);
            assert!(r.unwrap() < 1.0, "k = {k}");
        }
        let (mean, var) = predict(&m, STEPS).unwrap_or_else(|e| panic!("k = {k}: {e}"));
        assert!(mean.iter().chain(&var).all(|v| v.is_finite()));
    }
}
