//! The memoryless variant of the paper's ablation (§6.3, Figure 3(c)): "an observation model
//! `h = I` and a pure diagonal matrix representation for the covariance matrices".
//!
//! The belief keeps its layout (`2m` mean `[μu | μl]`, covariance rows `[σu | σl | σs]`), but
//! the whole state is observed (`H = I`, observations of width `2m`) and the covariance is
//! diagonal: `σs = 0` after every operation. Each of the `2m` state dimensions is then an
//! independent scalar Gaussian (`μ`, `σ` below stand for any of them, `σ` the matching entry of
//! `[σu | σl]`):
//!
//! ```text
//! observation update   ι = 1/(σ + r),  μ⁺ = μ + σ ι (w − μ),  σ⁺ = σ r ι,        σs⁺ = 0
//! set update           S = Σ 1/ν_n,  v = Σ (β_n − μ)/ν_n,  g = 1/(1 + σ S),
//!                      μ⁺ = μ + σ g v,  σ⁺ = σ g,                               σs⁺ = 0
//! projection           σs ← 0   (after a predict: Σ⁻ = diag(A Σ Aᵀ) + Q for a diagonal Σ)
//! ```
//!
//! The predict of a diagonal belief is the ordinary one ([`crate::fast_predict`],
//! [`crate::task_predict_general`]): with `σs = 0` its `u` and `l` rows are
//! `(A11∘A11)σu + (A12∘A12)σl + q_u` and `(A21∘A21)σu + (A22∘A22)σl + q_l`, i.e. the diagonal of
//! `A Σ Aᵀ + Q`; [`diagonal_projection`] then drops the cross term `σs` it also produced.
//! The updates read only `σu`, `σl` (a prior's `σs` is taken as zero and receives no gradient).
//! Backward passes are in docs/math.md (M60). A masked row (or an empty set) gives the prior with
//! `σs = 0`.

use crate::belief::{BeliefMut, BeliefRef};
use crate::error::{BeliefError, Result, check_len};
use mts3_kernels::Real;

fn check_pair<T: Real>(
    prior: &BeliefRef<'_, T>,
    post_mean: usize,
    post_cov: usize,
    what: &'static str,
) -> Result<()> {
    check_len(what, post_mean, prior.mean.len())?;
    check_len(what, post_cov, prior.cov.len())
}

/// Posterior of a diagonal belief after observing the whole state: `obs`, `obs_var` are
/// `B × 2m` (`H = I`), `mask[b] == false` leaves row `b` unobserved. Writes `post` (with
/// `σs = 0`); no allocation.
pub fn diagonal_observation_update<T: Real>(
    prior: BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    post: BeliefMut<'_, T>,
) -> Result<()> {
    let s = prior.shape();
    let n = 2 * s.m;
    check_len("observation (B × 2m)", obs.len(), s.batch * n)?;
    check_len("observation variance (B × 2m)", obs_var.len(), s.batch * n)?;
    if let Some(mask) = mask {
        check_len("observation mask", mask.len(), s.batch)?;
    }
    check_pair(&prior, post.mean.len(), post.cov.len(), "posterior")?;
    for b in 0..s.batch {
        let pm = &prior.mean[b * n..(b + 1) * n];
        let pc = &prior.cov[b * 3 * s.m..(b + 1) * 3 * s.m];
        let qm = &mut post.mean[b * n..(b + 1) * n];
        let qc = &mut post.cov[b * 3 * s.m..(b + 1) * 3 * s.m];
        qc[n..].fill(T::zero());
        if mask.is_some_and(|k| !k[b]) {
            qm.copy_from_slice(pm);
            qc[..n].copy_from_slice(&pc[..n]);
            continue;
        }
        let (w, r) = (&obs[b * n..(b + 1) * n], &obs_var[b * n..(b + 1) * n]);
        for j in 0..n {
            let inv = T::one() / (pc[j] + r[j]);
            qm[j] = pm[j] + pc[j] * inv * (w[j] - pm[j]);
            qc[j] = pc[j] * r[j] * inv;
        }
    }
    Ok(())
}

