//! MTS3, the Multi Time Scale State Space world model (Shaj et al., NeurIPS 2023), in Rust.
//!
//! This crate is the one dependency a user adds: it re-exports the workspace's crates and adds
//! run configurations, checkpoints, a streaming filter, plots and the `mts3` program.

pub mod atomic;
pub mod checkpoint;
pub mod cli;
pub mod config;
pub mod demo;
pub mod error;
pub mod eval;
pub mod filter;
pub mod model;
pub mod plot;
pub mod report;
pub mod reproduce;
pub mod run;
pub mod splits;

pub use checkpoint::{Checkpoint, DataDescription};
pub use config::RunConfig;
pub use error::{Error, Result};
pub use filter::{Filter, StepOutput};
pub use model::{Forecast, Model};
pub use run::{RunSummary, Trainer};

pub use mts3_belief as belief;
pub use mts3_data as data;
pub use mts3_nn as nn;
pub use mts3_sim as sim;
pub use mts3_ssm as ssm;
