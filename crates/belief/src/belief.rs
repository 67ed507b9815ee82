//! The factorized Gaussian belief and the diagonal Gaussian, owned and as views (docs/math.md §1).
//!
//! A belief over a `2m`-dim latent `z = [u; l]` (observed upper half, memory lower half) keeps
//! its covariance as three diagonals: `σu = diag Σuu`, `σl = diag Σll`, `σs = diag Σul`; every
//! other entry is zero. A batch of `B` beliefs lives in two row-major buffers:
//!
//! * `mean`: `B × 2m`, each row `[μu | μl]`;
//! * `cov`:  `B × 3m`, each row `[σu | σl | σs]`.
//!
//! The covariance row order is the order in which the decoder of the paper reads it
//! (`[σu, σl, σs]`), and it lets the factorized propagation run as one product (see
//! [`crate::transition`]).

use crate::error::{BeliefError, Result, check_len, check_positive};
use mts3_kernels::Real;

/// Shape of a batch of factorized beliefs: `batch` rows of latent size `m` (state `2m`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BeliefShape {
    /// Number of beliefs `B`.
    pub batch: usize,
    /// Latent observation size `m`; the state has `2m` entries.
    pub m: usize,
}

impl BeliefShape {
    /// Length of the mean buffer, `B · 2m`.
    pub fn mean_len(self) -> usize {
        self.batch * 2 * self.m
    }
    /// Length of the covariance buffer, `B · 3m`.
    pub fn cov_len(self) -> usize {
        self.batch * 3 * self.m
    }
    pub(crate) fn check(self, what: &'static str, mean: usize, cov: usize) -> Result<()> {
        check_positive("latent size m", self.m)?;
        check_len(what, mean, self.mean_len())?;
        check_len(what, cov, self.cov_len())
    }
}

/// Infers the batch size from a mean buffer of `B · 2m` elements.
fn batch_of(what: &'static str, mean_len: usize, m: usize) -> Result<usize> {
    check_positive("latent size m", m)?;
    if mean_len % (2 * m) != 0 {
        return Err(BeliefError::Ragged {
            what,
            len: mean_len,
            row: 2 * m,
        });
    }
    Ok(mean_len / (2 * m))
}

/// A read-only view of a batch of factorized beliefs.
#[derive(Debug, Clone, Copy)]
pub struct BeliefRef<'a, T> {
    /// `B × 2m`, rows `[μu | μl]`.
    pub mean: &'a [T],
    /// `B × 3m`, rows `[σu | σl | σs]`.
    pub cov: &'a [T],
    shape: BeliefShape,
}

/// A mutable view of a batch of factorized beliefs (also used for their gradients).
#[derive(Debug)]
pub struct BeliefMut<'a, T> {
    /// `B × 2m`, rows `[μu | μl]`.
    pub mean: &'a mut [T],
    /// `B × 3m`, rows `[σu | σl | σs]`.
    pub cov: &'a mut [T],
    shape: BeliefShape,
}

impl<'a, T: Real> BeliefRef<'a, T> {
    /// Views `mean` (`B × 2m`) and `cov` (`B × 3m`); checks the shapes only.
    pub fn new(mean: &'a [T], cov: &'a [T], m: usize) -> Result<Self> {
        let batch = batch_of("belief mean", mean.len(), m)?;
        let shape = BeliefShape { batch, m };
        shape.check("belief covariance", mean.len(), cov.len())?;
        Ok(Self { mean, cov, shape })
    }
    /// Batch size and latent size.
    pub fn shape(&self) -> BeliefShape {
        self.shape
    }
    /// Checks values: finite means, `σu, σl > 0` and `σu σl − σs² > 0` everywhere.
    pub fn validate(&self) -> Result<()> {
        validate_belief(self.mean, self.cov, self.shape)
    }
    /// Row `b`, split into its five `m`-vectors.
    pub fn row(&self, b: usize) -> BeliefRow<'a, T> {
        let m = self.shape.m;
        let mean = &self.mean[b * 2 * m..(b + 1) * 2 * m];
        let cov = &self.cov[b * 3 * m..(b + 1) * 3 * m];
        BeliefRow {
            mean_u: &mean[..m],
            mean_l: &mean[m..],
            var_u: &cov[..m],
            var_l: &cov[m..2 * m],
            cov_ul: &cov[2 * m..],
        }
    }
}

/// One belief of a batch, by part: `μu`, `μl`, `σu`, `σl`, `σs`.
#[derive(Debug, Clone, Copy)]
pub struct BeliefRow<'a, T> {
    /// Mean of the observed half `u`.
    pub mean_u: &'a [T],
    /// Mean of the memory half `l`.
    pub mean_l: &'a [T],
    /// `σu = diag Σuu`.
    pub var_u: &'a [T],
    /// `σl = diag Σll`.
    pub var_l: &'a [T],
    /// `σs = diag Σul`.
    pub cov_ul: &'a [T],
}

