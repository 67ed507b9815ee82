//! The paper's model ablations (§6.3, Figure 3(c)) as model options: what each removes, shown on
//! the model's own outputs and parameters. Their gradients are checked in `model_gradients.rs`.

use mts3_nn::{Tape, Tensor};
use mts3_ssm::{Compat, ModelConfig, Mts3};
use mts3_train::SeqBatch;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn tiny(strides: Vec<usize>) -> ModelConfig {
    ModelConfig {
        obs_dim: 2,
        act_dim: 1,
        latent: 2,
        strides,
        encoder_hidden: 3,
        control_hidden: 3,
        abstract_hidden: 4,
        decoder_hidden: 3,
        compat: Compat::default(),
        ..ModelConfig::default()
    }
}

fn batch(steps: usize, b: usize, seed: u64) -> SeqBatch<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    SeqBatch {
        batch: b,
        steps,
        obs: Tensor::from_fn(steps * b, 2, |_, _| rng.random_range(-1.0..1.0)),
        act: Tensor::from_fn(steps * b, 1, |_, _| rng.random_range(-1.0..1.0)),
        observed: (0..steps * b).map(|_| rng.random_bool(0.7)).collect(),
    }
}

/// The level-1 task priors (mean, covariance) of a forward pass.
fn task_priors(model: &Mts3<f64>, batch: &SeqBatch<f64>) -> (Vec<f64>, Vec<f64>) {
    let mut tape = Tape::new();
    let trace = model.forward(&mut tape, batch).unwrap();
    let v = |var| tape.value(var).unwrap().as_slice().to_vec();
    (v(trace.slow[0].prior.0), v(trace.slow[0].prior.1))
}

fn param_count(model: &Mts3<f64>) -> usize {
    model
        .store
        .ids()
        .map(|id| model.store.value(id).unwrap().as_slice().len())
        .sum()
}

fn randomized(cfg: ModelConfig, seed: u64) -> Mts3<f64> {
    let mut model = Mts3::<f64>::new(cfg.check().unwrap(), seed).unwrap();
    // Y and C start at zero: move every parameter so that the abstract action would matter.
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    let ids: Vec<_> = model.store.ids().collect();
    for id in ids {
        for v in model.store.value_mut(id).unwrap().as_mut_slice() {
            *v += rng.random_range(-0.3..0.3);
        }
    }
    model
}

/// With action abstraction the actions of window 1 change the task prior of window 1 (the
/// transition into it is driven by its abstract action); without it they do not, and the prior
/// of window 0 is the initial belief either way. Fails if the abstract action still reaches
/// the task.
#[test]
fn without_action_abstraction_the_actions_do_not_reach_the_task() {
    let (h, steps, b) = (3, 9, 2);
    for (on, seed) in [(true, 1), (false, 2)] {
        let model = randomized(
            ModelConfig {
                action_abstraction: on,
                ..tiny(vec![h])
            },
            seed,
        );
        let base = batch(steps, b, seed + 10);
        let mut moved = base.clone();
        // Change every action inside window 1 (steps 3..6), nothing else.
        for t in h..2 * h {
            for r in 0..b {
                moved.act.as_mut_slice()[t * b + r] += 0.5;
            }
        }
        let (m0, c0) = task_priors(&model, &base);
        let (m1, c1) = task_priors(&model, &moved);
        let n2 = b * 2 * model.config().latent;
        let n3 = b * 3 * model.config().latent;
        let window1_changed = m0[n2..2 * n2]
            .iter()
            .zip(&m1[n2..2 * n2])
            .chain(c0[n3..2 * n3].iter().zip(&c1[n3..2 * n3]))
            .any(|(x, y)| (x - y).abs() > 1e-9);
        assert_eq!(
            window1_changed,
            on,
            "action_abstraction = {on}: the task prior of window 1 {} with its actions",
            if window1_changed { "moved" } else { "stayed" }
        );
        if !on {
            assert_eq!((m0, c0), (m1, c1), "no task prior depends on the actions");
        }
    }
}

