//! The paper's baselines (Shaj et al., NeurIPS 2023, §5 and appendix E), each a
//! [`mts3_ssm::Forecaster`] trained by the same trainer as MTS3 and asked the same long-horizon
//! question (`mts3_ssm::predict`).
//!
//! Every baseline is configured like MTS3 — an unchecked config, `check()`, a checked config —
//! and names a window `H` ([`mts3_ssm::Forecaster::window`]): the unit of its imputation masks
//! and of the evaluation context, so that models compared are trained and scored alike.

pub mod rkn;
pub mod window;

pub use rkn::{CheckedRknConfig, HipRssm, HipRssmConfig, Rkn, RknConfig};
pub use window::Window;