impl<'a, T: Real> BeliefMut<'a, T> {
    /// Views `mean` (`B × 2m`) and `cov` (`B × 3m`) mutably; checks the shapes only.
    pub fn new(mean: &'a mut [T], cov: &'a mut [T], m: usize) -> Result<Self> {
        let batch = batch_of("belief mean", mean.len(), m)?;
        let shape = BeliefShape { batch, m };
        shape.check("belief covariance", mean.len(), cov.len())?;
        Ok(Self { mean, cov, shape })
    }
    /// Batch size and latent size.
    pub fn shape(&self) -> BeliefShape {
        self.shape
    }
    /// A read-only view of the same buffers.
    pub fn as_ref(&self) -> BeliefRef<'_, T> {
        BeliefRef {
            mean: self.mean,
            cov: self.cov,
            shape: self.shape,
        }
    }
    /// Reborrows mutably (to pass the view on without giving it up).
    pub fn reborrow(&mut self) -> BeliefMut<'_, T> {
        BeliefMut {
            mean: self.mean,
            cov: self.cov,
            shape: self.shape,
        }
    }
    /// Sets every entry to zero (the usual start of a gradient accumulator).
    pub fn fill_zero(&mut self) {
        self.mean.fill(T::zero());
        self.cov.fill(T::zero());
    }
    /// Copies `src` into this view; the shapes must agree.
    pub fn copy_from(&mut self, src: BeliefRef<'_, T>) -> Result<()> {
        check_len("belief copy (mean)", src.mean.len(), self.mean.len())?;
        check_len("belief copy (cov)", src.cov.len(), self.cov.len())?;
        self.mean.copy_from_slice(src.mean);
        self.cov.copy_from_slice(src.cov);
        Ok(())
    }
}

/// An owned batch of factorized beliefs.
#[derive(Debug, Clone, PartialEq)]
pub struct Belief<T> {
    mean: Vec<T>,
    cov: Vec<T>,
    shape: BeliefShape,
}

impl<T: Real> Belief<T> {
    /// Takes ownership of `mean` (`B × 2m`) and `cov` (`B × 3m`, rows `[σu | σl | σs]`) after
    /// checking shapes and values (finite, positive variances, positive determinant).
    pub fn new(mean: Vec<T>, cov: Vec<T>, m: usize) -> Result<Self> {
        let shape = BeliefRef::new(&mean, &cov, m)?.shape;
        validate_belief(&mean, &cov, shape)?;
        Ok(Self { mean, cov, shape })
    }
    /// The isotropic belief `N(mean, diag)` with `σu = σl = var`, `σs = cov_ul`
    /// (docs/math.md (M36): mean 0, `σu = σl = 10`, `σs = 0`; the public code's `σs = 1` is compat
    /// option 4).
    pub fn isotropic(batch: usize, m: usize, mean: T, var: T, cov_ul: T) -> Result<Self> {
        check_positive("batch", batch)?;
        check_positive("latent size m", m)?;
        let shape = BeliefShape { batch, m };
        let mut cov = vec![var; shape.cov_len()];
        for b in 0..batch {
            cov[b * 3 * m + 2 * m..(b + 1) * 3 * m].fill(cov_ul);
        }
        Self::new(vec![mean; shape.mean_len()], cov, m)
    }
    /// All-zero buffers of the given shape: a gradient accumulator or an output to write into.
    /// Not a valid belief until written.
    pub fn zeros(shape: BeliefShape) -> Self {
        Self {
            mean: vec![T::zero(); shape.mean_len()],
            cov: vec![T::zero(); shape.cov_len()],
            shape,
        }
    }
    /// Batch size and latent size.
    pub fn shape(&self) -> BeliefShape {
        self.shape
    }
    /// `B × 2m` means.
    pub fn mean(&self) -> &[T] {
        &self.mean
    }
    /// `B × 3m` covariance diagonals `[σu | σl | σs]`.
    pub fn cov(&self) -> &[T] {
        &self.cov
    }
    /// Read-only view.
    pub fn view(&self) -> BeliefRef<'_, T> {
        BeliefRef {
            mean: &self.mean,
            cov: &self.cov,
            shape: self.shape,
        }
    }
    /// Mutable view.
    pub fn view_mut(&mut self) -> BeliefMut<'_, T> {
        BeliefMut {
            mean: &mut self.mean,
            cov: &mut self.cov,
            shape: self.shape,
        }
    }
    /// Gives back the buffers `(mean, cov)`.
    pub fn into_parts(self) -> (Vec<T>, Vec<T>) {
        (self.mean, self.cov)
    }
}

fn validate_finite<T: Real>(what: &'static str, xs: &[T]) -> Result<()> {
    match xs.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(index) => Err(BeliefError::NonFinite {
            what,
            index,
            value: xs[index].to_f64(),
        }),
    }
}

fn validate_positive<T: Real>(what: &'static str, xs: &[T]) -> Result<()> {
    validate_finite(what, xs)?;
    match xs.iter().position(|&x| x <= T::zero()) {
        None => Ok(()),
        Some(index) => Err(BeliefError::NonPositiveVariance {
            what,
            index,
            value: xs[index].to_f64(),
        }),
    }
}