/// Without action abstraction no level has an abstract-action encoder or `Y`: the parameter
/// count drops by exactly their sizes, per slow level.
#[test]
fn without_action_abstraction_the_encoder_and_y_are_not_created() {
    for strides in [vec![3], vec![2, 4]] {
        let on = Mts3::<f64>::new(tiny(strides.clone()).check().unwrap(), 0).unwrap();
        let off_cfg = ModelConfig {
            action_abstraction: false,
            ..tiny(strides.clone())
        };
        let off = Mts3::<f64>::new(off_cfg.check().unwrap(), 0).unwrap();
        let (a, ah, m) = (1, 4, 2);
        // act_encoder: hidden (a+1 → ah), mean and var (ah → 2m), with biases; Y: 2m × 2m.
        let per_level = (a + 1) * ah + ah + 2 * (ah * 2 * m + 2 * m) + 4 * m * m;
        assert_eq!(
            param_count(&on) - param_count(&off),
            strides.len() * per_level,
            "{strides:?}"
        );
        for id in off.store.ids() {
            let name = off.store.name(id).unwrap();
            assert!(
                !name.contains("act_encoder") && !name.ends_with(".Y"),
                "{strides:?}: {name}"
            );
        }
        assert!(
            off.slow
                .iter()
                .all(|l| l.act_encoder.is_none() && l.y.is_none())
        );
        assert!(
            mts3_ssm::StreamingFilter::new(
                &Mts3::<f32>::new(
                    ModelConfig {
                        action_abstraction: false,
                        ..tiny(strides)
                    }
                    .check()
                    .unwrap(),
                    0
                )
                .unwrap()
            )
            .is_err()
        );
    }
}

/// Without memory every belief of every level is diagonal (`σs = 0` in every prior and
/// posterior, fast and slow), the observation encoders emit `2m` means and variances, every
/// observation moves the memory half too (it is observed), and the streaming filter refuses
/// the model by name.
#[test]
fn without_memory_every_belief_is_diagonal_and_the_whole_state_is_observed() {
    let (steps, b) = (12, 2);
    for strides in [vec![], vec![3], vec![2, 4]] {
        let cfg = ModelConfig {
            memory: false,
            ..tiny(strides.clone())
        };
        let model = randomized(cfg.clone(), 3);
        let m = model.config().latent;
        let mut tape = Tape::new();
        let trace = model.forward(&mut tape, &batch(steps, b, 4)).unwrap();
        let v = |var| tape.value(var).unwrap().as_slice().to_vec();
        let mut covs = vec![v(trace.prior.1), v(trace.post.1)];
        for s in &trace.slow {
            covs.push(v(s.prior.1));
            covs.push(v(s.post.1));
            assert_eq!(tape.value(s.beta.0).unwrap().shape().1, 2 * m);
        }
        for c in &covs {
            for row in c.chunks_exact(3 * m) {
                assert!(
                    row[2 * m..].iter().all(|&x| x == 0.0),
                    "{strides:?}: {row:?}"
                );
                assert!(
                    row[..2 * m].iter().all(|&x| x > 0.0),
                    "{strides:?}: {row:?}"
                );
            }
        }
        assert_eq!(tape.value(trace.enc.0).unwrap().shape().1, 2 * m);
        // The memory half is observed: at an observed step the update shrinks σl as well.
        let (prior_c, post_c) = (v(trace.prior.1), v(trace.post.1));
        let observed = batch(steps, b, 4).observed;
        let (t, row) = (1..steps)
            .flat_map(|t| (0..b).map(move |r| (t, r)))
            .find(|&(t, r)| observed[t * b + r])
            .unwrap();
        let (pr, po) = (
            &prior_c[((t - 1) * b + row) * 3 * m..],
            &post_c[(t * b + row) * 3 * m..],
        );
        for i in 0..2 * m {
            assert!(po[i] < pr[i], "{strides:?}: dimension {i} is not observed");
        }
        let f32_model = Mts3::<f32>::new(cfg.check().unwrap(), 0).unwrap();
        match mts3_ssm::StreamingFilter::new(&f32_model) {
            Err(mts3_train::ModelError::Config { field, .. }) => assert_eq!(field, "memory"),
            other => panic!("{other:?}"),
        }
    }
}
