//! Learning tests: each model must reach a stated loss on a task it can only solve by learning.

use mts3_nn::{
    Activation, Adam, AdamConfig, Gru, Linear, Lstm, Mlp, ParamStore, Tape, Tensor, Var,
};
use rand::{Rng, SeedableRng};

fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}

fn train_step(
    tape: &mut Tape<f32>,
    store: &mut ParamStore<f32>,
    adam: &mut Adam<f32>,
    loss: Var,
) -> f32 {
    let l = tape.value(loss).unwrap().as_slice()[0];
    tape.backward(loss).unwrap();
    store.zero_grad();
    tape.accumulate_param_grads(store).unwrap();
    mts3_nn::clip_grad_norm(store, 5.0).unwrap();
    adam.step(store).unwrap();
    l
}

/// MLP on y = sin(3x₁) + x₁x₂ over [−1, 1]²: target variance ≈ 0.6; must reach test MSE < 0.01.
#[test]
fn mlp_fits_nonlinear_regression() {
    let mut g = rng(1);
    let f = |a: f32, b: f32| (3.0 * a).sin() + a * b;
    let make = |g: &mut rand_chacha::ChaCha8Rng, n: usize| {
        let x = Tensor::from_fn(n, 2, |_, _| g.random_range(-1.0..1.0));
        let y = Tensor::from_fn(n, 1, |i, _| f(x.get(i, 0).unwrap(), x.get(i, 1).unwrap()));
        (x, y)
    };
    let (xtr, ytr) = make(&mut g, 256);
    let (xte, yte) = make(&mut g, 256);
    let mut store = ParamStore::new();
    let mlp = Mlp::new(&mut store, "mlp", &[2, 32, 32, 1], Activation::Tanh, &mut g).unwrap();
    let mut adam = Adam::new(
        AdamConfig {
            lr: 1e-2,
            ..AdamConfig::default()
        }
        .check()
        .unwrap(),
    );
    let mut tape = Tape::new();
    for _ in 0..600 {
        tape.reset();
        let (x, y) = (tape.input(&xtr).unwrap(), tape.input(&ytr).unwrap());
        let p = mlp.forward(&mut tape, &store, x).unwrap();
        let loss = tape.mse(p, y).unwrap();
        train_step(&mut tape, &mut store, &mut adam, loss);
    }
    tape.reset();
    let (x, y) = (tape.input(&xte).unwrap(), tape.input(&yte).unwrap());
    let p = mlp.forward(&mut tape, &store, x).unwrap();
    let loss = tape.mse(p, y).unwrap();
    let test = tape.value(loss).unwrap().as_slice()[0];
    eprintln!("MLP test MSE {test}");
    assert!(test < 0.01, "MLP test MSE {test}");
}

/// Sequence-sum data: 12 steps of u ~ U(−1, 1); target Σu/√12 (variance 1/3).
fn sum_task(g: &mut rand_chacha::ChaCha8Rng, b: usize) -> (Vec<Tensor<f32>>, Tensor<f32>) {
    let t = 12;
    let us: Vec<Tensor<f32>> = (0..t)
        .map(|_| Tensor::from_fn(b, 1, |_, _| g.random_range(-1.0..1.0)))
        .collect();
    let y = Tensor::from_fn(b, 1, |i, _| {
        us.iter().map(|u| u.get(i, 0).unwrap()).sum::<f32>() / (t as f32).sqrt()
    });
    (us, y)
}

enum Rnn {
    Gru(Gru<f32>),
    Lstm(Lstm<f32>),
}

fn rnn_loss(
    tape: &mut Tape<f32>,
    store: &ParamStore<f32>,
    rnn: &Rnn,
    head: &Linear,
    us: &[Tensor<f32>],
    y: &Tensor<f32>,
    h: usize,
) -> Var {
    let b = y.rows();
    let xs: Vec<Var> = us.iter().map(|u| tape.input(u).unwrap()).collect();
    let h0 = tape.input(&Tensor::zeros(b, h)).unwrap();
    let mut hs = Vec::new();
    match rnn {
        Rnn::Gru(gru) => gru.forward_seq(tape, store, &xs, h0, &mut hs).unwrap(),
        Rnn::Lstm(lstm) => {
            let c0 = tape.input(&Tensor::zeros(b, h)).unwrap();
            lstm.forward_seq(tape, store, &xs, h0, c0, &mut hs).unwrap();
        }
    }
    let p = head.forward(tape, store, *hs.last().unwrap()).unwrap();
    let yv = tape.input(y).unwrap();
    tape.mse(p, yv).unwrap()
}

fn learn_sum(lstm: bool) -> f32 {
    let mut g = rng(if lstm { 3 } else { 2 });
    let h = 16;
    let mut store = ParamStore::new();
    let rnn = if lstm {
        Rnn::Lstm(Lstm::new(&mut store, "rnn", 1, h, &mut g).unwrap())
    } else {
        Rnn::Gru(Gru::new(&mut store, "rnn", 1, h, &mut g).unwrap())
    };
    let head = Linear::new(&mut store, "head", h, 1, true, &mut g).unwrap();
    let mut adam = Adam::new(
        AdamConfig {
            lr: 1e-2,
            ..AdamConfig::default()
        }
        .check()
        .unwrap(),
    );
    let mut tape = Tape::new();
    for _ in 0..400 {
        // A fresh batch every step: the model must learn the rule, not the batch.
        let (us, y) = sum_task(&mut g, 64);
        tape.reset();
        let loss = rnn_loss(&mut tape, &store, &rnn, &head, &us, &y, h);
        train_step(&mut tape, &mut store, &mut adam, loss);
    }
    let (us, y) = sum_task(&mut g, 512);
    tape.reset();
    let loss = rnn_loss(&mut tape, &store, &rnn, &head, &us, &y, h);
    tape.value(loss).unwrap().as_slice()[0]
}

/// GRU learns the sequence sum: test MSE < 0.01 (predicting the mean gives 0.33).
#[test]
fn gru_learns_sequence_sum() {
    let l = learn_sum(false);
    eprintln!("GRU test MSE {l}");
    assert!(l < 0.01, "GRU test MSE {l}");
}

/// LSTM learns the sequence sum: test MSE < 0.01.
#[test]
fn lstm_learns_sequence_sum() {
    let l = learn_sum(true);
    eprintln!("LSTM test MSE {l}");
    assert!(l < 0.01, "LSTM test MSE {l}");
}
