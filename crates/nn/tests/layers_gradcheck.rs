//! Finite-difference checks (f64) of every layer, and the fused recurrent cells against the
//! generic-tape reference (values and gradients agree to 1e-10).

use mts3_nn::gradcheck::{GradCheckConfig, assert_gradients};
use mts3_nn::{
    Activation, GruCell, LayerNorm, Linear, LstmCell, Mlp, ParamStore, Result, Tape, Tensor, Var,
};
use rand::{Rng, SeedableRng};

fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}

fn rand_t(rng: &mut impl Rng, r: usize, c: usize) -> Tensor<f64> {
    Tensor::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
}

fn wsum(tape: &mut Tape<f64>, y: Var) -> Result<Var> {
    let (r, c) = tape.shape(y)?;
    let w = Tensor::from_fn(r, c, |i, j| 0.3 + ((i * 7 + j * 3) % 5) as f64 * 0.37);
    let w = tape.input(&w)?;
    let p = tape.mul(y, w)?;
    tape.sum(p)
}

#[test]
fn linear_mlp_layernorm() {
    let mut g = rng(10);
    let mut store = ParamStore::new();
    let lin = Linear::new(&mut store, "lin", 3, 4, true, &mut g).unwrap();
    let x = rand_t(&mut g, 5, 3);
    assert_gradients(
        &mut store,
        std::slice::from_ref(&x),
        |t, s, v| {
            let y = lin.forward(t, s, v[0])?;
            wsum(t, y)
        },
        GradCheckConfig::default(),
    )
    .unwrap();

    let mut store = ParamStore::new();
    for act in [
        Activation::Tanh,
        Activation::Sigmoid,
        Activation::Softplus { eps: 1e-3 },
        Activation::Elu1,
    ] {
        let mut store2 = ParamStore::new();
        let mlp = Mlp::new(&mut store2, "mlp", &[3, 6, 5, 2], act, &mut g).unwrap();
        assert_gradients(
            &mut store2,
            std::slice::from_ref(&x),
            |t, s, v| {
                let y = mlp.forward(t, s, v[0])?;
                wsum(t, y)
            },
            GradCheckConfig::default(),
        )
        .unwrap();
    }
    let ln = LayerNorm::new(&mut store, "ln", 3, 1e-5).unwrap();
    // Non-trivial γ, β so their gradients are not at a symmetric point.
    store
        .value_mut(ln.gamma)
        .unwrap()
        .as_mut_slice()
        .copy_from_slice(&[0.5, -1.2, 2.0]);
    store
        .value_mut(ln.beta)
        .unwrap()
        .as_mut_slice()
        .copy_from_slice(&[0.1, 0.0, -0.3]);
    assert_gradients(
        &mut store,
        &[x],
        |t, s, v| {
            let y = ln.forward(t, s, v[0])?;
            wsum(t, y)
        },
        GradCheckConfig::default(),
    )
    .unwrap();
}

#[test]
fn gru_cell_fused_gradcheck() {
    let mut g = rng(11);
    let mut store = ParamStore::new();
    let cell = GruCell::new(&mut store, "gru", 3, 4, &mut g).unwrap();
    let x0 = rand_t(&mut g, 2, 3);
    let x1 = rand_t(&mut g, 2, 3);
    let h0 = rand_t(&mut g, 2, 4);
    // Two steps, so the gradient through h' → h is exercised as well.
    assert_gradients(
        &mut store,
        &[x0, x1, h0],
        |t, s, v| {
            let h1 = cell.forward(t, s, v[0], v[2])?;
            let h2 = cell.forward(t, s, v[1], h1)?;
            wsum(t, h2)
        },
        GradCheckConfig::default(),
    )
    .unwrap();
}

