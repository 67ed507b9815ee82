//! The two predict steps of MTS3, built from [`FactorizedTransition`] (docs/math.md §7–§8).
//!
//! * [`task_conditional_predict`], fast time scale (paper §4.1, the task-conditional marginal
//!   transition): `μ⁻ = A μ⁺ + b(a) + C μ_l`, `Σ⁻ = fact(A, Σ⁺) + fact(C, Σ_l) + diag(Q)`, where
//!   `N(μ_l, Σ_l)` is the task belief, a factorized belief of the same size.
//!   [`fast_predict`] is the same step with the task term `(C μ_l, fact(C, Σ_l))` computed once
//!   per window ([`TaskTerm`]); its backward is split into the input part, per step
//!   ([`fast_predict_backward_input`]), and the parameter part, once over all steps
//!   ([`fast_predict_backward_params`]), which is how a filter's backward stays fast.
//! * [`task_predict`], slow time scale (paper §4.2): `μ_l⁻ = X μ_l⁺ + Y μ_α`,
//!   `Σ_l⁻ = fact(X, Σ_l⁺) + fact(Y, diag σ_α) + diag(S)`, where `N(μ_α, diag σ_α)` is the
//!   abstract action (`2m`-dim diagonal Gaussian). [`task_predict_coupled`] adds the coupling to
//!   the level above, `+ C_up μ_up`, `+ fact(C_up, Σ_up)` (docs/math.md (M30)), and can leave out
//!   `fact(Y, diag σ_α)` (compat option 2, "drop the action covariance").
//!
//! Both are marginalisations of a linear Gaussian over an independent Gaussian input, so the
//! covariances add. Process noise is `2m`-dim (`[Q_u | Q_l]`, shared across the batch) and acts
//! on the two variance diagonals only; its gradient is summed over the batch.

use faer::Accum;

use crate::belief::{BeliefMut, BeliefRef, DiagRef};
use crate::error::{Result, check_len};
use crate::task_term::TaskTerm;
use crate::transition::{FactorizedTransition, TransitionGrad};
use mts3_kernels::Real;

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
    task_predict_coupled(post, action, true, None, noise, x, y, prior)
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
    task_predict_coupled_backward(
        post,
        action,
        true,
        None,
        x,
        y,
        grad_prior,
        grad_post,
        grad_action_mean,
        grad_action_var,
        None,
        grad_noise,
        grad_x,
        grad_y,
    )
}

/// Fast-scale predict with a precomputed task term: `μ⁻ = A μ⁺ + b(a) (+ C μ_l)`,
/// `Σ⁻ = fact(A, Σ⁺) (+ fact(C, Σ_l)) + diag(Q)`. `task = None` is the one-level (RKN) model.
/// Writes `prior`; no allocation.
pub fn fast_predict<T: Real>(
    post: BeliefRef<'_, T>,
    control: &[T],
    task: Option<&TaskTerm<T>>,
    noise: &[T],
    a: &FactorizedTransition<T>,
    prior: BeliefMut<'_, T>,
) -> Result<()> {
    let s = post.shape();
    check_len("transition latent size", a.m(), s.m)?;
    check_len("process noise (2m)", noise.len(), 2 * s.m)?;
    check_len("control term (B × 2m)", control.len(), s.mean_len())?;
    check_len("prior mean", prior.mean.len(), s.mean_len())?;
    check_len("prior covariance", prior.cov.len(), s.cov_len())?;
    prior.mean.copy_from_slice(control);
    a.forward_mean(post.mean, prior.mean, Accum::Add)?;
    a.forward_cov(post.cov, prior.cov, Accum::Replace)?;
    if let Some(term) = task {
        check_len(
            "task term (batch, m)",
            term.shape().mean_len(),
            s.mean_len(),
        )?;
        add_into(prior.mean, term.mean());
        add_into(prior.cov, term.cov());
    }
    add_noise(prior.cov, noise, s.m);
    Ok(())
}

/// The input part of [`fast_predict`]'s backward: **adds** into the gradients of the posterior,
/// the control term and the noise. The task term's gradient is `grad_prior` itself (it adds
/// linearly; see [`crate::task_term_backward_input`]); `∂L/∂A` is
/// [`fast_predict_backward_params`], once over all steps.
pub fn fast_predict_backward_input<T: Real>(
    a: &FactorizedTransition<T>,
    grad_prior: BeliefRef<'_, T>,
    grad_post: BeliefMut<'_, T>,
    grad_control: &mut [T],
    grad_noise: &mut [T],
) -> Result<()> {
    let s = grad_prior.shape();
    check_len("transition latent size", a.m(), s.m)?;
    check_len("process noise gradient (2m)", grad_noise.len(), 2 * s.m)?;
    check_len(
        "control gradient (B × 2m)",
        grad_control.len(),
        s.mean_len(),
    )?;
    add_into(grad_control, grad_prior.mean);
    a.backward_mean_input(grad_prior.mean, grad_post.mean)?;
    a.backward_cov_input(grad_prior.cov, grad_post.cov)?;
    noise_grad(grad_prior.cov, grad_noise, s.m);
    Ok(())
}

