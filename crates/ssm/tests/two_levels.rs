//! On the switching linear system of `mts3-sim`, the two-level model (MTS3)
//! beats the one-level model (MTS3 without the slow scale) at long horizons by a clear, stated
//! margin.
//!
//! # Setup
//! Data: [`SwitchingLdsParams::rare_switches`] (preset `switching-lds-rare`: the default system,
//! 3 modes of 2 damped oscillators each, 1.5–1.8 Hz, decays 0.15–0.94 /s, one of the two
//! coordinates of each oscillator observed, 2 inputs; modes stay 600–1000 steps), 40
//! trajectories of 1200 steps split 65 / 15 / 20 % by trajectory, cut into windows of `T` = 150
//! steps (training windows overlap by half): 390 training, 48 validation and 64 test windows.
//! Both models: latent `m` = 6, every hidden width 24, `H` = 15 (the slow window of the
//! two-level model and the truncation window of the one-level model), 30 epochs, batch 16,
//! curriculum from 0.25 (+0.1 every 3 epochs), otherwise `TrainConfig::default()` (2 threads);
//! the only difference is `strides: [15]` vs `[]`. Protocol: the first 2 windows (30 steps)
//! observed, the other 120 predicted open loop under the logged actions; NLL per step and RMSE,
//! both on normalized values, over the whole horizon and its last third (horizon steps 81–120).
//!
//! # Measured
//! 15 runs, data seeds 1–5 × model seeds 0–2 (`cargo xtask test --slow` runs it; by hand
//! `cargo test -p mts3-ssm --test integration two_levels:: -- --ignored --nocapture`), dev profile, 2
//! threads; repeated runs on this machine give the same numbers. The lead is one level − two
//! levels, the ratio two levels / one level:
//!
//! | | min | median | max | mean ± std | two levels better |
//! |---|---:|---:|---:|---:|---:|
//! | horizon NLL, one level | 1.880 | 3.527 | 6.042 | 3.48 ± 0.99 | |
//! | horizon NLL, two levels | 0.741 | 1.503 | 2.298 | 1.47 ± 0.42 | |
//! | horizon NLL lead | 0.716 | 1.990 | 4.475 | 2.01 ± 0.86 | 15 / 15 |
//! | NLL lead, horizon steps 81–120 | 1.128 | 3.386 | 4.836 | 3.14 ± 1.10 | 15 / 15 |
//! | horizon RMSE ratio | 0.175 | 0.551 | 1.005 | 0.57 ± 0.24 | 14 / 15 |
//! | RMSE ratio, steps 81–120 | 0.151 | 0.505 | 1.215 | 0.55 ± 0.28 | 14 / 15 |
//!
//! The one-level model also predicts worse means in most runs (some of its runs drift far, RMSE
//! up to 5), but not in every one (data seed 3 / model seed 0: horizon RMSE 0.661 vs 0.664;
//! data seed 4 / model seed 0: last third 1.023 vs 1.243), so the means are asserted only not
//! to be worse by more than 10 % over the whole horizon. On the fixed seeds of the test: horizon
//! NLL 3.620 (one level) vs 1.664 (two levels), last third 5.223 vs 2.758, horizon RMSE 1.127 vs
//! 0.549. On the shared 2-core machine the test takes 26 s (both models; `cargo test -p
//! mts3-ssm --test integration two_levels:: -- --nocapture`), the ignored one 278 s.
//!
//! # Assertion
//! On the fixed seeds ([`DATA_SEED`], [`MODEL_SEED`]), so the test is deterministic: the
//! two-level model's horizon NLL is lower by at least [`NLL_MARGIN`] = 0.5 nats per step
//! (smallest lead measured 0.716), its NLL over the last third lower by at least
//! [`LAST_NLL_MARGIN`] = 0.75 (smallest 1.128), and its horizon RMSE at most [`RMSE_RATIO`] = 1.1
//! times the one-level model's (largest ratio 1.005). The ignored test
//! [`margin_holds_across_seeds`] asserts the same on all 15 seed pairs.