#[test]
fn lstm_cell_fused_gradcheck() {
    let mut g = rng(12);
    let mut store = ParamStore::new();
    let cell = LstmCell::new(&mut store, "lstm", 3, 4, &mut g).unwrap();
    let x0 = rand_t(&mut g, 2, 3);
    let x1 = rand_t(&mut g, 2, 3);
    let h0 = rand_t(&mut g, 2, 4);
    let c0 = rand_t(&mut g, 2, 4);
    assert_gradients(
        &mut store,
        &[x0, x1, h0, c0],
        |t, s, v| {
            let (h1, c1) = cell.forward(t, s, v[0], v[2], v[3])?;
            let (h2, c2) = cell.forward(t, s, v[1], h1, c1)?;
            let a = wsum(t, h2)?;
            let b = t.sum(c2)?;
            t.add(a, b)
        },
        GradCheckConfig::default(),
    )
    .unwrap();
    // Only one of the two outputs receives a gradient: the absent one must count as zero.
    let x = rand_t(&mut g, 2, 3);
    assert_gradients(
        &mut store,
        &[x, rand_t(&mut g, 2, 4), rand_t(&mut g, 2, 4)],
        |t, s, v| {
            let (_h, c1) = cell.forward(t, s, v[0], v[1], v[2])?;
            wsum(t, c1)
        },
        GradCheckConfig::default(),
    )
    .unwrap();
}

/// Runs `steps` steps with either implementation; returns loss, input grads and param grads.
fn run_seq(
    store: &mut ParamStore<f64>,
    xs: &[Tensor<f64>],
    h0: &Tensor<f64>,
    mut step: impl FnMut(&mut Tape<f64>, &ParamStore<f64>, Var, Var) -> Result<Var>,
) -> (f64, Vec<Tensor<f64>>, Vec<Tensor<f64>>) {
    let mut t = Tape::new();
    let xv: Vec<Var> = xs.iter().map(|x| t.leaf(x, true).unwrap()).collect();
    let hv = t.leaf(h0, true).unwrap();
    let mut h = hv;
    let mut acc: Option<Var> = None;
    for &x in &xv {
        h = step(&mut t, store, x, h).unwrap();
        let l = wsum(&mut t, h).unwrap();
        acc = Some(match acc {
            Some(a) => t.add(a, l).unwrap(),
            None => l,
        });
    }
    let loss = acc.unwrap();
    t.backward(loss).unwrap();
    store.zero_grad();
    t.accumulate_param_grads(store).unwrap();
    let mut ig: Vec<Tensor<f64>> = xv.iter().map(|&v| t.grad(v).unwrap().to_tensor()).collect();
    ig.push(t.grad(hv).unwrap().to_tensor());
    let pg = store
        .ids()
        .map(|id| store.grad(id).unwrap().clone())
        .collect();
    (t.value(loss).unwrap().as_slice()[0], ig, pg)
}

fn assert_close(
    a: &(f64, Vec<Tensor<f64>>, Vec<Tensor<f64>>),
    b: &(f64, Vec<Tensor<f64>>, Vec<Tensor<f64>>),
    tol: f64,
) {
    assert!(
        (a.0 - b.0).abs() <= tol * a.0.abs().max(1.0),
        "loss {} vs {}",
        a.0,
        b.0
    );
    for (x, y) in a.1.iter().zip(&b.1).chain(a.2.iter().zip(&b.2)) {
        let d = x.max_abs_diff(y);
        assert!(d <= tol, "gradient differs by {d}");
    }
}

#[test]
fn gru_fused_matches_reference() {
    let mut g = rng(13);
    let mut store = ParamStore::new();
    let cell = GruCell::new(&mut store, "gru", 5, 7, &mut g).unwrap();
    let xs: Vec<_> = (0..6).map(|_| rand_t(&mut g, 3, 5)).collect();
    let h0 = rand_t(&mut g, 3, 7);
    let fused = run_seq(&mut store, &xs, &h0, |t, s, x, h| cell.forward(t, s, x, h));
    let refr = run_seq(&mut store, &xs, &h0, |t, s, x, h| {
        cell.forward_reference(t, s, x, h)
    });
    assert_close(&fused, &refr, 1e-10);
}

