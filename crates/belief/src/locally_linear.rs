//! The locally linear transition of the Recurrent Kalman Network (Becker et al. 2019, §3.2) and
//! of HiP-RSSM (Shaj et al. 2022): a per-row mixture of `K` basis transitions.
//!
//! Each basis `A⁽ᵏ⁾` is a `2m × 2m` matrix in MTS3's block form `[[A11, A12], [A21, A22]]`
//! (stacked `K × 4m²`, row-major). Row `b` of a batch mixes them with its own weights `α_b`
//! (`B × K`, in the RKN the softmax of a linear map of the posterior mean):
//!
//! ```text
//! A_b  = Σ_k α_bk A⁽ᵏ⁾
//! μ⁻_b = A_b μ⁺_b + b(a)_b (+ C μ_l)
//! Σ⁻_b = fact(A_b, Σ⁺_b) (+ fact(C, Σ_l)) + diag(Q)
//! ```
//!
//! with `fact` the factorized propagation of [`crate::transition`] (only the three block
//! diagonals of `A Σ Aᵀ` are kept). Unlike MTS3's fast predict, the matrix differs per row and per
//! step, so `fact` cannot be one product with a propagation matrix built once: the mixing is one
//! product `(B × K)·(K × 4m²)` into caller scratch, then each row's `fact` runs element-wise
//! over its `m × m` blocks.
//!
//! The backward ([`mixed_transition_predict_backward`]) adds the gradients with respect to the
//! posterior, the weights `α`, the basis, the control term and `Q`; the task term's gradient is
//! `grad_prior` itself (it adds linearly, see [`crate::task_term_backward_input`]).

use crate::belief::{BeliefMut, BeliefRef};
use crate::error::{Result, check_len, check_positive};
use crate::task_term::TaskTerm;
use mts3_kernels::Real;
use mts3_kernels::{Trans, gemm};

/// Sizes of a mixed-transition predict: `batch` rows, latent size `m`, `bases` basis matrices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MixedShape {
    /// Rows `B`.
    pub batch: usize,
    /// Latent observation size `m` (state `2m`).
    pub m: usize,
    /// Number of basis transitions `K`.
    pub bases: usize,
}

impl MixedShape {
    /// Entries of one `2m × 2m` matrix, `4m²`.
    pub fn matrix_len(self) -> usize {
        4 * self.m * self.m
    }
    /// Length of the basis buffer, `K · 4m²`.
    pub fn basis_len(self) -> usize {
        self.bases * self.matrix_len()
    }
    /// Scratch [`mixed_transition_predict`] needs: the `B` mixed matrices, `B · 4m²`.
    pub fn scratch_len(self) -> usize {
        self.batch * self.matrix_len()
    }
    /// Scratch [`mixed_transition_predict_backward`] needs: the mixed matrices and their
    /// gradients, `2 · B · 4m²`.
    pub fn backward_scratch_len(self) -> usize {
        2 * self.scratch_len()
    }
}

/// The gradient buffers of [`mixed_transition_predict_backward`]; every one is **added** into.
#[derive(Debug)]
pub struct MixedGrads<'a, T> {
    /// `∂L/∂posterior` (`B` rows).
    pub post: BeliefMut<'a, T>,
    /// `∂L/∂α` (`B × K`).
    pub weights: &'a mut [T],
    /// `∂L/∂basis` (`K × 4m²`).
    pub basis: &'a mut [T],
    /// `∂L/∂b(a)` (`B × 2m`).
    pub control: &'a mut [T],
    /// `∂L/∂Q` (`2m`), summed over the rows.
    pub noise: &'a mut [T],
}

fn check_args<T: Real>(
    post: &BeliefRef<'_, T>,
    weights: &[T],
    basis: &[T],
    noise_len: usize,
    scratch: usize,
    bases: usize,
) -> Result<MixedShape> {
    let s = post.shape();
    check_positive("number of basis transitions K", bases)?;
    let shape = MixedShape {
        batch: s.batch,
        m: s.m,
        bases,
    };
    check_len("mixing weights (B × K)", weights.len(), s.batch * bases)?;
    check_len(
        "basis transitions (K × 4m²)",
        basis.len(),
        shape.basis_len(),
    )?;
    check_len("process noise (2m)", noise_len, 2 * s.m)?;
    check_len("mixed-transition scratch", scratch, shape.scratch_len())?;
    Ok(shape)
}

/// `mixed (B × 4m²) = weights (B × K) · basis (K × 4m²)`: every row's `A_b`.
fn mix<T: Real>(shape: MixedShape, weights: &[T], basis: &[T], mixed: &mut [T]) {
    gemm(
        mixed,
        shape.batch,
        shape.matrix_len(),
        false,
        weights,
        shape.batch,
        shape.bases,
        Trans::No,
        basis,
        shape.bases,
        shape.matrix_len(),
        Trans::No,
        T::one(),
    );
}

