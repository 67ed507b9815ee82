//! The RKN and HiP-RSSM baselines: model-level gradients against central finite
//! differences in f64 (the belief algebra's own adjoints are checked in
//! `crates/belief/tests/locally_linear.rs`), learning on a small simulator against hold-last,
//! no information from the future, rebuild by parameter name, config checks and serde.

use mts3_baselines::rkn::{CheckedHipRssmConfig, paper_lr};
use mts3_baselines::{HipRssm, HipRssmConfig, Rkn, RknConfig};
use mts3_data::{Dataset, Normalizer};
use mts3_kernels::Real;
use mts3_nn::{ParamStore, Tape, Tensor, Var};
use mts3_train::{Forecaster, ModelError, SeqBatch, TrainConfig, predict, train};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn tiny_rkn() -> RknConfig {
    RknConfig {
        obs_dim: 2,
        act_dim: 1,
        window: 3,
        latent: 2,
        bases: 3,
        encoder_hidden: 4,
        control_hidden: 3,
        decoder_hidden: 4,
        initial_variance: 2.0,
        ..RknConfig::default()
    }
}

fn tiny_hip() -> HipRssmConfig {
    let r = tiny_rkn();
    HipRssmConfig {
        obs_dim: r.obs_dim,
        act_dim: r.act_dim,
        window: r.window,
        latent: r.latent,
        bases: r.bases,
        encoder_hidden: r.encoder_hidden,
        control_hidden: r.control_hidden,
        decoder_hidden: r.decoder_hidden,
        task_hidden: 3,
        initial_variance: r.initial_variance,
        ..HipRssmConfig::default()
    }
}