#[test]
fn lstm_fused_matches_reference() {
    let mut g = rng(14);
    let mut store = ParamStore::new();
    let cell = LstmCell::new(&mut store, "lstm", 5, 6, &mut g).unwrap();
    let xs: Vec<_> = (0..6).map(|_| rand_t(&mut g, 3, 5)).collect();
    let h0 = rand_t(&mut g, 3, 12);
    // Carry (h, c) concatenated as one state so both implementations share `run_seq`.
    let step = |fused: bool| {
        let cell = cell.clone();
        move |t: &mut Tape<f64>, s: &ParamStore<f64>, x: Var, hc: Var| -> Result<Var> {
            let [h, c] = t.split_cols(hc, [6, 6])?;
            let (h2, c2) = if fused {
                cell.forward(t, s, x, h, c)?
            } else {
                cell.forward_reference(t, s, x, h, c)?
            };
            t.concat(&[h2, c2])
        }
    };
    let fused = run_seq(&mut store, &xs, &h0, step(true));
    let refr = run_seq(&mut store, &xs, &h0, step(false));
    assert_close(&fused, &refr, 1e-10);
}

#[test]
fn f32_fused_gru_close_to_f64() {
    let mut g = rng(15);
    let mut s64 = ParamStore::<f64>::new();
    let c64 = GruCell::new(&mut s64, "gru", 4, 8, &mut g).unwrap();
    let mut s32 = ParamStore::<f32>::new();
    for id in s64.ids() {
        s32.add(s64.name(id).unwrap(), s64.value(id).unwrap().cast())
            .unwrap();
    }
    let c32 = GruCell::new(&mut ParamStore::<f32>::new(), "gru", 4, 8, &mut g).unwrap();
    let x = rand_t(&mut g, 3, 4);
    let h = rand_t(&mut g, 3, 8);
    let mut t64 = Tape::new();
    let (xv, hv) = (t64.input(&x).unwrap(), t64.input(&h).unwrap());
    let y64 = c64.forward(&mut t64, &s64, xv, hv).unwrap();
    let mut t32 = Tape::new();
    let (xv, hv) = (t32.input(&x.cast()).unwrap(), t32.input(&h.cast()).unwrap());
    let y32 = c32.forward(&mut t32, &s32, xv, hv).unwrap();
    let d = t64
        .value(y64)
        .unwrap()
        .to_tensor()
        .max_abs_diff(&t32.value(y32).unwrap().to_tensor().cast());
    assert!(d < 1e-5, "f32 vs f64 GRU differ by {d}");
}

