//! The trainer, in three rooms that only make sense together:
//!
//! * [`step`]: [`TrainStep`], one optimisation step — the batch split across worker threads and
//!   micro-batches sized from the L2 cache ([`micro_batch_rows`]), gradient clip, Adam;
//! * [`epochs`]: the epoch loop — [`Training`] one epoch at a time with validation model
//!   selection, patience and the time budget; [`train`] and [`train_with`] drive it;
//! * [`state`]: [`TrainState`] and [`TrainProgress`], what a stopped run saves to continue with
//!   bit-identical results.

pub mod epochs;
pub mod state;
pub mod step;

pub use epochs::{EpochLog, StopReason, TrainReport, Training, train, train_with};
pub use state::{TrainProgress, TrainState};
pub use step::{TrainStep, accumulate_gradient, apply_update, micro_batch_rows};
