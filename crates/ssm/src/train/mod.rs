//! Training (docs/math.md §12–§13), in four rooms:
//!
//! * [`config`]: [`TrainConfig`], the hyperparameters (defaults the paper's);
//! * [`step`]: [`TrainStep`], one optimisation step — the batch split across worker threads and
//!   micro-batches sized from the L2 cache ([`micro_batch_rows`]), gradient clip, Adam;
//! * [`epochs`]: the epoch loop — [`Training`] one epoch at a time with validation model selection,
//!   patience and the time budget; [`train`] and [`train_with`] drive it;
//! * [`state`]: [`TrainState`] and [`TrainProgress`], what a stopped run saves to continue with
//!   bit-identical results (the `mts3` crate's `checkpoint` module writes it as a safetensors
//!   file).
//!
//! The validation score and the long-horizon protocol are in [`crate::predict`](mod@crate::predict). Every random
//! draw comes from [`TrainConfig::seed`].

pub mod config;
pub mod epochs;
pub mod state;
pub mod step;

pub use config::{TrainConfig, duration_words};
pub use epochs::{EpochLog, TrainReport, Training, train, train_with};
pub use state::{TrainProgress, TrainState};
pub use step::{TrainStep, micro_batch_rows};

#[cfg(test)]
mod tests;
