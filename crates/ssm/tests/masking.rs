//! Issue item 7c: a masked step leaves the belief at its prior (and a fully masked window the
//! task at its prior), and an all-masked horizon of 10 000 steps gives finite variances that grow
//! from the last observation, or else a typed error, never a NaN.

use mts3_data::{Channel, Dataset, Metadata};
use mts3_nn::{Tape, Tensor};
use mts3_ssm::{Compat, ModelConfig, Mts3};
use mts3_train::{ModelError, SeqBatch, predict};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn small(strides: Vec<usize>, compat: Compat) -> ModelConfig {
    ModelConfig {
        obs_dim: 2,
        act_dim: 1,
        latent: 3,
        strides,
        encoder_hidden: 8,
        control_hidden: 8,
        abstract_hidden: 8,
        decoder_hidden: 8,
        compat,
        ..ModelConfig::default()
    }
}

#[test]
fn masked_steps_and_windows_keep_the_prior() {
    let (t, b, h, m) = (20, 3, 5, 3);
    let model = Mts3::<f32>::new(small(vec![h], Compat::default()).check().unwrap(), 4).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    // Row 1 misses all of window 2; every row misses every third step.
    let observed: Vec<bool> = (0..t * b)
        .map(|i| {
            let (step, row) = (i / b, i % b);
            step % 3 != 2 && !(row == 1 && (2 * h..3 * h).contains(&step))
        })
        .collect();
    let batch = SeqBatch {
        batch: b,
        steps: t,
        obs: Tensor::from_fn(t * b, 2, |_, _| rng.random_range(-1.0f32..1.0)),
        act: Tensor::from_fn(t * b, 1, |_, _| rng.random_range(-1.0f32..1.0)),
        observed: observed.clone(),
    };
    let mut tape = Tape::new();
    let tr = model.forward(&mut tape, &batch).unwrap();
    let (pm, pc) = (
        tape.value(tr.prior.0).unwrap(),
        tape.value(tr.prior.1).unwrap(),
    );
    let (qm, qc) = (
        tape.value(tr.post.0).unwrap(),
        tape.value(tr.post.1).unwrap(),
    );
    for step in 1..t {
        for row in 0..b {
            if observed[step * b + row] {
                continue;
            }
            let (cur, prev) = (step * b + row, (step - 1) * b + row);
            assert_eq!(
                qm.as_slice()[cur * 2 * m..(cur + 1) * 2 * m],
                pm.as_slice()[prev * 2 * m..(prev + 1) * 2 * m]
            );
            assert_eq!(
                qc.as_slice()[cur * 3 * m..(cur + 1) * 3 * m],
                pc.as_slice()[prev * 3 * m..(prev + 1) * 3 * m]
            );
        }
    }
    let s = &tr.slow[0];
    let (tm, tc) = (
        tape.value(s.prior.0).unwrap(),
        tape.value(s.prior.1).unwrap(),
    );
    let (um, uc) = (tape.value(s.post.0).unwrap(), tape.value(s.post.1).unwrap());
    let k = 2 * b + 1; // window 2, row 1
    assert_eq!(
        um.as_slice()[k * 2 * m..(k + 1) * 2 * m],
        tm.as_slice()[k * 2 * m..(k + 1) * 2 * m]
    );
    assert_eq!(
        uc.as_slice()[k * 3 * m..(k + 1) * 3 * m],
        tc.as_slice()[k * 3 * m..(k + 1) * 3 * m]
    );
    // …while an observed window moves it.
    let k = 2 * b;
    assert_ne!(
        uc.as_slice()[k * 3 * m..(k + 1) * 3 * m],
        tc.as_slice()[k * 3 * m..(k + 1) * 3 * m]
    );
}

fn long_sequence(steps: usize) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let obs: Vec<f32> = (0..steps * 2)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let act: Vec<f32> = (0..steps).map(|_| rng.random_range(-1.0..1.0)).collect();
    let targets = obs.clone();
    let meta = Metadata::new(
        Channel::numbered("o", 2, "-"),
        Channel::numbered("a", 1, "-"),
        100.0,
        "test",
    );
    Dataset::new(1, steps, obs, act, targets, meta).unwrap()
}

