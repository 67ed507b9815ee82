//! The two predict steps of MTS3, built from [`FactorizedTransition`] (SPEC §3–4).
//!
//! * [`task_conditional_predict`], fast time scale (paper §4.1, the task-conditional marginal
//!   transition): `μ⁻ = A μ⁺ + b(a) + C μ_l`, `Σ⁻ = fact(A, Σ⁺) + fact(C, Σ_l) + diag(Q)`, where
//!   `N(μ_l, Σ_l)` is the task belief, a factorized belief of the same size.
//! * [`task_predict`], slow time scale (paper §4.2): `μ_l⁻ = X μ_l⁺ + Y μ_α`,
//!   `Σ_l⁻ = fact(X, Σ_l⁺) + fact(Y, diag σ_α) + diag(S)`, where `N(μ_α, diag σ_α)` is the
//!   abstract action (`2m`-dim diagonal Gaussian).
//!
//! Both are marginalisations of a linear Gaussian over an independent Gaussian input, so the
//! covariances add. Process noise is `2m`-dim (`[Q_u | Q_l]`, shared across the batch) and acts
//! on the two variance diagonals only; its gradient is summed over the batch.

use faer::Accum;

use crate::Real;
use crate::belief::{BeliefMut, BeliefRef, DiagRef};
use crate::error::{Result, check_len};
use crate::transition::{FactorizedTransition, TransitionGrad};

fn add_noise<T: Real>(cov: &mut [T], noise: &[T], m: usize) {
    for row in cov.chunks_exact_mut(3 * m) {
        for (c, q) in row[..2 * m].iter_mut().zip(noise) {
            *c += *q;
        }
    }
}

fn noise_grad<T: Real>(grad_cov: &[T], grad_noise: &mut [T], m: usize) {
    for row in grad_cov.chunks_exact(3 * m) {
        for (g, q) in grad_noise.iter_mut().zip(&row[..2 * m]) {
            *g += *q;
        }
    }
}

fn check_common<T: Real>(
    post: &BeliefRef<'_, T>,
    a: &FactorizedTransition<T>,
    c: &FactorizedTransition<T>,
    noise: &[T],
) -> Result<()> {
    let m = post.shape().m;
    check_len("transition latent size", a.m(), m)?;
    check_len("input transition latent size", c.m(), m)?;
    check_len("process noise (2m)", noise.len(), 2 * m)
}

/// Fast-scale predict: writes the prior of the next step into `prior` from the posterior `post`,
/// the control term `control` (`B × 2m`, the output `b(a_t)` of the control model), the task
/// belief `task`, process noise `noise` (`2m`) and transitions `a` (A) and `c` (C). No allocation.
pub fn task_conditional_predict<T: Real>(
    post: BeliefRef<'_, T>,
    control: &[T],
    task: BeliefRef<'_, T>,
    noise: &[T],
    a: &FactorizedTransition<T>,
    c: &FactorizedTransition<T>,
    prior: BeliefMut<'_, T>,
) -> Result<()> {
    check_common(&post, a, c, noise)?;
    let s = post.shape();
    check_len("control term (B × 2m)", control.len(), s.mean_len())?;
    check_len("task belief mean", task.mean.len(), s.mean_len())?;
    check_len("task belief covariance", task.cov.len(), s.cov_len())?;
    check_len("prior mean", prior.mean.len(), s.mean_len())?;
    check_len("prior covariance", prior.cov.len(), s.cov_len())?;
    prior.mean.copy_from_slice(control);
    a.forward_mean(post.mean, prior.mean, Accum::Add)?;
    c.forward_mean(task.mean, prior.mean, Accum::Add)?;
    a.forward_cov(post.cov, prior.cov, Accum::Replace)?;
    c.forward_cov(task.cov, prior.cov, Accum::Add)?;
    add_noise(prior.cov, noise, s.m);
    Ok(())
}