fn random_batch<T: Real>(
    steps: usize,
    b: usize,
    p_obs: f64,
    seed: u64,
) -> (SeqBatch<T>, Tensor<T>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draw = |n: usize| {
        Tensor::from_fn(steps * b, n, |_, _| {
            T::from_f64(rng.random_range(-1.0..1.0))
        })
    };
    let (obs, act, targets) = (draw(2), draw(1), draw(2));
    let observed = (0..steps * b).map(|_| rng.random_bool(p_obs)).collect();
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

/// The loss of a forward pass recorded by `forward` with the values of `store`.
type Forward<'a> = dyn Fn(&ParamStore<f64>, &mut Tape<f64>) -> (Var, Var) + 'a;

fn nll(store: &ParamStore<f64>, forward: &Forward<'_>, targets: &Tensor<f64>) -> (Tape<f64>, Var) {
    let mut tape = Tape::new();
    let (mean, var) = forward(store, &mut tape);
    let l = mts3_train::gaussian_nll_loss(&mut tape, mean, var, targets, 0.0).unwrap();
    (tape, l)
}

/// Every parameter's gradient against central finite differences (element-wise and norm-wise).
fn check_gradients(store: &mut ParamStore<f64>, forward: &Forward<'_>, targets: &Tensor<f64>) {
    let (mut tape, l) = nll(store, forward, targets);
    tape.backward(l).unwrap();
    store.zero_grad();
    tape.accumulate_param_grads(store).unwrap();
    let loss = |s: &ParamStore<f64>| {
        let (tape, l) = nll(s, forward, targets);
        tape.value(l).unwrap().as_slice()[0]
    };
    let (mut diff, mut norm) = (0.0f64, 0.0f64);
    let ids: Vec<_> = store.ids().collect();
    for id in ids {
        let name = store.name(id).unwrap().to_string();
        let g = store.grad(id).unwrap().as_slice().to_vec();
        let mut sub_norm = 0.0f64;
        for (i, &gi) in g.iter().enumerate() {
            let x0 = store.value(id).unwrap().as_slice()[i];
            let h = 1e-6 * x0.abs().max(1.0);
            store.value_mut(id).unwrap().as_mut_slice()[i] = x0 + h;
            let fp = loss(store);
            store.value_mut(id).unwrap().as_mut_slice()[i] = x0 - h;
            let fm = loss(store);
            store.value_mut(id).unwrap().as_mut_slice()[i] = x0;
            let fd = (fp - fm) / (2.0 * h);
            assert!(
                (gi - fd).abs() <= 1e-6 * fd.abs().max(1.0) + 1e-7,
                "{name}[{i}]: analytic {gi} vs finite difference {fd}"
            );
            diff += (gi - fd) * (gi - fd);
            norm += fd * fd;
            sub_norm += fd * fd;
        }
        assert!(sub_norm > 0.0, "{name}: the loss does not depend on it");
    }
    assert!(norm.sqrt() > 1e-3);
    assert!(
        diff.sqrt() / norm.sqrt() < 1e-6,
        "relative error {:.2e}",
        diff.sqrt() / norm.sqrt()
    );
}

/// Moves every parameter away from its structured initialisation (and `C` away from zero).
fn perturb(store: &mut ParamStore<f64>, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ids: Vec<_> = store.ids().collect();
    for id in ids {
        for v in store.value_mut(id).unwrap().as_mut_slice() {
            *v += rng.random_range(-0.2..0.2);
        }
    }
}

#[test]
fn rkn_gradient_matches_finite_differences() {
    let mut model = Rkn::<f64>::new(tiny_rkn().check().unwrap(), 1).unwrap();
    perturb(&mut model.store, 2);
    let (batch, targets) = random_batch::<f64>(6, 2, 0.7, 3);
    let mut store = model.store.clone();
    let forward =
        |s: &ParamStore<f64>, tape: &mut Tape<f64>| model.trace_with(s, tape, &batch).unwrap().pred;
    check_gradients(&mut store, &forward, &targets);
}

#[test]
fn hip_rssm_gradient_matches_finite_differences() {
    let mut model = HipRssm::<f64>::new(tiny_hip().check().unwrap(), 4).unwrap();
    perturb(&mut model.store, 5);
    // 7 steps in windows of 3: three task windows, the last one partial.
    let (batch, targets) = random_batch::<f64>(7, 2, 0.7, 6);
    let mut store = model.store.clone();
    let forward = |s: &ParamStore<f64>, tape: &mut Tape<f64>| {
        model.trace_with(s, tape, &batch).unwrap().0.pred
    };
    check_gradients(&mut store, &forward, &targets);
}

fn sim_data(n: usize, steps: usize, seed: u64) -> Dataset {
    mts3_sim::preset("switching-lds")
        .unwrap()
        .simulator
        .simulate(n, steps, seed)
        .unwrap()
        .to_dataset()
        .unwrap()
}

/// RMSE over the horizon of the forecast and of holding the last context observation.
fn horizon_rmse(data: &Dataset, f: &mts3_train::Forecast) -> (f64, f64) {
    let (n, t_len, d) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    let (mut model, mut hold, mut count) = (0.0f64, 0.0f64, 0usize);
    for j in 0..n {
        let (obs, tgt) = (data.sequence_obs(j), data.sequence_targets(j));
        let last = &obs[(f.context - 1) * d..f.context * d];
        for t in f.context..t_len {
            for c in 0..d {
                let y = f64::from(tgt[t * d + c]);
                model += (f64::from(f.mean[(t * n + j) * d + c]) - y).powi(2);
                hold += (f64::from(last[c]) - y).powi(2);
                count += 1;
            }
        }
    }
    ((model / count as f64).sqrt(), (hold / count as f64).sqrt())
}

fn learns<M: Forecaster>(mut model: M, what: &str) {
    let train_data = sim_data(24, 60, 10);
    let norm = Normalizer::fit(&train_data).unwrap();
    let train_data = norm.normalize(&train_data).unwrap();
    let val = norm.normalize(&sim_data(8, 60, 12)).unwrap();
    let test = norm.normalize(&sim_data(8, 60, 11)).unwrap();
    let tc = TrainConfig {
        epochs: 80,
        batch_size: 8,
        lr: 3e-3,
        threads: 2,
        ..TrainConfig::default()
    };
    let report = train(&mut model, &train_data, &val, &tc, |_| {}).unwrap();
    let f = predict(&model, &test, 2, 2).unwrap();
    assert_eq!(f.context, 30);
    assert!(f.var.iter().all(|v| *v > 0.0));
    let (rmse, hold) = horizon_rmse(&test, &f);
    eprintln!(
        "{what}: horizon RMSE {rmse:.4} vs hold-last {hold:.4}; {:?}",
        report.epochs.last().map(|e| e.val_nll)
    );
    assert!(
        rmse < 0.7 * hold,
        "{what}: horizon RMSE {rmse:.4} not 30 % below hold-last {hold:.4}"
    );
}

fn small_rkn(d: usize, a: usize) -> RknConfig {
    RknConfig {
        obs_dim: d,
        act_dim: a,
        window: 15,
        latent: 4,
        bases: 4,
        encoder_hidden: 16,
        control_hidden: 16,
        decoder_hidden: 16,
        ..RknConfig::default()
    }
}

fn small_hip(d: usize, a: usize) -> CheckedHipRssmConfig {
    let r = small_rkn(d, a);
    HipRssmConfig {
        obs_dim: d,
        act_dim: a,
        window: r.window,
        latent: r.latent,
        bases: r.bases,
        encoder_hidden: 16,
        control_hidden: 16,
        decoder_hidden: 16,
        task_hidden: 16,
        ..HipRssmConfig::default()
    }
    .check()
    .unwrap()
}

#[test]
fn rkn_and_hip_rssm_beat_hold_last_after_brief_training() {
    let d = sim_data(1, 2, 0);
    let (od, ad) = (d.obs_dim(), d.act_dim());
    learns(
        Rkn::<f32>::new(small_rkn(od, ad).check().unwrap(), 0).unwrap(),
        "rkn",
    );
    learns(
        HipRssm::<f32>::new(small_hip(od, ad), 0).unwrap(),
        "hip-rssm",
    );
}

/// (a) Zeroing every observation (and target) after the context leaves `predict` bit-identical.
fn future_blind_predict<M: Forecaster>(model: &M) {
    let data = sim_data(3, 40, 20);
    let f = predict(model, &data, 1, 1).unwrap();
    let (n, t_len, d) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    let (mut obs, act, mut targets, meta) = data.clone().into_parts();
    for j in 0..n {
        for buf in [&mut obs, &mut targets] {
            buf[(j * t_len + f.context) * d..(j + 1) * t_len * d].fill(0.0);
        }
    }
    let blanked = Dataset::new(n, t_len, obs, act, targets, meta).unwrap();
    let g = predict(model, &blanked, 1, 1).unwrap();
    assert_eq!(f.mean, g.mean);
    assert_eq!(f.var, g.var);
}

/// (b) With every flag set, changing the observation of step `s` changes no row `t < s`, and
/// does change a later row.
fn causal_rows<M: Forecaster>(model: &M, d: usize) {
    let (steps, b) = (12, 2);
    let (batch, _) = random_batch::<f32>(steps, b, 1.0, 30);
    let run = |batch: &SeqBatch<f32>| {
        let mut tape = Tape::new();
        let (m, v) = model.forward_with(model.store(), &mut tape, batch).unwrap();
        let m = tape.value(m).unwrap().as_slice().to_vec();
        let v = tape.value(v).unwrap().as_slice().to_vec();
        (m, v)
    };
    let base = run(&batch);
    for s in [1, 4, 7, 11] {
        let mut other = batch.clone();
        for r in s * b * d..(s + 1) * b * d {
            other.obs.as_mut_slice()[r] += 0.7;
        }
        let changed = run(&other);
        let cut = s * b * d;
        assert_eq!(base.0[..cut], changed.0[..cut], "mean rows before step {s}");
        assert_eq!(
            base.1[..cut],
            changed.1[..cut],
            "variance rows before step {s}"
        );
        assert_ne!(base.0[cut..], changed.0[cut..], "step {s} is used at all");
    }
}

#[test]
fn no_information_from_the_future() {
    let data = sim_data(1, 2, 0);
    let (od, ad) = (data.obs_dim(), data.act_dim());
    let mut cfg = small_rkn(od, ad);
    cfg.window = 10;
    let rkn = Rkn::<f32>::new(cfg.clone().check().unwrap(), 3).unwrap();
    let mut hip = small_hip(od, ad).as_config().clone();
    hip.window = 10;
    let mut hip = HipRssm::<f32>::new(hip.check().unwrap(), 3).unwrap();
    // A non-zero task coupling, so that the task path is exercised.
    let c = hip.c;
    for (i, v) in hip
        .store
        .value_mut(c)
        .unwrap()
        .as_mut_slice()
        .iter_mut()
        .enumerate()
    {
        *v = 0.05 * ((i % 7) as f32 - 3.0);
    }
    future_blind_predict(&rkn);
    future_blind_predict(&hip);
    let tiny = Rkn::<f32>::new(tiny_rkn().check().unwrap(), 4).unwrap();
    causal_rows(&tiny, 2);
    let mut tiny_hip = HipRssm::<f32>::new(tiny_hip().check().unwrap(), 4).unwrap();
    let c = tiny_hip.c;
    tiny_hip
        .store
        .value_mut(c)
        .unwrap()
        .as_mut_slice()
        .fill(0.1);
    causal_rows(&tiny_hip, 2);
}

#[test]
fn hip_rssm_task_uses_earlier_windows_only() {
    // The task of window k is conditioned on windows < k: an observation in window 0 moves the
    // task of windows 1 and 2, one in window 1 only that of window 2.
    let model = HipRssm::<f64>::new(tiny_hip().check().unwrap(), 8).unwrap();
    let (batch, _) = random_batch::<f64>(9, 2, 1.0, 9);
    let tasks = |batch: &SeqBatch<f64>| {
        let mut tape = Tape::new();
        let (_, (m, _)) = model.trace_with(&model.store, &mut tape, batch).unwrap();
        tape.value(m).unwrap().as_slice().to_vec()
    };
    let base = tasks(&batch);
    let n2 = 2 * 2 * 2; // B · 2m per window
    assert!(
        base[..n2].iter().all(|v| *v == 0.0),
        "window 0 uses the prior N(0, I)"
    );
    for (s, first_changed) in [(1usize, 1usize), (4, 2)] {
        let mut other = batch.clone();
        other.obs.as_mut_slice()[s * 2 * 2] += 0.5;
        let changed = tasks(&other);
        assert_eq!(
            base[..first_changed * n2],
            changed[..first_changed * n2],
            "step {s}"
        );
        assert_ne!(
            base[first_changed * n2..],
            changed[first_changed * n2..],
            "step {s}"
        );
    }
}

fn copy_by_name(from: &ParamStore<f32>, to: &mut ParamStore<f32>) {
    assert_eq!(from.len(), to.len());
    for id in from.ids() {
        let name = from.name(id).unwrap();
        let dst = to.id(name).unwrap();
        let value = from.value(id).unwrap().clone();
        assert_eq!(to.value(dst).unwrap().shape(), value.shape(), "{name}");
        *to.value_mut(dst).unwrap() = value;
    }
}

#[test]
fn rebuild_by_name_gives_the_same_forecast() {
    let data = sim_data(3, 30, 40);
    let (od, ad) = (data.obs_dim(), data.act_dim());
    let a = Rkn::<f32>::new(small_rkn(od, ad).check().unwrap(), 1).unwrap();
    let mut b = Rkn::<f32>::new(small_rkn(od, ad).check().unwrap(), 2).unwrap();
    assert_ne!(
        predict(&a, &data, 1, 1).unwrap().mean,
        predict(&b, &data, 1, 1).unwrap().mean
    );
    copy_by_name(&a.store, &mut b.store);
    assert_eq!(
        predict(&a, &data, 1, 1).unwrap(),
        predict(&b, &data, 1, 1).unwrap()
    );
    let a = HipRssm::<f32>::new(small_hip(od, ad), 1).unwrap();
    let mut b = HipRssm::<f32>::new(small_hip(od, ad), 2).unwrap();
    copy_by_name(&a.store, &mut b.store);
    assert_eq!(
        predict(&a, &data, 1, 1).unwrap(),
        predict(&b, &data, 1, 1).unwrap()
    );
    assert_eq!(a.kind(), "hip-rssm");
    assert_eq!(
        Rkn::<f32>::new(small_rkn(od, ad).check().unwrap(), 0)
            .unwrap()
            .kind(),
        "rkn"
    );
}

fn field_of(r: mts3_train::Result<impl std::fmt::Debug>) -> &'static str {
    match r {
        Err(ModelError::Config { field, .. }) => field,
        other => panic!("expected a config error, got {other:?}"),
    }
}

