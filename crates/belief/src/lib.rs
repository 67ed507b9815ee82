//! Factorized Gaussian belief algebra of MTS3 and the Recurrent Kalman Network (RKN).
//!
//! MTS3 (Shaj et al., *Multi Time Scale World Models*, NeurIPS 2023) infers a latent state
//! `z = [u; l]` of size `2m` (observed upper half, memory lower half, observation model
//! `H = [I, 0]`) at every time scale with closed-form Gaussian operations on a *factorized*
//! covariance: the three diagonals `σu = diag Σuu`, `σl = diag Σll`, `σs = diag Σul`, all other
//! entries zero. This crate implements those operations, batched (`B` rows, row-major
//! buffers), generic over `f32` and `f64`, each as a forward pass that writes into caller buffers
//! without allocating and a backward pass (vector–Jacobian product) that adds the gradient with
//! respect to every input, so that a training framework can use them as fused operations.
//!
//! | operation | equation (docs/math.md / paper) | forward | backward |
//! |---|---|---|---|
//! | block inverse | rule 1, app. A | [`block_inverse`] | [`block_inverse_backward`] |
//! | observation update | rule 2, app. A | [`observation_update`] | [`observation_update_backward`] |
//! | set (task) update | rule 3, §4.2 | [`set_update`] | [`set_update_backward`] |
//! | Bayesian aggregation | rule 4, §4.2 | [`bayesian_aggregation`] | [`bayesian_aggregation_backward`] |
//! | `fact(M, Σ)` and `M μ` | rule 5, app. A | [`FactorizedTransition`] | [`TransitionGrad`] |
//! | fast predict | §3, §4.1 | [`task_conditional_predict`] | [`task_conditional_predict_backward`] |
//! | fast predict, task term once per window | §3, §4.1 | [`TaskTerm`], [`fast_predict`] | [`task_term_backward_input`] / [`task_term_backward_params`], [`fast_predict_backward_input`] / [`fast_predict_backward_params`] |
//! | slow (task) predict | §4, §4.2 | [`task_predict`] | [`task_predict_backward`] |
//! | slow predict with upper coupling | §4–5 | [`task_predict_coupled`] | [`task_predict_coupled_backward`] |
//! | slow predict, optional abstract action (ablation §6.3) | §4–5 | [`task_predict_general`] | [`task_predict_general_backward`] |
//! | memoryless ablation (§6.3): `H = I`, diagonal covariance | §6.3 | [`diagonal_observation_update`], [`diagonal_set_update`], [`diagonal_projection`] | [`diagonal_observation_update_backward`], [`diagonal_set_update_backward`], [`diagonal_projection_backward`] |
//! | locally linear (RKN) predict | RKN §3.2, HiP-RSSM | [`mixed_transition_predict`] | [`mixed_transition_predict_backward`] |
//! | spectral radius of a transition, and the projections onto `ρ ≤ r` | `stable_transitions` | [`spectral_radius`], [`limit_spectral_radius`], [`clip_eigenvalues`] | — |
//! | batch-1 rows (streaming) | §2–5 | [`observation_update_row`], [`SetSums`], [`AggregationSums`], [`FastPredictTerm`], [`fast_predict_row`], [`task_predict_row`] (in two parts: [`task_predict_row_posterior`], [`task_predict_row_rest`]) over [`RowTransition`]s; the packed product [`RowProduct`] | — |
//!
//! Key equations (element-wise per latent dimension):
//!
//! ```text
//! observation update:  q_u = σu/(σu + r),  q_l = σs/(σu + r),  e = w − μu
//!                      μu += q_u e,  μl += q_l e,  σu ← (1 − q_u)σu,  σs ← (1 − q_u)σs,
//!                      σl ← σl − q_l σs
//! set update:          S = Σ 1/ν_n,  v = Σ (β_n − μu)/ν_n,  g = 1/(1 + σu S)
//!                      μu += σu g v,  μl += σs g v,  σu ← σu g,  σs ← σs g,  σl ← σl − σs² S g
//! aggregation:         σα = 1/(1/σ0 + Σ 1/ρ_n),  μα = μ0 + σα Σ (α_n − μ0)/ρ_n
//! fact(M, Σ):          u = (M11∘M11)σu + 2(M11∘M12)σs + (M12∘M12)σl   (and l, s alike)
//! ```
//!
//! The derivations of every backward pass are in `docs/math.md`; the property tests in
//! `tests/` check each operation against dense `faer` references and finite differences.
//!
//! # Example: filtering a short sequence
//!
//! A one-dimensional (`m = 1`) random walk observed through noise, with two missing steps:
//! observation update, then predict with `A = I`, no control and no task.
//!
//! ```
//! use mts3_belief::{Belief, FactorizedTransition, observation_update, task_conditional_predict};
//!
//! # fn main() -> Result<(), mts3_belief::BeliefError> {
//! let m = 1;
//! let a = FactorizedTransition::<f64>::identity(m)?;
//! let no_task = FactorizedTransition::<f64>::block_scaled(m, [0.0; 4])?;
//! let task = Belief::<f64>::isotropic(1, m, 0.0, 1.0, 0.0)?; // ignored: C = 0
//! let noise = [0.01, 0.01]; // Q_u, Q_l
//! let control = [0.0, 0.0];
//!
//! let mut prior = Belief::<f64>::isotropic(1, m, 0.0, 10.0, 0.0)?;
//! let mut post = Belief::zeros(prior.shape());
//! let observations = [0.9, 1.1, f64::NAN, f64::NAN, 1.0];
//! for &w in &observations {
//!     let observed = [w.is_finite()];
//!     let w = [if w.is_finite() { w } else { 0.0 }];
//!     observation_update(prior.view(), &w, &[0.1], Some(&observed), post.view_mut())?;
//!     task_conditional_predict(post.view(), &control, task.view(), &noise, &a, &no_task,
//!                              prior.view_mut())?;
//! }
//! // The filter's mean is near the observations, and its variance shrank from the initial 10.
//! assert!((post.mean()[0] - 1.0).abs() < 0.1);
//! assert!(post.cov()[0] < 0.1);
//! post.view().validate()?;
//! # Ok(())
//! # }
//! ```

