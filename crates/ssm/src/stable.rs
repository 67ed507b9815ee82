//! `stable_transitions` (not in the paper): the projection that keeps a transition's open loop
//! bounded for any horizon, applied to the fast `A` and every slow `X` after initialisation and
//! after every optimiser step ([`crate::Mts3::limit_transitions`]).

use crate::StableProjection;
use mts3_kernels::Real;
use mts3_train::Result;

/// The radius below which `stable_transitions` holds every transition's mean map (and its
/// square for the covariance map): the workspace's one [`mts3_belief::STABLE_RADIUS`].
pub use mts3_belief::STABLE_RADIUS;

/// Rescales the transition `matrix` (row-major `2m × 2m`) in place so that its open loop is
/// stable by construction: the mean map `μ ↦ M μ` has spectral radius at most
/// [`STABLE_RADIUS`] `= r`, and so has the covariance map, squared: `ρ(W) ≤ r²` where
/// `W = W(M)` is the factorized propagation (`fact(M, Σ) = cov · W`, docs/math.md (M16)),
/// restricted to `[σu | σl]` when `memory = false` (the ablation projects `σs` to 0 after each
/// predict).
///
/// Why both: the factorized covariance keeps only the diagonal of each block of `M Σ Mᵀ`, and
/// that projection can grow where `M` does not. `M = diag(B, B)` with `B = [[1, 1], [−1, −0.9]]`
/// over two latent indices has `ρ(M) ≈ 0.32`, but its variances follow `B ∘ B`, of radius ≈ 1.9:
/// the mean forgets while the variance overflows (`crates/ssm/tests/long_rollout.rs`). Among
/// 20 000 random 4 × 4 matrices rescaled to `ρ(M) = 1`, `ρ(W)` reached 18. `W(sM) = s² W(M)`,
/// so one factor `s = min(r / ρ(M), r / √ρ(W))` bounds both.
///
/// `projection` says how the mean map is brought inside the bound: by that factor too
/// ([`StableProjection::Rescale`]), or by moving only its eigenvalues outside the circle
/// ([`StableProjection::ClipEigenvalues`]); the covariance map, where it still exceeds `r²`,
/// by the common factor in both.
///
/// # Errors
/// [`ModelError::Belief`](mts3_train::ModelError::Belief) for a non-finite entry or a matrix of another size.
pub fn limit_transition<T: Real>(
    matrix: &mut [T],
    m: usize,
    memory: bool,
    projection: StableProjection,
) -> Result<()> {
    match projection {
        StableProjection::Rescale => {
            mts3_belief::limit_factorized_transition(matrix, m, !memory, STABLE_RADIUS)?;
        }
        StableProjection::ClipEigenvalues => {
            mts3_belief::clip_factorized_transition(matrix, m, !memory, STABLE_RADIUS)?;
        }
    }
    Ok(())
}