use mts3_data::{Dataset, Normalizer, SplitFractions};
use mts3_metrics::{Bin, Layout, MetricsParams, Scored, evaluate};
use mts3_sim::{Simulator, SwitchingLdsParams};
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::{TrainConfig, predict, train};

/// Seed of the data of the deterministic test (simulation and split).
const DATA_SEED: u64 = 1;
/// Seed of initialisation, shuffling and masks of the deterministic test.
const MODEL_SEED: u64 = 0;
/// Required lead of the two-level model in horizon NLL (nats per step).
const NLL_MARGIN: f64 = 0.5;
/// Required lead of the two-level model in NLL over the last third of the horizon.
const LAST_NLL_MARGIN: f64 = 0.75;
/// The two-level model's horizon RMSE may exceed the one-level model's by this factor at most.
const RMSE_RATIO: f64 = 1.1;

/// Sequence length `T`.
const T: usize = 150;
/// Slow window `H` (and the one-level model's truncation window).
const H: usize = 15;
/// Observed context in windows.
const CONTEXT_WINDOWS: usize = 2;

/// Normalized training, validation and test windows drawn from `seed`.
fn data(seed: u64) -> (Dataset, Dataset, Dataset) {
    let traj = SwitchingLdsParams::rare_switches()
        .check()
        .unwrap()
        .simulate(40, 1200, seed)
        .unwrap()
        .to_trajectory_set()
        .unwrap();
    let split = traj
        .split_random(
            SplitFractions {
                validation: 0.15,
                test: 0.2,
            },
            seed,
        )
        .unwrap();
    let tr = split.train.windows(T, T / 2).unwrap();
    let va = split.validation.windows(T, T).unwrap();
    let te = split.test.windows(T, T).unwrap();
    let norm = Normalizer::fit(&tr).unwrap();
    (
        norm.normalize(&tr).unwrap(),
        norm.normalize(&va).unwrap(),
        norm.normalize(&te).unwrap(),
    )
}

/// `N × T × D` targets to the metrics' time-major `T × N × D`.
fn time_major_targets(data: &Dataset) -> Vec<f32> {
    let (n, t_len, d) = (data.n_sequences(), data.seq_len(), data.obs_dim());
    let mut out = vec![0.0f32; t_len * n * d];
    for j in 0..n {
        let seq = data.sequence_targets(j);
        for t in 0..t_len {
            out[(t * n + j) * d..(t * n + j + 1) * d].copy_from_slice(&seq[t * d..(t + 1) * d]);
        }
    }
    out
}

/// Test-split scores of one trained model.
#[derive(Debug, Clone, Copy)]
struct Outcome {
    /// NLL per step over the whole predicted horizon.
    nll: f64,
    /// NLL per step over the last third of the horizon.
    nll_last: f64,
    /// RMSE (normalized) over the whole horizon.
    rmse: f64,
    /// RMSE (normalized) over the last third.
    rmse_last: f64,
}

/// Trains a model with the given slow strides (`[]`: one level, `[H]`: two levels) and scores
/// its long-horizon predictions of the test windows.
fn train_and_score(
    strides: Vec<usize>,
    (tr, va, te): &(Dataset, Dataset, Dataset),
    seed: u64,
) -> Outcome {
    let cfg = ModelConfig {
        obs_dim: tr.obs_dim(),
        act_dim: tr.act_dim(),
        latent: 6,
        strides,
        tbptt: H,
        encoder_hidden: 24,
        control_hidden: 24,
        abstract_hidden: 24,
        decoder_hidden: 24,
        ..ModelConfig::default()
    }
    .check()
    .unwrap();
    let mut model = Mts3::<f32>::new(cfg, seed).unwrap();
    let tc = TrainConfig {
        epochs: 30,
        batch_size: 16,
        seed,
        context_windows: CONTEXT_WINDOWS,
        curriculum_start: 0.25,
        curriculum_every: 3,
        threads: 2,
        ..TrainConfig::default()
    };
    train(&mut model, tr, va, &tc, |_| {}).unwrap();
    let p = predict(&model, te, CONTEXT_WINDOWS, 2).unwrap();
    assert_eq!(p.context, CONTEXT_WINDOWS * H);
    let layout = Layout::new(T, te.n_sequences(), te.obs_dim()).unwrap();
    let scored = Scored::horizon(layout, p.context..T).unwrap();
    let horizon = T - p.context;
    let last = Bin::new(horizon - horizon / 3 + 1, horizon).unwrap();
    let metrics = MetricsParams::paper()
        .with_bins(vec![last])
        .check()
        .unwrap();
    let report = evaluate(&p, &time_major_targets(te), &scored, None, &metrics).unwrap();
    let last = report.bins[0].scores.as_ref().unwrap();
    Outcome {
        nll: report.pooled.nll.unwrap(),
        nll_last: last.nll.unwrap(),
        rmse: report.pooled.rmse,
        rmse_last: last.rmse,
    }
}