/// Vector–Jacobian product of [`diagonal_observation_update`]: **adds** the gradients with
/// respect to the prior (`σs` gets none), the observation and its variance.
pub fn diagonal_observation_update_backward<T: Real>(
    prior: BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    grad_post: BeliefRef<'_, T>,
    grad_prior: BeliefMut<'_, T>,
    grad_obs: &mut [T],
    grad_obs_var: &mut [T],
) -> Result<()> {
    let s = prior.shape();
    let n = 2 * s.m;
    check_len("observation (B × 2m)", obs.len(), s.batch * n)?;
    check_len("observation variance (B × 2m)", obs_var.len(), s.batch * n)?;
    check_len("observation gradient", grad_obs.len(), s.batch * n)?;
    check_len(
        "observation variance gradient",
        grad_obs_var.len(),
        s.batch * n,
    )?;
    if let Some(mask) = mask {
        check_len("observation mask", mask.len(), s.batch)?;
    }
    check_pair(
        &prior,
        grad_post.mean.len(),
        grad_post.cov.len(),
        "posterior gradient",
    )?;
    check_pair(
        &prior,
        grad_prior.mean.len(),
        grad_prior.cov.len(),
        "prior gradient",
    )?;
    for b in 0..s.batch {
        let pm = &prior.mean[b * n..(b + 1) * n];
        let pc = &prior.cov[b * 3 * s.m..(b + 1) * 3 * s.m];
        let gm = &grad_post.mean[b * n..(b + 1) * n];
        let gc = &grad_post.cov[b * 3 * s.m..(b + 1) * 3 * s.m];
        let hm = &mut grad_prior.mean[b * n..(b + 1) * n];
        let hc = &mut grad_prior.cov[b * 3 * s.m..(b + 1) * 3 * s.m];
        if mask.is_some_and(|k| !k[b]) {
            for j in 0..n {
                hm[j] += gm[j];
                hc[j] += gc[j];
            }
            continue;
        }
        let (w, r) = (&obs[b * n..(b + 1) * n], &obs_var[b * n..(b + 1) * n]);
        let gw = &mut grad_obs[b * n..(b + 1) * n];
        let gr = &mut grad_obs_var[b * n..(b + 1) * n];
        for j in 0..n {
            let (sig, rj) = (pc[j], r[j]);
            let inv = T::one() / (sig + rj);
            let e = w[j] - pm[j];
            let ge = gm[j] * sig * inv;
            let ginv = gm[j] * sig * e + gc[j] * sig * rj;
            hm[j] += gm[j] - ge;
            gw[j] += ge;
            hc[j] += gm[j] * e * inv + gc[j] * rj * inv - ginv * inv * inv;
            gr[j] += gc[j] * sig * inv - ginv * inv * inv;
        }
    }
    Ok(())
}

