//! The RKN observation update (docs/math.md (M7); paper appendix A, eq. of the factorized update).
//!
//! With observation model `H = [I, 0]`, an observation `w` (m) of `μu` with variance `r` gives,
//! element-wise, `q_u = σu/(σu + r)`, `q_l = σs/(σu + r)`, `e = w − μu` and
//!
//! ```text
//! μu⁺ = μu + q_u e        σu⁺ = (1 − q_u) σu = σu r/(σu + r)
//! μl⁺ = μl + q_l e        σs⁺ = (1 − q_u) σs = σs r/(σu + r)
//!                         σl⁺ = σl − q_l σs  = (σu σl − σs² + σl r)/(σu + r)
//! ```
//!
//! `σl⁺` is computed in the last form, from the prior's determinant: it has no cancellation,
//! so a valid prior always gives `σl⁺ > 0`; the posterior determinant is `r d/(σu + r) > 0`.
//! A masked-out row is copied unchanged: no `inf` variance is ever used to encode "missing".

use crate::belief::{BeliefMut, BeliefRef};
use crate::error::{Result, check_len};
use mts3_kernels::Real;

fn check_args<T: Real>(
    prior: &BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
) -> Result<()> {
    let s = prior.shape();
    check_len("observation", obs.len(), s.batch * s.m)?;
    check_len("observation variance", obs_var.len(), s.batch * s.m)?;
    if let Some(mask) = mask {
        check_len("observation mask", mask.len(), s.batch)?;
    }
    Ok(())
}

/// Writes the posterior of `prior` after observing `obs` (`B × m`) with variances `obs_var`
/// (`B × m`) into `post`. `mask[b] == false` marks row `b`'s observation as missing; `None`
/// observes every row.
///
/// `prior` and `post` must not alias (Rust's borrows guarantee it). No allocation.
pub fn observation_update<T: Real>(
    prior: BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    post: BeliefMut<'_, T>,
) -> Result<()> {
    check_args(&prior, obs, obs_var, mask)?;
    let s = prior.shape();
    check_len("posterior mean", post.mean.len(), prior.mean.len())?;
    check_len("posterior covariance", post.cov.len(), prior.cov.len())?;
    let m = s.m;
    for b in 0..s.batch {
        let (pm, pc) = (
            &prior.mean[b * 2 * m..(b + 1) * 2 * m],
            &prior.cov[b * 3 * m..(b + 1) * 3 * m],
        );
        let (qm, qc) = (
            &mut post.mean[b * 2 * m..(b + 1) * 2 * m],
            &mut post.cov[b * 3 * m..(b + 1) * 3 * m],
        );
        if mask.is_some_and(|k| !k[b]) {
            qm.copy_from_slice(pm);
            qc.copy_from_slice(pc);
            continue;
        }
        let w = &obs[b * m..(b + 1) * m];
        let r = &obs_var[b * m..(b + 1) * m];
        crate::row::observation_update_row(pm, pc, w, r, qm, qc);
    }
    Ok(())
}

/// Vector–Jacobian product of [`observation_update`]: given the gradient `grad_post` of a loss
/// with respect to the posterior, **adds** the loss's gradients with respect to the prior, the
/// observation and the observation variance to `grad_prior`, `grad_obs`, `grad_obs_var`.
///
/// Recomputes the gains from the prior instead of saving them (docs/math.md (M9)).
pub fn observation_update_backward<T: Real>(
    prior: BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    grad_post: BeliefRef<'_, T>,
    grad_prior: BeliefMut<'_, T>,
    grad_obs: &mut [T],
    grad_obs_var: &mut [T],
) -> Result<()> {
    check_args(&prior, obs, obs_var, mask)?;
    let s = prior.shape();
    check_len(
        "posterior gradient (mean)",
        grad_post.mean.len(),
        prior.mean.len(),
    )?;
    check_len(
        "posterior gradient (cov)",
        grad_post.cov.len(),
        prior.cov.len(),
    )?;
    check_len(
        "prior gradient (mean)",
        grad_prior.mean.len(),
        prior.mean.len(),
    )?;
    check_len(
        "prior gradient (cov)",
        grad_prior.cov.len(),
        prior.cov.len(),
    )?;
    check_len("observation gradient", grad_obs.len(), obs.len())?;
    check_len(
        "observation variance gradient",
        grad_obs_var.len(),
        obs.len(),
    )?;
    let m = s.m;
    let two = T::one() + T::one();
    for b in 0..s.batch {
        let (pm, pc) = (
            &prior.mean[b * 2 * m..(b + 1) * 2 * m],
            &prior.cov[b * 3 * m..(b + 1) * 3 * m],
        );
        let (gm, gc) = (
            &grad_post.mean[b * 2 * m..(b + 1) * 2 * m],
            &grad_post.cov[b * 3 * m..(b + 1) * 3 * m],
        );
        let (hm, hc) = (
            &mut grad_prior.mean[b * 2 * m..(b + 1) * 2 * m],
            &mut grad_prior.cov[b * 3 * m..(b + 1) * 3 * m],
        );
        if mask.is_some_and(|k| !k[b]) {
            for (h, g) in hm.iter_mut().zip(gm) {
                *h += *g;
            }
            for (h, g) in hc.iter_mut().zip(gc) {
                *h += *g;
            }
            continue;
        }
        let w = &obs[b * m..(b + 1) * m];
        let r = &obs_var[b * m..(b + 1) * m];
        let gw = &mut grad_obs[b * m..(b + 1) * m];
        let gr = &mut grad_obs_var[b * m..(b + 1) * m];
        let (mu, su, ss) = (&pm[..m], &pc[..m], &pc[2 * m..3 * m]);
        let (gmu, gml) = gm.split_at(m);
        let (gsu, rest) = gc.split_at(m);
        let (gsl, gss) = rest.split_at(m);
        let (hmu, hml) = hm.split_at_mut(m);
        let (hsu, rest) = hc.split_at_mut(m);
        let (hsl, hss) = rest.split_at_mut(m);
        for i in 0..m {
            let ri = r[i];
            let inv = T::one() / (su[i] + ri);
            let e = w[i] - mu[i];
            let gk = gmu[i] * su[i] + gml[i] * ss[i];
            let gq = gsu[i] * su[i] + gss[i] * ss[i];
            let ge = gk * inv;
            let ginv2 = (gk * e + gq * ri - gsl[i] * ss[i] * ss[i]) * inv * inv;
            hmu[i] += gmu[i] - ge;
            hml[i] += gml[i];
            gw[i] += ge;
            hsu[i] += gmu[i] * e * inv + gsu[i] * ri * inv - ginv2;
            hsl[i] += gsl[i];
            hss[i] += gml[i] * e * inv + gss[i] * ri * inv - two * gsl[i] * ss[i] * inv;
            gr[i] += gq * inv - ginv2;
        }
    }
    Ok(())
}