/// Both models on the data of `data_seed`, trained from `model_seed`: (one level, two levels).
fn compare(data_seed: u64, model_seed: u64) -> (Outcome, Outcome) {
    let sets = data(data_seed);
    assert_eq!(
        (
            sets.0.n_sequences(),
            sets.1.n_sequences(),
            sets.2.n_sequences()
        ),
        (390, 48, 64)
    );
    let one = train_and_score(vec![], &sets, model_seed);
    let two = train_and_score(vec![H], &sets, model_seed);
    println!(
        "data seed {data_seed}, model seed {model_seed}: one level {one:.3?} | two levels {two:.3?}"
    );
    (one, two)
}

fn assert_margin(one: Outcome, two: Outcome, what: &str) {
    assert!(
        one.nll - two.nll >= NLL_MARGIN,
        "{what}: horizon NLL one level {:.3} vs two levels {:.3}, lead below {NLL_MARGIN}",
        one.nll,
        two.nll
    );
    assert!(
        one.nll_last - two.nll_last >= LAST_NLL_MARGIN,
        "{what}: last-third NLL one level {:.3} vs two levels {:.3}, lead below {LAST_NLL_MARGIN}",
        one.nll_last,
        two.nll_last
    );
    assert!(
        two.rmse <= RMSE_RATIO * one.rmse,
        "{what}: horizon RMSE one level {:.3} vs two levels {:.3}",
        one.rmse,
        two.rmse
    );
}

#[test]
fn two_levels_beat_one_level_at_long_horizons() {
    let start = std::time::Instant::now();
    let (one, two) = compare(DATA_SEED, MODEL_SEED);
    println!("{:.1} s", start.elapsed().as_secs_f64());
    assert_margin(one, two, "fixed seeds");
}

/// The distribution of the module docs: every data seed 1–5 with every model seed 0–2.
#[test]
#[ignore = "slow (15 seed pairs, about 5 minutes in the dev profile): run by cargo xtask test --slow"]
fn margin_holds_across_seeds() {
    let mut leads = Vec::new();
    for data_seed in 1..=5 {
        for model_seed in 0..=2 {
            let (one, two) = compare(data_seed, model_seed);
            leads.push((
                one.nll - two.nll,
                one.nll_last - two.nll_last,
                two.rmse / one.rmse,
                two.rmse_last / one.rmse_last,
            ));
        }
    }
    let stats = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (v[0], v[v.len() / 2], v[v.len() - 1])
    };
    println!(
        "one − two levels, (min, median, max): horizon NLL {:.3?}, last-third NLL {:.3?}; \
         RMSE two / one levels {:.3?}, last third {:.3?}",
        stats(leads.iter().map(|l| l.0).collect()),
        stats(leads.iter().map(|l| l.1).collect()),
        stats(leads.iter().map(|l| l.2).collect()),
        stats(leads.iter().map(|l| l.3).collect()),
    );
    for (i, &(nll, last, ratio, _)) in leads.iter().enumerate() {
        let what = format!("data seed {}, model seed {}", 1 + i / 3, i % 3);
        assert!(nll >= NLL_MARGIN, "{what}: horizon NLL lead {nll:.3}");
        assert!(
            last >= LAST_NLL_MARGIN,
            "{what}: last-third NLL lead {last:.3}"
        );
        assert!(
            ratio <= RMSE_RATIO,
            "{what}: last-third RMSE ratio {ratio:.3}"
        );
    }
}