/// The parameter part of [`fast_predict`]'s backward: `∂L/∂A += …` for any number of rows at
/// once (every step of a sequence: the posteriors each predict read and the gradients of the
/// priors it wrote, `N × 2m` / `N × 3m`). Finish `grad_a` with [`TransitionGrad::finish`].
pub fn fast_predict_backward_params<T: Real>(
    a: &FactorizedTransition<T>,
    post: BeliefRef<'_, T>,
    grad_prior: BeliefRef<'_, T>,
    grad_a: &mut TransitionGrad<T>,
) -> Result<()> {
    grad_a.accumulate_mean(a, post.mean, grad_prior.mean)?;
    grad_a.accumulate_cov(a, post.cov, grad_prior.cov)
}

/// The coupling of a slow level to the level above (docs/math.md (M30), (M33)): `C_up` and the
/// upper level's task belief of the current upper window.
#[derive(Debug, Clone, Copy)]
pub struct UpperTask<'a, T> {
    /// The coupling transition `C_up`.
    pub c: &'a FactorizedTransition<T>,
    /// The upper level's task belief (`B` rows).
    pub task: BeliefRef<'a, T>,
}

/// Gradient buffers of an [`UpperTask`]: **added** into by [`task_predict_coupled_backward`].
#[derive(Debug)]
pub struct UpperTaskGrad<'a, T> {
    /// `∂L/∂C_up` accumulator.
    pub c: &'a mut TransitionGrad<T>,
    /// `∂L/∂(upper task belief)`.
    pub task: BeliefMut<'a, T>,
}

/// The abstract action of a slow predict (docs/math.md (M29)): the aggregated action
/// `N(μα, diag σα)` (`B × 2m`), the matrix `Y` that brings it in, and whether its covariance enters
/// (`covariance = false` is compat option 2).
#[derive(Debug, Clone, Copy)]
pub struct ActionTerm<'a, T> {
    /// The abstract-action matrix `Y`.
    pub y: &'a FactorizedTransition<T>,
    /// The abstract action (mean and variance, `B × 2m`).
    pub action: DiagRef<'a, T>,
    /// Whether `fact(Y, diag σα)` is added.
    pub covariance: bool,
}

/// Gradient buffers of an [`ActionTerm`]: **added** into by [`task_predict_general_backward`].
#[derive(Debug)]
pub struct ActionTermGrad<'a, T> {
    /// `∂L/∂Y` accumulator.
    pub y: &'a mut TransitionGrad<T>,
    /// `∂L/∂μα` (`B × 2m`).
    pub mean: &'a mut [T],
    /// `∂L/∂σα` (`B × 2m`; untouched without the covariance term).
    pub var: &'a mut [T],
}

/// Slow-scale task predict of a level with the coupling to the level above (docs/math.md (M30)):
/// `μ⁻ = X μ⁺ + Y μα (+ C_up μ_up)`, `Σ⁻ = fact(X, Σ⁺) [+ fact(Y, diag σα)] (+ fact(C_up, Σ_up))
/// + diag(S)`. `action_covariance = false` leaves `fact(Y, diag σα)` out (compat option 2).
/// Writes `prior`; no allocation.
pub fn task_predict_coupled<T: Real>(
    post: BeliefRef<'_, T>,
    action: DiagRef<'_, T>,
    action_covariance: bool,
    upper: Option<UpperTask<'_, T>>,
    noise: &[T],
    x: &FactorizedTransition<T>,
    y: &FactorizedTransition<T>,
    prior: BeliefMut<'_, T>,
) -> Result<()> {
    let action = ActionTerm {
        y,
        action,
        covariance: action_covariance,
    };
    task_predict_general(post, Some(action), upper, noise, x, prior)
}

/// The slow predict with an optional abstract action: [`task_predict_coupled`] when `action`
/// is given, and without it (the "no action abstraction" ablation of the paper's §6.3)
/// `μ⁻ = X μ⁺ (+ C_up μ_up)`, `Σ⁻ = fact(X, Σ⁺) (+ fact(C_up, Σ_up)) + diag(S)`: the task
/// transition sees no action at all. Writes `prior`; no allocation.
pub fn task_predict_general<T: Real>(
    post: BeliefRef<'_, T>,
    action: Option<ActionTerm<'_, T>>,
    upper: Option<UpperTask<'_, T>>,
    noise: &[T],
    x: &FactorizedTransition<T>,
    prior: BeliefMut<'_, T>,
) -> Result<()> {
    let s = post.shape();
    check_len("transition latent size", x.m(), s.m)?;
    check_len("process noise (2m)", noise.len(), 2 * s.m)?;
    check_len("prior mean", prior.mean.len(), s.mean_len())?;
    check_len("prior covariance", prior.cov.len(), s.cov_len())?;
    x.forward_mean(post.mean, prior.mean, Accum::Replace)?;
    x.forward_cov(post.cov, prior.cov, Accum::Replace)?;
    if let Some(act) = action {
        check_len("action transition latent size", act.y.m(), s.m)?;
        check_action(&act.action, s.mean_len())?;
        act.y
            .forward_mean(act.action.mean, prior.mean, Accum::Add)?;
        if act.covariance {
            act.y
                .forward_diag_cov(act.action.var, prior.cov, Accum::Add)?;
        }
    }
    if let Some(up) = upper {
        check_len("upper coupling latent size", up.c.m(), s.m)?;
        up.c.forward_mean(up.task.mean, prior.mean, Accum::Add)?;
        up.c.forward_cov(up.task.cov, prior.cov, Accum::Add)?;
    }
    add_noise(prior.cov, noise, s.m);
    Ok(())
}

