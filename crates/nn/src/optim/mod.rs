//! Optimizers and gradient clipping, updating a [`crate::ParamStore`] in place.

mod adam;
mod clip;
mod sgd;

pub use adam::{Adam, AdamConfig, ValidAdamConfig};
pub use clip::clip_grad_norm;
pub use sgd::{Sgd, SgdConfig, ValidSgdConfig};
