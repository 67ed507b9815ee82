//! The LSTM and GRU baselines (`mts3_baselines::recurrent`): the fused LSTM sequence op against
//! finite differences and against the cell step by step; the model's gradient against finite
//! differences; learning beats hold-last; no information from the future; rebuild by name;
//! the config's checks, serde and per-dataset table.

use std::sync::Arc;

use mts3_baselines::recurrent::{Cell, LstmSeqOp};
use mts3_baselines::{RecurrentConfig, RecurrentForecaster, hold_last_observation};
use mts3_data::{Dataset, Normalizer};
use mts3_metrics::Layout;
use mts3_nn::gradcheck::{GradCheckConfig, assert_gradients};
use mts3_nn::{CustomOp, LstmCell, ParamStore, Result as NnResult, Tape, Tensor, Var};
use mts3_train::{
    Forecaster, ModelError, SeqBatch, TrainConfig, gaussian_nll_loss, predict, train,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn rand_t(rng: &mut impl Rng, r: usize, c: usize) -> Tensor<f64> {
    Tensor::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
}

/// A weighted sum, so that every output element has its own gradient.
fn wsum(tape: &mut Tape<f64>, y: Var) -> NnResult<Var> {
    let (r, c) = tape.shape(y)?;
    let w = Tensor::from_fn(r, c, |i, j| 0.3 + ((i * 7 + j * 3) % 5) as f64 * 0.37);
    let w = tape.input(&w)?;
    let p = tape.mul(y, w)?;
    tape.sum(p)
}

fn lstm_seq(
    tape: &mut Tape<f64>,
    store: &ParamStore<f64>,
    cell: &LstmCell<f64>,
    op: &Arc<dyn CustomOp<f64>>,
    [x, h0, c0]: [Var; 3],
) -> NnResult<Var> {
    let ps = [cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh]
        .map(|p| tape.param(store, p))
        .into_iter()
        .collect::<NnResult<Vec<_>>>()?;
    Ok(tape
        .custom(op, &[x, h0, c0, ps[0], ps[1], ps[2], ps[3]])?
        .get(0))
}

/// The fused LSTM over a sequence: its backward against central differences (inputs, initial
/// state and every parameter), and its values and gradients against `LstmCell` applied step by
/// step, for schedules of 1, 2, 3 and all steps per chunk.
#[test]
fn lstm_sequence_op_gradcheck_and_matches_cells() {
    let mut g = rng(1);
    let mut store = ParamStore::new();
    let cell = LstmCell::new(&mut store, "lstm", 3, 4, &mut g).unwrap();
    let (b, steps) = (2, 5);
    let xs = rand_t(&mut g, steps * b, 3);
    let h0 = rand_t(&mut g, b, 4);
    let c0 = rand_t(&mut g, b, 4);
    let op: Arc<dyn CustomOp<f64>> = Arc::new(LstmSeqOp { chunk_rows: 2 * b });
    assert_gradients(
        &mut store,
        &[xs.clone(), h0.clone(), c0.clone()],
        |t, s, v| {
            let hs = lstm_seq(t, s, &cell, &op, [v[0], v[1], v[2]])?;
            wsum(t, hs)
        },
        GradCheckConfig::default(),
    )
    .unwrap();
    // Loss and all gradients of a run: through the fused op, or through cells on row slices.
    let run = |store: &mut ParamStore<f64>, op: Option<&Arc<dyn CustomOp<f64>>>| {
        let mut t = Tape::new();
        let v = [&xs, &h0, &c0].map(|x| t.leaf(x, true).unwrap());
        let hs = match op {
            Some(op) => lstm_seq(&mut t, store, &cell, op, v).unwrap(),
            None => {
                let (mut h, mut c) = (v[1], v[2]);
                let mut all = Vec::new();
                for k in 0..steps {
                    let x = t.slice_rows(v[0], k * b, b).unwrap();
                    (h, c) = cell.forward(&mut t, store, x, h, c).unwrap();
                    all.push(h);
                }
                // B × (T·H): the same elements as the fused T·B × H output, by columns.
                t.concat(&all).unwrap()
            }
        };
        let wide = if op.is_some() {
            let parts: Vec<Var> = (0..steps)
                .map(|k| t.slice_rows(hs, k * b, b).unwrap())
                .collect();
            t.concat(&parts).unwrap()
        } else {
            hs
        };
        let loss = wsum(&mut t, wide).unwrap();
        t.backward(loss).unwrap();
        store.zero_grad();
        t.accumulate_param_grads(store).unwrap();
        let mut grads: Vec<Tensor<f64>> =
            v.iter().map(|&x| t.grad(x).unwrap().to_tensor()).collect();
        grads.extend(store.ids().map(|id| store.grad(id).unwrap().clone()));
        (t.value(wide).unwrap().to_tensor(), grads)
    };
    let (hc, gc) = run(&mut store, None);
    for chunk_rows in [b, 2 * b, 3 * b, 1024] {
        let op: Arc<dyn CustomOp<f64>> = Arc::new(LstmSeqOp { chunk_rows });
        let (hf, gf) = run(&mut store, Some(&op));
        assert!(
            hf.max_abs_diff(&hc) < 1e-12,
            "chunk_rows {chunk_rows}: values"
        );
        for (k, (a, c)) in gf.iter().zip(&gc).enumerate() {
            assert!(
                a.max_abs_diff(c) < 1e-10,
                "chunk_rows {chunk_rows}: gradient {k} differs by {}",
                a.max_abs_diff(c)
            );
        }
    }
}

fn tiny(cell: Cell) -> RecurrentConfig {
    RecurrentConfig {
        cell,
        obs_dim: 2,
        act_dim: 1,
        window: 3,
        encoder_hidden: 3,
        latent_obs: 2,
        latent_state: 3,
        decoder_hidden: 3,
    }
}

fn random_batch<T: mts3_kernels::Real>(
    steps: usize,
    b: usize,
    (d, a): (usize, usize),
    p_observed: f64,
    seed: u64,
) -> (SeqBatch<T>, Tensor<T>) {
    let mut g = rng(seed);
    let mut draw =
        |r: usize, c: usize| Tensor::from_fn(r, c, |_, _| T::from_f64(g.random_range(-1.0..1.0)));
    let obs = draw(steps * b, d);
    let act = draw(steps * b, a);
    let targets = draw(steps * b, d);
    let observed = (0..steps * b).map(|_| g.random_bool(p_observed)).collect();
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

/// The model's Gaussian NLL against central differences with respect to every parameter, in
/// f64, with random missing observations, for both cells.
#[test]
fn model_gradient_matches_finite_differences() {
    for (k, cell) in [Cell::Lstm, Cell::Gru].into_iter().enumerate() {
        let cfg = tiny(cell).check().unwrap();
        let model = RecurrentForecaster::<f64>::new(cfg, 10 + k as u64).unwrap();
        let (batch, targets) = random_batch::<f64>(6, 2, (2, 1), 0.6, 20 + k as u64);
        let mut store = model.store.clone();
        assert_gradients(
            &mut store,
            &[],
            |tape, s, _| {
                let (mean, var) = model.forward_with(s, tape, &batch).map_err(|e| {
                    mts3_nn::NnError::InvalidHyper {
                        name: "forward",
                        reason: e.to_string(),
                    }
                })?;
                gaussian_nll_loss(tape, mean, var, &targets, 0.0).map_err(|e| {
                    mts3_nn::NnError::InvalidHyper {
                        name: "loss",
                        reason: e.to_string(),
                    }
                })
            },
            GradCheckConfig {
                step: 1e-6,
                tol: 1e-6,
            },
        )
        .unwrap_or_else(|e| panic!("{cell:?}: {e}"));
    }
}

/// A row of the forecast of `model` for `batch`: `(mean, var)` values.
fn forecast(model: &RecurrentForecaster<f32>, batch: &SeqBatch<f32>) -> (Vec<f32>, Vec<f32>) {
    let mut tape = Tape::new();
    let (m, v) = Forecaster::forward_with(model, model.store(), &mut tape, batch).unwrap();
    (
        tape.value(m).unwrap().as_slice().to_vec(),
        tape.value(v).unwrap().as_slice().to_vec(),
    )
}

/// Row `t` never depends on an observation of a step `s > t` (all flags set, one observation
/// changed: rows before it identical, bit for bit, some row from it on different), nor on an
/// observation whose flag is clear (changing it changes nothing).
#[test]
fn rows_depend_on_no_later_or_masked_observation() {
    for cell in [Cell::Lstm, Cell::Gru] {
        let cfg = RecurrentConfig {
            encoder_hidden: 8,
            latent_obs: 4,
            latent_state: 6,
            decoder_hidden: 8,
            ..tiny(cell)
        };
        let model = RecurrentForecaster::<f32>::new(cfg.check().unwrap(), 3).unwrap();
        let (steps, b, d) = (12, 3, 2);
        let (mut batch, _) = random_batch::<f32>(steps, b, (d, 1), 1.0, 4);
        let (m0, v0) = forecast(&model, &batch);
        for s in [1, 5, 11] {
            let mut changed = batch.clone();
            let row = s * b + 1;
            changed.obs.as_mut_slice()[row * d] += 0.75;
            let (m1, v1) = forecast(&model, &changed);
            let n = s * b * d;
            assert_eq!(m0[..n], m1[..n], "{cell:?}: a row before step {s} moved");
            assert_eq!(
                v0[..n],
                v1[..n],
                "{cell:?}: a variance before step {s} moved"
            );
            assert_ne!(m0[n..], m1[n..], "{cell:?}: step {s}'s observation is used");
        }
        // Clear one flag: that observation's value no longer matters.
        let row = 4 * b + 2;
        batch.observed[row] = false;
        let (m0, v0) = forecast(&model, &batch);
        batch.obs.as_mut_slice()[row * d] = 123.0;
        let (m1, v1) = forecast(&model, &batch);
        assert_eq!((m0, v0), (m1, v1), "{cell:?}: a masked observation leaked");
    }
}

/// `n` normalized sequences of `steps` steps of the switching linear system.
fn sim_data(n: usize, steps: usize, seed: u64) -> Dataset {
    let sim = mts3_sim::preset("switching-lds").unwrap().simulator;
    let data = sim.simulate(n, steps, seed).unwrap().to_dataset().unwrap();
    Normalizer::fit(&data).unwrap().normalize(&data).unwrap()
}

/// `data`'s observations (or targets) time-major, `T × N × D`.
fn time_major(data: &Dataset, targets: bool) -> Vec<f32> {
    let (n, steps, d) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    let mut out = vec![0.0; steps * n * d];
    for j in 0..n {
        let src = if targets {
            data.sequence_targets(j)
        } else {
            data.sequence_obs(j)
        };
        for t in 0..steps {
            out[(t * n + j) * d..(t * n + j + 1) * d].copy_from_slice(&src[t * d..(t + 1) * d]);
        }
    }
    out
}

/// RMSE (normalized units) of time-major `mean` against the targets over targets
/// `context..T`, the protocol's horizon.
fn horizon_rmse(data: &Dataset, mean: &[f32], context: usize) -> f64 {
    let (n, d) = (data.n_sequences(), data.obs_dim());
    let y = time_major(data, true);
    let from = context * n * d;
    let se: f64 = mean[from..]
        .iter()
        .zip(&y[from..])
        .map(|(m, y)| f64::from(m - y).powi(2))
        .sum();
    (se / (y.len() - from) as f64).sqrt()
}

/// Trained a few seconds on the switching linear system (32 sequences of 90 steps, 200 short
/// epochs), both cells forecast the open-loop horizon (2 windows of context, 60 steps ahead
/// under the logged actions) at half hold-last's RMSE or better, and clearly better than the
/// data's mean (normalized: 0), so they learned the dynamics, not only the level. Measured:
/// LSTM 0.50, GRU 0.40, hold-last 1.54, mean 0.96.
#[test]
fn learning_beats_hold_last() {
    let (train_set, val_set) = (sim_data(32, 90, 1), sim_data(16, 90, 2));
    let (n, steps, d) = (val_set.n_sequences(), val_set.seq_len(), val_set.obs_dim());
    let context = 2 * 15;
    let observed: Vec<bool> = (0..steps * n).map(|r| r / n < context).collect();
    let hold = hold_last_observation(
        Layout::new(steps, n, d).unwrap(),
        &time_major(&val_set, false),
        &observed,
    )
    .unwrap();
    let rh = horizon_rmse(&val_set, &hold, context);
    let r0 = horizon_rmse(&val_set, &vec![0.0; hold.len()], context);
    for cell in [Cell::Lstm, Cell::Gru] {
        let cfg = RecurrentConfig {
            cell,
            obs_dim: train_set.obs_dim(),
            act_dim: train_set.act_dim(),
            window: 15,
            encoder_hidden: 32,
            latent_obs: 8,
            latent_state: 32,
            decoder_hidden: 32,
        };
        let mut model = RecurrentForecaster::<f32>::new(cfg.check().unwrap(), 7).unwrap();
        let tc = TrainConfig {
            epochs: 200,
            batch_size: 8,
            lr: 1e-2,
            threads: 2,
            ..TrainConfig::default()
        };
        train(&mut model, &train_set, &val_set, &tc, |_| {}).unwrap();
        let f = predict(&model, &val_set, 2, 2).unwrap();
        assert_eq!(f.context, context);
        assert!(f.var.iter().all(|v| *v > 0.0));
        let rm = horizon_rmse(&val_set, &f.mean, f.context);
        eprintln!("{cell:?}: horizon RMSE {rm:.4}, hold-last {rh:.4}, mean {r0:.4}");
        assert!(
            rm < 0.5 * rh,
            "{cell:?}: RMSE {rm:.4} not half hold-last's {rh:.4}"
        );
        assert!(
            rm < 0.75 * r0,
            "{cell:?}: RMSE {rm:.4} not 25 % below the mean's {r0:.4}"
        );
    }
}

/// Zeroing every observation after the context leaves `predict`'s forecast bit-identical.
#[test]
fn forecast_ignores_observations_after_the_context() {
    let data = sim_data(5, 60, 3);
    let (n, steps, d) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    let (obs, act, targets, meta) = data.clone().into_parts();
    let mut zeroed = obs;
    let context = 2 * 15;
    for j in 0..n {
        for t in context..steps {
            zeroed[(j * steps + t) * d..(j * steps + t + 1) * d].fill(0.0);
        }
    }
    let blind = Dataset::new(n, steps, zeroed, act, targets, meta).unwrap();
    for cell in [Cell::Lstm, Cell::Gru] {
        let cfg = RecurrentConfig {
            cell,
            obs_dim: d,
            act_dim: data.act_dim(),
            window: 15,
            encoder_hidden: 16,
            latent_obs: 4,
            latent_state: 8,
            decoder_hidden: 16,
        };
        let model = RecurrentForecaster::<f32>::new(cfg.check().unwrap(), 5).unwrap();
        let (a, b) = (
            predict(&model, &data, 2, 1).unwrap(),
            predict(&model, &blind, 2, 1).unwrap(),
        );
        assert_eq!(a.context, context);
        assert_eq!(a.mean, b.mean, "{cell:?}");
        assert_eq!(a.var, b.var, "{cell:?}");
    }
}

/// A model rebuilt from its config with another seed, then given the saved values by name,
/// forecasts bit for bit the same; the names say the kind.
#[test]
fn rebuild_by_name_is_bit_identical() {
    let data = sim_data(3, 45, 4);
    for cell in [Cell::Lstm, Cell::Gru] {
        let cfg = RecurrentConfig {
            cell,
            obs_dim: data.obs_dim(),
            act_dim: data.act_dim(),
            window: 15,
            ..RecurrentConfig::default()
        }
        .check()
        .unwrap();
        let original = RecurrentForecaster::<f32>::new(cfg.clone(), 1).unwrap();
        let mut rebuilt = RecurrentForecaster::<f32>::new(cfg, 2).unwrap();
        assert_eq!(original.kind(), cell.kind());
        let ids: Vec<_> = original.store.ids().collect();
        assert_eq!(ids.len(), rebuilt.store.len());
        let a = predict(&original, &data, 1, 1).unwrap();
        assert_ne!(a.mean, predict(&rebuilt, &data, 1, 1).unwrap().mean);
        for id in ids {
            let name = original.store.name(id).unwrap();
            assert!(name.starts_with(&format!("{}.", cell.kind())), "{name}");
            let target = rebuilt.store.id(name).unwrap();
            let v = original.store.value(id).unwrap().clone();
            *rebuilt.store.value_mut(target).unwrap() = v;
        }
        let b = predict(&rebuilt, &data, 1, 1).unwrap();
        assert_eq!((a.mean, a.var), (b.mean, b.var), "{cell:?}");
        assert_eq!(
            rebuilt.config_value().unwrap(),
            original.config_value().unwrap()
        );
    }
}

fn field_of(cfg: RecurrentConfig) -> &'static str {
    match cfg.check() {
        Err(ModelError::Config { field, .. }) => field,
        other => panic!("accepted or other error: {other:?}"),
    }
}

/// The check names the field of every bad value; serde round-trips, refuses unknown keys and
/// fills missing ones from the paper's defaults.
#[test]
fn config_checks_serde_and_defaults() {
    let ok = RecurrentConfig {
        obs_dim: 6,
        act_dim: 6,
        ..RecurrentConfig::default()
    };
    assert!(ok.clone().check().is_ok());
    type Setter = fn(&mut RecurrentConfig, usize);
    let fields: [(&str, Setter); 7] = [
        ("obs_dim", |c, v| c.obs_dim = v),
        ("act_dim", |c, v| c.act_dim = v),
        ("window", |c, v| c.window = v),
        ("encoder_hidden", |c, v| c.encoder_hidden = v),
        ("latent_obs", |c, v| c.latent_obs = v),
        ("latent_state", |c, v| c.latent_state = v),
        ("decoder_hidden", |c, v| c.decoder_hidden = v),
    ];
    for (name, set) in fields {
        for v in [0, 1_000_001] {
            let mut c = ok.clone();
            set(&mut c, v);
            assert_eq!(field_of(c), name, "{name} = {v}");
        }
    }
    // Widths that pass one by one but multiply into billions of parameters.
    let huge = RecurrentConfig {
        latent_state: 100_000,
        ..ok.clone()
    };
    assert_eq!(field_of(huge), "latent_state");
    // Serde: the cell is the kind's, not a key (the program sets it from `[model] kind`).
    let gru = ok.clone().with_cell(Cell::Gru);
    let json = serde_json::to_string(&gru).unwrap();
    assert!(!json.contains("cell"), "{json}");
    assert_eq!(
        serde_json::from_str::<RecurrentConfig>(&json)
            .unwrap()
            .with_cell(Cell::Gru),
        gru
    );
    let partial: RecurrentConfig = serde_json::from_str(r#"{"obs_dim": 6, "act_dim": 2}"#).unwrap();
    assert_eq!(
        partial,
        RecurrentConfig {
            obs_dim: 6,
            act_dim: 2,
            ..RecurrentConfig::default()
        }
    );
    assert!(serde_json::from_str::<RecurrentConfig>(r#"{"latent": 3}"#).is_err());
    assert!(serde_json::from_str::<RecurrentConfig>(r#"{"cell": "gru"}"#).is_err());
    let d = RecurrentConfig::default();
    assert_eq!(
        (
            d.encoder_hidden,
            d.latent_obs,
            d.latent_state,
            d.decoder_hidden,
            d.window
        ),
        (120, 15, 45, 120, 30)
    );
    assert_eq!(Cell::from_kind("gru"), Some(Cell::Gru));
    assert_eq!(Cell::from_kind("lstm").map(Cell::kind), Some("lstm"));
    assert_eq!(Cell::from_kind("mts3"), None);
}

/// Every dataset preset of `mts3-ssm` has a row, with its window; the paper's values where it
/// gives them (appendix E).
#[test]
fn per_dataset_values_follow_the_paper() {
    for name in mts3_train::PRESETS {
        let c = RecurrentConfig::for_dataset(name).unwrap_or_else(|| panic!("{name}: no row"));
        assert_eq!(c.window, mts3_train::preset(name).unwrap().window, "{name}");
        assert_eq!(c.latent_state, 3 * c.latent_obs, "{name}");
    }
    assert_eq!(
        RecurrentConfig::datasets().count(),
        mts3_train::PRESETS.len()
    );
    let hc = RecurrentConfig::for_dataset("half-cheetah").unwrap();
    assert_eq!((hc.latent_obs, hc.latent_state, hc.window), (15, 45, 15));
    let maze = RecurrentConfig::for_dataset("maze2d").unwrap();
    assert_eq!((maze.latent_obs, maze.latent_state), (30, 90));
    assert_eq!(RecurrentConfig::paper_lr("panda"), Some(3e-3));
    assert_eq!(RecurrentConfig::paper_lr("franka-kitchen"), Some(1e-3));
    assert_eq!(RecurrentConfig::paper_lr("schunk"), None);
    assert!(RecurrentConfig::for_dataset("nowhere").is_none());
}

/// A batch of other dimensions, a store of another model and an empty sequence are typed
/// errors, not panics.
#[test]
fn misfits_are_typed_errors() {
    let model = RecurrentForecaster::<f32>::new(tiny(Cell::Gru).check().unwrap(), 0).unwrap();
    let mut tape = Tape::new();
    let (wrong_obs, _) = random_batch::<f32>(4, 2, (3, 1), 1.0, 0);
    let (wrong_act, _) = random_batch::<f32>(4, 2, (2, 2), 1.0, 0);
    for batch in [wrong_obs, wrong_act] {
        match model.forward_with(model.store(), &mut tape, &batch) {
            Err(ModelError::Shape { .. }) => {}
            other => panic!("{other:?}"),
        }
    }
    let other = RecurrentForecaster::<f32>::new(tiny(Cell::Lstm).check().unwrap(), 0).unwrap();
    let (batch, _) = random_batch::<f32>(4, 2, (2, 1), 1.0, 0);
    let mut small = ParamStore::new();
    small
        .add("x", Tensor::zeros(1, 1))
        .expect("a fresh store takes a name");
    assert!(matches!(
        other.forward_with(&small, &mut tape, &batch),
        Err(ModelError::Weights(_))
    ));
    assert!(matches!(
        model.check_steps(0),
        Err(ModelError::Shape { .. })
    ));
    assert_eq!(
        model.window(2),
        2,
        "the window is capped at the sequence length"
    );
    assert_eq!(model.window(100), 3);
}
