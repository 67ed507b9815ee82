//! MTS3, the Multi Time Scale State Space world model (Shaj et al., NeurIPS 2023), in Rust.
//!
//! This crate is the one dependency a user adds: it re-exports the workspace's crates
//! ([`kernels`], [`belief`], [`nn`], [`data`], [`sim`], [`metrics`], [`train`], [`ssm`],
//! [`baselines`], and the rooms of a run from `mts3-run`) and holds the small user API on top:
//!
//! * [`RunConfig`] (TOML, [`config`]), [`Trainer`] and run folders ([`run`]): train with model
//!   selection on validation data, score on test data, resume exactly;
//! * [`Model`]: a trained network with its normalizer, saved as one [`Checkpoint`] file;
//!   [`Model::predict`] forecasts in the data's units; [`Filter`] runs it online, one step at a
//!   time;
//! * [`eval`]: long-horizon scores; [`long_horizon`]: long open loops (two windows observed, a
//!   hundred predicted) on fresh simulator data, with diagnostics of why a model loses there;
//! * with the default feature `plots`: `plot` and `report` (figures), `demo`, `compare` and
//!   `reproduce` (the `mts3 demo` and `cargo xtask reproduce` experiments).
//!
//! The `mts3` program is the crate `mts3-cli`.
//!
//! # Example: train briefly, forecast, filter online
//!
//! ```
//! use mts3::{Model, RunConfig, Trainer};
//!
//! # fn main() -> mts3::Result<()> {
//! let mut cfg = RunConfig::from_preset("switching-lds", None)?;
//! // A tiny model and data so that the example runs in a second.
//! cfg.data.trajectories = 10;
//! cfg.data.trajectory_steps = 200;
//! cfg.data.seq_len = 60;
//! let m = cfg.mts3_mut()?; // the `[model]` section of kind "mts3"
//! m.latent = 4;
//! m.strides = vec![15];
//! (m.encoder_hidden, m.control_hidden) = (8, 8);
//! (m.abstract_hidden, m.decoder_hidden) = (8, 8);
//! (cfg.train.epochs, cfg.train.batch_size) = (2, 8);
//! let dir = std::env::temp_dir().join(format!("mts3-doc-{}", std::process::id()));
//! let run = Trainer::new(cfg).out_dir(&dir).no_plots().train()?;
//! assert_eq!(run.report.epochs.len(), 2);
//!
//! let model = Model::load(&dir.join("checkpoint.safetensors"))?;
//! // Observe 20 steps of a test sequence, forecast under its 60 logged actions.
//! let (_, test) = run.tested()?;
//! let (obs, act) = (test.sequence_obs(0), test.sequence_act(0));
//! let f = model.predict(&obs[..20 * model.obs_dim()], act, 1)?;
//! assert_eq!(f.layout.steps(), 41); // o_20 … o_60
//!
//! let mut filter = model.filter()?;
//! filter.push_actions(&act[..15 * model.act_dim()])?; // the first window's plan
//! let p = filter.step(Some(&obs[..model.obs_dim()]))?; // o_0 in, prediction of o_1 out
//! assert!(p.var.iter().all(|v| *v > 0.0));
//! # std::fs::remove_dir_all(&dir).ok();
//! # Ok(())
//! # }
//! ```

pub use mts3_metrics::Forecast;
pub use mts3_run::{
    Checkpoint, DataDescription, Error, Filter, FilterRollout, Model, ModelSpec, Network, Result,
    Rollouts, RunConfig, RunSummary, StepOutput, Trainer,
};

// The rooms of a run, at the paths users and the program know them by (`mts3::config`, …).
#[cfg(feature = "plots")]
pub use mts3_run::report;
pub use mts3_run::{
    atomic, channels, checkpoint, config, control, data_record, error, eval, filter, long_horizon,
    model, network, progress, rollouts, run, run_folder, splits, warnings,
};

// Figures and experiments.
#[cfg(feature = "plots")]
pub use mts3_plots as plot;
#[cfg(feature = "plots")]
pub use mts3_reproduce as reproduce;
#[cfg(feature = "plots")]
pub use mts3_reproduce::{compare, demo};

// The workspace's crates.
pub use mts3_baselines as baselines;
pub use mts3_belief as belief;
pub use mts3_data as data;
pub use mts3_kernels as kernels;
pub use mts3_metrics as metrics;
pub use mts3_nn as nn;
pub use mts3_plan as plan;
pub use mts3_sim as sim;
pub use mts3_ssm as ssm;
pub use mts3_train as train;

// The README's Rust example is compiled as a doctest, so it stays true.
#[cfg(doctest)]
#[doc = include_str!("../../../README.md")]
struct ReadmeDoctests;
