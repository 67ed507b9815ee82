//! Bayesian aggregation of a set into one diagonal Gaussian: the abstract action
//! (docs/math.md (M13); paper §4.2, following Volpp et al. 2021).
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

use crate::belief::{DiagMut, DiagRef};
use crate::error::{BeliefError, Result, check_len, check_positive};
use mts3_kernels::Real;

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

use crate::set_update::LANES;

/// Sums over the set for row `b`, entries `i0 .. i0 + w`: `T = Σ k/ρ` and `P = Σ k (α − μ0)/ρ`,
/// lanes innermost (see [`LANES`]).
#[inline(always)]
fn sums<T: Real>(
    elems: &[T],
    elem_var: &[T],
    mask: Option<&[bool]>,
    mu0: &[T],
    (b, n, width, i0, w): (usize, usize, usize, usize, usize),
    s: &mut [T; LANES],
    p: &mut [T; LANES],
) {
    s.fill(T::zero());
    p.fill(T::zero());
    for j in 0..n {
        if mask.is_some_and(|k| !k[b * n + j]) {
            continue;
        }
        let base = (b * n + j) * width + i0;
        let (a, r) = (&elems[base..base + w], &elem_var[base..base + w]);
        for l in 0..w {
            let inv = T::one() / r[l];
            s[l] += inv;
            p[l] += (a[l] - mu0[l]) * inv;
        }
    }
}

/// One entry of the aggregation from its prior `N(μ0, σ0)` and the set sums `S = Σ 1/ρ`,
/// `P = Σ (α − μ0)/ρ`: `(μα, σα)`. Shared by [`bayesian_aggregation`] and the streaming
/// [`crate::AggregationSums::finish`].
#[inline(always)]
pub(crate) fn aggregate_element<T: Real>(mu0: T, s0: T, s: T, p: T) -> (T, T) {
    let var = T::one() / (T::one() / s0 + s);
    (mu0 + var * p, var)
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
    let (mut sv, mut pv) = ([T::zero(); LANES], [T::zero(); LANES]);
    for b in 0..batch {
        for i0 in (0..width).step_by(LANES) {
            let w = LANES.min(width - i0);
            let k0 = b * width + i0;
            let mu0 = &prior.mean[k0..k0 + w];
            sums(
                elems,
                elem_var,
                mask,
                mu0,
                (b, n, width, i0, w),
                &mut sv,
                &mut pv,
            );
            for l in 0..w {
                let k = k0 + l;
                (out.mean[k], out.var[k]) = aggregate_element(mu0[l], prior.var[k], sv[l], pv[l]);
            }
        }
    }
    Ok(())
}

/// Vector–Jacobian product of [`bayesian_aggregation`]: **adds** the gradients with respect to
/// the prior, the elements and their variances (docs/math.md (M14)).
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
    let (mut sv, mut pv) = ([T::zero(); LANES], [T::zero(); LANES]);
    let (mut gpv, mut gtv) = ([T::zero(); LANES], [T::zero(); LANES]);
    for b in 0..batch {
        for i0 in (0..width).step_by(LANES) {
            let w = LANES.min(width - i0);
            let k0 = b * width + i0;
            let mu0 = &prior.mean[k0..k0 + w];
            sums(
                elems,
                elem_var,
                mask,
                mu0,
                (b, n, width, i0, w),
                &mut sv,
                &mut pv,
            );
            for l in 0..w {
                let k = k0 + l;
                let (s, p, s0) = (sv[l], pv[l], prior.var[k]);
                let var = T::one() / (T::one() / s0 + s);
                // μα = μ0 + P·σα, σα = 1/T with T = 1/σ0 + S.
                let (gmu, gvar) = (grad_out.mean[k], grad_out.var[k]);
                gpv[l] = gmu * var;
                gtv[l] = -(gmu * p + gvar) * var * var;
                grad_prior.mean[k] += gmu - gpv[l] * s;
                grad_prior.var[k] -= gtv[l] / (s0 * s0);
            }
            for j in 0..n {
                if mask.is_some_and(|m| !m[b * n + j]) {
                    continue;
                }
                let base = (b * n + j) * width + i0;
                let (a, r) = (&elems[base..base + w], &elem_var[base..base + w]);
                let ge = &mut grad_elems[base..base + w];
                for l in 0..w {
                    ge[l] += gpv[l] / r[l];
                }
                let gr = &mut grad_elem_var[base..base + w];
                for l in 0..w {
                    let inv = T::one() / r[l];
                    gr[l] -= (gpv[l] * (a[l] - mu0[l]) + gtv[l]) * inv * inv;
                }
            }
        }
    }
    Ok(())
}
