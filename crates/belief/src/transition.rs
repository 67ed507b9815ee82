//! A linear transition `z ↦ M z` on factorized beliefs: the mean product and the factorized
//! propagation `fact(M, Σ)` (docs/math.md (M15); paper appendix A).
//!
//! `M` is `2m × 2m` in four dense `m × m` blocks `[[M11, M12], [M21, M22]]`. The propagated
//! covariance `M Σ Mᵀ` is dense; MTS3 and RKN keep only its three block diagonals
//! (∘ is the element-wise product):
//!
//! ```text
//! u = (M11∘M11) σu + 2 (M11∘M12) σs + (M12∘M12) σl
//! l = (M21∘M21) σu + 2 (M21∘M22) σs + (M22∘M22) σl
//! s = (M21∘M11) σu + (M22∘M11 + M21∘M12) σs + (M22∘M12) σl
//! ```
//!
//! Stacking a batch's covariance rows `[σu | σl | σs]` into a `B × 3m` matrix, all nine terms
//! are one product `cov · W` with a `3m × 3m` matrix `W` built from `M`. `W` depends only on `M`,
//! which is fixed for a whole sequence, so [`FactorizedTransition::set_matrix`] builds it once
//! and each time step costs one `(B × 3m)·(3m × 3m)` and one `(B × 2m)·(2m × 2m)` product.
//! Likewise the backward pass accumulates `∂L/∂W` over all steps in a [`TransitionGrad`] and
//! folds it into `∂L/∂M` once ([`TransitionGrad::finish`]).

use faer::Accum;

use crate::error::{Result, check_len, check_positive};
use mts3_kernels::Real;
use mts3_kernels::{Trans, gemm};

/// The transition matrix `M` (row-major `2m × 2m`) and its propagation matrix `W` (`3m × 3m`).
///
/// `Mᵀ` and `Wᵀ` are kept as well: every per-step product then reads its right-hand matrix as
/// stored, which is faer's fast path for the few-row products of a filter step (at 4 rows,
/// `(4 × 90)·(90 × 90)` took 0.71 µs with `W` as stored against 4.5 µs through a transposed
/// view; `cargo run --release -p mts3-belief --example small_products`).
#[derive(Debug, Clone)]
pub struct FactorizedTransition<T> {
    m: usize,
    matrix: Vec<T>,
    matrix_t: Vec<T>,
    w: Vec<T>,
    w_t: Vec<T>,
}

/// Accumulated gradients of a [`FactorizedTransition`]: `∂L/∂M` from the mean products and
/// `∂L/∂W` from the covariance products, until [`TransitionGrad::finish`] folds the latter in.
#[derive(Debug, Clone)]
pub struct TransitionGrad<T> {
    m: usize,
    matrix: Vec<T>,
    w: Vec<T>,
}

/// Block indices of the covariance row `[σu | σl | σs]`.
const U: usize = 0;
const L: usize = 1;
const S: usize = 2;

impl<T: Real> FactorizedTransition<T> {
    /// A transition of latent size `m` set to `M = I`.
    pub fn identity(m: usize) -> Result<Self> {
        check_positive("latent size m", m)?;
        let mut matrix = vec![T::zero(); 4 * m * m];
        for i in 0..2 * m {
            matrix[i * 2 * m + i] = T::one();
        }
        Self::new(&matrix, m)
    }

    /// A transition with matrix `matrix` (row-major `2m × 2m`).
    pub fn new(matrix: &[T], m: usize) -> Result<Self> {
        check_positive("latent size m", m)?;
        let mut t = Self {
            m,
            matrix: vec![T::zero(); 4 * m * m],
            matrix_t: vec![T::zero(); 4 * m * m],
            w: vec![T::zero(); 9 * m * m],
            w_t: vec![T::zero(); 9 * m * m],
        };
        t.set_matrix(matrix)?;
        Ok(t)
    }

    /// Latent size `m`.
    pub fn m(&self) -> usize {
        self.m
    }

    /// The matrix `M`, row-major `2m × 2m`.
    pub fn matrix(&self) -> &[T] {
        &self.matrix
    }

    /// The propagation matrix `W` (`3m × 3m`, row-major) with `fact(M, Σ) = cov · W`.
    pub fn propagation_matrix(&self) -> &[T] {
        &self.w
    }

    /// `Mᵀ`, row-major `2m × 2m`: `M` input-major, for the batch-1 row kernels (`crate::row`).
    pub(crate) fn matrix_t(&self) -> &[T] {
        &self.matrix_t
    }

