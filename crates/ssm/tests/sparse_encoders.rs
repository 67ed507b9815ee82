//! The observation encoders run on observed steps only in training and prediction
//! (`Mts3::forecast_with`, which the `Forecaster` impl records), and on every step in the trace
//! API (`Mts3::trace_with`, `trace_prediction_with`). These tests hold the two to the same numbers
//! up to the rounding of products over fewer rows (faer's kernels for a product depend on its
//! row count, and differ between instruction sets), over masks with missing steps, fully
//! missing windows, and every step observed or missing.
//! They fail if the sparse pass drops an observed row, misplaces one, or lets an unobserved
//! row's (zero) encoding reach a belief or a gradient.
//!
//! The decoders likewise run only on the steps whose prediction is read (`decode_from`,
//! `predict_horizon`, validation): those rows are the full pass's, to the same rounding.

use mts3_kernels::Real;
use mts3_nn::{ParamStore, Tape, Tensor};
use mts3_ssm::{Compat, ModelConfig, Mts3};
use mts3_train::{Forecaster, SeqBatch};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn config(strides: Vec<usize>, memory: bool, compat: Compat) -> ModelConfig {
    ModelConfig {
        obs_dim: 5,
        act_dim: 3,
        latent: 6,
        strides,
        encoder_hidden: 24,
        control_hidden: 16,
        abstract_hidden: 20,
        decoder_hidden: 18,
        memory,
        compat,
        ..ModelConfig::default()
    }
}

/// Masks of `steps × b` rows (time-major): random drops at `p_obs`, and whole windows of `h`
/// steps dropped for some sequences.
fn mask(steps: usize, b: usize, h: usize, p_obs: f64, rng: &mut ChaCha8Rng) -> Vec<bool> {
    let windows: Vec<bool> = (0..steps.div_ceil(h) * b)
        .map(|_| rng.random_bool(0.7))
        .collect();
    (0..steps * b)
        .map(|row| {
            let (t, j) = (row / b, row % b);
            windows[(t / h) * b + j] && rng.random_bool(p_obs)
        })
        .collect()
}

fn batch<T: Real>(steps: usize, b: usize, observed: Vec<bool>, seed: u64) -> SeqBatch<T> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    SeqBatch {
        batch: b,
        steps,
        obs: Tensor::from_fn(steps * b, 5, |_, _| {
            T::from_f64(rng.random_range(-1.0..1.0))
        }),
        act: Tensor::from_fn(steps * b, 3, |_, _| {
            T::from_f64(rng.random_range(-1.0..1.0))
        }),
        observed,
    }
}

/// Predictions and every parameter gradient of the NLL, through the dense (`sparse = false`) or
/// the sparse pass.
fn run<T: Real>(
    model: &Mts3<T>,
    batch: &SeqBatch<T>,
    sparse: bool,
    rollout: bool,
) -> (Vec<T>, Vec<T>, Vec<Vec<T>>) {
    let mut store: ParamStore<T> = model.store.clone();
    store.zero_grad();
    let mut tape = Tape::new();
    let trace = match (sparse, rollout) {
        (true, r) => model.forecast_with(&store, &mut tape, batch, r, 0).unwrap(),
        (false, false) => model.trace_with(&store, &mut tape, batch).unwrap(),
        (false, true) => model
            .trace_prediction_with(&store, &mut tape, batch)
            .unwrap(),
    };
    let (mean, var) = (
        tape.value(trace.pred.0).unwrap().as_slice().to_vec(),
        tape.value(trace.pred.1).unwrap().as_slice().to_vec(),
    );
    let targets = Tensor::from_fn(batch.steps * batch.batch, 5, |i, j| {
        T::from_f64(((i * 3 + j) % 7) as f64 / 7.0 - 0.5)
    });
    let loss = model.nll(&mut tape, &trace, &targets, 0.0).unwrap();
    tape.backward(loss).unwrap();
    tape.accumulate_param_grads(&mut store).unwrap();
    let grads = store
        .ids()
        .map(|id| store.grad(id).unwrap().as_slice().to_vec())
        .collect();
    (mean, var, grads)
}

