//! The AR-Transformer and the Multi-Transformer baselines: gradients against finite
//! differences (f64), the rollout's fed-back means, learning on a simulator against hold-last,
//! no information from the future, rebuilding from a config, and the configs' checks.

use mts3_baselines::transformer::{
    ArTransformer, ArTransformerConfig, BatchToTimeMajor, MultiTransformer, MultiTransformerConfig,
    batch_to_time_major,
};
use mts3_data::{Dataset, Normalizer};
use mts3_kernels::Real;
use mts3_nn::gradcheck::{GradCheckConfig, check_gradients};
use mts3_nn::{CustomOp, ParamStore, Tape, Tensor, Var};
use mts3_train::{
    Forecaster, ModelError, SeqBatch, TrainConfig, gaussian_nll_loss, predict, train,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

// ---------------------------------------------------------------- helpers

fn tiny_ar() -> ArTransformerConfig {
    ArTransformerConfig {
        obs_dim: 2,
        act_dim: 1,
        window: 3,
        embed: 8,
        layers: 2,
        heads: 2,
        ff_hidden: 6,
    }
}

fn tiny_multi() -> MultiTransformerConfig {
    MultiTransformerConfig {
        obs_dim: 2,
        act_dim: 1,
        window: 3,
        embed: 8,
        encoder_layers: 2,
        decoder_layers: 2,
        heads: 2,
        ff_hidden: 6,
        head_hidden: 5,
    }
}

/// A random batch of `b` sequences of `steps` steps (2 observation channels, 1 action), each
/// step observed with probability `p_obs`, and random targets.
fn random_batch<T: Real>(
    steps: usize,
    b: usize,
    p_obs: f64,
    seed: u64,
) -> (SeqBatch<T>, Tensor<T>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draw =
        |rows, cols| Tensor::from_fn(rows, cols, |_, _| T::from_f64(rng.random_range(-1.0..1.0)));
    let obs = draw(steps * b, 2);
    let act = draw(steps * b, 1);
    let targets = draw(steps * b, 2);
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

/// Moves every parameter away from its initialisation (LayerNorm's γ = 1, β = 0 would hide a
/// wrong gradient of theirs).
fn jitter(store: &mut ParamStore<f64>, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ids: Vec<_> = store.ids().collect();
    for id in ids {
        for v in store.value_mut(id).unwrap().as_mut_slice() {
            *v += rng.random_range(-0.2..0.2);
        }
    }
}

type Fwd<'a> =
    dyn Fn(&ParamStore<f64>, &mut Tape<f64>, &SeqBatch<f64>) -> mts3_train::Result<(Var, Var)> + 'a;

fn nll(store: &ParamStore<f64>, fwd: &Fwd<'_>, batch: &SeqBatch<f64>, y: &Tensor<f64>) -> f64 {
    let mut tape = Tape::new();
    let (m, v) = fwd(store, &mut tape, batch).unwrap();
    let l = gaussian_nll_loss(&mut tape, m, v, y, 0.0).unwrap();
    tape.value(l).unwrap().as_slice()[0]
}

/// The NLL's gradient with respect to every parameter against central differences.
fn check_model_gradient(
    store: &mut ParamStore<f64>,
    fwd: &Fwd<'_>,
    batch: &SeqBatch<f64>,
    y: &Tensor<f64>,
) {
    let mut tape = Tape::new();
    let (m, v) = fwd(store, &mut tape, batch).unwrap();
    let l = gaussian_nll_loss(&mut tape, m, v, y, 0.0).unwrap();
    tape.backward(l).unwrap();
    store.zero_grad();
    tape.accumulate_param_grads(store).unwrap();
    let ids: Vec<_> = store.ids().collect();
    let (mut diff, mut norm, mut checked) = (0.0f64, 0.0f64, 0usize);
    for id in ids {
        let name = store.name(id).unwrap().to_string();
        let g = store.grad(id).unwrap().as_slice().to_vec();
        for (i, &gi) in g.iter().enumerate() {
            let x0 = store.value(id).unwrap().as_slice()[i];
            let h = 1e-6;
            store.value_mut(id).unwrap().as_mut_slice()[i] = x0 + h;
            let fp = nll(store, fwd, batch, y);
            store.value_mut(id).unwrap().as_mut_slice()[i] = x0 - h;
            let fm = nll(store, fwd, batch, y);
            store.value_mut(id).unwrap().as_mut_slice()[i] = x0;
            let fd = (fp - fm) / (2.0 * h);
            assert!(
                (gi - fd).abs() <= 1e-6 * fd.abs().max(1.0),
                "{name}[{i}]: analytic {gi} vs finite difference {fd}"
            );
            diff += (gi - fd) * (gi - fd);
            norm += fd * fd;
            checked += 1;
        }
    }
    assert!(checked > 500, "only {checked} parameters");
    assert!(norm.sqrt() > 1e-2, "the loss depends on the parameters");
    assert!(
        diff.sqrt() / norm.sqrt() < 1e-7,
        "relative error {}",
        diff.sqrt() / norm.sqrt()
    );
}

/// Switching-LDS data, normalized: `(train, test)`.
fn lds(n_train: usize, n_test: usize, steps: usize) -> (Dataset, Dataset) {
    let sim = mts3_sim::preset("switching-lds").unwrap().simulator;
    let tr = sim
        .simulate(n_train, steps, 1)
        .unwrap()
        .to_dataset()
        .unwrap();
    let te = sim
        .simulate(n_test, steps, 2)
        .unwrap()
        .to_dataset()
        .unwrap();
    let norm = Normalizer::fit(&tr).unwrap();
    (norm.normalize(&tr).unwrap(), norm.normalize(&te).unwrap())
}

/// RMSE over the horizon rows `context..T` (row `t` predicts target `t`) of time-major means,
/// that of holding the last context observation, and that of predicting the (normalized)
/// data mean 0.
fn horizon_rmse(mean: &[f32], data: &Dataset, context: usize) -> (f64, f64, f64) {
    let (n, t_len, d) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    let (obs, y) = (data.obs(), data.targets());
    let (mut se, mut se_hold, mut se0, mut count) = (0.0f64, 0.0f64, 0.0f64, 0usize);
    for t in context..t_len {
        for s in 0..n {
            for c in 0..d {
                let target = f64::from(y[(s * t_len + t) * d + c]);
                let held = f64::from(obs[(s * t_len + context - 1) * d + c]);
                se += (f64::from(mean[(t * n + s) * d + c]) - target).powi(2);
                se_hold += (held - target).powi(2);
                se0 += target * target;
                count += 1;
            }
        }
    }
    let rmse = |se: f64| (se / count as f64).sqrt();
    (rmse(se), rmse(se_hold), rmse(se0))
}

/// Observations of every sequence after step `from` set to zero.
fn zero_after(data: &Dataset, from: usize) -> Dataset {
    let (n, t_len, d) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    let (mut obs, act, targets, meta) = data.clone().into_parts();
    for s in 0..n {
        for t in from..t_len {
            obs[(s * t_len + t) * d..(s * t_len + t + 1) * d].fill(0.0);
        }
    }
    Dataset::new(n, t_len, obs, act, targets, meta).unwrap()
}

fn forecast<F: Forecaster>(model: &F, batch: &SeqBatch<f32>) -> (Vec<f32>, Vec<f32>) {
    let mut tape = Tape::new();
    let (m, v) = model.forward_with(model.store(), &mut tape, batch).unwrap();
    (
        tape.value(m).unwrap().as_slice().to_vec(),
        tape.value(v).unwrap().as_slice().to_vec(),
    )
}

// ---------------------------------------------------------------- 1. gradients

#[test]
fn batch_to_time_major_gradient_matches_finite_differences() {
    let (b, t, d) = (3, 4, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let x = Tensor::from_fn(b * t, d, |_, _| rng.random_range(-1.0..1.0));
    let w = Tensor::from_fn(b * t, d, |_, _| rng.random_range(-1.0..1.0));
    // The forward is the permutation itself.
    let mut tape = Tape::<f64>::new();
    let xv = tape.input(&x).unwrap();
    let y = batch_to_time_major(&mut tape, xv, b, t).unwrap();
    let y = tape.value(y).unwrap().to_tensor();
    for s in 0..b {
        for k in 0..t {
            assert_eq!(y.row(k * b + s), x.row(s * t + k));
        }
    }
    let mut store = ParamStore::<f64>::new();
    let op: Arc<dyn CustomOp<f64>> = Arc::new(BatchToTimeMajor { batch: b, steps: t });
    let report = check_gradients(
        &mut store,
        &[x],
        |tape, _, v| {
            let y = tape.custom(&op, &[v[0]])?.get(0);
            let wv = tape.input(&w)?;
            let p = tape.mul(y, wv)?;
            let p = tape.square(p)?;
            tape.sum(p)
        },
        GradCheckConfig::default(),
    )
    .unwrap();
    assert!(report.passed, "{report:?}");
    assert_eq!(report.checked, b * t * d);
}

#[test]
fn ar_transformer_gradient_matches_finite_differences() {
    let mut model = ArTransformer::<f64>::new(tiny_ar().check().unwrap(), 1).unwrap();
    jitter(&mut model.store, 2);
    // The fed-back means are detached (see `transformer::ar`): finite differences of the loss
    // see them move with the parameters and the gradient does not, so the check observes
    // every step after the first (an unobserved first step is fed zero, not a mean).
    let (mut batch, y) = random_batch::<f64>(6, 2, 1.0, 3);
    batch.observed[1] = false;
    let mut store = model.store.clone();
    let fwd = |s: &ParamStore<f64>, tape: &mut Tape<f64>, b: &SeqBatch<f64>| {
        model.forward_with(s, tape, b)
    };
    check_model_gradient(&mut store, &fwd, &batch, &y);
}

#[test]
fn multi_transformer_gradient_matches_finite_differences() {
    let mut model = MultiTransformer::<f64>::new(tiny_multi().check().unwrap(), 4).unwrap();
    jitter(&mut model.store, 5);
    let (batch, y) = random_batch::<f64>(6, 2, 0.6, 6);
    assert!(batch.observed.iter().any(|o| !o) && batch.observed.iter().any(|o| *o));
    let mut store = model.store.clone();
    let fwd = |s: &ParamStore<f64>, tape: &mut Tape<f64>, b: &SeqBatch<f64>| {
        model.forward_with(s, tape, b)
    };
    check_model_gradient(&mut store, &fwd, &batch, &y);
}

/// The rollout's cached block-wise decoding feeds each unobserved step the mean that the
/// recorded causal pass gives for it (row `t − 1`), observed steps their observation, and an
/// unobserved first step zero: under random masks (mostly one-step blocks, windows of several
/// observed steps too) and under the protocol's mask (the context decoded as one block).
#[test]
fn ar_rollout_feeds_back_the_recorded_means() {
    let mut model = ArTransformer::<f64>::new(tiny_ar().check().unwrap(), 7).unwrap();
    jitter(&mut model.store, 8);
    let (b, t_len, d) = (3, 12, 2);
    let (mut random, _) = random_batch::<f64>(t_len, b, 0.5, 9);
    random.observed[0] = false;
    // Steps 3..6 observed everywhere: a block of several steps after an unobserved one.
    random.observed[3 * b..6 * b].fill(true);
    let mut protocol = random.clone();
    for (r, o) in protocol.observed.iter_mut().enumerate() {
        *o = r / b < 5;
    }
    for batch in [random, protocol] {
        let x = model.rolled_out_tokens(&model.store, &batch).unwrap();
        let mut tape = Tape::new();
        let (mean, _) = model.forward_with(&model.store, &mut tape, &batch).unwrap();
        let mean = tape.value(mean).unwrap().to_tensor();
        let mut fed_back = 0;
        for s in 0..b {
            for t in 0..t_len {
                let tok = x.row(s * t_len + t);
                let r = t * b + s;
                let flag = if batch.observed[r] { 1.0 } else { 0.0 };
                assert_eq!(tok[d], flag);
                assert_eq!(tok[d + 1..], *batch.act.row(r));
                if batch.observed[r] {
                    assert_eq!(tok[..d], *batch.obs.row(r));
                } else if t == 0 {
                    assert_eq!(tok[..d], [0.0, 0.0]);
                } else {
                    let want = mean.row((t - 1) * b + s);
                    for c in 0..d {
                        assert!(
                            (tok[c] - want[c]).abs() < 1e-10,
                            "s {s}, t {t}: {tok:?} vs {want:?}"
                        );
                    }
                    fed_back += 1;
                }
            }
        }
        assert!(fed_back >= 10, "{fed_back} fed-back steps");
    }
}

// ---------------------------------------------------------------- 2. learning

/// Trains on 32 switching-LDS sequences of 60 steps, then forecasts 8 others from a context of
/// two windows (20 steps) over a 40-step horizon. Over such a horizon the data mean is already
/// a better guess than holding the last observation, so the model must also beat the mean:
/// it has to have learned the dynamics, not only to stay near 0.
fn learns<F: Forecaster>(model: &mut F, vs_hold: f64, vs_mean: f64) {
    let (tr, te) = lds(32, 8, 60);
    let tc = TrainConfig {
        epochs: 100,
        batch_size: 8,
        lr: 3e-3,
        threads: 2,
        seed: 3,
        ..TrainConfig::default()
    };
    train(model, &tr, &tr, &tc, |_| {}).unwrap();
    let p = predict(&*model, &te, 2, 2).unwrap();
    assert_eq!(p.context, 20);
    let (rmse, hold, mean) = horizon_rmse(&p.mean, &te, p.context);
    let kind = model.kind();
    println!("{kind}: horizon RMSE {rmse:.4}, hold-last {hold:.4}, data mean {mean:.4}");
    assert!(
        rmse < vs_hold * hold,
        "{kind}: RMSE {rmse} is not below {vs_hold} × hold-last's {hold}"
    );
    assert!(
        rmse < vs_mean * mean,
        "{kind}: RMSE {rmse} is not below {vs_mean} × the data mean's {mean}"
    );
}

fn small_ar() -> ArTransformerConfig {
    ArTransformerConfig {
        obs_dim: 0,
        act_dim: 0,
        window: 10,
        embed: 16,
        layers: 2,
        heads: 2,
        ff_hidden: 32,
    }
}

fn small_multi() -> MultiTransformerConfig {
    MultiTransformerConfig {
        obs_dim: 0,
        act_dim: 0,
        window: 10,
        embed: 16,
        encoder_layers: 1,
        decoder_layers: 1,
        heads: 2,
        ff_hidden: 32,
        head_hidden: 16,
    }
}

fn dims(data: &Dataset) -> (usize, usize) {
    (data.obs_dim(), data.act_dim())
}

#[test]
fn ar_transformer_beats_hold_last_on_switching_lds() {
    let (d, a) = dims(&lds(1, 1, 10).0);
    let cfg = ArTransformerConfig {
        obs_dim: d,
        act_dim: a,
        ..small_ar()
    };
    let mut model = ArTransformer::<f32>::new(cfg.check().unwrap(), 0).unwrap();
    learns(&mut model, 0.6, 0.75);
}

#[test]
fn multi_transformer_beats_hold_last_on_switching_lds() {
    let (d, a) = dims(&lds(1, 1, 10).0);
    let cfg = MultiTransformerConfig {
        obs_dim: d,
        act_dim: a,
        ..small_multi()
    };
    let mut model = MultiTransformer::<f32>::new(cfg.check().unwrap(), 0).unwrap();
    learns(&mut model, 0.65, 0.85);
}

// ---------------------------------------------------------------- 3. no future information

fn no_future<F: Forecaster>(model: &F) {
    // (a) The protocol's forecast ignores every observation after the context.
    let (_, te) = lds(1, 4, 30);
    let h = model.window(30);
    let p = predict(model, &te, 2, 1).unwrap();
    let q = predict(model, &zero_after(&te, 2 * h), 2, 1).unwrap();
    assert_eq!(p.mean, q.mean, "{}: means", model.kind());
    assert_eq!(p.var, q.var, "{}: variances", model.kind());
    // ... and so does any forecast with unobserved steps anywhere (the training masks).
    let d = model.obs_dim();
    let (mut batch, _) = random_masked(model, 12, 3, 0.5, 11);
    let before = forecast(model, &batch);
    for (r, &o) in batch.observed.clone().iter().enumerate() {
        if !o {
            batch.obs.as_mut_slice()[r * d..(r + 1) * d].fill(7.5);
        }
    }
    assert_eq!(
        forecast(model, &batch),
        before,
        "{}: masked values",
        model.kind()
    );

    // (b) With every flag set, changing o_s changes no row t < s, and changes row s.
    let (b_len, t_len) = (3, 12);
    let (mut batch, _) = random_masked(model, t_len, b_len, 1.0, 12);
    let (m0, v0) = forecast(model, &batch);
    let s = 7;
    for b in 0..b_len {
        batch.obs.as_mut_slice()[(s * b_len + b) * d] += 1.0;
    }
    let (m1, v1) = forecast(model, &batch);
    let rows = s * b_len * d;
    assert_eq!(
        m0[..rows],
        m1[..rows],
        "{}: means before step {s}",
        model.kind()
    );
    assert_eq!(
        v0[..rows],
        v1[..rows],
        "{}: variances before step {s}",
        model.kind()
    );
    assert_ne!(
        m0[rows..rows + b_len * d],
        m1[rows..rows + b_len * d],
        "{}: row {s}",
        model.kind()
    );
}

fn random_masked<F: Forecaster>(
    model: &F,
    steps: usize,
    b: usize,
    p_obs: f64,
    seed: u64,
) -> (SeqBatch<f32>, ()) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (d, a) = (model.obs_dim(), model.act_dim());
    let obs = Tensor::from_fn(steps * b, d, |_, _| rng.random_range(-1.0..1.0));
    let act = Tensor::from_fn(steps * b, a, |_, _| rng.random_range(-1.0..1.0));
    let observed = (0..steps * b).map(|_| rng.random_bool(p_obs)).collect();
    (
        SeqBatch {
            batch: b,
            steps,
            obs,
            act,
            observed,
        },
        (),
    )
}

#[test]
fn ar_transformer_uses_no_future_observation() {
    let (d, a) = dims(&lds(1, 1, 10).0);
    let cfg = ArTransformerConfig {
        obs_dim: d,
        act_dim: a,
        window: 5,
        ..small_ar()
    };
    no_future(&ArTransformer::<f32>::new(cfg.check().unwrap(), 1).unwrap());
}

#[test]
fn multi_transformer_uses_no_future_observation() {
    let (d, a) = dims(&lds(1, 1, 10).0);
    let cfg = MultiTransformerConfig {
        obs_dim: d,
        act_dim: a,
        window: 5,
        ..small_multi()
    };
    no_future(&MultiTransformer::<f32>::new(cfg.check().unwrap(), 1).unwrap());
}

// ---------------------------------------------------------------- 4. rebuild and configs

fn copy_by_name(from: &ParamStore<f32>, to: &mut ParamStore<f32>) {
    assert_eq!(from.len(), to.len());
    for id in from.ids() {
        let name = from.name(id).unwrap();
        let dst = to.id(name).unwrap();
        let v = from.value(id).unwrap().clone();
        assert_eq!(to.value(dst).unwrap().shape(), v.shape(), "{name}");
        *to.value_mut(dst).unwrap() = v;
    }
}

fn rebuilds<F: Forecaster>(a: &F, b: &mut F) {
    let (batch, _) = random_masked(a, 10, 2, 0.6, 13);
    let fa = forecast(a, &batch);
    assert_ne!(forecast(b, &batch), fa, "other seeds give other parameters");
    copy_by_name(a.store(), b.store_mut());
    assert_eq!(forecast(b, &batch), fa);
    assert_eq!(a.config_value().unwrap(), b.config_value().unwrap());
}

#[test]
fn rebuilt_models_forecast_bit_identically() {
    let cfg = tiny_ar().check().unwrap();
    let a = ArTransformer::<f32>::new(cfg.clone(), 1).unwrap();
    let mut b = ArTransformer::<f32>::new(cfg, 2).unwrap();
    rebuilds(&a, &mut b);
    assert_eq!(a.kind(), "ar-transformer");
    assert!(
        a.store()
            .ids()
            .all(|id| a.store().name(id).unwrap().starts_with("artf."))
    );

    let cfg = tiny_multi().check().unwrap();
    let a = MultiTransformer::<f32>::new(cfg.clone(), 1).unwrap();
    let mut b = MultiTransformer::<f32>::new(cfg, 2).unwrap();
    rebuilds(&a, &mut b);
    assert_eq!(a.kind(), "multi-transformer");
    assert!(
        a.store()
            .ids()
            .all(|id| a.store().name(id).unwrap().starts_with("mtf."))
    );
    assert_eq!(a.window(100), 3);
    assert_eq!(a.window(2), 2);
}

fn field_of(e: ModelError) -> &'static str {
    match e {
        ModelError::Config { field, .. } => field,
        other => panic!("not a config error: {other:?}"),
    }
}

#[test]
fn configs_reject_bad_values_by_field() {
    let ar = tiny_ar();
    for (cfg, field) in [
        (
            ArTransformerConfig {
                embed: 0,
                ..ar.clone()
            },
            "embed",
        ),
        (
            ArTransformerConfig {
                obs_dim: 0,
                ..ar.clone()
            },
            "obs_dim",
        ),
        (
            ArTransformerConfig {
                act_dim: 0,
                ..ar.clone()
            },
            "act_dim",
        ),
        (
            ArTransformerConfig {
                window: 0,
                ..ar.clone()
            },
            "window",
        ),
        (
            ArTransformerConfig {
                layers: 2_000_000,
                ..ar.clone()
            },
            "layers",
        ),
        (
            ArTransformerConfig {
                heads: 3,
                ..ar.clone()
            },
            "heads",
        ),
        (
            ArTransformerConfig {
                ff_hidden: 0,
                ..ar.clone()
            },
            "ff_hidden",
        ),
    ] {
        assert_eq!(field_of(cfg.check().unwrap_err()), field);
    }
    let mt = tiny_multi();
    for (cfg, field) in [
        (
            MultiTransformerConfig {
                embed: 0,
                ..mt.clone()
            },
            "embed",
        ),
        (
            MultiTransformerConfig {
                encoder_layers: 0,
                ..mt.clone()
            },
            "encoder_layers",
        ),
        (
            MultiTransformerConfig {
                decoder_layers: 0,
                ..mt.clone()
            },
            "decoder_layers",
        ),
        (
            MultiTransformerConfig {
                heads: 5,
                ..mt.clone()
            },
            "heads",
        ),
        (
            MultiTransformerConfig {
                head_hidden: 1_000_001,
                ..mt.clone()
            },
            "head_hidden",
        ),
        (
            MultiTransformerConfig {
                window: 0,
                ..mt.clone()
            },
            "window",
        ),
    ] {
        assert_eq!(field_of(cfg.check().unwrap_err()), field);
    }
    // A batch of the wrong width is a shape error, not a panic.
    let model = ArTransformer::<f32>::new(tiny_ar().check().unwrap(), 0).unwrap();
    let (mut batch, _) = random_masked(&model, 4, 2, 1.0, 0);
    batch.act = Tensor::zeros(8, 3);
    let mut tape = Tape::new();
    assert!(matches!(
        Forecaster::forward_with(&model, model.store(), &mut tape, &batch),
        Err(ModelError::Shape { .. })
    ));
}

#[test]
fn configs_round_trip_through_serde_and_default_to_the_paper() {
    let ar = tiny_ar();
    let json = serde_json::to_string(&ar).unwrap();
    assert_eq!(
        serde_json::from_str::<ArTransformerConfig>(&json).unwrap(),
        ar
    );
    let mt = tiny_multi();
    let json = serde_json::to_string(&mt).unwrap();
    assert_eq!(
        serde_json::from_str::<MultiTransformerConfig>(&json).unwrap(),
        mt
    );
    assert!(serde_json::from_str::<ArTransformerConfig>(r#"{"embedding": 3}"#).is_err());
    let partial: MultiTransformerConfig = serde_json::from_str(r#"{"obs_dim": 4}"#).unwrap();
    assert_eq!(
        partial,
        MultiTransformerConfig {
            obs_dim: 4,
            ..MultiTransformerConfig::default()
        }
    );

    let d = ArTransformerConfig::default();
    assert_eq!((d.embed, d.layers, d.heads, d.window), (96, 4, 4, 30));
    let d = MultiTransformerConfig::default();
    assert_eq!(
        (d.embed, d.encoder_layers, d.decoder_layers, d.heads),
        (128, 2, 1, 4)
    );

    let k = ArTransformerConfig::for_dataset("franka-kitchen").unwrap();
    assert_eq!((k.embed, k.layers, k.heads, k.window), (64, 4, 4, 15));
    assert_eq!(ArTransformerConfig::paper_lr("maze2d"), Some(5e-5));
    let w = MultiTransformerConfig::for_dataset("mobile-robot").unwrap();
    assert_eq!(
        (w.embed, w.encoder_layers, w.decoder_layers, w.window),
        (64, 4, 2, 75)
    );
    assert_eq!(MultiTransformerConfig::paper_lr("panda"), Some(2e-5));
    assert!(ArTransformerConfig::for_dataset("switching-lds").is_none());
    assert!(MultiTransformerConfig::paper_lr("nope").is_none());
}

/// The attention memory the long-horizon check sizes a prediction with comes from the typed
/// config: `heads · T²` softmax weights of 4 bytes per attention in the pool's size class (the Multi-Transformer's decoder
/// layers attend twice), saturating.
#[test]
fn attention_bytes_follow_the_config() {
    let ar = ArTransformerConfig {
        obs_dim: 2,
        act_dim: 1,
        heads: 2,
        layers: 3,
        ..ArTransformerConfig::default()
    };
    let ar = ArTransformer::<f32>::new(ar.check().unwrap(), 0).unwrap();
    // 2 · 100² = 20 000 weights: the pool's class of 20 000 is 20 480 (steps of 2048 in the
    // octave 16 384..32 768).
    assert_eq!(ar.attention_bytes(100), Some(20_480 * 4 * 3));
    let mt = MultiTransformerConfig {
        obs_dim: 2,
        act_dim: 1,
        heads: 2,
        encoder_layers: 1,
        decoder_layers: 2,
        ..MultiTransformerConfig::default()
    };
    let mt = MultiTransformer::<f32>::new(mt.check().unwrap(), 0).unwrap();
    assert_eq!(mt.attention_bytes(100), Some(20_480 * 4 * (1 + 2 * 2)));
    assert_eq!(ar.attention_bytes(usize::MAX), Some(u64::MAX));
}