/// Locally linear predict (module docs): writes the prior of the next step into `prior` from the
/// posterior `post`, the mixing weights `weights` (`B × K`), the basis `basis` (`K × 4m²`, `K`
/// given by `bases`), the control term `control` (`B × 2m`), an optional task term (HiP-RSSM) and
/// the process noise `noise` (`2m`). `scratch` (`B · 4m²`, [`MixedShape::scratch_len`]) holds the
/// mixed matrices `A_b` afterwards. No allocation.
pub fn mixed_transition_predict<T: Real>(
    post: BeliefRef<'_, T>,
    weights: &[T],
    basis: &[T],
    bases: usize,
    control: &[T],
    task: Option<&TaskTerm<T>>,
    noise: &[T],
    scratch: &mut [T],
    prior: BeliefMut<'_, T>,
) -> Result<()> {
    let shape = check_args(&post, weights, basis, noise.len(), scratch.len(), bases)?;
    let s = post.shape();
    check_len("control term (B × 2m)", control.len(), s.mean_len())?;
    check_len("prior mean", prior.mean.len(), s.mean_len())?;
    check_len("prior covariance", prior.cov.len(), s.cov_len())?;
    if let Some(term) = task {
        check_len(
            "task term (batch, m)",
            term.shape().mean_len(),
            s.mean_len(),
        )?;
    }
    mix(shape, weights, basis, scratch);
    let (m, n2, n3) = (s.m, 2 * s.m, 3 * s.m);
    let ml = shape.matrix_len();
    for b in 0..s.batch {
        let a = &scratch[b * ml..(b + 1) * ml];
        let mu = &post.mean[b * n2..(b + 1) * n2];
        let cv = &post.cov[b * n3..(b + 1) * n3];
        let out_m = &mut prior.mean[b * n2..(b + 1) * n2];
        out_m.copy_from_slice(&control[b * n2..(b + 1) * n2]);
        for (r, o) in out_m.iter_mut().enumerate() {
            let row = &a[r * n2..(r + 1) * n2];
            let mut acc = T::zero();
            for (x, y) in row.iter().zip(mu) {
                acc += *x * *y;
            }
            *o += acc;
        }
        let out_c = &mut prior.cov[b * n3..(b + 1) * n3];
        let (su, sl, ss) = (&cv[..m], &cv[m..n2], &cv[n2..]);
        let two = T::one() + T::one();
        for i in 0..m {
            let (mut u, mut l, mut x) = (T::zero(), T::zero(), T::zero());
            for j in 0..m {
                let p = a[i * n2 + j];
                let q = a[i * n2 + m + j];
                let r = a[(m + i) * n2 + j];
                let d = a[(m + i) * n2 + m + j];
                u += p * p * su[j] + two * p * q * ss[j] + q * q * sl[j];
                l += r * r * su[j] + two * r * d * ss[j] + d * d * sl[j];
                x += r * p * su[j] + (d * p + r * q) * ss[j] + d * q * sl[j];
            }
            out_c[i] = u + noise[i];
            out_c[m + i] = l + noise[m + i];
            out_c[n2 + i] = x;
        }
        if let Some(term) = task {
            for (o, t) in out_m.iter_mut().zip(&term.mean()[b * n2..(b + 1) * n2]) {
                *o += *t;
            }
            for (o, t) in out_c.iter_mut().zip(&term.cov()[b * n3..(b + 1) * n3]) {
                *o += *t;
            }
        }
    }
    Ok(())
}

/// Vector–Jacobian product of [`mixed_transition_predict`]: given `grad_prior`, **adds** into
/// every buffer of `grads`. Recomputes the mixed matrices into `scratch`
/// ([`MixedShape::backward_scratch_len`], `2 · B · 4m²`) instead of keeping them per step.
/// The task term's gradient is `grad_prior`. No allocation.
pub fn mixed_transition_predict_backward<T: Real>(
    post: BeliefRef<'_, T>,
    weights: &[T],
    basis: &[T],
    bases: usize,
    grad_prior: BeliefRef<'_, T>,
    scratch: &mut [T],
    grads: MixedGrads<'_, T>,
) -> Result<()> {
    let shape = check_backward_args(&post, weights, basis, bases, &grad_prior, scratch, &grads)?;
    let half = scratch.len() / 2;
    let s = post.shape();
    let (mixed, gmixed) = scratch.split_at_mut(half);
    mix(shape, weights, basis, mixed);
    let (n2, n3) = (2 * s.m, 3 * s.m);
    let ml = shape.matrix_len();
    for b in 0..s.batch {
        let a = &mixed[b * ml..(b + 1) * ml];
        let ga = &mut gmixed[b * ml..(b + 1) * ml];
        let gm = &grad_prior.mean[b * n2..(b + 1) * n2];
        let gc = &grad_prior.cov[b * n3..(b + 1) * n3];
        for (g, h) in grads.control[b * n2..(b + 1) * n2].iter_mut().zip(gm) {
            *g += *h;
        }
        for (g, h) in grads.noise.iter_mut().zip(&gc[..n2]) {
            *g += *h;
        }
        let hm = &mut grads.post.mean[b * n2..(b + 1) * n2];
        row_mean_backward(a, &post.mean[b * n2..(b + 1) * n2], gm, ga, hm);
        let hc = &mut grads.post.cov[b * n3..(b + 1) * n3];
        row_cov_backward(s.m, a, &post.cov[b * n3..(b + 1) * n3], gc, ga, hc);
    }
    // ∂α = ∂A · basisᵀ and ∂basis = αᵀ · ∂A, one product each over the batch.
    gemm(
        grads.weights,
        s.batch,
        bases,
        true,
        gmixed,
        s.batch,
        ml,
        Trans::No,
        basis,
        bases,
        ml,
        Trans::Yes,
        T::one(),
    );
    gemm(
        grads.basis,
        bases,
        ml,
        true,
        weights,
        s.batch,
        bases,
        Trans::Yes,
        gmixed,
        s.batch,
        ml,
        Trans::No,
        T::one(),
    );
    Ok(())
}

