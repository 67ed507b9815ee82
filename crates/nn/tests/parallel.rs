//! Data parallelism by splitting the batch: one tape per thread on its half, gradients summed.
//! The sum over halves must equal the single-tape gradient of the whole batch.

use mts3_nn::{Gru, Linear, ParamStore, Tape, Tensor, Var};
use rand::{Rng, SeedableRng};

fn loss_on(
    tape: &mut Tape<f64>,
    store: &ParamStore<f64>,
    gru: &Gru<f64>,
    head: &Linear,
    xs: &[Tensor<f64>],
    y: &Tensor<f64>,
    scale: f64,
) -> Var {
    let b = y.rows();
    let xv: Vec<Var> = xs.iter().map(|x| tape.input(x).unwrap()).collect();
    let h0 = tape.input(&Tensor::zeros(b, 6)).unwrap();
    let mut hs = Vec::new();
    gru.forward_seq(tape, store, &xv, h0, &mut hs).unwrap();
    let p = head.forward(tape, store, *hs.last().unwrap()).unwrap();
    let yv = tape.input(y).unwrap();
    let d = tape.sub(p, yv).unwrap();
    let sq = tape.square(d).unwrap();
    let s = tape.sum(sq).unwrap();
    // Sum of squares scaled by 1/B_total, so halves add up to the full-batch mean.
    tape.scale(s, scale).unwrap()
}

fn rows(t: &Tensor<f64>, start: usize, len: usize) -> Tensor<f64> {
    t.view().rows_range(start, len).unwrap().to_tensor()
}

#[test]
fn two_threads_on_batch_halves_sum_to_the_full_batch_gradient() {
    let mut g = rand_chacha::ChaCha8Rng::seed_from_u64(30);
    let mut store = ParamStore::new();
    let gru = Gru::new(&mut store, "gru", 2, 6, &mut g).unwrap();
    let head = Linear::new(&mut store, "head", 6, 1, true, &mut g).unwrap();
    let b = 8;
    let xs: Vec<Tensor<f64>> = (0..5)
        .map(|_| Tensor::from_fn(b, 2, |_, _| g.random_range(-1.0..1.0)))
        .collect();
    let y = Tensor::from_fn(b, 1, |_, _| g.random_range(-1.0..1.0));

    let mut tape = Tape::new();
    let l = loss_on(&mut tape, &store, &gru, &head, &xs, &y, 1.0 / b as f64);
    tape.backward(l).unwrap();
    store.zero_grad();
    tape.accumulate_param_grads(&mut store).unwrap();
    let full: Vec<Tensor<f64>> = store
        .ids()
        .map(|id| store.grad(id).unwrap().clone())
        .collect();

    // Each thread records and differentiates on its own tape; the store is only read meanwhile.
    let half = b / 2;
    let tapes: Vec<Tape<f64>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..2)
            .map(|k| {
                let (store, gru, head) = (&store, &gru, &head);
                let xs_k: Vec<Tensor<f64>> = xs.iter().map(|x| rows(x, k * half, half)).collect();
                let y_k = rows(&y, k * half, half);
                s.spawn(move || {
                    let mut t = Tape::new();
                    let l = loss_on(&mut t, store, gru, head, &xs_k, &y_k, 1.0 / b as f64);
                    t.backward(l).unwrap();
                    t
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    store.zero_grad();
    for t in &tapes {
        t.accumulate_param_grads(&mut store).unwrap();
    }
    for (id, f) in store.ids().zip(&full) {
        assert!(store.grad(id).unwrap().max_abs_diff(f) < 1e-14);
    }
}
