//! [`Decoder`]: a latent belief to a Gaussian prediction of the observation.

use super::VAR_FLOOR;
use crate::{Linear, ParamStore, Result, Tape, Var};
use mts3_kernels::Real;

/// Decoder of a latent belief: a mean MLP on the latent mean `μ` (`2m`) and a variance MLP on
/// the factorized covariance `[σu, σl, σs]` (`3m`), each Linear → ReLU → Linear, the variance
/// `softplus + VAR_FLOOR`.
#[derive(Debug, Clone)]
pub struct Decoder {
    /// Mean hidden layer (`2m → hidden`).
    pub mean_hidden: Linear,
    /// Mean output (`hidden → D`).
    pub mean_out: Linear,
    /// Variance hidden layer (`3m → hidden`).
    pub var_hidden: Linear,
    /// Variance output (`hidden → D`, softplus + `VAR_FLOOR`).
    pub var_out: Linear,
}

impl Decoder {
    /// The prediction `(mean, variance)` (`N × D` each) of the beliefs `(mean, cov)`
    /// (`N × 2m`, `N × 3m`).
    pub fn forward<T: Real>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        (mean, cov): (Var, Var),
    ) -> Result<(Var, Var)> {
        let hm = self.mean_hidden.forward_relu(tape, store, mean)?;
        let pred_mean = self.mean_out.forward(tape, store, hm)?;
        let hv = self.var_hidden.forward_relu(tape, store, cov)?;
        let pv = self.var_out.forward(tape, store, hv)?;
        let pred_var = tape.softplus(pv, VAR_FLOOR)?;
        Ok((pred_mean, pred_var))
    }
}
