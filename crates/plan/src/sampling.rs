//! Seeded Gaussian candidates around a plan, clipped into the bounds.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::Bounds;

/// Fills `plans` (`K × H × A`) with `center + std ⊙ ε`, `ε ~ N(0, I)` drawn from `rng` in
/// order, each clipped into `bounds`; `center` and `std` are `H × A`.
pub(crate) fn sample_around(
    rng: &mut ChaCha8Rng,
    center: &[f32],
    std: &[f32],
    bounds: &Bounds,
    plans: &mut [f32],
) {
    for plan in plans.chunks_exact_mut(center.len()) {
        for ((v, &c), &s) in plan.iter_mut().zip(center).zip(std) {
            let z: f32 = rng.sample(StandardNormal);
            *v = c + s * z;
        }
        bounds.clip(plan);
    }
}
