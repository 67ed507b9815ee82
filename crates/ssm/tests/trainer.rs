//! The trainer of `mts3-train` on MTS3: micro-batches give the whole slice's gradient, the
//! gradient norm it records is the gradient's before the clip, a resumed run is bit-identical
//! to a straight one, a changed run is refused, and the no-imputation settings give
//! all-observed masks.

use std::ops::ControlFlow;

use mts3_data::{Dataset, Normalizer};
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::trainer::state::values;
use mts3_train::*;

fn data() -> Dataset {
    let sim = mts3_sim::preset("switching-lds").unwrap().simulator;
    let d = sim.simulate(6, 30, 2).unwrap().to_dataset().unwrap();
    Normalizer::fit(&d).unwrap().normalize(&d).unwrap()
}

fn model(d: &Dataset, latent: usize, seed: u64) -> Mts3<f32> {
    let cfg = ModelConfig {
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
    .check()
    .unwrap();
    Mts3::new(cfg, seed).unwrap()
}

fn cfg() -> TrainConfig {
    TrainConfig {
        epochs: 4,
        batch_size: 2,
        threads: 2,
        seed: 5,
        ..TrainConfig::default()
    }
}

fn bits(m: &Mts3<f32>) -> Vec<u32> {
    values(&m.store)
        .concat()
        .iter()
        .map(|v| v.to_bits())
        .collect()
}

/// Each epoch's losses and gradient norms, to the bit.
fn losses(r: &TrainReport) -> Vec<[u64; 5]> {
    r.epochs
        .iter()
        .map(|e| {
            [
                e.train_nll,
                e.val_nll,
                e.grad_norm_mean,
                e.grad_norm_max,
                e.clipped,
            ]
            .map(f64::to_bits)
        })
        .collect()
}

/// A step through micro-batches of one sequence gives the loss and the gradient of the same
/// step on each worker's whole slice at once (up to the order of float summation).
#[test]
fn micro_batches_give_the_whole_slice_gradient() {
    let d = data();
    let cfg = TrainConfig {
        batch_size: 5,
        ..cfg()
    };
    let indices = [0, 3, 1, 5, 2];
    let step = |micro_batch_rows: usize| {
        let mut m = model(&d, 3, 1);
        let cfg = TrainConfig {
            micro_batch_rows,
            ..cfg.clone()
        };
        let mut trainer = TrainStep::new(&m, &cfg).unwrap();
        let loss = trainer.run(&mut m, &d, &indices, 0.5).unwrap();
        let grads: Vec<Vec<f32>> = m
            .store
            .ids()
            .map(|id| m.store.grad(id).unwrap().as_slice().to_vec())
            .collect();
        (loss, grads)
    };
    // 30 steps: one sequence per micro-batch, against one micro-batch per worker slice.
    let (loss_1, g_1) = step(1);
    let (loss_all, g_all) = step(usize::MAX);
    assert!((loss_1 - loss_all).abs() <= 1e-5 * loss_all.abs().max(1.0));
    let norm: f64 = g_all
        .concat()
        .iter()
        .map(|&x| f64::from(x).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        norm > 1e-3,
        "a vanishing gradient would prove nothing ({norm})"
    );
    for (a, b) in g_1.concat().iter().zip(g_all.concat().iter()) {
        assert!((a - b).abs() <= 1e-5 * norm as f32, "{a} vs {b}");
    }
}

/// The norm a step records is the global norm of the gradient before the clip (f64 over every
/// parameter), and the epoch's log counts the clipped steps: all under a clip below every
/// norm, none under one above.
#[test]
fn the_recorded_gradient_norm_is_the_one_before_the_clip() {
    let d = data();
    let norm_of = |m: &Mts3<f32>| -> f64 {
        m.store
            .ids()
            .flat_map(|id| m.store.grad(id).unwrap().as_slice().to_vec())
            .map(|g| f64::from(g).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    for clip_norm in [1e9, 1e-3] {
        let cfg = TrainConfig { clip_norm, ..cfg() };
        let mut m = model(&d, 3, 1);
        let mut step = TrainStep::new(&m, &cfg).unwrap();
        assert_eq!(step.grad_norm(), 0.0);
        step.run(&mut m, &d, &[0, 3, 1], 0.5).unwrap();
        let recorded = step.grad_norm();
        assert!(
            recorded > 1e-3,
            "a vanishing gradient proves nothing ({recorded})"
        );
        // The store keeps the clipped gradient: the same one under the large clip, one of norm
        // `clip_norm` under the small.
        let kept = norm_of(&m);
        if clip_norm > recorded {
            assert!(
                (kept - recorded).abs() <= 1e-9 * recorded,
                "{kept} vs {recorded}"
            );
        } else {
            assert!(
                (kept - clip_norm).abs() <= 1e-6 * clip_norm,
                "{kept} vs {clip_norm}"
            );
        }
        let mut m = model(&d, 3, 1);
        let r = train(&mut m, &d, &d, &cfg, |_| {}).unwrap();
        for e in &r.epochs {
            assert!(
                e.grad_norm_max >= e.grad_norm_mean && e.grad_norm_mean > 0.0,
                "{e:?}"
            );
            assert_eq!(e.clipped, if clip_norm > 1.0 { 0.0 } else { 1.0 }, "{e:?}");
        }
    }
}

#[test]
fn a_resumed_run_is_bit_identical_to_a_straight_one() {
    let d = data();
    let mut straight = model(&d, 3, 1);
    let a = train(&mut straight, &d, &d, &cfg(), |_| {}).unwrap();

    let mut first = model(&d, 3, 1);
    let mut run = Training::new(&first, &d, &d, &cfg()).unwrap();
    for _ in 0..2 {
        run.run_epoch(&mut first).unwrap();
    }
    let json = serde_json::to_string(&run.state(&first).unwrap()).unwrap();
    drop(run);
    let state: TrainState = serde_json::from_str(&json).unwrap();
    assert_eq!(state.progress.epoch, 2);

    // Another initialisation: every parameter must come from the state.
    let mut resumed = model(&d, 3, 99);
    let b = train_with(&mut resumed, &d, &d, &cfg(), Some(state), |_, _, _| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let (x, y) = (bits(&straight), bits(&resumed));
    assert_eq!(x.len(), y.len());
    let differ = x.iter().zip(&y).filter(|(a, b)| a != b).count();
    assert_eq!(differ, 0, "{differ} of {} parameters differ", x.len());
    assert_eq!(losses(&a), losses(&b));
    assert_eq!((a.best_epoch, a.steps), (b.best_epoch, b.steps));
    assert_eq!(a.best_val_nll.to_bits(), b.best_val_nll.to_bits());
}

#[test]
fn the_callback_can_stop_and_a_changed_run_is_refused() {
    let d = data();
    let mut m = model(&d, 3, 1);
    let mut saved = None;
    let r = train_with(&mut m, &d, &d, &cfg(), None, |log, run, model| {
        assert_eq!(run.epochs_done(), log.epoch + 1);
        saved = Some(run.state(model).unwrap());
        ControlFlow::Break(())
    })
    .unwrap();
    assert_eq!(r.epochs.len(), 1);
    let state = saved.unwrap();

    // A different learning rate would be another run.
    let lr = TrainConfig { lr: 1e-3, ..cfg() };
    let err = Training::resume(&mut model(&d, 3, 0), &d, &d, &lr, state.clone()).unwrap_err();
    assert!(
        matches!(err, ModelError::Config { field: "lr", .. }),
        "{err}"
    );
    // Another architecture.
    let err = Training::resume(&mut model(&d, 4, 0), &d, &d, &cfg(), state.clone());
    assert!(err.is_err());
    // Same shapes, another configuration.
    let mut other_cfg = model(&d, 3, 0).config().as_config().clone();
    other_cfg.initial_variance = 5.0;
    let mut other = Mts3::new(other_cfg.check().unwrap(), 0).unwrap();
    let err = Training::resume(&mut other, &d, &d, &cfg(), state.clone()).unwrap_err();
    assert!(err.to_string().contains("initial_variance"), "{err}");
    // Another training set size.
    let sim = mts3_sim::preset("switching-lds").unwrap().simulator;
    let other = sim.simulate(5, 30, 2).unwrap().to_dataset().unwrap();
    assert!(Training::resume(&mut model(&d, 3, 0), &other, &d, &cfg(), state.clone()).is_err());
    // Parts that do not fit together.
    let mut broken = state.clone();
    broken.progress.epoch = 3;
    assert!(Training::resume(&mut model(&d, 3, 0), &d, &d, &cfg(), broken).is_err());
    let mut broken = state.clone();
    broken.best[0][0] = f32::NAN;
    assert!(Training::resume(&mut model(&d, 3, 0), &d, &d, &cfg(), broken).is_err());

    // More epochs may be asked for; the time budget counts the time before the resume.
    let longer = TrainConfig { epochs: 9, ..cfg() };
    let run = Training::resume(&mut model(&d, 3, 0), &d, &d, &longer, state.clone()).unwrap();
    assert!(!run.is_done());
    let mut spent = state;
    spent.progress.elapsed_s = 100.0;
    let budget = TrainConfig {
        time_budget_s: 50.0,
        ..cfg()
    };
    let run = Training::resume(&mut model(&d, 3, 0), &d, &d, &budget, spent).unwrap();
    assert!(run.is_done() && run.elapsed_s() >= 100.0);
}

/// The paper's third ablation, "no imputation" (§6.3): the `[train]` keys
/// `step_observed = 1.0`, `curriculum_start = 0.0`, `curriculum_increment = 0.0`,
/// `curriculum_max = 0.0` are accepted, are [`TrainConfig::without_imputation`], hold the
/// curriculum at `p_task = 0` for every epoch, and give all-observed training masks (the paper's
/// defaults do not); a training step runs with them.
#[test]
fn no_imputation_keys_give_all_observed_masks() {
    let toml_text = "step_observed = 1.0\ncurriculum_start = 0.0\n\
                     curriculum_increment = 0.0\ncurriculum_max = 0.0\n";
    let parsed: TrainConfig = toml::from_str(toml_text).unwrap();
    assert_eq!(parsed, TrainConfig::default().without_imputation());
    let d = data();
    let masks_observed = |c: &TrainConfig| {
        let curriculum = c.curriculum().unwrap();
        let mut sampler = mts3_data::MaskSampler::new(c.mask_params(10).unwrap(), 3);
        (0..200).all(|epoch| {
            let mask = sampler.sample(4, 30, curriculum.p_task(epoch)).unwrap();
            mask.observed().iter().all(|&o| o) && mask.window_observed().iter().all(|&o| o)
        })
    };
    let one_step = TrainConfig {
        epochs: 1,
        ..cfg().without_imputation()
    };
    assert!(masks_observed(&one_step));
    assert!(!masks_observed(&cfg()), "the paper's masks do hide steps");
    assert!((0..200).all(|e| one_step.curriculum().unwrap().p_task(e) == 0.0));
    // The trainer accepts the settings and trains with them.
    let mut m = model(&d, 3, 1);
    let report = train(&mut m, &d, &d, &one_step, |_| {}).unwrap();
    assert!(report.epochs[0].train_nll.is_finite());
}
