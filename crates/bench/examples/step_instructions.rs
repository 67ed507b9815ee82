//! Instruction counts of the benchmark's training step and prediction (Schunk setting, the
//! same model, data and masks as `benches/training.rs`) on one thread, for `valgrind --tool=
//! callgrind`, which counts instructions the same way whatever else the machine is doing: a
//! before/after figure that the wall-clock noise of a shared 2-core VM cannot blur.
//!
//! `step_instructions train N` takes one warm-up step, then `N` more; `predict N` one warm-up
//! prediction of 79 × 450 steps (150 observed), then `N` more; `horizon N` the same with
//! `predict_horizon`, which decodes only the rows it returns. The difference of the totals of
//! `N = 3` and `N = 1` is two calls' instructions (docs/PERFORMANCE.md):
//!
//! ```sh
//! cargo build --release -p mts3-bench --example step_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null target/release/examples/step_instructions train 1
//! ```

use mts3_ssm::Mts3;
use mts3_train::{TrainConfig, TrainStep, predict, predict_horizon};

#[path = "../benches/common/schunk_setting.rs"]
mod schunk_setting;
use schunk_setting::*;

fn main() {
    let mut args = std::env::args().skip(1);
    let what = args.next().unwrap_or_else(|| "train".into());
    let n: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(1);
    let model_config = config().check().expect("config");
    match what.as_str() {
        "train" => {
            let data = dataset(B, 1);
            let indices: Vec<usize> = (0..B).collect();
            let mut model = Mts3::<f32>::new(model_config, 0).expect("model");
            let tc = TrainConfig {
                threads: 1,
                batch_size: B,
                seed: 0,
                ..TrainConfig::default()
            };
            let mut step = TrainStep::new(&model, &tc).expect("train step");
            for _ in 0..=n {
                let loss = step.run(&mut model, &data, &indices, P_TASK).expect("step");
                assert!(loss.is_finite());
            }
        }
        "predict" => {
            let data = dataset(N_PREDICT, 2);
            let model = Mts3::<f32>::new(model_config, 0).expect("model");
            for _ in 0..=n {
                let p = predict(&model, &data, CONTEXT_WINDOWS, 1).expect("predict");
                assert_eq!(p.context, CONTEXT_WINDOWS * H);
            }
        }
        "horizon" => {
            let data = dataset(N_PREDICT, 2);
            let model = Mts3::<f32>::new(model_config, 0).expect("model");
            for _ in 0..=n {
                let p = predict_horizon(&model, &data, CONTEXT_WINDOWS * H, 1).expect("predict");
                assert_eq!(p.context, CONTEXT_WINDOWS * H);
            }
        }
        other => panic!("unknown mode {other}: train, predict or horizon"),
    }
}