/// The set size `N` of a `B × N × 2m` set, with every shape checked.
fn check_set<T: Real>(
    prior: &BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
) -> Result<usize> {
    let s = prior.shape();
    let row = s.batch * 2 * s.m;
    if obs.len() % row != 0 {
        return Err(BeliefError::Ragged {
            what: "set observations (B × N × 2m)",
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

/// `S = Σ 1/ν_n` and `P = Σ β_n/ν_n` of row `b`, dimension `j`, over the observed elements.
#[inline(always)]
fn sums<T: Real>(
    obs: &[T],
    var: &[T],
    mask: Option<&[bool]>,
    b: usize,
    n: usize,
    w: usize,
    j: usize,
) -> (T, T) {
    let (mut ssum, mut psum) = (T::zero(), T::zero());
    for e in 0..n {
        if mask.is_some_and(|k| !k[b * n + e]) {
            continue;
        }
        let at = (b * n + e) * w + j;
        let inv = T::one() / var[at];
        ssum += inv;
        psum += obs[at] * inv;
    }
    (ssum, psum)
}

/// Posterior of a diagonal belief after a set of observations of the whole state (`H = I`):
/// `obs`, `obs_var` are `B × N × 2m`, `mask` `B × N`. Writes `post` (with `σs = 0`); an empty
/// or fully masked set gives the prior. No allocation.
pub fn diagonal_set_update<T: Real>(
    prior: BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    post: BeliefMut<'_, T>,
) -> Result<()> {
    let n = check_set(&prior, obs, obs_var, mask)?;
    check_pair(&prior, post.mean.len(), post.cov.len(), "posterior")?;
    let s = prior.shape();
    let w = 2 * s.m;
    for b in 0..s.batch {
        let pm = &prior.mean[b * w..(b + 1) * w];
        let pc = &prior.cov[b * 3 * s.m..(b + 1) * 3 * s.m];
        let qm = &mut post.mean[b * w..(b + 1) * w];
        let qc = &mut post.cov[b * 3 * s.m..(b + 1) * 3 * s.m];
        qc[w..].fill(T::zero());
        for j in 0..w {
            let (ssum, psum) = sums(obs, obs_var, mask, b, n, w, j);
            let g = T::one() / (T::one() + pc[j] * ssum);
            let v = psum - pm[j] * ssum;
            qm[j] = pm[j] + pc[j] * g * v;
            qc[j] = pc[j] * g;
        }
    }
    Ok(())
}

/// Vector–Jacobian product of [`diagonal_set_update`]: **adds** the gradients with respect to
/// the prior (`σs` gets none), the set's observations and their variances (masked elements get
/// nothing).
pub fn diagonal_set_update_backward<T: Real>(
    prior: BeliefRef<'_, T>,
    obs: &[T],
    obs_var: &[T],
    mask: Option<&[bool]>,
    grad_post: BeliefRef<'_, T>,
    grad_prior: BeliefMut<'_, T>,
    grad_obs: &mut [T],
    grad_obs_var: &mut [T],
) -> Result<()> {
    let n = check_set(&prior, obs, obs_var, mask)?;
    check_pair(
        &prior,
        grad_post.mean.len(),
        grad_post.cov.len(),
        "posterior gradient",
    )?;
    check_pair(
        &prior,
        grad_prior.mean.len(),
        grad_prior.cov.len(),
        "prior gradient",
    )?;
    check_len("set observation gradient", grad_obs.len(), obs.len())?;
    check_len("set variance gradient", grad_obs_var.len(), obs.len())?;
    let s = prior.shape();
    let w = 2 * s.m;
    for b in 0..s.batch {
        let pm = &prior.mean[b * w..(b + 1) * w];
        let pc = &prior.cov[b * 3 * s.m..(b + 1) * 3 * s.m];
        let gm = &grad_post.mean[b * w..(b + 1) * w];
        let gc = &grad_post.cov[b * 3 * s.m..(b + 1) * 3 * s.m];
        let hm = &mut grad_prior.mean[b * w..(b + 1) * w];
        let hc = &mut grad_prior.cov[b * 3 * s.m..(b + 1) * 3 * s.m];
        for j in 0..w {
            let (mu, sig) = (pm[j], pc[j]);
            let (ssum, psum) = sums(obs, obs_var, mask, b, n, w, j);
            let g = T::one() / (T::one() + sig * ssum);
            let v = psum - mu * ssum;
            let gv = gm[j] * sig * g;
            let gg = gm[j] * sig * v + gc[j] * sig;
            let gs = -gg * sig * g * g - gv * mu;
            hm[j] += gm[j] - gv * ssum;
            hc[j] += gm[j] * g * v + gc[j] * g - gg * ssum * g * g;
            for e in 0..n {
                if mask.is_some_and(|k| !k[b * n + e]) {
                    continue;
                }
                let at = (b * n + e) * w + j;
                let inv = T::one() / obs_var[at];
                grad_obs[at] += gv * inv;
                grad_obs_var[at] -= (gv * obs[at] + gs) * inv * inv;
            }
        }
    }
    Ok(())
}

/// Makes the covariance rows `cov` (`B × 3m`, `[σu | σl | σs]`) diagonal: `σs ← 0`. Applied
/// after a predict of a diagonal belief.
pub fn diagonal_projection<T: Real>(cov: &mut [T], m: usize) -> Result<()> {
    if m == 0 || cov.len() % (3 * m) != 0 {
        return Err(BeliefError::Ragged {
            what: "covariance rows (B × 3m)",
            len: cov.len(),
            row: 3 * m,
        });
    }
    for row in cov.chunks_exact_mut(3 * m) {
        row[2 * m..].fill(T::zero());
    }
    Ok(())
}

/// Vector–Jacobian product of [`diagonal_projection`], in place on the gradient of the
/// projected covariance: the `σs` part, a constant zero after the projection, passes nothing on.
pub fn diagonal_projection_backward<T: Real>(grad_cov: &mut [T], m: usize) -> Result<()> {
    diagonal_projection(grad_cov, m)
}
