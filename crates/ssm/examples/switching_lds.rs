//! Trains the two-level MTS3 and the one-level model (action-conditional RKN) on the switching
//! linear system of `mts3-sim` and compares their long-horizon predictions on held-out data.
//!
//! Run: `cargo run --release -p mts3-ssm --example switching_lds [epochs]`

use mts3_data::{Normalizer, SplitFractions};
use mts3_sim::preset;
use mts3_ssm::{ModelConfig, Mts3, TrainConfig, evaluate_nll, predict, train};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let epochs: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(30);
    let steps: usize = std::env::args()
        .nth(2)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(300);
    let h = 30;
    let p = preset("switching-lds")?;
    let traj = p.simulator.simulate(60, 1000, 7)?.to_trajectory_set()?;
    let split = traj.split_random(
        SplitFractions {
            validation: 0.15,
            test: 0.15,
        },
        1,
    )?;
    let win = |s: &mts3_data::TrajectorySet| s.windows(steps, steps / 2);
    let (tr, va, te) = (
        win(&split.train)?,
        win(&split.validation)?,
        win(&split.test)?,
    );
    let norm = Normalizer::fit(&tr)?;
    let (tr, va, te) = (
        norm.normalize(&tr)?,
        norm.normalize(&va)?,
        norm.normalize(&te)?,
    );
    println!(
        "train {} / val {} / test {} windows of {steps} steps",
        tr.n_sequences(),
        va.n_sequences(),
        te.n_sequences()
    );
    for (name, strides) in [("one level (RKN)", vec![]), ("two levels (MTS3)", vec![h])] {
        let cfg = ModelConfig {
            obs_dim: tr.obs_dim(),
            act_dim: tr.act_dim(),
            latent: 8,
            strides,
            tbptt: h,
            encoder_hidden: 32,
            control_hidden: 32,
            abstract_hidden: 64,
            decoder_hidden: 64,
            ..ModelConfig::default()
        }
        .check()?;
        let mut model = Mts3::<f32>::new(cfg, 0)?;
        let tc = TrainConfig {
            epochs,
            batch_size: 32,
            context_windows: 2,
            curriculum_start: 0.25,
            curriculum_every: 3,
            ..TrainConfig::default()
        };
        let start = std::time::Instant::now();
        let report = train(&mut model, &tr, &va, &tc, |e| {
            if e.epoch % 5 == 0 {
                println!(
                    "  {name} epoch {:3}: train {:8.3} val {:8.3}",
                    e.epoch, e.train_nll, e.val_nll
                );
            }
        })?;
        let test_nll = evaluate_nll(&model, &te, 2, 2)?;
        let pr = predict(&model, &te, 2, 2)?;
        let rmse = mts3_ssm::train::horizon_rmse(&pr, &te, |_, v| f64::from(v));
        println!(
            "{name}: {} steps in {:.1} s, best epoch {}, test NLL {test_nll:.3}, test RMSE (normalized) {rmse:.4}",
            report.steps,
            start.elapsed().as_secs_f64(),
            report.best_epoch
        );
    }
    Ok(())
}
