//! Resuming through the files on disk: `E` epochs straight, or `k < E` epochs, the training
//! state written to a file, a fresh process's view (a model built anew from the configuration,
//! the state read back) and the rest: every parameter, every epoch's losses and the selected
//! epoch are bit-identical.

use std::ops::ControlFlow;
use std::path::PathBuf;

use mts3::checkpoint::{Checkpoint, DataDescription, load_train_state, save_train_state};
use mts3::data::{Dataset, Normalizer, SplitFractions};
use mts3::ssm::{ModelConfig, Mts3};
use mts3::train::{TrainConfig, TrainReport, predict, train};
use mts3::train::{Training, train_with};

struct Folder(PathBuf);

impl Folder {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("mts3-resume-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Self(p)
    }
}

impl Drop for Folder {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Training and validation splits (normalized) and their normalizer.
fn data() -> (Dataset, Dataset, Normalizer) {
    let sim = mts3::sim::preset("switching-lds").unwrap().simulator;
    let set = sim.simulate(8, 90, 4).unwrap().to_trajectory_set().unwrap();
    let split = set
        .split_random(
            SplitFractions {
                validation: 0.25,
                test: 0.125,
            },
            2,
        )
        .unwrap();
    let (tr, va) = (
        split.train.windows(40, 20).unwrap(),
        split.validation.windows(40, 40).unwrap(),
    );
    let norm = Normalizer::fit(&tr).unwrap();
    (
        norm.normalize(&tr).unwrap(),
        norm.normalize(&va).unwrap(),
        norm,
    )
}

fn config(d: &Dataset) -> ModelConfig {
    ModelConfig {
        obs_dim: d.obs_dim(),
        act_dim: d.act_dim(),
        latent: 4,
        strides: vec![10],
        encoder_hidden: 12,
        control_hidden: 12,
        abstract_hidden: 12,
        decoder_hidden: 12,
        ..ModelConfig::default()
    }
}

fn train_config() -> TrainConfig {
    TrainConfig {
        epochs: 6,
        batch_size: 3,
        threads: 2,
        seed: 13,
        // A curriculum stage change inside the run, so the resumed part must know the epoch.
        curriculum_every: 2,
        ..TrainConfig::default()
    }
}

/// What a process starting from nothing builds: a model of the run's configuration, with
/// another initialisation than the run's (so every value must come from the file).
fn fresh_model(d: &Dataset) -> Mts3<f32> {
    Mts3::new(config(d).check().unwrap(), 12345).unwrap()
}

fn param_bits(m: &Mts3<f32>) -> Vec<u32> {
    m.store
        .ids()
        .flat_map(|id| m.store.value(id).unwrap().as_slice().to_vec())
        .map(f32::to_bits)
        .collect()
}

fn loss_bits(r: &TrainReport) -> Vec<(usize, u64, u64)> {
    r.epochs
        .iter()
        .map(|e| (e.epoch, e.train_nll.to_bits(), e.val_nll.to_bits()))
        .collect()
}

fn assert_same(straight: &(TrainReport, Mts3<f32>), resumed: &(TrainReport, Mts3<f32>)) {
    let (a, b) = (param_bits(&straight.1), param_bits(&resumed.1));
    assert_eq!(a.len(), b.len());
    let differ = a.iter().zip(&b).filter(|(x, y)| x != y).count();
    assert_eq!(differ, 0, "{differ} of {} parameters differ", a.len());
    assert_eq!(loss_bits(&straight.0), loss_bits(&resumed.0));
    assert_eq!(straight.0.best_epoch, resumed.0.best_epoch);
    assert_eq!(
        straight.0.best_val_nll.to_bits(),
        resumed.0.best_val_nll.to_bits()
    );
    assert_eq!(straight.0.steps, resumed.0.steps);
}

fn straight(tr: &Dataset, va: &Dataset) -> (TrainReport, Mts3<f32>) {
    let mut m = Mts3::new(config(tr).check().unwrap(), 13).unwrap();
    let r = train(&mut m, tr, va, &train_config(), |_| {}).unwrap();
    (r, m)
}

#[test]
fn a_run_stopped_and_resumed_through_files_is_bit_identical() {
    let (tr, va, norm) = data();
    let dir = Folder::new("driver");
    let state_file = dir.0.join("train-state.safetensors");
    let reference = straight(&tr, &va);
    assert_eq!(reference.0.epochs.len(), 6);

    for k in [1, 3, 5] {
        // Part one: k epochs, the state written after each, as `mts3 train` does.
        let mut m = Mts3::new(config(&tr).check().unwrap(), 13).unwrap();
        let mut run = Training::new(&m, &tr, &va, &train_config()).unwrap();
        for _ in 0..k {
            run.run_epoch(&mut m).unwrap();
            save_train_state(&state_file, &run.state(&m).unwrap()).unwrap();
        }
        drop((run, m));

        // Part two, from the file only.
        let mut m = fresh_model(&tr);
        let state = load_train_state(&state_file, &m).unwrap();
        assert_eq!(state.progress.epoch, k);
        let mut run = Training::resume(&mut m, &tr, &va, &train_config(), state).unwrap();
        while !run.is_done() {
            run.run_epoch(&mut m).unwrap();
        }
        let report = run.finish(&mut m).unwrap();
        assert_same(&reference, &(report, m));
    }

    // The selected model, written as a checkpoint and read back, predicts the same bits.
    let ck = Checkpoint::new(
        reference.1.into(),
        norm,
        DataDescription::of("switching-lds", &tr, &va),
        Some(train_config()),
    );
    let path = dir.0.join("checkpoint.safetensors");
    ck.save(&path).unwrap();
    let back = Checkpoint::load(&path).unwrap();
    let (p, q) = (
        predict(&ck.model, &va, 2, 1).unwrap(),
        predict(&back.model, &va, 2, 1).unwrap(),
    );
    assert_eq!(
        p.mean.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        q.mean.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
}

#[test]
fn the_callback_variant_stops_twice_and_finishes_the_same_run() {
    let (tr, va, _) = data();
    let dir = Folder::new("callback");
    let state_file = dir.0.join("train-state.safetensors");
    let reference = straight(&tr, &va);

    // Stop after epochs 2 and 4 (saving every epoch), then run to the end; each part in a
    // "new process": a fresh model and the state from the file.
    for (part, stop_at) in [Some(2), Some(4), None].into_iter().enumerate() {
        let (mut m, resume) = if part == 0 {
            (Mts3::new(config(&tr).check().unwrap(), 13).unwrap(), None)
        } else {
            let m = fresh_model(&tr);
            let state = load_train_state(&state_file, &m).unwrap();
            (m, Some(state))
        };
        let mut failure = None;
        let report = train_with(
            &mut m,
            &tr,
            &va,
            &train_config(),
            resume,
            |log, run, model| {
                if let Err(e) = save_train_state(&state_file, &run.state(model).unwrap()) {
                    failure = Some(e);
                    return ControlFlow::Break(());
                }
                match stop_at {
                    Some(n) if log.epoch + 1 >= n => ControlFlow::Break(()),
                    _ => ControlFlow::Continue(()),
                }
            },
        )
        .unwrap();
        assert!(failure.is_none(), "{failure:?}");
        match stop_at {
            Some(n) => assert_eq!(report.epochs.len(), n),
            None => assert_same(&reference, &(report, m)),
        }
    }
}

/// A run records which rule ended it: the epoch limit, or patience (the convergence budget of
/// `reproduce`), whichever held first; patience counts epochs without a better validation NLL,
/// from the curriculum's last stage on (epoch 14 here: a stage every 2 epochs).
#[test]
fn the_report_says_which_stop_rule_ended_training() {
    use mts3::train::StopReason;
    let (tr, va, _) = data();
    let by_limit = straight(&tr, &va).0;
    assert_eq!(by_limit.stopped_by, StopReason::EpochLimit);
    // Patience 1 with a learning rate too large to keep improving, and a curriculum that holds
    // its rate from epoch 0 (its last stage): ends before the cap, one epoch after the best.
    let cfg = TrainConfig {
        epochs: 40,
        patience: 1,
        lr: 0.3,
        curriculum_increment: 0.0,
        ..train_config()
    };
    assert_eq!(cfg.curriculum().unwrap().last_stage_epoch(), 0);
    let mut m = Mts3::new(config(&tr).check().unwrap(), 13).unwrap();
    let r = train(&mut m, &tr, &va, &cfg, |_| {}).unwrap();
    assert_eq!(
        r.stopped_by,
        StopReason::Patience,
        "{} epochs",
        r.epochs.len()
    );
    assert!(r.epochs.len() < 40);
    assert_eq!(r.epochs.len(), r.best_epoch + 2);
    // Under a rising curriculum (a stage every 2 epochs: the last from epoch 14) patience waits
    // for the last stage: no stop before epoch 15, then one epoch after the best.
    let cfg = TrainConfig {
        epochs: 40,
        patience: 1,
        ..train_config()
    };
    let last_stage = cfg.curriculum().unwrap().last_stage_epoch();
    assert_eq!(last_stage, 14);
    let mut m = Mts3::new(config(&tr).check().unwrap(), 13).unwrap();
    let r = train(&mut m, &tr, &va, &cfg, |_| {}).unwrap();
    let a_worse_epoch_before = r.epochs[..last_stage]
        .windows(2)
        .any(|w| w[1].val_nll >= w[0].val_nll);
    assert!(
        a_worse_epoch_before,
        "every epoch improved: the test proves nothing"
    );
    assert!(r.epochs.len() > last_stage, "{} epochs", r.epochs.len());
    if r.stopped_by == StopReason::Patience {
        assert_eq!(r.epochs.len(), (r.best_epoch + 2).max(last_stage + 1));
    }
}

/// The epochs trained when `cfg`'s patience (grown by `patience_fraction`) first holds on the
/// validation NLLs `val` (the curriculum's last stage at epoch 0), or `None` before their end.
fn patience_stop(val: &[f64], cfg: &TrainConfig) -> Option<usize> {
    let (mut best, mut best_done) = (f64::INFINITY, 0);
    for (i, &v) in val.iter().enumerate() {
        let done = i + 1;
        if v < best {
            (best, best_done) = (v, done);
        }
        let grown = (cfg.patience_fraction * done as f64 - 1e-9).ceil() as usize;
        if done - best_done >= cfg.patience.max(grown) {
            return Some(done);
        }
    }
    None
}

/// `patience_fraction` grows the patience with the epochs trained: the run ends at the first
/// epoch with `max(patience, ⌈f · epochs⌉)` epochs since the best, later than the fixed
/// patience alone would have ended the same epochs.
#[test]
fn a_growing_patience_ends_training_where_the_rule_says() {
    use mts3::train::StopReason;
    let (tr, va, _) = data();
    let cfg = TrainConfig {
        epochs: 40,
        patience: 1,
        patience_fraction: 0.75,
        lr: 0.1,
        curriculum_increment: 0.0,
        ..train_config()
    };
    assert!(
        cfg.stop_rule()
            .contains("max(1, 0.75 × the epochs trained)")
    );
    let mut m = Mts3::new(config(&tr).check().unwrap(), 13).unwrap();
    let r = train(&mut m, &tr, &va, &cfg, |_| {}).unwrap();
    let val: Vec<f64> = r.epochs.iter().map(|e| e.val_nll).collect();
    // Training does not depend on the patience: the fixed patience's stop lies in these epochs.
    let fixed = patience_stop(
        &val,
        &TrainConfig {
            patience_fraction: 0.0,
            ..cfg.clone()
        },
    )
    .expect("the fixed patience stops within the run: the test proves nothing");
    match patience_stop(&val, &cfg) {
        Some(done) => {
            assert_eq!(r.stopped_by, StopReason::Patience);
            assert_eq!(r.epochs.len(), done);
        }
        None => assert_eq!((r.stopped_by, r.epochs.len()), (StopReason::EpochLimit, 40)),
    }
    assert!(
        r.epochs.len() > fixed,
        "the grown patience ended at {} epochs, the fixed one at {fixed}",
        r.epochs.len()
    );
    // The best epoch lies in the first quarter of the epochs trained (the rule at 0.75).
    if r.stopped_by == StopReason::Patience {
        assert!(4 * (r.best_epoch + 1) <= r.epochs.len(), "{r:?}");
    }
}

/// What `cfg`'s learning-rate decay does on the validation NLLs `val` (the curriculum's last
/// stage at epoch 0), replayed apart from the trainer: each epoch's learning rate, and the
/// epochs trained when patience first holds at the floor (`None` before their end).
fn decay_replay(val: &[f64], cfg: &TrainConfig) -> (Vec<f64>, Option<usize>) {
    let rate = |k: i32| (cfg.lr * cfg.lr_decay.powi(k)).max(cfg.lr_min);
    let (mut best, mut since_change, mut decays) = (f64::INFINITY, 0, 0);
    let mut lrs = Vec::new();
    for (i, &v) in val.iter().enumerate() {
        lrs.push(rate(decays));
        if v < best {
            (best, since_change) = (v, 0);
        } else {
            since_change += 1;
        }
        if rate(decays) > cfg.lr_min && since_change >= cfg.lr_decay_patience {
            (decays, since_change) = (decays + 1, 0);
        }
        if rate(decays) <= cfg.lr_min && since_change >= cfg.patience {
            return (lrs, Some(i + 1));
        }
    }
    (lrs, None)
}

/// `lr_decay` multiplies the learning rate after each plateau of `lr_decay_patience` epochs
/// down to `lr_min`, and patience then ends the run at that floor: every epoch's rate and the
/// stop are what a replay of the run's own validation NLLs says; Adam steps with the lowered
/// rate (the epochs before the first decay equal a constant-rate run's to the bit, the one
/// after it does not); and a run stopped after a decay and resumed from the files is the run
/// trained straight.
#[test]
fn a_learning_rate_decay_lowers_the_rate_on_plateaus_and_stops_at_its_floor() {
    use mts3::train::StopReason;
    let (tr, va, _) = data();
    let dir = Folder::new("decay");
    let state_file = dir.0.join("train-state.safetensors");
    let cfg = TrainConfig {
        epochs: 40,
        patience: 2,
        lr: 0.1,
        lr_decay: 0.5,
        lr_decay_patience: 1,
        lr_min: 0.1 / 8.0,
        curriculum_increment: 0.0,
        ..train_config()
    };
    assert!(
        cfg.stop_rule().contains("at lr_min = 0.0125"),
        "{}",
        cfg.stop_rule()
    );
    let mut m = Mts3::new(config(&tr).check().unwrap(), 13).unwrap();
    let r = train(&mut m, &tr, &va, &cfg, |_| {}).unwrap();
    let val: Vec<f64> = r.epochs.iter().map(|e| e.val_nll).collect();
    let (lrs, stop) = decay_replay(&val, &cfg);
    let logged: Vec<u64> = r.epochs.iter().map(|e| e.lr.to_bits()).collect();
    assert_eq!(logged, lrs.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    match stop {
        Some(done) => assert_eq!((r.stopped_by, r.epochs.len()), (StopReason::Patience, done)),
        None => assert_eq!((r.stopped_by, r.epochs.len()), (StopReason::EpochLimit, 40)),
    }
    // The test proves something only if the rate fell, and reached its floor.
    let first = lrs
        .iter()
        .position(|&v| v < cfg.lr)
        .expect("no decay in 40 epochs: the test proves nothing");
    assert_eq!(*lrs.last().unwrap(), cfg.lr_min, "{lrs:?}");

    // The same run at the constant rate agrees up to the first decayed epoch, then differs.
    let constant = TrainConfig {
        epochs: first + 1,
        patience: 0,
        lr_decay: 0.0,
        lr_decay_patience: 0,
        lr_min: 0.0,
        ..cfg.clone()
    };
    let mut c = Mts3::new(config(&tr).check().unwrap(), 13).unwrap();
    let rc = train(&mut c, &tr, &va, &constant, |_| {}).unwrap();
    let bits = |e: &mts3::train::EpochLog| (e.train_nll.to_bits(), e.val_nll.to_bits());
    for (a, b) in r.epochs.iter().zip(&rc.epochs).take(first) {
        assert_eq!(bits(a), bits(b), "epoch {}", a.epoch);
    }
    assert_ne!(bits(&r.epochs[first]), bits(&rc.epochs[first]));

    // Stopped after the first decayed epoch, resumed from the files: the same run.
    let mut m2 = Mts3::new(config(&tr).check().unwrap(), 13).unwrap();
    let mut run = Training::new(&m2, &tr, &va, &cfg).unwrap();
    for _ in 0..=first {
        run.run_epoch(&mut m2).unwrap();
    }
    save_train_state(&state_file, &run.state(&m2).unwrap()).unwrap();
    drop((run, m2));
    let mut m3 = fresh_model(&tr);
    let state = load_train_state(&state_file, &m3).unwrap();
    assert!(
        state.progress.lr_decays >= 1,
        "{}",
        state.progress.lr_decays
    );
    let mut run = Training::resume(&mut m3, &tr, &va, &cfg, state).unwrap();
    while !run.is_done() {
        run.run_epoch(&mut m3).unwrap();
    }
    let resumed = run.finish(&mut m3).unwrap();
    assert_eq!(
        resumed
            .epochs
            .iter()
            .map(|e| e.lr.to_bits())
            .collect::<Vec<_>>(),
        logged
    );
    assert_same(&(r, m), &(resumed, m3));

    // A resumed run keeps its schedule: another decay is refused by its key.
    let mut m4 = fresh_model(&tr);
    let state = load_train_state(&state_file, &m4).unwrap();
    let other = TrainConfig {
        lr_decay: 0.25,
        ..cfg.clone()
    };
    let err = Training::resume(&mut m4, &tr, &va, &other, state).unwrap_err();
    assert!(err.to_string().contains("lr_decay"), "{err}");
}