/// Asserts `|a − b| ≤ tol · max |a|` element by element (the scale is never zero here).
fn close<T: Real>(a: &[T], b: &[T], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = a.iter().fold(0.0f64, |m, x| m.max(Real::to_f64(*x).abs()));
    assert!(scale > 0.0, "{what}: all zero, which would prove nothing");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let (x, y) = (Real::to_f64(*x), Real::to_f64(*y));
        assert!((x - y).abs() <= tol * scale, "{what}[{i}]: {x} against {y}");
    }
}

fn cases() -> Vec<(&'static str, ModelConfig, usize)> {
    vec![
        ("two levels", config(vec![5], true, Compat::default()), 30),
        (
            "three levels",
            config(vec![3, 9], true, Compat::default()),
            27,
        ),
        ("no memory", config(vec![5], false, Compat::default()), 30),
        (
            "public code",
            config(vec![5], true, Compat::public_code()),
            30,
        ),
        ("one level", config(vec![], true, Compat::default()), 24),
    ]
}

fn masks(steps: usize, b: usize, h: usize, seed: u64) -> Vec<(&'static str, Vec<bool>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    vec![
        ("training mask", mask(steps, b, h, 0.85, &mut rng)),
        ("sparse mask", mask(steps, b, h, 0.3, &mut rng)),
        (
            "context then open loop",
            (0..steps * b).map(|r| r / b < steps / 3).collect(),
        ),
        ("every step observed", vec![true; steps * b]),
        ("no step observed", vec![false; steps * b]),
    ]
}

/// f64: the sparse pass's predictions and parameter gradients are the dense pass's to 1e-13
/// and 1e-12 of the largest (they differ only in how the products sum).
#[test]
fn sparse_encoders_match_the_dense_pass_f64() {
    let b = 3;
    for (case, cfg, steps) in cases() {
        let h = cfg.strides.first().copied().unwrap_or(steps);
        let model = Mts3::<f64>::new(cfg.check().unwrap(), 7).unwrap();
        for (what, observed) in masks(steps, b, h, 11) {
            let x = batch::<f64>(steps, b, observed, 3);
            for rollout in [false, true] {
                let (dm, dv, dg) = run(&model, &x, false, rollout);
                let (sm, sv, sg) = run(&model, &x, true, rollout);
                close(&dm, &sm, 1e-13, &format!("{case}, {what}: means"));
                close(&dv, &sv, 1e-13, &format!("{case}, {what}: variances"));
                close(
                    &dg.concat(),
                    &sg.concat(),
                    1e-12,
                    &format!("{case}, {what}: gradients"),
                );
            }
        }
    }
}

/// f32, the type training runs in: predictions and gradients to 1e-5 of the largest.
#[test]
fn sparse_encoders_match_the_dense_pass_f32() {
    let b = 4;
    for (case, cfg, steps) in cases() {
        let h = cfg.strides.first().copied().unwrap_or(steps);
        let model = Mts3::<f32>::new(cfg.check().unwrap(), 9).unwrap();
        for (what, observed) in masks(steps, b, h, 12) {
            let x = batch::<f32>(steps, b, observed, 4);
            let (dm, dv, dg) = run(&model, &x, false, false);
            let (sm, sv, sg) = run(&model, &x, true, false);
            close(&dm, &sm, 1e-5, &format!("{case}, {what}: means"));
            close(&dv, &sv, 1e-5, &format!("{case}, {what}: variances"));
            close(
                &dg.concat(),
                &sg.concat(),
                1e-5,
                &format!("{case}, {what}: gradients"),
            );
        }
    }
}

/// The `Forecaster` impl, what training and prediction call, is the sparse pass: its outputs
/// are those of `forecast_with`, and unobserved steps' encodings are not computed there.
#[test]
fn the_forecaster_records_the_sparse_pass() {
    let (steps, b) = (30, 2);
    let model =
        Mts3::<f32>::new(config(vec![5], true, Compat::default()).check().unwrap(), 1).unwrap();
    let observed: Vec<bool> = (0..steps * b).map(|r| r / b < 10).collect();
    let x = batch::<f32>(steps, b, observed.clone(), 5);

    let mut tape = Tape::new();
    let (mean, _) = Forecaster::forward_with(&model, &model.store, &mut tape, &x).unwrap();
    let via_trait = tape.value(mean).unwrap().as_slice().to_vec();
    let mut tape = Tape::new();
    let trace = model
        .forecast_with(&model.store, &mut tape, &x, false, 0)
        .unwrap();
    assert_eq!(
        via_trait,
        tape.value(trace.pred.0).unwrap().as_slice(),
        "the same pass"
    );
    let w = tape.value(trace.enc.0).unwrap();
    let m = w.cols();
    for (row, &obs) in observed.iter().enumerate() {
        let enc = &w.as_slice()[row * m..(row + 1) * m];
        assert_eq!(
            enc.iter().all(|&v| v == 0.0),
            !obs,
            "row {row}: observed {obs}, encoding {enc:?}"
        );
    }
}

