//! Stability of a linear transition `z ↦ M z`: its spectral radius `ρ(M) = max |λ|`, the rate at
//! which an open loop of `M` grows (`ρ > 1`) or forgets (`ρ < 1`), and the projection that
//! rescales `M` so that `ρ(M) ≤ r` (the `stable_transitions` option of MTS3: an open-loop mean
//! then cannot grow exponentially, however long the horizon).
//!
//! A radius below 1 holds a fixed transition's open loop; a transition that changes every step (a
//! mixture of bases, as the RKN's) needs a norm: every basis of spectral norm `‖A⁽ᵏ⁾‖₂ ≤ r` makes
//! every convex mixture `Σ αₖ A⁽ᵏ⁾` contract too (`‖Σ αₖ A⁽ᵏ⁾‖₂ ≤ Σ αₖ ‖A⁽ᵏ⁾‖₂ ≤ r`), its mean
//! map and its factorized covariance map alike (docs/math.md (M42a)):
//! [`limit_spectral_norm`].
//!
//! The radius is Gelfand's formula `ρ = lim ‖Mᵏ‖^{1/k}` at `k = 2⁴⁰`: forty squarings of `M`,
//! each rescaled to Frobenius norm 1 so that nothing overflows. The Frobenius norm overestimates
//! `ρᵏ` by at most a factor polynomial in `k` (Jordan blocks), which the `k`-th root takes to 1
//! within about 1e-10 relative at the transitions' sizes. It works for complex eigenvalues, where
//! power iteration does not converge, and costs 40 products of `n × n`, nothing next to a
//! training step.

use crate::error::{BeliefError, Result, check_len};
use mts3_kernels::Real;

/// `a · b` of row-major `n × n` matrices, in `f64`.
fn square(a: &[f64], n: usize, out: &mut [f64]) {
    out.fill(0.0);
    for i in 0..n {
        for k in 0..n {
            let aik = a[i * n + k];
            if aik == 0.0 {
                continue;
            }
            for j in 0..n {
                out[i * n + j] += aik * a[k * n + j];
            }
        }
    }
}