/// Gradients of [`task_conditional_predict`]: **adds** into the gradients of the posterior, the
/// control term, the task belief, the process noise, and the two transitions' accumulators.
pub fn task_conditional_predict_backward<T: Real>(
    post: BeliefRef<'_, T>,
    task: BeliefRef<'_, T>,
    a: &FactorizedTransition<T>,
    c: &FactorizedTransition<T>,
    grad_prior: BeliefRef<'_, T>,
    grad_post: BeliefMut<'_, T>,
    grad_control: &mut [T],
    grad_task: BeliefMut<'_, T>,
    grad_noise: &mut [T],
    grad_a: &mut TransitionGrad<T>,
    grad_c: &mut TransitionGrad<T>,
) -> Result<()> {
    let s = post.shape();
    check_common(&post, a, c, grad_noise)?;
    check_len(
        "control gradient (B × 2m)",
        grad_control.len(),
        s.mean_len(),
    )?;
    check_len("task belief mean", task.mean.len(), s.mean_len())?;
    check_len("task belief covariance", task.cov.len(), s.cov_len())?;
    check_len("prior gradient (mean)", grad_prior.mean.len(), s.mean_len())?;
    check_len("prior gradient (cov)", grad_prior.cov.len(), s.cov_len())?;
    for (g, h) in grad_control.iter_mut().zip(grad_prior.mean) {
        *g += *h;
    }
    a.backward_mean(post.mean, grad_prior.mean, grad_post.mean, grad_a)?;
    c.backward_mean(task.mean, grad_prior.mean, grad_task.mean, grad_c)?;
    a.backward_cov(post.cov, grad_prior.cov, grad_post.cov, grad_a)?;
    c.backward_cov(task.cov, grad_prior.cov, grad_task.cov, grad_c)?;
    noise_grad(grad_prior.cov, grad_noise, s.m);
    Ok(())
}

/// Slow-scale task predict: writes the next window's task prior into `prior` from the task
/// posterior `post`, the abstract action `action` (`B × 2m` mean and variance), task process
/// noise `noise` (`2m`) and transitions `x` (X) and `y` (Y). No allocation.
pub fn task_predict<T: Real>(
    post: BeliefRef<'_, T>,
    action: DiagRef<'_, T>,
    noise: &[T],
    x: &FactorizedTransition<T>,
    y: &FactorizedTransition<T>,
    prior: BeliefMut<'_, T>,
) -> Result<()> {
    check_common(&post, x, y, noise)?;
    let s = post.shape();
    check_len(
        "abstract action mean (B × 2m)",
        action.mean.len(),
        s.mean_len(),
    )?;
    check_len(
        "abstract action variance (B × 2m)",
        action.var.len(),
        s.mean_len(),
    )?;
    check_len("prior mean", prior.mean.len(), s.mean_len())?;
    check_len("prior covariance", prior.cov.len(), s.cov_len())?;
    x.forward_mean(post.mean, prior.mean, Accum::Replace)?;
    y.forward_mean(action.mean, prior.mean, Accum::Add)?;
    x.forward_cov(post.cov, prior.cov, Accum::Replace)?;
    y.forward_diag_cov(action.var, prior.cov, Accum::Add)?;
    add_noise(prior.cov, noise, s.m);
    Ok(())
}

/// Gradients of [`task_predict`]: **adds** into the gradients of the task posterior, the
/// abstract action (mean and variance), the noise, and the two transitions' accumulators.
pub fn task_predict_backward<T: Real>(
    post: BeliefRef<'_, T>,
    action: DiagRef<'_, T>,
    x: &FactorizedTransition<T>,
    y: &FactorizedTransition<T>,
    grad_prior: BeliefRef<'_, T>,
    grad_post: BeliefMut<'_, T>,
    grad_action_mean: &mut [T],
    grad_action_var: &mut [T],
    grad_noise: &mut [T],
    grad_x: &mut TransitionGrad<T>,
    grad_y: &mut TransitionGrad<T>,
) -> Result<()> {
    let s = post.shape();
    check_common(&post, x, y, grad_noise)?;
    check_len(
        "abstract action mean (B × 2m)",
        action.mean.len(),
        s.mean_len(),
    )?;
    check_len(
        "abstract action variance (B × 2m)",
        action.var.len(),
        s.mean_len(),
    )?;
    check_len("prior gradient (mean)", grad_prior.mean.len(), s.mean_len())?;
    check_len("prior gradient (cov)", grad_prior.cov.len(), s.cov_len())?;
    x.backward_mean(post.mean, grad_prior.mean, grad_post.mean, grad_x)?;
    y.backward_mean(action.mean, grad_prior.mean, grad_action_mean, grad_y)?;
    x.backward_cov(post.cov, grad_prior.cov, grad_post.cov, grad_x)?;
    y.backward_diag_cov(action.var, grad_prior.cov, grad_action_var, grad_y)?;
    noise_grad(grad_prior.cov, grad_noise, s.m);
    Ok(())
}
