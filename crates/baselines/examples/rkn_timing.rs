//! Forward + backward time of one training batch of the RKN and HiP-RSSM at the paper's sizes
//! (latent observation 15, state and task 30, 32 bases, widths 120; 4 sequences × 450 steps,
//! 17 observation and 6 action channels as Half-Cheetah).
//!
//! `cargo run -p mts3-baselines --example rkn_timing` (the debug profile unless `--release`).

use std::time::Instant;

use mts3_baselines::{HipRssm, HipRssmConfig, Rkn, RknConfig};
use mts3_nn::{Tape, Tensor};
use mts3_train::{Forecaster, SeqBatch, gaussian_nll_loss};

fn time<M: Forecaster>(model: &M, name: &str) -> Result<(), Box<dyn std::error::Error>> {
    let (b, steps, d, a) = (4, 450, model.obs_dim(), model.act_dim());
    let wave = |r: usize, c: usize| ((r * 7 + c * 3) as f32 * 0.01).sin();
    let batch = SeqBatch {
        batch: b,
        steps,
        obs: Tensor::from_fn(steps * b, d, wave),
        act: Tensor::from_fn(steps * b, a, |r, c| wave(r + 1, c)),
        observed: (0..steps * b).map(|r| (r / b) % 5 != 4).collect(),
    };
    let targets = Tensor::from_fn(steps * b, d, |r, c| wave(r + b, c));
    let mut store = model.store().clone();
    let mut runs = Vec::new();
    for _ in 0..4 {
        let t0 = Instant::now();
        let mut tape = Tape::new();
        let (mean, var) = model.forward_with(&store, &mut tape, &batch)?;
        let loss = gaussian_nll_loss(&mut tape, mean, var, &targets, 0.0)?;
        let t1 = Instant::now();
        tape.backward(loss)?;
        store.zero_grad();
        tape.accumulate_param_grads(&mut store)?;
        runs.push(((t1 - t0).as_secs_f64(), t1.elapsed().as_secs_f64()));
    }
    // The first run warms the tape's pool; report the others.
    for (i, (f, bw)) in runs.iter().enumerate().skip(1) {
        println!(
            "{name} run {i}: forward {:.1} ms, backward {:.1} ms",
            f * 1e3,
            bw * 1e3
        );
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let rkn = RknConfig {
        obs_dim: 17,
        act_dim: 6,
        ..RknConfig::for_dataset("half-cheetah").ok_or("no preset")?
    };
    time(&Rkn::<f32>::new(rkn.check()?, 0)?, "rkn")?;
    let hip = HipRssmConfig {
        obs_dim: 17,
        act_dim: 6,
        ..HipRssmConfig::for_dataset("half-cheetah").ok_or("no preset")?
    };
    time(&HipRssm::<f32>::new(hip.check()?, 0)?, "hip-rssm")?;
    Ok(())
}