/// The lengths [`mixed_transition_predict_backward`] needs; the shape of the mixture.
fn check_backward_args<T: Real>(
    post: &BeliefRef<'_, T>,
    weights: &[T],
    basis: &[T],
    bases: usize,
    grad_prior: &BeliefRef<'_, T>,
    scratch: &[T],
    grads: &MixedGrads<'_, T>,
) -> Result<MixedShape> {
    let half = scratch.len() / 2;
    let shape = check_args(post, weights, basis, grads.noise.len(), half, bases)?;
    check_len(
        "mixed-transition backward scratch",
        scratch.len(),
        shape.backward_scratch_len(),
    )?;
    let s = post.shape();
    check_len("prior gradient (mean)", grad_prior.mean.len(), s.mean_len())?;
    check_len("prior gradient (cov)", grad_prior.cov.len(), s.cov_len())?;
    check_len(
        "posterior gradient (mean)",
        grads.post.mean.len(),
        s.mean_len(),
    )?;
    check_len(
        "posterior gradient (cov)",
        grads.post.cov.len(),
        s.cov_len(),
    )?;
    check_len(
        "control gradient (B × 2m)",
        grads.control.len(),
        s.mean_len(),
    )?;
    check_len(
        "mixing weights gradient",
        grads.weights.len(),
        weights.len(),
    )?;
    check_len("basis gradient", grads.basis.len(), basis.len())?;
    Ok(shape)
}

/// One row's mean part `μ⁻ = A μ⁺`: sets `ga` to `∂A[r, c] = gm[r] μ[c]` and adds
/// `∂μ = Aᵀ gm` into `hm`.
fn row_mean_backward<T: Real>(a: &[T], mu: &[T], gm: &[T], ga: &mut [T], hm: &mut [T]) {
    let n2 = mu.len();
    // Mean: ∂A[r, c] = gm[r] μ[c], ∂μ = Aᵀ gm.
    for r in 0..n2 {
        let row = &a[r * n2..(r + 1) * n2];
        let grow = &mut ga[r * n2..(r + 1) * n2];
        for c in 0..n2 {
            grow[c] = gm[r] * mu[c];
            hm[c] += row[c] * gm[r];
        }
    }
}

/// One row's covariance part `Σ⁻ = fact(A, Σ⁺)`: adds the derivatives of the three
/// block-diagonal sums (module docs) into `ga` (∂A) and `hc` (∂Σ⁺).
fn row_cov_backward<T: Real>(m: usize, a: &[T], cv: &[T], gc: &[T], ga: &mut [T], hc: &mut [T]) {
    let n2 = 2 * m;
    let two = T::one() + T::one();
    // Covariance: the derivatives of the three block-diagonal sums (module docs).
    let (su, sl, ss) = (&cv[..m], &cv[m..n2], &cv[n2..]);
    let (gu, gl, gs) = (&gc[..m], &gc[m..n2], &gc[n2..]);
    for i in 0..m {
        for j in 0..m {
            let (ip, iq, ir, id) = (
                i * n2 + j,
                i * n2 + m + j,
                (m + i) * n2 + j,
                (m + i) * n2 + m + j,
            );
            let (p, q, r, d) = (a[ip], a[iq], a[ir], a[id]);
            ga[ip] += gu[i] * two * (p * su[j] + q * ss[j]) + gs[i] * (r * su[j] + d * ss[j]);
            ga[iq] += gu[i] * two * (p * ss[j] + q * sl[j]) + gs[i] * (r * ss[j] + d * sl[j]);
            ga[ir] += gl[i] * two * (r * su[j] + d * ss[j]) + gs[i] * (p * su[j] + q * ss[j]);
            ga[id] += gl[i] * two * (r * ss[j] + d * sl[j]) + gs[i] * (p * ss[j] + q * sl[j]);
            hc[j] += gu[i] * p * p + gl[i] * r * r + gs[i] * r * p;
            hc[m + j] += gu[i] * q * q + gl[i] * d * d + gs[i] * d * q;
            hc[n2 + j] += two * (gu[i] * p * q + gl[i] * r * d) + gs[i] * (d * p + r * q);
        }
    }
}