    /// Replaces `M` (e.g. after an optimizer step) and rebuilds `W`. No allocation.
    pub fn set_matrix(&mut self, matrix: &[T]) -> Result<()> {
        let m = self.m;
        check_len("transition matrix (2m × 2m)", matrix.len(), 4 * m * m)?;
        crate::belief::check_finite("transition matrix", matrix)?;
        self.matrix.copy_from_slice(matrix);
        let two = T::one() + T::one();
        let n3 = 3 * m;
        for i in 0..m {
            for j in 0..m {
                let a = matrix[i * 2 * m + j];
                let b = matrix[i * 2 * m + m + j];
                let c = matrix[(m + i) * 2 * m + j];
                let d = matrix[(m + i) * 2 * m + m + j];
                // W[in block · m + j, out block · m + i] is the coefficient of σ_in[j] in out[i].
                let w = &mut self.w;
                let at = |bi: usize, bo: usize| (bi * m + j) * n3 + bo * m + i;
                w[at(U, U)] = a * a;
                w[at(U, L)] = c * c;
                w[at(U, S)] = c * a;
                w[at(L, U)] = b * b;
                w[at(L, L)] = d * d;
                w[at(L, S)] = d * b;
                w[at(S, U)] = two * a * b;
                w[at(S, L)] = two * c * d;
                w[at(S, S)] = d * a + c * b;
            }
        }
        transpose_into(&self.matrix, 2 * m, &mut self.matrix_t);
        transpose_into(&self.w, n3, &mut self.w_t);
        Ok(())
    }

    fn rows(&self, what: &'static str, len: usize, width: usize) -> Result<usize> {
        if len % width != 0 {
            return Err(crate::BeliefError::Ragged {
                what,
                len,
                row: width,
            });
        }
        Ok(len / width)
    }

    /// `out (B × 2m) [+]= mean · Mᵀ`: each row's mean mapped through `M`.
    pub fn forward_mean(&self, mean: &[T], out: &mut [T], accum: Accum) -> Result<()> {
        let n2 = 2 * self.m;
        let rows = self.rows("transition input mean", mean.len(), n2)?;
        check_len("transition output mean", out.len(), mean.len())?;
        gemm(
            out,
            rows,
            n2,
            accum == Accum::Add,
            mean,
            rows,
            n2,
            Trans::No,
            &self.matrix_t,
            n2,
            n2,
            Trans::No,
            T::one(),
        );
        Ok(())
    }

    /// `out (B × 3m) [+]= fact(M, Σ)` for covariance rows `cov` (`B × 3m`, `[σu | σl | σs]`).
    pub fn forward_cov(&self, cov: &[T], out: &mut [T], accum: Accum) -> Result<()> {
        let n3 = 3 * self.m;
        let rows = self.rows("transition input covariance", cov.len(), n3)?;
        check_len("transition output covariance", out.len(), cov.len())?;
        gemm(
            out,
            rows,
            n3,
            accum == Accum::Add,
            cov,
            rows,
            n3,
            Trans::No,
            &self.w,
            n3,
            n3,
            Trans::No,
            T::one(),
        );
        Ok(())
    }

    /// `out (B × 3m) [+]= fact(M, diag var)` for a diagonal covariance `var` (`B × 2m`,
    /// `[var_u | var_l]`), i.e. `σs = 0`: the abstract action's covariance.
    pub fn forward_diag_cov(&self, var: &[T], out: &mut [T], accum: Accum) -> Result<()> {
        let (n2, n3) = (2 * self.m, 3 * self.m);
        let rows = self.rows("transition input variance", var.len(), n2)?;
        check_len("transition output covariance", out.len(), rows * n3)?;
        gemm(
            out,
            rows,
            n3,
            accum == Accum::Add,
            var,
            rows,
            n2,
            Trans::No,
            &self.w[..n2 * n3],
            n2,
            n3,
            Trans::No,
            T::one(),
        );
        Ok(())
    }

    /// Backward of [`Self::forward_mean`]: `grad_mean += grad_out · M`, `∂L/∂M += grad_outᵀ · mean`.
    pub fn backward_mean(
        &self,
        mean: &[T],
        grad_out: &[T],
        grad_mean: &mut [T],
        grad: &mut TransitionGrad<T>,
    ) -> Result<()> {
        grad.check(self)?;
        self.backward_mean_input(grad_out, grad_mean)?;
        grad.accumulate_mean(self, mean, grad_out)
    }

