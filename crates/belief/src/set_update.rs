//! The task update: a factorized belief conditioned on a *set* of observations of its upper half
//! (docs/math.md §4; paper §4.2 and appendix B, the slow time scale's "observation update").
//!
//! The paper writes it in precision form: invert the prior (rule 1), add `Σ_n 1/ν_n` to the
//! upper precision, invert back, and move the mean by `Σ⁺ Hᵀ Σ_n (β_n − μu)/ν_n`. With
//! `S = Σ_n 1/ν_n` and `v = Σ_n (β_n − μu)/ν_n` (per latent dimension) this equals, exactly,
//!
//! ```text
//! g   = 1/(1 + σu S)
//! μu⁺ = μu + σu g v        σu⁺ = σu g
//! μl⁺ = μl + σs g v        σs⁺ = σs g
//!                          σl⁺ = σl − σs² S g = (σl + d S) g,   d = σu σl − σs²
//! ```
//!
//! (docs/math.md (M11) derives it). [`set_update`] runs this gain form: it needs no inversion of a
//! near-singular precision in `f32`, an empty or fully masked set gives `S = 0` and returns the
//! prior bit for bit, and `σl⁺` has no cancellation. [`set_update_precision_form`] runs the
//! paper's steps literally, as a reference and for parity with the public code.
//!
//! Layout: `obs` and `obs_var` are `B × N × m` (row `b`, set element `n`), `mask` is `B × N`.

use crate::belief::{BeliefMut, BeliefRef};
use crate::error::{BeliefError, Result, check_len};
use mts3_kernels::Real;

/// Infers the set size `N` from `obs` and checks every shape; returns `N`.
fn check_args<T: Real>(
    prior: &BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
) -> Result<usize> {
    let s = prior.shape();
    let row = s.batch * s.m;
    if obs.len() % row != 0 {
        return Err(BeliefError::Ragged {
            what: "set observations (B × N × m)",
            len: obs.len(),
            row,
        });
    }
    let n = obs.len() / row;
    check_len("set observation variances", obs_var.len(), obs.len())?;
    if let Some(mask) = mask {
        check_len("set mask (B × N)", mask.len(), s.batch * n)?;
    }
    Ok(n)
}

/// Latent dimensions processed together: the set sums run over `N` with the lanes innermost
/// (contiguous in memory, so they vectorize) and live on the stack.
pub(crate) const LANES: usize = 16;

/// Sums of the set for row `b`, dimensions `i0 .. i0 + w`: `S = Σ k_n/ν_n`, `P = Σ k_n β_n/ν_n`.
#[inline(always)]
fn set_sums<T: Real>(
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    (b, n, m, i0, w): (usize, usize, usize, usize, usize),
    s: &mut [T; LANES],
    p: &mut [T; LANES],
) {
    s.fill(T::zero());
    p.fill(T::zero());
    for j in 0..n {
        if mask.is_some_and(|k| !k[b * n + j]) {
            continue;
        }
        let base = (b * n + j) * m + i0;
        let (o, v) = (&obs[base..base + w], &obs_var[base..base + w]);
        for l in 0..w {
            let inv = T::one() / v[l];
            s[l] += inv;
            p[l] += o[l] * inv;
        }
    }
}

/// Per-element posterior of a set update: `(S, P, μu, μl, σu, σl, σs) ↦ (μu, μl, σu, σl, σs)`.
type Element<T> = [T; 5];

/// Runs `kernel` on every latent dimension of every row, with the set sums `S = Σ k/ν` and
/// `P = Σ k β/ν`, writing its result into `post`. Shared by both forms of the update.
fn update_rows<T: Real>(
    prior: BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    post: BeliefMut<'_, T>,
    kernel: impl Fn(T, T, Element<T>) -> Element<T>,
) -> Result<()> {
    let n = check_args(&prior, obs, obs_var, mask)?;
    check_len("posterior mean", post.mean.len(), prior.mean.len())?;
    check_len("posterior covariance", post.cov.len(), prior.cov.len())?;
    let s = prior.shape();
    let m = s.m;
    for b in 0..s.batch {
        let pm = &prior.mean[b * 2 * m..(b + 1) * 2 * m];
        let pc = &prior.cov[b * 3 * m..(b + 1) * 3 * m];
        let qm = &mut post.mean[b * 2 * m..(b + 1) * 2 * m];
        let qc = &mut post.cov[b * 3 * m..(b + 1) * 3 * m];
        let (mut sv, mut pv) = ([T::zero(); LANES], [T::zero(); LANES]);
        for i0 in (0..m).step_by(LANES) {
            let w = LANES.min(m - i0);
            set_sums(obs, obs_var, mask, (b, n, m, i0, w), &mut sv, &mut pv);
            for l in 0..w {
                let i = i0 + l;
                let prior_i = [pm[i], pm[m + i], pc[i], pc[m + i], pc[2 * m + i]];
                let [mu, ml, su, sl, ss] = kernel(sv[l], pv[l], prior_i);
                (qm[i], qm[m + i]) = (mu, ml);
                (qc[i], qc[m + i], qc[2 * m + i]) = (su, sl, ss);
            }
        }
    }
    Ok(())
}

/// Writes the posterior of `prior` given the set `obs` (`B × N × m`) with variances `obs_var`
/// into `post`; `mask[b·N + n] == false` leaves element `n` of row `b` out. No allocation.
pub fn set_update<T: Real>(
    prior: BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    post: BeliefMut<'_, T>,
) -> Result<()> {
    update_rows(prior, obs, obs_var, mask, post, gain_form)
}