#[test]
fn ten_thousand_masked_steps_stay_finite_and_grow() {
    let (steps, h, m) = (10_000, 50, 3);
    let data = long_sequence(steps);
    // A stable transition (the public code's initialisation has spectral radius 0.2).
    let compat = Compat {
        transition_init: true,
        ..Compat::default()
    };
    for strides in [vec![h], vec![]] {
        let cfg = ModelConfig {
            tbptt: h,
            ..small(strides.clone(), compat)
        };
        let model = Mts3::<f32>::new(cfg.check().unwrap(), 7).unwrap();
        let p = predict(&model, &data, 2, 1).unwrap();
        assert!(
            p.var.iter().chain(&p.mean).all(|v| v.is_finite()),
            "{strides:?}"
        );
        // The latent predictive variance grows from the last observed step over the horizon.
        let context = 2 * h;
        let batch = SeqBatch {
            batch: 1,
            steps,
            obs: Tensor::from_slice(steps, 2, data.obs()).unwrap(),
            act: Tensor::from_slice(steps, 1, data.act()).unwrap(),
            observed: (0..steps).map(|t| t < context).collect(),
        };
        let mut tape = Tape::new();
        let tr = model.forward(&mut tape, &batch).unwrap();
        let cov = tape.value(tr.prior.1).unwrap();
        let post = tape.value(tr.post.1).unwrap();
        let var_u = |t: usize| -> f32 { cov.as_slice()[t * 3 * m..t * 3 * m + m].iter().sum() };
        // The filtered variance at the last observation, and every prediction after it.
        let filtered: f32 = post.as_slice()[(context - 1) * 3 * m..(context - 1) * 3 * m + m]
            .iter()
            .sum();
        assert!(var_u(steps - 1).is_finite());
        assert!(
            (context - 1..steps).all(|t| var_u(t) > filtered),
            "{strides:?}: filtered {filtered}"
        );
    }
}

/// `fast.A` and `level1.X` set to `1.5 I` in both diagonal blocks: the open-loop latent variance
/// grows by 2.25 a step, out of f32's range within about 110 unobserved steps but inside f64's
/// for the 400 steps predicted here.
fn unstable<T: mts3_kernels::Real>(model: &mut Mts3<T>) {
    let m = model.config().latent;
    for name in ["fast.A", "level1.X"] {
        let id = model.store.id(name).unwrap();
        let a = model.store.value_mut(id).unwrap();
        for i in 0..2 * m {
            for j in 0..2 * m {
                let v = if i == j { 1.5 } else { 0.0 };
                a.as_mut_slice()[i * 2 * m + j] = T::from_f64(v);
            }
        }
    }
}

#[test]
fn an_unstable_open_loop_is_a_typed_error_not_a_nan() {
    let (steps, h) = (500, 50);
    let data = long_sequence(steps);
    let cfg = ModelConfig {
        tbptt: h,
        ..small(vec![h], Compat::default())
    }
    .check()
    .unwrap();
    // The overflow is real: in f64 the same model's open-loop variance leaves f32's range.
    let mut model64 = Mts3::<f64>::new(cfg.clone(), 7).unwrap();
    unstable(&mut model64);
    let to64 = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
    let batch = SeqBatch {
        batch: 1,
        steps,
        obs: Tensor::new(steps, 2, to64(data.obs())).unwrap(),
        act: Tensor::new(steps, 1, to64(data.act())).unwrap(),
        observed: (0..steps).map(|t| t < 2 * h).collect(),
    };
    let mut tape = Tape::new();
    let tr = model64.forward(&mut tape, &batch).unwrap();
    let largest = tape
        .value(tr.prior.1)
        .unwrap()
        .as_slice()
        .iter()
        .fold(0.0f64, |a, &v| a.max(v));
    assert!(
        largest.is_finite() && largest > f64::from(f32::MAX),
        "largest variance {largest:e}"
    );
    // …and in f32 it is reported as a typed error.
    let mut model = Mts3::<f32>::new(cfg, 7).unwrap();
    unstable(&mut model);
    match predict(&model, &data, 2, 1) {
        // The prediction path checks every level as it goes: the step and level of
        // the first belief beyond the rollout bounds, before any op overflows.
        Err(e @ ModelError::RolloutDiverged { .. }) => {
            assert!(e.is_overflow(), "{e}");
            assert!(e.to_string().contains("diverged at step"), "{e}");
        }
        Ok(_) => panic!("an overflowing open loop returned a prediction"),
        Err(e) => panic!("unexpected error {e}"),
    }
}
