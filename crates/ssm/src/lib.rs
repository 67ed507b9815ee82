//! The trainable N-level MTS3 world model (Shaj et al., NeurIPS 2023; docs/math.md §7–§15).
//!
//! * [`Mts3`]: the model — a fast time-scale SSM (level 0, per step) conditioned on the task
//!   belief of a slow time-scale SSM (level 1, per window of `H` steps), and optionally more
//!   levels above; one level is MTS3 without the slow scale (one linear transition; the RKN
//!   baseline of `mts3-baselines` has a locally linear one).
//! * [`FastFilter`], [`SlowFilter`]: each level's whole recurrence as one fused tape operation
//!   with a hand-written backward built from `mts3-belief`'s adjoints.
//! * [`ModelConfig`] / [`Compat`]: hyperparameters (defaults = the paper) and the public code's
//!   behaviours as named options; [`ModelConfig::from_preset`]: a dataset's settings (docs/math.md §16).
//! * [`StreamingFilter`]: the model online, one step at a time.
//!
//! MTS3 is a `mts3_train::Forecaster` ([`forecaster`]): `mts3-train` trains it (imputation
//! masks, validation model selection) and asks it the long-horizon question, as it does every
//! baseline of `mts3-baselines`.
//!
//! `docs/model.md` describes the design and its checks.
//!
//! # Example: train briefly, then predict an unobserved horizon
//!
//! ```
//! use mts3_data::Normalizer;
//! use mts3_ssm::{ModelConfig, Mts3};
//! use mts3_train::{TrainConfig, predict, train};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let sim = mts3_sim::preset("switching-lds")?.simulator;
//! let data = sim.simulate(8, 60, 0)?.to_dataset()?;      // 8 sequences of 60 steps
//! let data = Normalizer::fit(&data)?.normalize(&data)?;
//! let cfg = ModelConfig {
//!     obs_dim: data.obs_dim(),
//!     act_dim: data.act_dim(),
//!     latent: 4,
//!     strides: vec![15],                                   // two levels, H = 15
//!     encoder_hidden: 16, control_hidden: 16, abstract_hidden: 16, decoder_hidden: 16,
//!     ..ModelConfig::default()
//! }
//! .check()?;
//! let mut model = Mts3::<f32>::new(cfg, 0)?;
//! let tc = TrainConfig { epochs: 2, batch_size: 4, ..TrainConfig::default() };
//! let report = train(&mut model, &data, &data, &tc, |e| println!("epoch {}: {:.3}", e.epoch, e.val_nll))?;
//! assert_eq!(report.epochs.len(), 2);
//! // Observe two windows (30 steps), predict the other 30 under the logged actions.
//! let p = predict(&model, &data, 2, 1)?;
//! assert_eq!(p.context, 30);
//! assert!(p.var.iter().all(|v| *v > 0.0));
//! # Ok(())
//! # }
//! ```

pub mod config;
pub mod filter;
pub mod forecaster;
pub mod interop;
pub mod model;
pub mod stable;
pub mod stream;

pub use config::{CheckedModelConfig, Compat, CouplingInit, ModelConfig, StableProjection};
pub use filter::{
    ActionInputs, Divergence, FastFilter, FastFilterInputs, FastFilterOutputs, SlowFilter,
    SlowFilterInputs, SlowFilterOutputs, TaskInputs,
};
pub use model::{Mts3, SlowTrace, Trace};

pub use stream::{BeliefView, StepCost, StepPrediction, StreamingFilter};
