//! No allocation per time step: after warm-up, a training pass — forward,
//! loss, backward — of every recurrent baseline makes as many heap allocations for a sequence
//! of 120 steps as for one of 30, so none of them happens per step.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use mts3_baselines::{
    HipRssm, HipRssmConfig, RecurrentConfig, RecurrentForecaster, Rkn, RknConfig,
    recurrent::Cell as RnnCell,
};
use mts3_nn::{Tape, Tensor};
use mts3_train::{Forecaster, SeqBatch, gaussian_nll_loss};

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

const B: usize = 3;
const D: usize = 2;
const A: usize = 2;

/// A batch of `steps` steps with every third step unobserved (so the masked path runs too).
fn batch(steps: usize) -> (SeqBatch<f32>, Tensor<f32>) {
    let rows = steps * B;
    let wave = |r: usize, k: usize| ((r * 7 + k * 3) as f32 * 0.37).sin();
    let obs: Vec<f32> = (0..rows * D).map(|i| wave(i / D, i % D)).collect();
    let act: Vec<f32> = (0..rows * A).map(|i| wave(i / A + 11, i % A)).collect();
    let targets: Vec<f32> = (0..rows * D).map(|i| wave(i / D + B, i % D)).collect();
    (
        SeqBatch {
            batch: B,
            steps,
            obs: Tensor::new(rows, D, obs).unwrap(),
            act: Tensor::new(rows, A, act).unwrap(),
            observed: (0..rows).map(|r| (r / B) % 3 != 2).collect(),
        },
        Tensor::new(rows, D, targets).unwrap(),
    )
}

/// Allocations of one warmed-up training pass over `steps` steps.
fn allocations_per_pass(model: &dyn Forecaster, steps: usize) -> usize {
    let (seq, targets) = batch(steps);
    let mut store = model.store().clone();
    let mut tape = Tape::new();
    let mut pass = |tape: &mut Tape<f32>| {
        tape.reset();
        let (mean, var) = model.forward_with(&store, tape, &seq).unwrap();
        let loss = gaussian_nll_loss(tape, mean, var, &targets, 0.0).unwrap();
        tape.backward_with(loss, &[1.0]).unwrap();
        tape.accumulate_param_grads(&mut store).unwrap();
    };
    // Warm-up: the tape's pool and every op's buffers reach their sizes.
    pass(&mut tape);
    pass(&mut tape);
    COUNT.with(|c| c.set(0));
    COUNTING.with(|c| c.set(true));
    pass(&mut tape);
    COUNTING.with(|c| c.set(false));
    COUNT.with(Cell::get)
}

fn models() -> Vec<Box<dyn Forecaster>> {
    let rnn = |cell| {
        RecurrentConfig {
            obs_dim: D,
            act_dim: A,
            window: 15,
            encoder_hidden: 8,
            latent_obs: 4,
            latent_state: 6,
            decoder_hidden: 8,
            ..RecurrentConfig::default()
        }
        .with_cell(cell)
    };
    let rkn = RknConfig {
        obs_dim: D,
        act_dim: A,
        window: 15,
        latent: 3,
        bases: 4,
        encoder_hidden: 8,
        control_hidden: 8,
        decoder_hidden: 8,
        ..RknConfig::default()
    };
    let hip = HipRssmConfig {
        obs_dim: D,
        act_dim: A,
        window: 15,
        latent: 3,
        bases: 4,
        encoder_hidden: 8,
        control_hidden: 8,
        decoder_hidden: 8,
        task_hidden: 8,
        ..HipRssmConfig::default()
    };
    vec![
        Box::new(RecurrentForecaster::<f32>::new(rnn(RnnCell::Lstm).check().unwrap(), 0).unwrap()),
        Box::new(RecurrentForecaster::<f32>::new(rnn(RnnCell::Gru).check().unwrap(), 0).unwrap()),
        Box::new(Rkn::<f32>::new(rkn.check().unwrap(), 0).unwrap()),
        Box::new(HipRssm::<f32>::new(hip.check().unwrap(), 0).unwrap()),
    ]
}

#[test]
fn a_longer_sequence_makes_no_more_allocations() {
    for model in models() {
        let short = allocations_per_pass(model.as_ref(), 30);
        let long = allocations_per_pass(model.as_ref(), 120);
        assert_eq!(
            long,
            short,
            "{}: {short} allocations for 30 steps, {long} for 120: some happen per step",
            model.kind()
        );
    }
}