    /// The input part of [`Self::backward_mean`]: `grad_mean += grad_out · M`. With
    /// [`TransitionGrad::accumulate_mean`] over all steps at once afterwards, a filter's backward
    /// pass does one product with `T·B` rows for `∂L/∂M` instead of one outer product per step.
    pub fn backward_mean_input(&self, grad_out: &[T], grad_mean: &mut [T]) -> Result<()> {
        let n2 = 2 * self.m;
        let rows = self.rows("transition output gradient", grad_out.len(), n2)?;
        check_len("transition input gradient", grad_mean.len(), grad_out.len())?;
        gemm(
            grad_mean,
            rows,
            n2,
            true,
            grad_out,
            rows,
            n2,
            Trans::No,
            &self.matrix,
            n2,
            n2,
            Trans::No,
            T::one(),
        );
        Ok(())
    }

    /// Backward of [`Self::forward_cov`]: `grad_cov += grad_out · Wᵀ`, `∂L/∂W += covᵀ · grad_out`.
    pub fn backward_cov(
        &self,
        cov: &[T],
        grad_out: &[T],
        grad_cov: &mut [T],
        grad: &mut TransitionGrad<T>,
    ) -> Result<()> {
        grad.check(self)?;
        self.backward_cov_input(grad_out, grad_cov)?;
        grad.accumulate_cov(self, cov, grad_out)
    }

    /// The input part of [`Self::backward_cov`]: `grad_cov += grad_out · Wᵀ` (see
    /// [`Self::backward_mean_input`] and [`TransitionGrad::accumulate_cov`]).
    pub fn backward_cov_input(&self, grad_out: &[T], grad_cov: &mut [T]) -> Result<()> {
        let n3 = 3 * self.m;
        let rows = self.rows("transition output gradient", grad_out.len(), n3)?;
        check_len("transition input gradient", grad_cov.len(), grad_out.len())?;
        gemm(
            grad_cov,
            rows,
            n3,
            true,
            grad_out,
            rows,
            n3,
            Trans::No,
            &self.w_t,
            n3,
            n3,
            Trans::No,
            T::one(),
        );
        Ok(())
    }

    /// Backward of [`Self::forward_diag_cov`].
    pub fn backward_diag_cov(
        &self,
        var: &[T],
        grad_out: &[T],
        grad_var: &mut [T],
        grad: &mut TransitionGrad<T>,
    ) -> Result<()> {
        let (n2, n3) = (2 * self.m, 3 * self.m);
        let rows = self.rows("transition input variance", var.len(), n2)?;
        check_len("transition output gradient", grad_out.len(), rows * n3)?;
        check_len("transition input gradient", grad_var.len(), var.len())?;
        grad.check(self)?;
        let w = &self.w[..n2 * n3];
        gemm(
            grad_var,
            rows,
            n2,
            true,
            grad_out,
            rows,
            n3,
            Trans::No,
            w,
            n2,
            n3,
            Trans::Yes,
            T::one(),
        );
        let gw = &mut grad.w[..n2 * n3];
        gemm(
            gw,
            n2,
            n3,
            true,
            var,
            rows,
            n2,
            Trans::Yes,
            grad_out,
            rows,
            n3,
            Trans::No,
            T::one(),
        );
        Ok(())
    }
}

impl<T: Real> TransitionGrad<T> {
    /// A zero gradient for transitions of latent size `m`.
    pub fn zeros(m: usize) -> Self {
        Self {
            m,
            matrix: vec![T::zero(); 4 * m * m],
            w: vec![T::zero(); 9 * m * m],
        }
    }

    fn check(&self, t: &FactorizedTransition<T>) -> Result<()> {
        check_len("transition gradient (latent size)", self.m, t.m)
    }

    /// `∂L/∂M += grad_outᵀ · mean` for any number of rows of `mean` and `grad_out` (`N × 2m`
    /// each): the parameter part of [`FactorizedTransition::backward_mean`], for all steps of a
    /// sequence at once.
    pub fn accumulate_mean(
        &mut self,
        t: &FactorizedTransition<T>,
        mean: &[T],
        grad_out: &[T],
    ) -> Result<()> {
        self.check(t)?;
        let n2 = 2 * self.m;
        let rows = t.rows("transition input mean", mean.len(), n2)?;
        check_len("transition output gradient", grad_out.len(), mean.len())?;
        gemm(
            &mut self.matrix,
            n2,
            n2,
            true,
            grad_out,
            rows,
            n2,
            Trans::Yes,
            mean,
            rows,
            n2,
            Trans::No,
            T::one(),
        );
        Ok(())
    }