/// Gradients of [`task_predict_coupled`]: **adds** into the gradients of the task posterior,
/// the abstract action (its variance only with `action_covariance`), the upper task and
/// `C_up` (`grad_upper`, needed exactly when `upper` is given), the noise and the `X`, `Y`
/// accumulators.
pub fn task_predict_coupled_backward<T: Real>(
    post: BeliefRef<'_, T>,
    action: DiagRef<'_, T>,
    action_covariance: bool,
    upper: Option<UpperTask<'_, T>>,
    x: &FactorizedTransition<T>,
    y: &FactorizedTransition<T>,
    grad_prior: BeliefRef<'_, T>,
    grad_post: BeliefMut<'_, T>,
    grad_action_mean: &mut [T],
    grad_action_var: &mut [T],
    grad_upper: Option<UpperTaskGrad<'_, T>>,
    grad_noise: &mut [T],
    grad_x: &mut TransitionGrad<T>,
    grad_y: &mut TransitionGrad<T>,
) -> Result<()> {
    let action = ActionTerm {
        y,
        action,
        covariance: action_covariance,
    };
    let grad_action = ActionTermGrad {
        y: grad_y,
        mean: grad_action_mean,
        var: grad_action_var,
    };
    task_predict_general_backward(
        post,
        Some((action, grad_action)),
        upper,
        x,
        grad_prior,
        grad_post,
        grad_upper,
        grad_noise,
        grad_x,
    )
}

/// Gradients of [`task_predict_general`]: **adds** into the gradients of the task posterior,
/// the abstract action and `Y` (when there is one: the action and its gradient buffers come
/// together), the upper task and `C_up` (`grad_upper`, needed exactly when `upper` is given),
/// the noise and the `X` accumulator.
pub fn task_predict_general_backward<T: Real>(
    post: BeliefRef<'_, T>,
    action: Option<(ActionTerm<'_, T>, ActionTermGrad<'_, T>)>,
    upper: Option<UpperTask<'_, T>>,
    x: &FactorizedTransition<T>,
    grad_prior: BeliefRef<'_, T>,
    grad_post: BeliefMut<'_, T>,
    grad_upper: Option<UpperTaskGrad<'_, T>>,
    grad_noise: &mut [T],
    grad_x: &mut TransitionGrad<T>,
) -> Result<()> {
    let s = post.shape();
    check_len("transition latent size", x.m(), s.m)?;
    check_len("process noise gradient (2m)", grad_noise.len(), 2 * s.m)?;
    check_len("prior gradient (mean)", grad_prior.mean.len(), s.mean_len())?;
    check_len("prior gradient (cov)", grad_prior.cov.len(), s.cov_len())?;
    x.backward_mean(post.mean, grad_prior.mean, grad_post.mean, grad_x)?;
    x.backward_cov(post.cov, grad_prior.cov, grad_post.cov, grad_x)?;
    if let Some((act, g)) = action {
        check_len("action transition latent size", act.y.m(), s.m)?;
        check_action(&act.action, s.mean_len())?;
        act.y
            .backward_mean(act.action.mean, grad_prior.mean, g.mean, g.y)?;
        if act.covariance {
            act.y
                .backward_diag_cov(act.action.var, grad_prior.cov, g.var, g.y)?;
        }
    }
    match (upper, grad_upper) {
        (Some(up), Some(g)) => {
            up.c.backward_mean(up.task.mean, grad_prior.mean, g.task.mean, g.c)?;
            up.c.backward_cov(up.task.cov, grad_prior.cov, g.task.cov, g.c)?;
        }
        (None, None) => {}
        _ => {
            return Err(crate::BeliefError::Shape {
                what: "upper task gradient (given exactly when the upper task is)",
                expected: usize::from(upper.is_some()),
                got: usize::from(upper.is_none()),
            });
        }
    }
    noise_grad(grad_prior.cov, grad_noise, s.m);
    Ok(())
}

fn check_action<T: Real>(action: &DiagRef<'_, T>, len: usize) -> Result<()> {
    check_len("abstract action mean (B × 2m)", action.mean.len(), len)?;
    check_len("abstract action variance (B × 2m)", action.var.len(), len)
}

fn add_into<T: Real>(dst: &mut [T], src: &[T]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d += *s;
    }
}
