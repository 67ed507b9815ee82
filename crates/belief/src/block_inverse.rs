//! Inverse of a symmetric matrix made of diagonal blocks (docs/math.md (M5); paper appendix A).
//!
//! `[[diag a_u, diag a_s], [diag a_s, diag a_l]]⁻¹ = [[diag b_u, diag b_s], [diag b_s, diag b_l]]`
//! with `d = a_u a_l − a_s²`, `b_u = a_l / d`, `b_s = −a_s / d`, `b_l = a_u / d`, element-wise.
//! It turns a factorized covariance into a factorized precision and back, and is its own inverse.
//!
//! Buffers use the belief's covariance layout: rows `[a_u | a_l | a_s]`, any number of rows.

use crate::error::{BeliefError, Result, check_len, check_positive};
use mts3_kernels::Real;

fn rows_of(what: &'static str, len: usize, m: usize) -> Result<usize> {
    check_positive("latent size m", m)?;
    if len % (3 * m) != 0 {
        return Err(BeliefError::Ragged {
            what,
            len,
            row: 3 * m,
        });
    }
    Ok(len / (3 * m))
}

/// Writes the block inverse of each row of `a` (`[a_u | a_l | a_s]`) into `b`.
///
/// Requires `a_u a_l − a_s² ≠ 0` (positive for a covariance); a singular block yields ±∞, so
/// validate inputs that do not come from a valid belief.
pub fn block_inverse<T: Real>(a: &[T], m: usize, b: &mut [T]) -> Result<()> {
    let rows = rows_of("block inverse input", a.len(), m)?;
    check_len("block inverse output", b.len(), a.len())?;
    for r in 0..rows {
        let a = &a[r * 3 * m..(r + 1) * 3 * m];
        let b = &mut b[r * 3 * m..(r + 1) * 3 * m];
        for i in 0..m {
            let (au, al, as_) = (a[i], a[m + i], a[2 * m + i]);
            let inv_d = T::one() / (au * al - as_ * as_);
            b[i] = al * inv_d;
            b[m + i] = au * inv_d;
            b[2 * m + i] = -as_ * inv_d;
        }
    }
    Ok(())
}

/// Vector–Jacobian product of [`block_inverse`]: adds `(∂b/∂a)ᵀ grad_b` to `grad_a`.
///
/// With `d = a_u a_l − a_s²` and `ḡ_d = −(ḡ_u b_u + ḡ_l b_l + ḡ_s b_s)/d`:
/// `ḡ_{a_u} = ḡ_l/d + ḡ_d a_l`, `ḡ_{a_l} = ḡ_u/d + ḡ_d a_u`, `ḡ_{a_s} = −ḡ_s/d − 2 ḡ_d a_s`
/// (docs/math.md (M6)).
pub fn block_inverse_backward<T: Real>(
    a: &[T],
    m: usize,
    grad_b: &[T],
    grad_a: &mut [T],
) -> Result<()> {
    let rows = rows_of("block inverse input", a.len(), m)?;
    check_len("block inverse output gradient", grad_b.len(), a.len())?;
    check_len("block inverse input gradient", grad_a.len(), a.len())?;
    let two = T::one() + T::one();
    for r in 0..rows {
        let a = &a[r * 3 * m..(r + 1) * 3 * m];
        let g = &grad_b[r * 3 * m..(r + 1) * 3 * m];
        let ga = &mut grad_a[r * 3 * m..(r + 1) * 3 * m];
        for i in 0..m {
            let (au, al, as_) = (a[i], a[m + i], a[2 * m + i]);
            let inv_d = T::one() / (au * al - as_ * as_);
            let (bu, bl, bs) = (al * inv_d, au * inv_d, -as_ * inv_d);
            let (gu, gl, gs) = (g[i], g[m + i], g[2 * m + i]);
            let gd = -(gu * bu + gl * bl + gs * bs) * inv_d;
            ga[i] += gl * inv_d + gd * al;
            ga[m + i] += gu * inv_d + gd * au;
            ga[2 * m + i] += -gs * inv_d - two * gd * as_;
        }
    }
    Ok(())
}
