//! Bayesian aggregation of a set into one diagonal Gaussian: the abstract action
//! (SPEC §2 rule 4; paper §4.2, following Volpp et al. 2021).
//!
//! A diagonal prior `N(μ0, σ0)` (paper and public code: `N(0, 1)`) and set elements `α_n` with
//! variances `ρ_n`, each an independent noisy view of one latent variable, give
//!
//! ```text
//! σα = 1/(1/σ0 + Σ_n 1/ρ_n)        μα = μ0 + σα Σ_n (α_n − μ0)/ρ_n
//! ```
//!
//! Layout: `prior` is `B × n`, `elems` and `elem_var` are `B × N × n`, `mask` is `B × N`
//! (`false` leaves an element out; a fully masked row returns the prior).

use crate::Real;
use crate::belief::{DiagMut, DiagRef};
use crate::error::{BeliefError, Result, check_len, check_positive};

fn check_args<T: Real>(
    prior: &DiagRef<'_, T>,
    elems: &[T],
    elem_var: &[T],
    mask: Option<&[bool]>,
    batch: usize,
) -> Result<(usize, usize)> {
    check_positive("batch", batch)?;
    if prior.mean.len() % batch != 0 || prior.mean.is_empty() {
        return Err(BeliefError::Ragged {
            what: "aggregation prior (B × n)",
            len: prior.mean.len(),
            row: batch,
        });
    }
    let width = prior.mean.len() / batch;
    check_len(
        "aggregation prior variance",
        prior.var.len(),
        prior.mean.len(),
    )?;
    let row = batch * width;
    if elems.len() % row != 0 {
        return Err(BeliefError::Ragged {
            what: "aggregation elements (B × N × n)",
            len: elems.len(),
            row,
        });
    }
    let n = elems.len() / row;
    check_len("aggregation element variances", elem_var.len(), elems.len())?;
    if let Some(mask) = mask {
        check_len("aggregation mask (B × N)", mask.len(), batch * n)?;
    }
    Ok((n, width))
}

/// Sums over the set for row `b`, entry `i`: `(Σ k/ρ, Σ k (α − μ0)/ρ)`.
#[inline(always)]
fn sums<T: Real>(
    elems: &[T],
    elem_var: &[T],
    mask: Option<&[bool]>,
    mu0: T,
    (b, n, width, i): (usize, usize, usize, usize),
) -> (T, T) {
    let mut s = T::zero();
    let mut p = T::zero();
    for j in 0..n {
        if mask.is_some_and(|k| !k[b * n + j]) {
            continue;
        }
        let idx = (b * n + j) * width + i;
        let inv = T::one() / elem_var[idx];
        s += inv;
        p += (elems[idx] - mu0) * inv;
    }
    (s, p)
}

/// Writes the aggregated Gaussian of `batch` sets into `out` (`B × n`). No allocation.
pub fn bayesian_aggregation<T: Real>(
    prior: DiagRef<'_, T>,
    elems: &[T],
    elem_var: &[T],
    mask: Option<&[bool]>,
    batch: usize,
    out: DiagMut<'_, T>,
) -> Result<()> {
    let (n, width) = check_args(&prior, elems, elem_var, mask, batch)?;
    check_len("aggregation output mean", out.mean.len(), prior.mean.len())?;
    check_len(
        "aggregation output variance",
        out.var.len(),
        prior.mean.len(),
    )?;
    for b in 0..batch {
        for i in 0..width {
            let k = b * width + i;
            let (mu0, s0) = (prior.mean[k], prior.var[k]);
            let (s, p) = sums(elems, elem_var, mask, mu0, (b, n, width, i));
            let var = T::one() / (T::one() / s0 + s);
            out.var[k] = var;
            out.mean[k] = mu0 + var * p;
        }
    }
    Ok(())
}

/// Vector–Jacobian product of [`bayesian_aggregation`]: **adds** the gradients with respect to
/// the prior, the elements and their variances (docs/math.md §4).
pub fn bayesian_aggregation_backward<T: Real>(
    prior: DiagRef<'_, T>,
    elems: &[T],
    elem_var: &[T],
    mask: Option<&[bool]>,
    batch: usize,
    grad_out: DiagRef<'_, T>,
    grad_prior: DiagMut<'_, T>,
    grad_elems: &mut [T],
    grad_elem_var: &mut [T],
) -> Result<()> {
    let (n, width) = check_args(&prior, elems, elem_var, mask, batch)?;
    check_len(
        "aggregation output gradient (mean)",
        grad_out.mean.len(),
        prior.mean.len(),
    )?;
    check_len(
        "aggregation output gradient (var)",
        grad_out.var.len(),
        prior.mean.len(),
    )?;
    check_len(
        "aggregation prior gradient (mean)",
        grad_prior.mean.len(),
        prior.mean.len(),
    )?;
    check_len(
        "aggregation prior gradient (var)",
        grad_prior.var.len(),
        prior.mean.len(),
    )?;
    check_len(
        "aggregation element gradient",
        grad_elems.len(),
        elems.len(),
    )?;
    check_len(
        "aggregation variance gradient",
        grad_elem_var.len(),
        elems.len(),
    )?;
    for b in 0..batch {
        for i in 0..width {
            let k = b * width + i;
            let (mu0, s0) = (prior.mean[k], prior.var[k]);
            let (s, p) = sums(elems, elem_var, mask, mu0, (b, n, width, i));
            let total = T::one() / s0 + s;
            let var = T::one() / total;
            // μα = μ0 + P/total, σα = 1/total.
            let (gmu, gvar) = (grad_out.mean[k], grad_out.var[k]);
            let gp = gmu * var;
            let gtotal = -(gmu * p + gvar) * var * var;
            grad_prior.mean[k] += gmu - gp * s;
            grad_prior.var[k] -= gtotal / (s0 * s0);
            for j in 0..n {
                if mask.is_some_and(|m| !m[b * n + j]) {
                    continue;
                }
                let idx = (b * n + j) * width + i;
                let inv = T::one() / elem_var[idx];
                grad_elems[idx] += gp * inv;
                grad_elem_var[idx] -= (gp * (elems[idx] - mu0) + gtotal) * inv * inv;
            }
        }
    }
    Ok(())
}
