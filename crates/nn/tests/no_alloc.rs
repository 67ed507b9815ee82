//! After one warm-up step, a training step performs no heap allocation at all: every buffer the
//! tape, the operations, the fused cells and Adam need comes back from the pool.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use mts3_nn::{
    Activation, Adam, AdamConfig, Gru, LayerNorm, Linear, Lstm, Mlp, ParamStore, Tape, Tensor, Var,
};
use rand::SeedableRng;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only counts calls made by the test thread.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            COUNT.with(|c| c.set(c.get() + 1));
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            COUNT.with(|c| c.set(c.get() + 1));
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_during(f: impl FnOnce()) -> usize {
    COUNT.with(|c| c.set(0));
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    COUNT.with(Cell::get)
}

#[test]
fn warmed_up_training_step_allocates_nothing() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut store = ParamStore::<f32>::new();
    let (b, i, h, steps) = (8, 5, 16, 30);
    let enc = Mlp::new(&mut store, "enc", &[i, 12, i], Activation::Relu, &mut rng).unwrap();
    let gru = Gru::new(&mut store, "gru", i, h, &mut rng).unwrap();
    let lstm = Lstm::new(&mut store, "lstm", h, h, &mut rng).unwrap();
    let ln = LayerNorm::new(&mut store, "ln", 2 * h, 1e-5).unwrap();
    let head = Linear::new(&mut store, "head", 2 * h, 1, true, &mut rng).unwrap();
    let mut adam = Adam::new(AdamConfig::default().check().unwrap());
    let xs: Vec<Tensor<f32>> = (0..steps)
        .map(|t| Tensor::from_fn(b, i, |r, c| ((t + r * 3 + c) as f32 * 0.1).sin()))
        .collect();
    let target = Tensor::from_fn(b, 1, |r, _| r as f32 * 0.1);
    let zeros = Tensor::zeros(b, h);
    let mut tape = Tape::new();
    let (mut xv, mut hs, mut hs2): (Vec<Var>, Vec<Var>, Vec<Var>) = (
        Vec::with_capacity(steps),
        Vec::with_capacity(steps),
        Vec::with_capacity(steps),
    );
    let mut step = |tape: &mut Tape<f32>, store: &mut ParamStore<f32>| {
        tape.reset();
        xv.clear();
        for x in &xs {
            let v = tape.input(x).unwrap();
            let e = enc.forward(tape, store, v).unwrap();
            xv.push(e);
        }
        let h0 = tape.input(&zeros).unwrap();
        gru.forward_seq(tape, store, &xv, h0, &mut hs).unwrap();
        let half = hs.len() / 2;
        let h_mid = tape.detach(hs[half]).unwrap(); // truncated BPTT boundary
        let c0 = tape.input(&zeros).unwrap();
        lstm.forward_seq(tape, store, &hs[half..], h_mid, c0, &mut hs2)
            .unwrap();
        let both = tape
            .concat(&[*hs.last().unwrap(), *hs2.last().unwrap()])
            .unwrap();
        let normed = ln.forward(tape, store, both).unwrap();
        let act = tape.softplus(normed, 1e-4).unwrap();
        let pred = head.forward(tape, store, act).unwrap();
        let y = tape.input(&target).unwrap();
        let loss = tape.mse(pred, y).unwrap();
        tape.backward(loss).unwrap();
        store.zero_grad();
        tape.accumulate_param_grads(store).unwrap();
        mts3_nn::clip_grad_norm(store, 1.0).unwrap();
        adam.step(store).unwrap();
    };
    step(&mut tape, &mut store);
    step(&mut tape, &mut store);
    let n = allocations_during(|| step(&mut tape, &mut store));
    assert_eq!(n, 0, "a warmed-up training step allocated {n} times");
    // And the counter works: an ordinary step on a fresh tape allocates.
    let mut fresh = Tape::new();
    assert!(allocations_during(|| step(&mut fresh, &mut store)) > 0);
}
