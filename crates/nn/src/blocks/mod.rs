//! The building blocks the sequence models of the workspace share — MTS3 (`mts3-ssm`), the RKN
//! and HiP-RSSM baselines (`mts3-baselines`) and, packed for batch 1, MTS3's streaming step —
//! each a type with its own `forward` on the tape:
//!
//! * [`GaussianEncoder`]: an observation to a Gaussian (mean, variance) in latent space;
//! * [`ControlModel`]: an action to its additive effect on the latent state, `b(a)`;
//! * [`Decoder`]: a latent belief (mean, factorized covariance) to a Gaussian prediction of the
//!   observation.
//!
//! Every variance head is `softplus(x) + VAR_FLOOR` ([`VAR_FLOOR`], one value for all models).

mod control_model;
mod decoder;
mod gaussian_encoder;

pub use control_model::ControlModel;
pub use decoder::Decoder;
pub use gaussian_encoder::GaussianEncoder;

/// The floor added to every softplus variance head (the paper's `softplus + 1e-4`), so a
/// predicted variance is never below `1e-4` in normalized units.
pub const VAR_FLOOR: f64 = 1e-4;