    /// `∂L/∂W += covᵀ · grad_out` for any number of rows (`N × 3m` each): the parameter part of
    /// [`FactorizedTransition::backward_cov`]; [`Self::finish`] folds it into `∂L/∂M`.
    pub fn accumulate_cov(
        &mut self,
        t: &FactorizedTransition<T>,
        cov: &[T],
        grad_out: &[T],
    ) -> Result<()> {
        self.check(t)?;
        let n3 = 3 * self.m;
        let rows = t.rows("transition input covariance", cov.len(), n3)?;
        check_len("transition output gradient", grad_out.len(), cov.len())?;
        gemm(
            &mut self.w,
            n3,
            n3,
            true,
            cov,
            rows,
            n3,
            Trans::Yes,
            grad_out,
            rows,
            n3,
            Trans::No,
            T::one(),
        );
        Ok(())
    }

    /// Sets the gradient to zero (start of a training step).
    pub fn reset(&mut self) {
        self.matrix.fill(T::zero());
        self.w.fill(T::zero());
    }

    /// Folds the accumulated `∂L/∂W` into `∂L/∂M` through `W = W(M)` (docs/math.md (M18)), clears
    /// `∂L/∂W`, and returns `∂L/∂M` (row-major `2m × 2m`). Call once after the last backward.
    pub fn finish(&mut self, t: &FactorizedTransition<T>) -> Result<&[T]> {
        self.check(t)?;
        let m = self.m;
        let n3 = 3 * m;
        let two = T::one() + T::one();
        let mat = &t.matrix;
        for i in 0..m {
            for j in 0..m {
                let at = |bi: usize, bo: usize| (bi * m + j) * n3 + bo * m + i;
                let g = |bi, bo| self.w[at(bi, bo)];
                let a = mat[i * 2 * m + j];
                let b = mat[i * 2 * m + m + j];
                let c = mat[(m + i) * 2 * m + j];
                let d = mat[(m + i) * 2 * m + m + j];
                let ga = two * a * g(U, U) + c * g(U, S) + two * b * g(S, U) + d * g(S, S);
                let gb = two * b * g(L, U) + d * g(L, S) + two * a * g(S, U) + c * g(S, S);
                let gc = two * c * g(U, L) + a * g(U, S) + two * d * g(S, L) + b * g(S, S);
                let gd = two * d * g(L, L) + b * g(L, S) + two * c * g(S, L) + a * g(S, S);
                self.matrix[i * 2 * m + j] += ga;
                self.matrix[i * 2 * m + m + j] += gb;
                self.matrix[(m + i) * 2 * m + j] += gc;
                self.matrix[(m + i) * 2 * m + m + j] += gd;
            }
        }
        self.w.fill(T::zero());
        Ok(&self.matrix)
    }

    /// `∂L/∂M` accumulated so far (complete only after [`Self::finish`]).
    pub fn matrix(&self) -> &[T] {
        &self.matrix
    }
}

impl<T: Real> FactorizedTransition<T> {
    /// `M = [[d11 I, d12 I], [d21 I, d22 I]]`: every block a multiple of the identity.
    ///
    /// The paper's initialisation (after RKN) is `block_scaled(m, [1, 0.2, −0.2, 1])`; the public
    /// code's (compat) is `block_scaled(m, [0, 0.2, −0.2, 0])`.
    pub fn block_scaled(m: usize, [d11, d12, d21, d22]: [T; 4]) -> Result<Self> {
        check_positive("latent size m", m)?;
        let n2 = 2 * m;
        let mut matrix = vec![T::zero(); n2 * n2];
        for i in 0..m {
            matrix[i * n2 + i] = d11;
            matrix[i * n2 + m + i] = d12;
            matrix[(m + i) * n2 + i] = d21;
            matrix[(m + i) * n2 + m + i] = d22;
        }
        Self::new(&matrix, m)
    }
}

/// `dst (n × n) = srcᵀ` for a row-major square `src`.
fn transpose_into<T: Copy>(src: &[T], n: usize, dst: &mut [T]) {
    for i in 0..n {
        for j in 0..n {
            dst[j * n + i] = src[i * n + j];
        }
    }
}
