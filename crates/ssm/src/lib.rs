//! The trainable N-level MTS3 world model (Shaj et al., NeurIPS 2023; SPEC §3–7).
//!
//! * [`Mts3`]: the model — a fast time-scale SSM (level 0, per step) conditioned on the task
//!   belief of a slow time-scale SSM (level 1, per window of `H` steps), and optionally more
//!   levels above; one level is the action-conditional RKN.
//! * [`FastFilter`], [`SlowFilter`]: each level's whole recurrence as one fused tape operation
//!   with a hand-written backward built from `mts3-belief`'s adjoints.
//! * [`ModelConfig`] / [`Compat`]: hyperparameters (defaults = the paper) and the public code's
//!   behaviours as named options.
//! * [`metrics`]: RMSE, NLL, calibration and CRPS of multi-step predictions.

pub mod config;
pub mod error;
pub mod filter;
pub mod loss;
pub mod metrics;
pub mod model;
pub mod presets;
pub mod public;
pub mod scalar;
pub mod train;

pub use config::{CheckedModelConfig, Compat, CouplingInit, ModelConfig};
pub use error::{Result, SsmError};
pub use filter::{FastFilter, SlowFilter};
pub use loss::GaussianNll;
pub use model::{Mts3, SeqBatch, SlowTrace, Trace};
pub use presets::{PRESETS, Preset, preset};
pub use scalar::Scalar;
pub use train::{
    EpochLog, Prediction, TrainConfig, TrainReport, Trainer, evaluate_nll, predict, train,
};