/// The gain form of one latent dimension, `(S, P, prior) ↦ posterior` (module docs): shared by
/// [`set_update`] and the streaming [`crate::SetSums::update`].
#[inline(always)]
pub(crate) fn gain_form<T: Real>(ssum: T, psum: T, [mu, ml, su, sl, ss]: Element<T>) -> Element<T> {
    let v = psum - mu * ssum;
    let g = T::one() / (T::one() + su * ssum);
    [
        mu + su * g * v,
        ml + ss * g * v,
        su * g,
        (sl + (su * sl - ss * ss) * ssum) * g,
        ss * g,
    ]
}

/// The paper's precision-form task update, step by step (forward only): prior covariance →
/// precision (rule 1), `λu += Σ 1/ν_n`, precision → covariance (rule 1), then the mean.
///
/// Mathematically identical to [`set_update`]; kept as a reference and for parity with the
/// public code, which computes it this way.
pub fn set_update_precision_form<T: Real>(
    prior: BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    post: BeliefMut<'_, T>,
) -> Result<()> {
    update_rows(
        prior,
        obs,
        obs_var,
        mask,
        post,
        |ssum, psum, [mu, ml, su, sl, ss]| {
            // Rule 1: covariance -> precision.
            let inv_d = T::one() / (su * sl - ss * ss);
            let (lu, ll, ls) = (sl * inv_d + ssum, su * inv_d, -ss * inv_d);
            // Rule 1: precision -> covariance.
            let inv_dp = T::one() / (lu * ll - ls * ls);
            let (cu, cl, cs) = (ll * inv_dp, lu * inv_dp, -ls * inv_dp);
            let v = psum - mu * ssum;
            [mu + cu * v, ml + cs * v, cu, cl, cs]
        },
    )
}

/// Vector–Jacobian product of [`set_update`]: **adds** the gradients with respect to the prior,
/// the set's observations and their variances to `grad_prior`, `grad_obs`, `grad_obs_var`
/// (docs/math.md (M12)). Masked elements receive no gradient.
pub fn set_update_backward<T: Real>(
    prior: BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    grad_post: BeliefRef<'_, T>,
    grad_prior: BeliefMut<'_, T>,
    grad_obs: &mut [T],
    grad_obs_var: &mut [T],
) -> Result<()> {
    let n = check_args(&prior, obs, obs_var, mask)?;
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
    check_len("set observation gradient", grad_obs.len(), obs.len())?;
    check_len("set variance gradient", grad_obs_var.len(), obs.len())?;
    let s = prior.shape();
    let m = s.m;
    let two = T::one() + T::one();
    for b in 0..s.batch {
        let pm = &prior.mean[b * 2 * m..(b + 1) * 2 * m];
        let pc = &prior.cov[b * 3 * m..(b + 1) * 3 * m];
        let gm = &grad_post.mean[b * 2 * m..(b + 1) * 2 * m];
        let gc = &grad_post.cov[b * 3 * m..(b + 1) * 3 * m];
        let hm = &mut grad_prior.mean[b * 2 * m..(b + 1) * 2 * m];
        let hc = &mut grad_prior.cov[b * 3 * m..(b + 1) * 3 * m];
        let (mut sv, mut pv) = ([T::zero(); LANES], [T::zero(); LANES]);
        let (mut gpv, mut gsv) = ([T::zero(); LANES], [T::zero(); LANES]);
        for i0 in (0..m).step_by(LANES) {
            let w = LANES.min(m - i0);
            set_sums(obs, obs_var, mask, (b, n, m, i0, w), &mut sv, &mut pv);
            for l in 0..w {
                let i = i0 + l;
                let (ssum, psum) = (sv[l], pv[l]);
                let mu = pm[i];
                let (su, ss) = (pc[i], pc[2 * m + i]);
                let (gmu, gml) = (gm[i], gm[m + i]);
                let (gsu, gsl, gss) = (gc[i], gc[m + i], gc[2 * m + i]);
                let v = psum - mu * ssum;
                let g = T::one() / (T::one() + su * ssum);
                let gv = (gmu * su + gml * ss) * g;
                let gg = (gmu * su + gml * ss) * v + gsu * su + gss * ss - gsl * ss * ss * ssum;
                gsv[l] = -gsl * ss * ss * g - gg * su * g * g - gv * mu;
                gpv[l] = gv;
                hm[i] += gmu - gv * ssum;
                hm[m + i] += gml;
                hc[i] += (gmu * v + gsu) * g - gg * ssum * g * g;
                hc[m + i] += gsl;
                hc[2 * m + i] += (gml * v + gss) * g - two * gsl * ss * ssum * g;
            }
            // P = Σ β/ν and S = Σ 1/ν feed back to every observed element of the set.
            for j in 0..n {
                if mask.is_some_and(|k| !k[b * n + j]) {
                    continue;
                }
                let base = (b * n + j) * m + i0;
                let (o, v) = (&obs[base..base + w], &obs_var[base..base + w]);
                let go = &mut grad_obs[base..base + w];
                for l in 0..w {
                    let inv = T::one() / v[l];
                    go[l] += gpv[l] * inv;
                }
                let gvar = &mut grad_obs_var[base..base + w];
                for l in 0..w {
                    let inv = T::one() / v[l];
                    gvar[l] -= (gpv[l] * o[l] + gsv[l]) * inv * inv;
                }
            }
        }
    }
    Ok(())
}
