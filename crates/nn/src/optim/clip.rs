//! Gradient-norm clipping, as `torch.nn.utils.clip_grad_norm_`.

use crate::error::{NnError, Result};
use crate::params::ParamStore;
use mts3_kernels::Real;

/// Scales all gradients by `max_norm / (‖g‖ + 1e-6)` when the global 2-norm ‖g‖ exceeds
/// `max_norm`; returns ‖g‖ before clipping. A non-finite norm is an error (nothing is changed).
pub fn clip_grad_norm<T: Real>(store: &mut ParamStore<T>, max_norm: f64) -> Result<f64> {
    if !(max_norm.is_finite() && max_norm > 0.0) {
        return Err(NnError::InvalidHyper {
            name: "max_norm",
            reason: "must be positive and finite".into(),
        });
    }
    // Accumulate in f64: millions of squared f32 terms lose digits otherwise.
    let mut sq = 0.0_f64;
    for id in store.ids() {
        sq += store
            .grad(id)?
            .as_slice()
            .iter()
            .map(|g| g.to_f64() * g.to_f64())
            .sum::<f64>();
    }
    let norm = sq.sqrt();
    if !norm.is_finite() {
        return Err(NnError::NonFinite {
            what: "gradient norm",
        });
    }
    if norm > max_norm {
        let s = T::from_f64(max_norm / (norm + 1e-6));
        for g in store.grads_mut() {
            g.as_mut_slice().iter_mut().for_each(|v| *v *= s);
        }
    }
    Ok(norm)
}