#[test]
fn gru_sequence_op_gradcheck_and_matches_cells() {
    let mut g = rng(16);
    let mut store = ParamStore::new();
    let cell = GruCell::new(&mut store, "gru", 3, 4, &mut g).unwrap();
    let (b, steps) = (2, 4);
    let xs = rand_t(&mut g, steps * b, 3);
    let h0 = rand_t(&mut g, b, 4);
    assert_gradients(
        &mut store,
        &[xs.clone(), h0.clone()],
        |t, s, v| {
            let hs = cell.forward_fused(t, s, v[0], v[1])?;
            wsum(t, hs)
        },
        GradCheckConfig::default(),
    )
    .unwrap();
    // Same loss through per-step cells on row slices: values and every gradient to 1e-10.
    let run = |store: &mut ParamStore<f64>, fused: bool| {
        let mut t = Tape::new();
        let (xv, hv) = (t.leaf(&xs, true).unwrap(), t.leaf(&h0, true).unwrap());
        let hs = if fused {
            cell.forward_fused(&mut t, store, xv, hv).unwrap()
        } else {
            let mut h = hv;
            let mut all = Vec::new();
            for k in 0..steps {
                let x = t.slice_rows(xv, k * b, b).unwrap();
                h = cell.forward(&mut t, store, x, h).unwrap();
                all.push(h);
            }
            // B × (T·H): the same elements as the fused T·B × H output, laid out by columns.
            t.concat(&all).unwrap()
        };
        let loss = if fused {
            // Rearrange the fused output to the B × (T·H) layout with row slices + concat.
            let parts: Vec<Var> = (0..steps)
                .map(|k| t.slice_rows(hs, k * b, b).unwrap())
                .collect();
            let wide = t.concat(&parts).unwrap();
            wsum(&mut t, wide).unwrap()
        } else {
            wsum(&mut t, hs).unwrap()
        };
        t.backward(loss).unwrap();
        store.zero_grad();
        t.accumulate_param_grads(store).unwrap();
        let mut grads = vec![
            t.grad(xv).unwrap().to_tensor(),
            t.grad(hv).unwrap().to_tensor(),
        ];
        grads.extend(store.ids().map(|id| store.grad(id).unwrap().clone()));
        (t.value(loss).unwrap().as_slice()[0], grads)
    };
    let (lf, gf) = run(&mut store, true);
    let (lc, gc) = run(&mut store, false);
    assert!((lf - lc).abs() < 1e-10);
    for (a, c) in gf.iter().zip(&gc) {
        assert!(a.max_abs_diff(c) < 1e-10);
    }
    // The chunked schedule (1, 2, 3 and all steps per chunk) gives the same numbers.
    for chunk_rows in [b, 2 * b, 3 * b, 100] {
        let op: std::sync::Arc<dyn mts3_nn::CustomOp<f64>> =
            std::sync::Arc::new(mts3_nn::layers::GruSeqOp { chunk_rows });
        let mut t = Tape::new();
        let (xv, hv) = (t.leaf(&xs, true).unwrap(), t.leaf(&h0, true).unwrap());
        let ps: Vec<Var> = [cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh]
            .iter()
            .map(|&p| t.param(&store, p).unwrap())
            .collect();
        let hs = t
            .custom(&op, &[xv, hv, ps[0], ps[1], ps[2], ps[3]])
            .unwrap()
            .get(0);
        let parts: Vec<Var> = (0..steps)
            .map(|k| t.slice_rows(hs, k * b, b).unwrap())
            .collect();
        let wide = t.concat(&parts).unwrap();
        let loss = wsum(&mut t, wide).unwrap();
        t.backward(loss).unwrap();
        store.zero_grad();
        t.accumulate_param_grads(&mut store).unwrap();
        let mut grads = vec![
            t.grad(xv).unwrap().to_tensor(),
            t.grad(hv).unwrap().to_tensor(),
        ];
        grads.extend(store.ids().map(|id| store.grad(id).unwrap().clone()));
        assert!((t.value(loss).unwrap().as_slice()[0] - lc).abs() < 1e-10);
        for (a, c) in grads.iter().zip(&gc) {
            assert!(a.max_abs_diff(c) < 1e-10, "chunk_rows {chunk_rows}");
        }
    }
}

#[test]
fn slice_rows_gradcheck() {
    let mut g = rng(17);
    let x = rand_t(&mut g, 5, 3);
    let mut store = ParamStore::new();
    assert_gradients(
        &mut store,
        &[x],
        |t, _, v| {
            let y = t.slice_rows(v[0], 1, 3)?;
            wsum(t, y)
        },
        GradCheckConfig::default(),
    )
    .unwrap();
}