fn frobenius(a: &[f64]) -> f64 {
    a.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// The spectral radius `max |λ|` of the row-major `n × n` matrix `m` (computed in `f64`); 0 for
/// a nilpotent matrix.
///
/// # Errors
/// [`BeliefError::Shape`] unless `m.len() = n²`; [`BeliefError::NonFinite`] for a NaN or
/// infinite entry.
pub fn spectral_radius<T: Real>(m: &[T], n: usize) -> Result<f64> {
    check_len("spectral_radius matrix", m.len(), n * n)?;
    if let Some((index, v)) = m.iter().enumerate().find(|(_, v)| !v.to_f64().is_finite()) {
        return Err(BeliefError::NonFinite {
            what: "spectral_radius matrix",
            value: v.to_f64(),
            index,
        });
    }
    let mut b: Vec<f64> = m.iter().map(|v| v.to_f64()).collect();
    let norm = frobenius(&b);
    if norm == 0.0 {
        return Ok(0.0);
    }
    b.iter_mut().for_each(|v| *v /= norm);
    // M^(2^j) = exp(log_scale) · b with ‖b‖ = 1.
    let mut log_scale = norm.ln();
    let mut k = 1.0f64;
    let mut next = vec![0.0f64; n * n];
    for _ in 0..40 {
        square(&b, n, &mut next);
        let norm = frobenius(&next);
        if norm < f64::MIN_POSITIVE {
            return Ok(0.0);
        }
        next.iter_mut().for_each(|v| *v /= norm);
        std::mem::swap(&mut b, &mut next);
        log_scale = 2.0 * log_scale + norm.ln();
        k *= 2.0;
    }
    Ok((log_scale / k).exp())
}

/// Rescales the row-major `n × n` matrix `m` in place so that `ρ(m) ≤ max_radius` (by
/// `max_radius / ρ(m)` where it is larger; unchanged otherwise). Returns the radius before.
///
/// # Errors
/// Those of [`spectral_radius`]; [`BeliefError::NotPositive`] unless `max_radius > 0` and finite.
pub fn limit_spectral_radius<T: Real>(m: &mut [T], n: usize, max_radius: f64) -> Result<f64> {
    if !(max_radius > 0.0 && max_radius.is_finite()) {
        return Err(BeliefError::NotPositive {
            what: "max_radius",
            value: max_radius,
        });
    }
    let rho = spectral_radius(m, n)?;
    if rho > max_radius {
        let s = T::from_f64(max_radius / rho);
        m.iter_mut().for_each(|v| *v *= s);
    }
    Ok(rho)
}

/// Pulls every eigenvalue of the row-major `n × n` matrix `m` with `|λ| > max_radius` onto the
/// circle `|λ| = max_radius` (its argument kept), in place, and leaves the other eigenvalues and
/// every eigenvector as they are. Returns the radius before.
///
/// With `M = V Λ V⁻¹` (faer's eigendecomposition, in `f64`), the result is
/// `M' = M + Σ_{|λᵢ| > r} (λᵢ·r/|λᵢ| − λᵢ) vᵢ wᵢᵀ` (`vᵢ` a column of `V`, `wᵢᵀ` a row of `V⁻¹`):
/// the modes inside the circle are not touched, where [`limit_spectral_radius`] shrinks all of
/// them by the same factor (a transition with many modes just above `r` loses every slower mode
/// to the one that crossed). Conjugate pairs move together, so `M'` is real (its imaginary
/// rounding is dropped). Where `V` is too ill-conditioned for the correction to land inside the
/// circle after rounding (a nearly defective `M`), the result is rescaled by `r / ρ(M')` as
/// [`limit_spectral_radius`] would, so `ρ(M') ≤ max_radius` holds for every input.
///
/// # Errors
/// Those of [`spectral_radius`]; [`BeliefError::NotPositive`] unless `max_radius > 0` and finite.
///
/// # Example
/// ```
/// use mts3_belief::{clip_eigenvalues, spectral_radius};
/// // Eigenvalues 1.2 and 0.5: the first is pulled to 0.9, the second stays.
/// let mut m = [1.2f64, 1.0, 0.0, 0.5];
/// let before = clip_eigenvalues(&mut m, 2, 0.9).unwrap();
/// assert!((before - 1.2).abs() < 1e-9);
/// assert!((spectral_radius(&m, 2).unwrap() - 0.9).abs() < 1e-9);
/// assert!((m[0] * m[3] - m[1] * m[2] - 0.45).abs() < 1e-9); // det = 0.9 · 0.5
/// ```
pub fn clip_eigenvalues<T: Real>(m: &mut [T], n: usize, max_radius: f64) -> Result<f64> {
    if !(max_radius > 0.0 && max_radius.is_finite()) {
        return Err(BeliefError::NotPositive {
            what: "max_radius",
            value: max_radius,
        });
    }
    let rho = spectral_radius(m, n)?;
    if rho <= max_radius {
        return Ok(rho);
    }
    let b: Vec<f64> = m.iter().map(|v| v.to_f64()).collect();
    if let Some(out) = clipped_eigenvalues(&b, n, max_radius) {
        m.iter_mut()
            .zip(&out)
            .for_each(|(v, &o)| *v = T::from_f64(o));
    }
    // Catches what rounding left outside the circle; where the decomposition failed (`m`
    // unchanged), it is the whole projection.
    limit_spectral_radius(m, n, max_radius)?;
    Ok(rho)
}

/// `M'` of [`clip_eigenvalues`] for the finite row-major `b`, or `None` where faer's
/// eigendecomposition does not converge or the correction is not finite.
fn clipped_eigenvalues(b: &[f64], n: usize, r: f64) -> Option<Vec<f64>> {
    use faer::linalg::solvers::DenseSolveCore;
    let evd = faer::MatRef::from_row_major_slice(b, n, n).eigen().ok()?;
    let (v, s) = (evd.U(), evd.S());
    let v_inv = v.partial_piv_lu().inverse();
    let mut out = b.to_vec();
    for k in 0..n {
        let lambda = s[k];
        let modulus = lambda.norm();
        if modulus <= r {
            continue;
        }
        let d = lambda * (r / modulus - 1.0);
        for i in 0..n {
            let vd = v[(i, k)] * d;
            for j in 0..n {
                out[i * n + j] += (vd * v_inv[(k, j)]).re;
            }
        }
    }
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// The radius below which a run's stable transitions hold every transition (MTS3's `A` and `X`,
/// the RKN's and HiP-RSSM's bases): strictly below 1, so that an open loop under bounded inputs
/// stays bounded for any horizon. At exactly 1 a constant input is integrated (the mean grows
/// linearly, a Jordan block polynomially); the margin 10⁻⁴ is far above the `f32` rounding of
/// the rescaled entries (~6·10⁻⁸ relative), so rounding cannot push a transition back to 1.
pub const STABLE_RADIUS: f64 = 0.9999;

/// The spectral norm `‖m‖₂` (largest singular value) of the row-major `n × n` matrix `m`,
/// computed in `f64` (faer's SVD).
///
/// # Errors
/// [`BeliefError::Shape`] unless `m.len() = n²`; [`BeliefError::NonFinite`] for a NaN or
/// infinite entry.
pub fn spectral_norm<T: Real>(m: &[T], n: usize) -> Result<f64> {
    check_len("spectral_norm matrix", m.len(), n * n)?;
    if let Some((index, v)) = m.iter().enumerate().find(|(_, v)| !v.to_f64().is_finite()) {
        return Err(BeliefError::NonFinite {
            what: "spectral_norm matrix",
            value: v.to_f64(),
            index,
        });
    }
    if n == 0 {
        return Ok(0.0);
    }
    let b: Vec<f64> = m.iter().map(|v| v.to_f64()).collect();
    let s = faer::MatRef::from_row_major_slice(&b, n, n)
        .singular_values()
        .map_err(|_| BeliefError::NonFinite {
            what: "spectral_norm matrix (its SVD did not converge)",
            value: f64::NAN,
            index: 0,
        })?;
    Ok(s.first().copied().unwrap_or(0.0))
}

/// Rescales the row-major `n × n` matrix `m` in place so that `‖m‖₂ ≤ max_norm` (by
/// `max_norm / ‖m‖₂` where it is larger; unchanged otherwise). Returns the norm before.
///
/// Every convex mixture of matrices so limited is limited too, and so is the factorized
/// covariance map of each: `fact(M, Σ)` keeps the 2 × 2 principal blocks of `M Σ Mᵀ` (one per
/// latent index), a pinching, which does not increase `‖·‖₂`, so
/// `‖fact(M, Σ)‖₂ ≤ ‖M‖₂² ‖Σ‖₂` (docs/math.md (M42a)).
///
/// # Errors
/// Those of [`spectral_norm`]; [`BeliefError::NotPositive`] unless `max_norm > 0` and finite.
pub fn limit_spectral_norm<T: Real>(m: &mut [T], n: usize, max_norm: f64) -> Result<f64> {
    if !(max_norm > 0.0 && max_norm.is_finite()) {
        return Err(BeliefError::NotPositive {
            what: "max_norm",
            value: max_norm,
        });
    }
    let norm = spectral_norm(m, n)?;
    if norm > max_norm {
        let s = T::from_f64(max_norm / norm);
        m.iter_mut().for_each(|v| *v *= s);
    }
    Ok(norm)
}

/// The spectral radius of the factorized covariance map of the transition `m` (row-major
/// `2·latent × 2·latent`): `Σ ↦ fact(M, Σ)` on `[σu | σl | σs]` (docs/math.md (M16)), or, for a
/// diagonal belief (`diagonal`: `σs` is projected to 0 after every predict), on `[σu | σl]`. An
/// open loop's covariance grows without bound when it exceeds 1, even where `ρ(M) < 1`: the
/// factorization keeps only the diagonal of each block of `M Σ Mᵀ`.
///
/// # Errors
/// Those of [`FactorizedTransition::new`](crate::FactorizedTransition::new) and
/// [`spectral_radius`].
pub fn covariance_map_radius<T: Real>(m: &[T], latent: usize, diagonal: bool) -> Result<f64> {
    let t = crate::FactorizedTransition::new(m, latent)?;
    let w = t.propagation_matrix();
    if !diagonal {
        return spectral_radius(w, 3 * latent);
    }
    // `W` is input-major (`cov · W`): its leading `2m × 2m` block maps `[σu | σl]` to itself.
    let n = 2 * latent;
    let sub: Vec<T> = (0..n * n)
        .map(|k| w[(k / n) * 3 * latent + k % n])
        .collect();
    spectral_radius(&sub, n)
}

/// Rescales the factorized transition `m` (row-major `2·latent × 2·latent`) in place so that
/// both its mean map and its covariance map contract: `ρ(M) ≤ max_radius` and
/// [`covariance_map_radius`] `≤ max_radius²`, by one factor (`W(sM) = s² W(M)`). Returns the two
/// radii: `ρ(M)` before and `ρ(W)` after the mean map's rescale.
///
/// # Errors
/// Those of [`limit_spectral_radius`] and [`covariance_map_radius`].
pub fn limit_factorized_transition<T: Real>(
    m: &mut [T],
    latent: usize,
    diagonal: bool,
    max_radius: f64,
) -> Result<(f64, f64)> {
    let rho = limit_spectral_radius(m, 2 * latent, max_radius)?;
    let rho_w = limit_covariance_map(m, latent, diagonal, max_radius)?;
    Ok((rho, rho_w))
}

/// [`limit_factorized_transition`] with the mean map's eigenvalues outside the circle clipped
/// ([`clip_eigenvalues`]) instead of the whole matrix rescaled: `ρ(M) ≤ max_radius` with the
/// modes inside the circle kept. Where the covariance map still exceeds `max_radius²` (clipping
/// can raise it: the factorization's `W` does not follow `M`'s eigenvalues), `M` is then
/// rescaled by `max_radius / √ρ(W)` as there, since only a common factor scales `W` exactly
/// (`W(sM) = s² W(M)`). Returns `ρ(M)` before and `ρ(W)` after the clip.
///
/// # Errors
/// Those of [`clip_eigenvalues`] and [`covariance_map_radius`].
pub fn clip_factorized_transition<T: Real>(
    m: &mut [T],
    latent: usize,
    diagonal: bool,
    max_radius: f64,
) -> Result<(f64, f64)> {
    let rho = clip_eigenvalues(m, 2 * latent, max_radius)?;
    let rho_w = limit_covariance_map(m, latent, diagonal, max_radius)?;
    Ok((rho, rho_w))
}

/// Rescales `m` so that [`covariance_map_radius`] `≤ max_radius²` (which also shrinks `ρ(M)`);
/// returns the radius before.
fn limit_covariance_map<T: Real>(
    m: &mut [T],
    latent: usize,
    diagonal: bool,
    max_radius: f64,
) -> Result<f64> {
    let rho_w = covariance_map_radius(m, latent, diagonal)?;
    if rho_w > max_radius * max_radius {
        let s = T::from_f64(max_radius / rho_w.sqrt());
        m.iter_mut().for_each(|v| *v *= s);
    }
    Ok(rho_w)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `M = [[1, 1], [−1, −0.9]]` (latent 1): `ρ(M)² = 0.1` is the radius of the exact 2 × 2
    /// covariance map, but a diagonal belief follows `M ∘ M = [[1, 1], [1, 0.81]]`, radius
    /// `(1.81 + √4.0361) / 2 ≈ 1.9095`; limited, both contract.
    #[test]
    fn the_covariance_map_can_grow_where_the_mean_map_does_not() {
        let mut m = [1.0f64, 1.0, -1.0, -0.9];
        let rho = spectral_radius(&m, 2).unwrap();
        assert!((rho * rho - 0.1).abs() < 1e-6, "{rho}");
        let full = covariance_map_radius(&m, 1, false).unwrap();
        assert!((full - 0.1).abs() < 1e-6, "{full}");
        let diag = covariance_map_radius(&m, 1, true).unwrap();
        let want = (1.81 + 4.0361f64.sqrt()) / 2.0;
        assert!((diag - want).abs() < 1e-6, "{diag}");
        let before = limit_factorized_transition(&mut m, 1, true, 0.99).unwrap();
        assert!((before.1 - want).abs() < 1e-6);
        assert!(covariance_map_radius(&m, 1, true).unwrap() <= 0.99 * 0.99 + 1e-9);
        assert!(spectral_radius(&m, 2).unwrap() < 0.99);
    }
}
