//! The gradient of the whole model's loss with respect to every parameter
//! matches central finite differences in f64, on tiny configurations of one, two and three
//! levels, with every compat option off and on, and random missing observations; and for the
//! paper's model ablations (§6.3).

use mts3_nn::{ParamStore, Tape, Tensor};
use mts3_ssm::{Compat, ModelConfig, Mts3};
use mts3_train::SeqBatch;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn tiny(strides: Vec<usize>, compat: Compat) -> ModelConfig {
    ModelConfig {
        obs_dim: 2,
        act_dim: 1,
        latent: 2,
        strides,
        encoder_hidden: 3,
        control_hidden: 3,
        abstract_hidden: 4,
        decoder_hidden: 3,
        initial_variance: 2.0,
        truncate_gradients: false,
        compat,
        ..ModelConfig::default()
    }
}

fn batch(steps: usize, b: usize, seed: u64) -> (SeqBatch<f64>, Tensor<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let obs = Tensor::from_fn(steps * b, 2, |_, _| rng.random_range(-1.0..1.0));
    let act = Tensor::from_fn(steps * b, 1, |_, _| rng.random_range(-1.0..1.0));
    let targets = Tensor::from_fn(steps * b, 2, |_, _| rng.random_range(-1.0..1.0));
    let observed = (0..steps * b).map(|_| rng.random_bool(0.7)).collect();
    (
        SeqBatch {
            batch: b,
            steps,
            obs,
            act,
            observed,
        },
        targets,
    )
}

fn loss(
    model: &Mts3<f64>,
    store: &ParamStore<f64>,
    batch: &SeqBatch<f64>,
    targets: &Tensor<f64>,
) -> f64 {
    let _ = store;
    let mut tape = Tape::new();
    let trace = model.forward(&mut tape, batch).unwrap();
    let l = model.nll(&mut tape, &trace, targets, 0.0).unwrap();
    tape.value(l).unwrap().as_slice()[0]
}

fn check(strides: Vec<usize>, compat: Compat, steps: usize, seed: u64) {
    check_config(tiny(strides, compat), steps, seed);
}

fn check_config(cfg: ModelConfig, steps: usize, seed: u64) {
    let strides = cfg.strides.clone();
    let cfg = cfg.check().unwrap();
    let mut model = Mts3::<f64>::new(cfg, seed).unwrap();
    // Move the parameters away from their structured initialisation.
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
    let ids: Vec<_> = model.store.ids().collect();
    for &id in &ids {
        for v in model.store.value_mut(id).unwrap().as_mut_slice() {
            *v += rng.random_range(-0.1..0.1);
        }
    }
    let (batch, targets) = batch(steps, 2, seed + 2);
    let mut tape = Tape::new();
    let trace = model.forward(&mut tape, &batch).unwrap();
    let l = model.nll(&mut tape, &trace, &targets, 0.0).unwrap();
    tape.backward(l).unwrap();
    model.store.zero_grad();
    tape.accumulate_param_grads(&mut model.store).unwrap();
    let (mut analytic, mut numeric) = (Vec::new(), Vec::new());
    for &id in &ids {
        let name = model.store.name(id).unwrap().to_string();
        let n = model.store.value(id).unwrap().as_slice().len();
        let g = model.store.grad(id).unwrap().as_slice().to_vec();
        for i in 0..n {
            let x0 = model.store.value(id).unwrap().as_slice()[i];
            let h = 1e-6 * x0.abs().max(1.0);
            model.store.value_mut(id).unwrap().as_mut_slice()[i] = x0 + h;
            let fp = loss(&model, &model.store, &batch, &targets);
            model.store.value_mut(id).unwrap().as_mut_slice()[i] = x0 - h;
            let fm = loss(&model, &model.store, &batch, &targets);
            model.store.value_mut(id).unwrap().as_mut_slice()[i] = x0;
            let fd = (fp - fm) / (2.0 * h);
            assert!(
                (g[i] - fd).abs() <= 1e-6 * fd.abs().max(1.0) + 1e-7,
                "{strides:?}, {name}[{i}]: analytic {} vs finite difference {fd}",
                g[i]
            );
            analytic.push(g[i]);
            numeric.push(fd);
        }
    }
    let diff: f64 = analytic
        .iter()
        .zip(&numeric)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt();
    let norm: f64 = numeric.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(norm > 1e-3, "the loss depends on the parameters");
    assert!(
        diff / norm < 1e-6,
        "{strides:?}: relative error {:.2e}",
        diff / norm
    );
}

#[test]
fn one_level_gradient_matches_finite_differences() {
    check(vec![], Compat::default(), 6, 1);
}

#[test]
fn two_level_gradient_matches_finite_differences() {
    check(vec![3], Compat::default(), 9, 2);
}

#[test]
fn two_level_public_code_gradient_matches_finite_differences() {
    check(vec![3], Compat::public_code(), 9, 3);
}

#[test]
fn three_level_gradient_matches_finite_differences() {
    check(vec![2, 4], Compat::default(), 8, 4);
}

/// The ablation without action abstraction (paper §6.3): the slow filter's backward without
/// the abstract-action group, on two and three levels.
#[test]
fn no_action_abstraction_gradient_matches_finite_differences() {
    for (strides, steps, seed) in [(vec![3], 9, 7), (vec![2, 4], 8, 8)] {
        check_config(
            ModelConfig {
                action_abstraction: false,
                ..tiny(strides, Compat::default())
            },
            steps,
            seed,
        );
    }
}

/// The memoryless ablation (paper §6.3: `H = I`, diagonal covariances): the filters' backward
/// through the diagonal updates and the projections, on one, two and three levels, and together
/// with the ablation of the action abstraction.
#[test]
fn no_memory_gradient_matches_finite_differences() {
    for (strides, actions, steps, seed) in [
        (vec![], true, 6, 9),
        (vec![3], true, 9, 10),
        (vec![2, 4], true, 8, 11),
        (vec![3], false, 9, 12),
    ] {
        check_config(
            ModelConfig {
                memory: false,
                action_abstraction: actions,
                ..tiny(strides, Compat::default())
            },
            steps,
            seed,
        );
    }
}

/// With truncation on, a sequence of one window has the same gradient as without it, and a
/// sequence of several windows a different one (the cut does something, and only at boundaries).
#[test]
fn truncation_acts_only_across_window_boundaries() {
    let grads = |truncate: bool, steps: usize| -> Vec<f64> {
        let cfg = ModelConfig {
            truncate_gradients: truncate,
            ..tiny(vec![3], Compat::default())
        };
        let mut model = Mts3::<f64>::new(cfg.check().unwrap(), 5).unwrap();
        let (batch, targets) = batch(steps, 2, 6);
        let mut tape = Tape::new();
        let trace = model.forward(&mut tape, &batch).unwrap();
        let l = model.nll(&mut tape, &trace, &targets, 0.0).unwrap();
        tape.backward(l).unwrap();
        model.store.zero_grad();
        tape.accumulate_param_grads(&mut model.store).unwrap();
        let id = model.store.id("fast.A").unwrap();
        model.store.grad(id).unwrap().as_slice().to_vec()
    };
    assert_eq!(grads(true, 3), grads(false, 3));
    let (a, b) = (grads(true, 9), grads(false, 9));
    assert!(a.iter().zip(&b).any(|(x, y)| (x - y).abs() > 1e-9));
}
