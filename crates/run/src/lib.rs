//! Runs of the `mts3` program and library: what it takes to train a model of the workspace on
//! logged trajectories and keep the result — every piece a run is made of, below the facade
//! crate `mts3` that re-exports it:
//!
//! * [`config`]: [`RunConfig`], the TOML run config (data, model of any kind, training, eval),
//!   checked once with the file, key and value at fault;
//! * [`splits`], [`channels`], [`data_record`]: the data of a run — CSV folders and NPZ files,
//!   train / validation / test splits, channel names and units, the data's SHA-256;
//! * [`network`]: [`ModelSpec`] → [`Network`], MTS3 or a baseline behind one `Forecaster`;
//! * [`checkpoint`]: a trained network and its normalizer in one safetensors [`Checkpoint`],
//!   and the resumable training state;
//! * [`run`], [`run_folder`]: [`Trainer`] / `run_training`, a run folder as a transaction (the
//!   lock, atomic writes, resume, `--force`);
//! * [`model`]: [`Model`], a loaded checkpoint that predicts in the data's units; [`filter`]:
//!   [`Filter`], the model online, one step at a time;
//! * [`eval`], [`long_horizon`]: long-horizon scores per horizon bin, and long open loops on
//!   fresh simulator data; behind the feature `plots`, [`report`]: a run's figures;
//! * [`progress`], [`warnings`]: what a run tells its caller; [`error`]: [`Error`].

pub mod atomic;
pub mod channels;
pub mod checkpoint;
pub mod config;
pub mod control;
pub mod curve;
pub mod data_record;
pub mod error;
pub mod eval;
pub mod filter;
pub mod long_horizon;
pub mod model;
pub mod network;
pub mod progress;
#[cfg(feature = "plots")]
pub mod report;
pub mod rollouts;
pub mod run;
pub mod run_folder;
pub mod splits;
pub mod warnings;

pub use checkpoint::{Checkpoint, DataDescription};
pub use config::RunConfig;
pub use error::{Error, Result};
pub use filter::{Filter, StepOutput};
pub use model::Model;
pub use network::{ModelSpec, Network};
pub use rollouts::{FilterRollout, Rollouts};
pub use run::{RunSummary, Trainer};