fn validate_belief<T: Real>(mean: &[T], cov: &[T], shape: BeliefShape) -> Result<()> {
    validate_finite("belief mean", mean)?;
    validate_finite("belief covariance", cov)?;
    let m = shape.m;
    for b in 0..shape.batch {
        let row = &cov[b * 3 * m..(b + 1) * 3 * m];
        for i in 0..m {
            let (su, sl, ss) = (row[i], row[m + i], row[2 * m + i]);
            let det = su * sl - ss * ss;
            if su <= T::zero() || sl <= T::zero() || det <= T::zero() {
                return Err(BeliefError::NotPositiveDefinite {
                    row: b,
                    dim: i,
                    det: det.to_f64(),
                    su: su.to_f64(),
                    sl: sl.to_f64(),
                    ss: ss.to_f64(),
                });
            }
        }
    }
    Ok(())
}

/// A read-only view of a batch of diagonal Gaussians: `mean` and `var`, both `B × n`.
#[derive(Debug, Clone, Copy)]
pub struct DiagRef<'a, T> {
    /// `B × n` means.
    pub mean: &'a [T],
    /// `B × n` variances.
    pub var: &'a [T],
}

/// A mutable view of a batch of diagonal Gaussians (also used for their gradients).
#[derive(Debug)]
pub struct DiagMut<'a, T> {
    /// `B × n` means.
    pub mean: &'a mut [T],
    /// `B × n` variances.
    pub var: &'a mut [T],
}

impl<'a, T: Real> DiagRef<'a, T> {
    /// Views `mean` and `var`, which must have equal length.
    pub fn new(mean: &'a [T], var: &'a [T]) -> Result<Self> {
        check_len("diagonal Gaussian variance", var.len(), mean.len())?;
        Ok(Self { mean, var })
    }
    /// Checks values: finite means, finite positive variances.
    pub fn validate(&self) -> Result<()> {
        validate_finite("diagonal Gaussian mean", self.mean)?;
        validate_positive("diagonal Gaussian variance", self.var)
    }
}

impl<'a, T: Real> DiagMut<'a, T> {
    /// Views `mean` and `var` mutably; they must have equal length.
    pub fn new(mean: &'a mut [T], var: &'a mut [T]) -> Result<Self> {
        check_len("diagonal Gaussian variance", var.len(), mean.len())?;
        Ok(Self { mean, var })
    }
    /// A read-only view of the same buffers.
    pub fn as_ref(&self) -> DiagRef<'_, T> {
        DiagRef {
            mean: self.mean,
            var: self.var,
        }
    }
    /// Sets every entry to zero.
    pub fn fill_zero(&mut self) {
        self.mean.fill(T::zero());
        self.var.fill(T::zero());
    }
}

/// An owned batch of diagonal Gaussians `N(mean, diag var)`, `B × n` each.
#[derive(Debug, Clone, PartialEq)]
pub struct DiagGaussian<T> {
    mean: Vec<T>,
    var: Vec<T>,
}

impl<T: Real> DiagGaussian<T> {
    /// Takes ownership after checking shapes and values.
    pub fn new(mean: Vec<T>, var: Vec<T>) -> Result<Self> {
        let v = DiagRef::new(&mean, &var)?;
        v.validate()?;
        Ok(Self { mean, var })
    }
    /// `N(mean, var·I)` for every one of `len` entries (the paper's aggregation prior is `N(0, 1)`).
    pub fn constant(len: usize, mean: T, var: T) -> Result<Self> {
        check_positive("diagonal Gaussian size", len)?;
        Self::new(vec![mean; len], vec![var; len])
    }
    /// Zero buffers of `len` entries: an accumulator or an output to write into.
    pub fn zeros(len: usize) -> Self {
        Self {
            mean: vec![T::zero(); len],
            var: vec![T::zero(); len],
        }
    }
    /// Means.
    pub fn mean(&self) -> &[T] {
        &self.mean
    }
    /// Variances.
    pub fn var(&self) -> &[T] {
        &self.var
    }
    /// Read-only view.
    pub fn view(&self) -> DiagRef<'_, T> {
        DiagRef {
            mean: &self.mean,
            var: &self.var,
        }
    }
    /// Mutable view.
    pub fn view_mut(&mut self) -> DiagMut<'_, T> {
        DiagMut {
            mean: &mut self.mean,
            var: &mut self.var,
        }
    }
}

/// Checks that every element of `xs` is finite: for observations and other inputs that are not
/// part of a belief.
pub fn check_finite<T: Real>(what: &'static str, xs: &[T]) -> Result<()> {
    validate_finite(what, xs)
}

/// Checks that every element of `xs` is a finite, positive variance.
pub fn check_variances<T: Real>(what: &'static str, xs: &[T]) -> Result<()> {
    validate_positive(what, xs)
}