mod aggregation;
mod belief;
mod block_inverse;
mod diagonal;
mod error;
mod locally_linear;
mod observation_update;
mod predict;
mod row;
mod row_product;
mod set_update;
mod stability;
mod task_term;
pub mod transition;

pub use aggregation::{bayesian_aggregation, bayesian_aggregation_backward};
pub use belief::{
    Belief, BeliefMut, BeliefRef, BeliefRow, BeliefShape, DiagGaussian, DiagMut, DiagRef,
    check_finite, check_variances,
};
pub use block_inverse::{block_inverse, block_inverse_backward};
pub use diagonal::{
    diagonal_observation_update, diagonal_observation_update_backward, diagonal_projection,
    diagonal_projection_backward, diagonal_set_update, diagonal_set_update_backward,
};
pub use error::{BeliefError, Result};
pub use locally_linear::{
    MixedGrads, MixedShape, mixed_transition_predict, mixed_transition_predict_backward,
};
pub use observation_update::{observation_update, observation_update_backward};
pub use predict::{
    ActionTerm, ActionTermGrad, UpperTask, UpperTaskGrad, fast_predict,
    fast_predict_backward_input, fast_predict_backward_params, task_conditional_predict,
    task_conditional_predict_backward, task_predict, task_predict_backward, task_predict_coupled,
    task_predict_coupled_backward, task_predict_general, task_predict_general_backward,
};
pub use row::{
    AggregationSums, FastPredictTerm, RowTransition, SetSums, fast_predict_row,
    observation_update_row, task_predict_row, task_predict_row_posterior, task_predict_row_rest,
};
pub use row_product::RowProduct;
pub use set_update::{set_update, set_update_backward, set_update_precision_form};
pub use stability::{
    STABLE_RADIUS, clip_eigenvalues, clip_factorized_transition, covariance_map_radius,
    limit_factorized_transition, limit_spectral_norm, limit_spectral_radius, spectral_norm,
    spectral_radius,
};
pub use task_term::{TaskTerm, task_term_backward_input, task_term_backward_params};
pub use transition::{FactorizedTransition, TransitionGrad};
