//! Training and forecasting for any sequence model of the workspace — MTS3 (`mts3-ssm`) and
//! the paper's baselines (`mts3-baselines`) alike. It knows no model: a model implements
//! [`Forecaster`], and everything here works through that contract.
//!
//! * [`forecaster`]: [`Forecaster`], what the trainer, the prediction protocol and the program
//!   ask of a model, and [`SeqBatch`] (`batch`), the batch a forecaster reads;
//! * [`config`]: [`TrainConfig`], the hyperparameters (defaults the paper's);
//! * [`trainer`]: [`TrainStep`], one optimisation step (threads, micro-batches sized from the L2
//!   cache: [`micro_batch_rows`], gradient clip, Adam); [`Training`], the epoch loop with
//!   validation model selection, patience and the time budget ([`train`], [`train_with`]);
//!   [`TrainState`], what a stopped run saves to continue with bit-identical results (the
//!   `mts3` program's run folders write it as a safetensors file);
//! * [`loss`]: [`GaussianNll`], the training loss as a fused tape op;
//! * [`predict`](mod@predict): the long-horizon protocol — [`predict()`] → a [`Forecast`]
//!   scored by `mts3-metrics` — and the bounds every open-loop prediction is held to;
//! * [`rollout`]: the bounds every open-loop prediction is held to, and their check;
//! * [`presets`]: the per-dataset settings (window, sequence length, context, batch, epochs);
//! * [`bounds`]: sizes checked before anything is allocated;
//! * [`error`]: [`ModelError`], the one error of a model and of its training.
//!
//! Every random draw comes from [`TrainConfig::seed`].

pub mod batch;
pub mod bounds;
pub mod config;
pub mod error;
pub mod forecaster;
pub mod loss;
pub mod predict;
pub mod presets;
pub mod rollout;
pub mod trainer;

pub use batch::SeqBatch;
pub use config::{TrainConfig, duration_words};
pub use error::{ModelError, Result};
pub use forecaster::Forecaster;
pub use loss::{GaussianNll, gaussian_nll_loss};
pub use mts3_metrics::Forecast;
pub use predict::{
    check_prediction_memory, evaluate_nll, evaluate_validation, predict, predict_for_scoring,
    predict_horizon, predict_steps, prediction_bytes,
};
pub use presets::{PRESETS, Preset, preset};
pub use trainer::{
    EpochLog, StopReason, TrainProgress, TrainReport, TrainState, TrainStep, Training,
    accumulate_gradient, apply_update, micro_batch_rows, train, train_with,
};