#[test]
fn configs_are_checked_by_field_and_round_trip() {
    let ok = tiny_rkn();
    type Edit = fn(&mut RknConfig);
    let cases: [(&str, Edit); 9] = [
        ("obs_dim", |c| c.obs_dim = 0),
        ("act_dim", |c| c.act_dim = 0),
        ("window", |c| c.window = 0),
        ("latent", |c| c.latent = 0),
        ("bases", |c| c.bases = 2_000_000),
        ("encoder_hidden", |c| c.encoder_hidden = 0),
        ("decoder_hidden", |c| c.decoder_hidden = 0),
        ("initial_variance", |c| c.initial_variance = f64::NAN),
        ("noise_init", |c| c.noise_init = -0.1),
    ];
    for (field, edit) in cases {
        let mut c = ok.clone();
        edit(&mut c);
        assert_eq!(field_of(c.check()), field);
    }
    let mut h = tiny_hip();
    h.task_hidden = 0;
    assert_eq!(field_of(h.check()), "task_hidden");
    let mut h = tiny_hip();
    h.bases = 0;
    assert_eq!(field_of(h.check()), "bases");

    let json = serde_json::to_string(&ok).unwrap();
    assert_eq!(serde_json::from_str::<RknConfig>(&json).unwrap(), ok);
    let json = serde_json::to_string(&tiny_hip()).unwrap();
    assert_eq!(
        serde_json::from_str::<HipRssmConfig>(&json).unwrap(),
        tiny_hip()
    );
    assert!(serde_json::from_str::<RknConfig>(r#"{"latnet": 3}"#).is_err());
    assert_eq!(
        serde_json::from_str::<RknConfig>("{}").unwrap(),
        RknConfig::default()
    );

    let hc = RknConfig::for_dataset("half-cheetah").unwrap();
    assert_eq!((hc.latent, hc.bases, hc.window), (15, 32, 15));
    let mr = HipRssmConfig::for_dataset("mobile-robot").unwrap();
    assert_eq!((mr.latent, mr.bases, mr.window), (30, 15, 75));
    assert_eq!(paper_lr("hydraulic"), Some(8e-4));
    assert_eq!(paper_lr("half-cheetah"), Some(1e-3));
    assert!(RknConfig::for_dataset("no-such-data").is_none());
    let d = RknConfig::default();
    assert_eq!(
        (d.latent, d.bases, d.encoder_hidden, d.decoder_hidden),
        (15, 32, 120, 120)
    );

    // The model's config as JSON is the config.
    let m = Rkn::<f32>::new(tiny_rkn().check().unwrap(), 0).unwrap();
    assert_eq!(
        serde_json::from_value::<RknConfig>(m.config_value().unwrap()).unwrap(),
        tiny_rkn()
    );
    let m = HipRssm::<f32>::new(tiny_hip().check().unwrap(), 0).unwrap();
    assert_eq!(
        serde_json::from_value::<HipRssmConfig>(m.config_value().unwrap()).unwrap(),
        tiny_hip()
    );
}

#[test]
fn bad_batches_are_typed_errors() {
    let m = Rkn::<f32>::new(tiny_rkn().check().unwrap(), 0).unwrap();
    let (mut batch, _) = random_batch::<f32>(4, 2, 1.0, 0);
    batch.observed.pop();
    let mut tape = Tape::new();
    assert!(matches!(
        m.forward_with(m.store(), &mut tape, &batch),
        Err(ModelError::Shape { .. })
    ));
    assert!(m.check_steps(0).is_err());
    assert_eq!(Forecaster::window(&m, 2), 2);
    assert_eq!(Forecaster::window(&m, 100), 3);
}