/// With `decode_from = k` the predictions of steps `k..` are the full pass's (to the rounding
/// of products over fewer rows), the earlier ones zero; through the protocol,
/// `predict_horizon` gives `predict_steps`' rows from `context − 1` on, and the validation NLL
/// is that of the full forecast.
#[test]
fn decoders_run_only_where_the_prediction_is_read() {
    use mts3_data::{Channel, Dataset, Metadata};
    let (steps, b) = (30, 3);
    let model =
        Mts3::<f32>::new(config(vec![5], true, Compat::default()).check().unwrap(), 2).unwrap();
    let observed: Vec<bool> = (0..steps * b).map(|r| r / b < 10).collect();
    let x = batch::<f32>(steps, b, observed, 6);
    let pred = |decode_from: usize| {
        let mut tape = Tape::new();
        let t = model
            .forecast_with(&model.store, &mut tape, &x, true, decode_from)
            .unwrap();
        (
            tape.value(t.pred.0).unwrap().as_slice().to_vec(),
            tape.value(t.pred.1).unwrap().as_slice().to_vec(),
        )
    };
    let (full_m, full_v) = pred(0);
    for k in [1, 9, 10, 29, 30, 1000] {
        let (m, v) = pred(k);
        // At least the last step is decoded.
        let first = k.min(steps - 1) * b * 5;
        close(
            &m[first..],
            &full_m[first..],
            1e-5,
            &format!("decode_from {k}: means"),
        );
        close(
            &v[first..],
            &full_v[first..],
            1e-5,
            &format!("decode_from {k}: variances"),
        );
        assert!(
            m[..first].iter().chain(&v[..first]).all(|&z| z == 0.0),
            "decode_from {k}"
        );
    }

    // Through the protocol, on a dataset of the same shapes.
    let n = 5;
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut draw =
        |len: usize| -> Vec<f32> { (0..len).map(|_| rng.random_range(-1.0..1.0)).collect() };
    let meta = Metadata::new(
        Channel::numbered("o", 5, ""),
        Channel::numbered("a", 3, ""),
        10.0,
        "tests/sparse_encoders.rs",
    );
    let data = Dataset::new(
        n,
        steps,
        draw(n * steps * 5),
        draw(n * steps * 3),
        draw(n * steps * 5),
        meta,
    )
    .unwrap();
    let context = 10;
    let all = mts3_train::predict_steps(&model, &data, context, 2).unwrap();
    let read = mts3_train::predict_horizon(&model, &data, context, 2).unwrap();
    let first = (context - 1) * n * 5;
    close(
        &all.mean[first..],
        &read.mean[first..],
        1e-5,
        "predict_horizon: means",
    );
    close(
        &all.var[first..],
        &read.var[first..],
        1e-5,
        "predict_horizon: variances",
    );
    assert!(
        read.mean[..first]
            .iter()
            .chain(&read.var[..first])
            .all(|&z| z == 0.0)
    );
    // The validation NLL (decoders on the horizon only) is the full forecast's.
    let mut targets = vec![0.0f32; steps * n * 5];
    for j in 0..n {
        let y = data.sequence_targets(j);
        for t in 0..steps {
            targets[(t * n + j) * 5..(t * n + j + 1) * 5].copy_from_slice(&y[t * 5..(t + 1) * 5]);
        }
    }
    let full = mts3_metrics::mean_nll(&all, &targets, &all.horizon().unwrap(), 0.0).unwrap();
    let nll = mts3_train::evaluate_nll(&model, &data, context, 2).unwrap();
    assert!(
        (nll - full).abs() <= 1e-5 * full.abs(),
        "validation NLL {nll}, full {full}"
    );
}