/// A graph of the size MTS3 trains on: 450 steps at batch 64, ~15 generic operations per step
/// (≈ 7 000 recorded operations), agrees with the fused sequence operation to 1e-10 in f64.
#[test]
fn long_recurrence_generic_tape_matches_fused_sequence() {
    let mut g = rng(18);
    let (b, i_dim, h, steps) = (64, 3, 8, 450);
    let mut store = ParamStore::new();
    let cell = GruCell::new(&mut store, "gru", i_dim, h, &mut g).unwrap();
    let xs = rand_t(&mut g, steps * b, i_dim);
    let h0 = rand_t(&mut g, b, h);
    let run = |store: &mut ParamStore<f64>, fused: bool| {
        let mut t = Tape::new();
        let (xv, hv) = (t.leaf(&xs, true).unwrap(), t.leaf(&h0, true).unwrap());
        let loss = if fused {
            let hs = cell.forward_fused(&mut t, store, xv, hv).unwrap();
            t.sum(hs).unwrap()
        } else {
            let mut hcur = hv;
            let mut all = Vec::with_capacity(steps);
            for k in 0..steps {
                let x = t.slice_rows(xv, k * b, b).unwrap();
                hcur = cell.forward_reference(&mut t, store, x, hcur).unwrap();
                all.push(hcur);
            }
            let wide = t.concat(&all).unwrap();
            t.sum(wide).unwrap()
        };
        assert!(!fused || t.len() < 20);
        t.backward(loss).unwrap();
        store.zero_grad();
        t.accumulate_param_grads(store).unwrap();
        let mut grads = vec![
            t.grad(xv).unwrap().to_tensor(),
            t.grad(hv).unwrap().to_tensor(),
        ];
        grads.extend(store.ids().map(|id| store.grad(id).unwrap().clone()));
        (t.value(loss).unwrap().as_slice()[0], grads, t.len())
    };
    let (lf, gf, _) = run(&mut store, true);
    let (lr, gr, nvars) = run(&mut store, false);
    assert!(nvars > 6000, "only {nvars} values recorded");
    assert!((lf - lr).abs() <= 1e-10 * lr.abs().max(1.0), "{lf} vs {lr}");
    for (a, c) in gf.iter().zip(&gr) {
        let scale = c.as_slice().iter().fold(1.0f64, |m, v| m.max(v.abs()));
        assert!(
            a.max_abs_diff(c) <= 1e-10 * scale,
            "differs by {}",
            a.max_abs_diff(c)
        );
    }
}

/// Buffers recycled through the pool hold stale numbers: a recording on a reused tape must give
/// exactly the numbers of a fresh tape.
#[test]
fn reused_tape_gives_identical_results() {
    let mut g = rng(19);
    let mut store = ParamStore::new();
    let gru = GruCell::new(&mut store, "gru", 3, 4, &mut g).unwrap();
    let lstm = LstmCell::new(&mut store, "lstm", 4, 4, &mut g).unwrap();
    let x = rand_t(&mut g, 2, 3);
    let h = rand_t(&mut g, 2, 4);
    let run = |t: &mut Tape<f64>, store: &mut ParamStore<f64>| {
        let (xv, hv) = (t.leaf(&x, true).unwrap(), t.leaf(&h, true).unwrap());
        let h1 = gru.forward(t, store, xv, hv).unwrap();
        let (h2, c2) = lstm.forward(t, store, h1, hv, h1).unwrap();
        let s = t.concat(&[h2, c2]).unwrap();
        let l = wsum(t, s).unwrap();
        t.backward(l).unwrap();
        store.zero_grad();
        t.accumulate_param_grads(store).unwrap();
        let mut out = vec![
            t.value(l).unwrap().to_tensor(),
            t.grad(xv).unwrap().to_tensor(),
            t.grad(hv).unwrap().to_tensor(),
        ];
        out.extend(store.ids().map(|id| store.grad(id).unwrap().clone()));
        out
    };
    let fresh = run(&mut Tape::new(), &mut store);
    let mut tape = Tape::new();
    // Fill the pool with unrelated, large numbers first.
    let junk = Tensor::from_fn(2, 16, |i, j| 1e6 + (i * 16 + j) as f64);
    for _ in 0..3 {
        tape.reset();
        let a = tape.leaf(&junk, true).unwrap();
        let b = tape.square(a).unwrap();
        let s = tape.sum(b).unwrap();
        tape.backward(s).unwrap();
    }
    tape.reset();
    let first = run(&mut tape, &mut store);
    tape.reset();
    let second = run(&mut tape, &mut store);
    assert_eq!(fresh, first);
    assert_eq!(fresh, second);
}
