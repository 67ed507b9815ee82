//! Trains the two-level MTS3 and the one-level model (MTS3 without the slow scale) on the switching
//! linear system of `mts3-sim` with rare mode switches (preset `switching-lds-rare`) and compares
//! their long-horizon predictions on held-out windows: the setting of
//! `crates/ssm/tests/two_levels.rs`, where the two-level model's NLL over
//! the unobserved horizon is lower by 0.7–4.5 nats per step (see that test's docs).
//!
//! Run: `cargo run --release -p mts3-ssm --example switching_lds [epochs] [data seed] [model seed]`
//! (defaults 30, 1, 0).
//!
//! Both models: latent 6, hidden widths 24, `H` = 15, windows of 150 steps; the first 2 windows
//! (30 steps) observed, 120 predicted under the logged actions. Only `strides` differs.

use mts3_data::{Dataset, Normalizer, SplitFractions};
use mts3_metrics::{Bin, Layout, MetricsParams, Scored, evaluate};
use mts3_sim::preset;
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::{TrainConfig, predict, train};

const T: usize = 150;
const H: usize = 15;
const CONTEXT_WINDOWS: usize = 2;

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

fn arg<T: std::str::FromStr>(i: usize, default: T) -> Result<T, T::Err> {
    std::env::args()
        .nth(i)
        .map(|s| s.parse())
        .transpose()
        .map(|v| v.unwrap_or(default))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let epochs: usize = arg(1, 30)?;
    let data_seed: u64 = arg(2, 1)?;
    let model_seed: u64 = arg(3, 0)?;
    let p = preset("switching-lds-rare")?;
    let traj = p
        .simulator
        .simulate(p.trajectories, p.steps, data_seed)?
        .to_trajectory_set()?;
    let split = traj.split_random(
        SplitFractions {
            validation: 0.15,
            test: 0.2,
        },
        data_seed,
    )?;
    let tr = split.train.windows(T, T / 2)?;
    let norm = Normalizer::fit(&tr)?;
    let tr = norm.normalize(&tr)?;
    let va = norm.normalize(&split.validation.windows(T, T)?)?;
    let te = norm.normalize(&split.test.windows(T, T)?)?;
    println!(
        "{}: train {} / val {} / test {} windows of {T} steps",
        p.simulator.spec().description,
        tr.n_sequences(),
        va.n_sequences(),
        te.n_sequences()
    );
    let layout = Layout::new(T, te.n_sequences(), te.obs_dim())?;
    let context = CONTEXT_WINDOWS * H;
    let scored = Scored::horizon(layout, context..T)?;
    let metrics = MetricsParams::paper()
        .with_bins(Bin::consecutive(40, T - context)?)
        .check()?;
    let targets = time_major_targets(&te);
    let mut nll = Vec::new();
    for (name, strides) in [
        ("MTS3 without the slow scale", vec![]),
        ("two levels (MTS3)", vec![H]),
    ] {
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
        .check()?;
        let mut model = Mts3::<f32>::new(cfg, model_seed)?;
        let tc = TrainConfig {
            epochs,
            batch_size: 16,
            seed: model_seed,
            context_windows: CONTEXT_WINDOWS,
            curriculum_start: 0.25,
            curriculum_every: 3,
            threads: 2,
            ..TrainConfig::default()
        };
        let report = train(&mut model, &tr, &va, &tc, |e| {
            if e.epoch % 5 == 0 {
                println!(
                    "  {name} epoch {:3}: train {:8.3} val {:8.3}",
                    e.epoch, e.train_nll, e.val_nll
                );
            }
        })?;
        let pr = predict(&model, &te, CONTEXT_WINDOWS, 2)?;
        let test = evaluate(&pr, &targets, &scored, None, &metrics)?;
        println!(
            "\n### {name}: {} steps in {:.1} s, best epoch {}; test horizon (RMSE normalized)\n",
            report.steps, report.seconds, report.best_epoch
        );
        print!("{}", test.to_markdown());
        println!();
        nll.push(test.pooled.nll.unwrap_or(f64::NAN));
    }
    println!(
        "horizon NLL per step: one level {:.3}, two levels {:.3}, lead of two levels {:.3}",
        nll[0],
        nll[1],
        nll[0] - nll[1]
    );
    Ok(())
}
