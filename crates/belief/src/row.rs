//! Batch-1 row kernels: the per-step forms of the belief algebra for a streaming filter that
//! runs one belief at a time (docs/math.md §2–§8).
//!
//! Same formulas as the batched operations — the observation update and the set update's gain
//! form *are* the batched ones' per-row code — but with the transition products as
//! [`RowProduct`]s over transitions packed once ([`RowTransition`]) instead of faer products,
//! which at one row cost more in call overhead than in arithmetic. Everything is
//! `#[inline(always)]` and generic, so it is compiled inside the caller: a caller run in the
//! AVX2 copy of `mts3_kernels::Isa::run` gets eight-lane loops. The products here round each
//! multiply–add twice ([`RowProduct::apply`]; no `fma` anywhere in this file), so under the FMA
//! rule of `mts3_kernels::simd` every instruction set gives the same bits.
//!
//! Buffers are one belief's `mean` (`2m`, `[μu | μl]`) and `cov` (`3m`, `[σu | σl | σs]`);
//! lengths are the caller's contract (checked in debug builds), and nothing allocates after
//! construction.

use faer::Accum;

use crate::aggregation::aggregate_element;
use crate::row_product::RowProduct;
use crate::set_update::gain_form;
use crate::transition::FactorizedTransition;
use mts3_kernels::Real;

/// A [`FactorizedTransition`] packed for the row kernels: `M μ` and `fact(M, Σ)` as
/// [`RowProduct`]s over `Mᵀ` and the propagation matrix `W(M)` (docs/math.md (M16)). A copy:
/// later changes to the transition do not reach it.
#[derive(Debug, Clone)]
pub struct RowTransition<T> {
    mean: RowProduct<T>,
    cov: RowProduct<T>,
    /// `W`'s first `2m` rows: `fact(M, diag var)`, whose `σs` inputs are zero.
    diag_cov: RowProduct<T>,
}

impl<T: Real> RowTransition<T> {
    /// Packs `t`.
    pub fn new(t: &FactorizedTransition<T>) -> Self {
        let m = t.m();
        let (n2, n3) = (2 * m, 3 * m);
        let w = t.propagation_matrix();
        let pack = |w: &[T], input, output| {
            RowProduct::from_input_major(w, input, output)
                .expect("a transition's matrices have the lengths of its latent size")
        };
        Self {
            mean: pack(t.matrix_t(), n2, n2),
            cov: pack(w, n3, n3),
            diag_cov: pack(&w[..n2 * n3], n2, n3),
        }
    }

    /// Latent size `m`.
    pub fn m(&self) -> usize {
        self.mean.input() / 2
    }

    /// `y += M x` for one mean (`2m`).
    #[inline(always)]
    fn row_mean(&self, x: &[T], y: &mut [T]) {
        self.mean.apply(x, None, y, Accum::Add);
    }
    /// `y += fact(M, Σ)` for one covariance row (`3m`).
    #[inline(always)]
    fn row_cov(&self, cov: &[T], y: &mut [T]) {
        self.cov.apply(cov, None, y, Accum::Add);
    }
    /// `y += fact(M, diag var)` for one diagonal covariance (`2m`, `σs = 0`).
    #[inline(always)]
    fn row_diag_cov(&self, var: &[T], y: &mut [T]) {
        self.diag_cov.apply(var, None, y, Accum::Add);
    }
}

/// [`crate::observation_update`] of one belief with observation `w` and variance `r` (`m`
/// each): writes the posterior `post_mean`, `post_cov`.
#[inline(always)]
pub fn observation_update_row<T: Real>(
    prior_mean: &[T],
    prior_cov: &[T],
    w: &[T],
    r: &[T],
    post_mean: &mut [T],
    post_cov: &mut [T],
) {
    let m = w.len();
    debug_assert!(r.len() == m && prior_mean.len() == 2 * m && prior_cov.len() == 3 * m);
    // Equal-length slices let the compiler drop bounds checks and vectorize the loop.
    let (mu, ml) = prior_mean.split_at(m);
    let (su, rest) = prior_cov.split_at(m);
    let (sl, ss) = rest.split_at(m);
    let (qmu, qml) = post_mean.split_at_mut(m);
    let (qsu, rest) = post_cov.split_at_mut(m);
    let (qsl, qss) = rest.split_at_mut(m);
    for i in 0..m {
        let inv = T::one() / (su[i] + r[i]);
        let e = w[i] - mu[i];
        qmu[i] = mu[i] + su[i] * e * inv;
        qml[i] = ml[i] + ss[i] * e * inv;
        qsu[i] = su[i] * r[i] * inv;
        qsl[i] = (su[i] * sl[i] - ss[i] * ss[i] + sl[i] * r[i]) * inv;
        qss[i] = ss[i] * r[i] * inv;
    }
}

/// The running sums of a set update (docs/math.md (M11)) folded in one observation at a time:
/// `S = Σ 1/ν_n`, `P = Σ β_n/ν_n` over the window's observed steps so far.
#[derive(Debug, Clone, PartialEq)]
pub struct SetSums<T> {
    s: Vec<T>,
    p: Vec<T>,
}

impl<T: Real> SetSums<T> {
    /// Copies `other`'s sums into these, reusing their storage (a branch of a filter's state:
    /// no allocation when both have the same latent size).
    pub fn copy_from(&mut self, other: &Self) {
        self.s.clone_from(&other.s);
        self.p.clone_from(&other.p);
    }

    /// Empty sums (the empty set) for latent size `m`.
    pub fn new(m: usize) -> Self {
        Self {
            s: vec![T::zero(); m],
            p: vec![T::zero(); m],
        }
    }

    /// Back to the empty set.
    pub fn clear(&mut self) {
        self.s.fill(T::zero());
        self.p.fill(T::zero());
    }

    /// Folds in one abstract observation `β` with variance `ν` (`m` each).
    #[inline(always)]
    pub fn add(&mut self, beta: &[T], nu: &[T]) {
        for (((s, p), &b), &v) in self.s.iter_mut().zip(&mut self.p).zip(beta).zip(nu) {
            let inv = T::one() / v;
            *s += inv;
            *p += b * inv;
        }
    }

    /// The set update of the prior (`prior_mean`, `prior_cov`) by the set folded in so far,
    /// written into `post_mean`, `post_cov`; bit for bit [`crate::set_update`] of the same set.
    #[inline(always)]
    pub fn update(
        &self,
        prior_mean: &[T],
        prior_cov: &[T],
        post_mean: &mut [T],
        post_cov: &mut [T],
    ) {
        let m = self.s.len();
        debug_assert!(prior_mean.len() == 2 * m && prior_cov.len() == 3 * m);
        for i in 0..m {
            let prior_i = [
                prior_mean[i],
                prior_mean[m + i],
                prior_cov[i],
                prior_cov[m + i],
                prior_cov[2 * m + i],
            ];
            let [mu, ml, su, sl, ss] = gain_form(self.s[i], self.p[i], prior_i);
            (post_mean[i], post_mean[m + i]) = (mu, ml);
            (post_cov[i], post_cov[m + i], post_cov[2 * m + i]) = (su, sl, ss);
        }
    }
}

/// The running sums of a Bayesian aggregation (docs/math.md (M13)) folded in one element at a time,
/// with its diagonal prior `N(μ0, σ0)`: `S = Σ 1/ρ_n`, `P = Σ (α_n − μ0)/ρ_n`.
#[derive(Debug, Clone, PartialEq)]
pub struct AggregationSums<T> {
    prior_mean: Vec<T>,
    prior_var: Vec<T>,
    s: Vec<T>,
    p: Vec<T>,
}

impl<T: Real> AggregationSums<T> {
    /// Copies `other`'s prior and sums into these, reusing their storage (no allocation when
    /// both have the same size).
    pub fn copy_from(&mut self, other: &Self) {
        self.prior_mean.clone_from(&other.prior_mean);
        self.prior_var.clone_from(&other.prior_var);
        self.s.clone_from(&other.s);
        self.p.clone_from(&other.p);
    }

    /// Empty sums over the prior `N(prior_mean, diag prior_var)` (the paper's is `N(0, 1)`).
    pub fn new(prior_mean: &[T], prior_var: &[T]) -> crate::Result<Self> {
        crate::error::check_len(
            "aggregation prior variance",
            prior_var.len(),
            prior_mean.len(),
        )?;
        crate::check_variances("aggregation prior variance", prior_var)?;
        let n = prior_mean.len();
        Ok(Self {
            prior_mean: prior_mean.to_vec(),
            prior_var: prior_var.to_vec(),
            s: vec![T::zero(); n],
            p: vec![T::zero(); n],
        })
    }

    /// Back to the empty set.
    pub fn clear(&mut self) {
        self.s.fill(T::zero());
        self.p.fill(T::zero());
    }

    /// Folds in one element `α` with variance `ρ`.
    #[inline(always)]
    pub fn add(&mut self, alpha: &[T], rho: &[T]) {
        for ((((s, p), &a), &r), &mu0) in self
            .s
            .iter_mut()
            .zip(&mut self.p)
            .zip(alpha)
            .zip(rho)
            .zip(&self.prior_mean)
        {
            let inv = T::one() / r;
            *s += inv;
            *p += (a - mu0) * inv;
        }
    }

    /// Writes the aggregated Gaussian of the elements folded in so far into `mean`, `var` and
    /// clears the sums for the next set; bit for bit [`crate::bayesian_aggregation`].
    #[inline(always)]
    pub fn finish(&mut self, mean: &mut [T], var: &mut [T]) {
        for (((((mu, v), s), p), &mu0), &s0) in mean
            .iter_mut()
            .zip(var)
            .zip(&mut self.s)
            .zip(&mut self.p)
            .zip(&self.prior_mean)
            .zip(&self.prior_var)
        {
            (*mu, *v) = aggregate_element(mu0, s0, *s, *p);
            (*s, *p) = (T::zero(), T::zero());
        }
    }
}

/// The part of a fast predict that is constant over a window: the task term plus the process
/// noise, `C μtask` and `fact(C, Σtask) + diag(Q)` (docs/math.md (M21); the one-level model's is
/// `0`, `diag(Q)`). The row form of [`crate::TaskTerm`].
#[derive(Debug, Clone, PartialEq)]
pub struct FastPredictTerm<T> {
    mean: Vec<T>,
    cov: Vec<T>,
}

impl<T: Real> FastPredictTerm<T> {
    /// Copies `other`'s term into this one, reusing its storage (no allocation when both have
    /// the same size).
    pub fn copy_from(&mut self, other: &Self) {
        self.mean.clone_from(&other.mean);
        self.cov.clone_from(&other.cov);
    }

    /// The term without a task: `0`, `diag(noise)` (`noise` is `[Q_u | Q_l]`, `2m`).
    pub fn without_task(noise: &[T]) -> Self {
        let m = noise.len() / 2;
        let mut t = Self {
            mean: vec![T::zero(); 2 * m],
            cov: vec![T::zero(); 3 * m],
        };
        t.set_without_task(noise);
        t
    }

    /// Resets the term to `0`, `diag(noise)`.
    pub fn set_without_task(&mut self, noise: &[T]) {
        let n2 = self.mean.len();
        self.mean.fill(T::zero());
        self.cov.fill(T::zero());
        self.cov[..n2].copy_from_slice(noise);
    }

    /// Sets the term of the task belief (`task_mean`, `task_cov`) through `c`, plus `noise`:
    /// once per window.
    #[inline(always)]
    pub fn set(&mut self, c: &RowTransition<T>, task_mean: &[T], task_cov: &[T], noise: &[T]) {
        let n2 = self.mean.len();
        self.mean.fill(T::zero());
        c.row_mean(task_mean, &mut self.mean);
        self.cov.fill(T::zero());
        c.row_cov(task_cov, &mut self.cov);
        for (v, &q) in self.cov[..n2].iter_mut().zip(noise) {
            *v += q;
        }
    }

    /// `C μtask`, `2m`.
    pub fn mean(&self) -> &[T] {
        &self.mean
    }

    /// `fact(C, Σtask) + diag(Q)`, `3m`.
    pub fn cov(&self) -> &[T] {
        &self.cov
    }
}

/// [`crate::fast_predict`] of one belief: `μ⁻ = A μ⁺ + b(a) + C μtask`,
/// `Σ⁻ = fact(A, Σ⁺) + fact(C, Σtask) + diag(Q)`, with the window's constant part in `term`.
#[inline(always)]
pub fn fast_predict_row<T: Real>(
    a: &RowTransition<T>,
    post_mean: &[T],
    post_cov: &[T],
    control: &[T],
    term: &FastPredictTerm<T>,
    prior_mean: &mut [T],
    prior_cov: &mut [T],
) {
    prior_mean.copy_from_slice(control);
    a.row_mean(post_mean, prior_mean);
    for (p, &c) in prior_mean.iter_mut().zip(&term.mean) {
        *p += c;
    }
    prior_cov.copy_from_slice(&term.cov);
    a.row_cov(post_cov, prior_cov);
}

/// [`crate::task_predict_coupled`] of one belief: `μ⁻ = X μ⁺ + Y μα (+ C_up μ_up)`,
/// `Σ⁻ = fact(X, Σ⁺) [+ fact(Y, diag σα)] (+ fact(C_up, Σ_up)) + diag(S)`. `action_var = None`
/// leaves the action covariance out (compat option 2); `upper` is `(C_up, μ_up, Σ_up)`.
/// Exactly [`task_predict_row_posterior`] followed by [`task_predict_row_rest`].
#[inline(always)]
pub fn task_predict_row<T: Real>(
    x: &RowTransition<T>,
    y: &RowTransition<T>,
    post_mean: &[T],
    post_cov: &[T],
    action_mean: &[T],
    action_var: Option<&[T]>,
    upper: Option<(&RowTransition<T>, &[T], &[T])>,
    noise: &[T],
    prior_mean: &mut [T],
    prior_cov: &mut [T],
) {
    task_predict_row_posterior(x, post_mean, post_cov, prior_mean, prior_cov);
    task_predict_row_rest(
        y,
        action_mean,
        action_var,
        upper,
        noise,
        prior_mean,
        prior_cov,
    );
}

/// The first part of [`task_predict_row`], which needs only the last window's posterior:
/// `μ⁻ = X μ⁺`, `Σ⁻ = fact(X, Σ⁺)`. A streaming filter runs it as soon as that posterior is
/// known, at the window's last step, and the rest at the next window's first.
#[inline(always)]
pub fn task_predict_row_posterior<T: Real>(
    x: &RowTransition<T>,
    post_mean: &[T],
    post_cov: &[T],
    prior_mean: &mut [T],
    prior_cov: &mut [T],
) {
    prior_mean.fill(T::zero());
    x.row_mean(post_mean, prior_mean);
    prior_cov.fill(T::zero());
    x.row_cov(post_cov, prior_cov);
}

/// The rest of [`task_predict_row`] on the output of [`task_predict_row_posterior`]: adds
/// `Y μα (+ C_up μ_up)` to the mean and `[fact(Y, diag σα)] (+ fact(C_up, Σ_up)) + diag(S)` to
/// the covariance.
#[inline(always)]
pub fn task_predict_row_rest<T: Real>(
    y: &RowTransition<T>,
    action_mean: &[T],
    action_var: Option<&[T]>,
    upper: Option<(&RowTransition<T>, &[T], &[T])>,
    noise: &[T],
    prior_mean: &mut [T],
    prior_cov: &mut [T],
) {
    y.row_mean(action_mean, prior_mean);
    if let Some(var) = action_var {
        y.row_diag_cov(var, prior_cov);
    }
    if let Some((c, up_mean, up_cov)) = upper {
        c.row_mean(up_mean, prior_mean);
        c.row_cov(up_cov, prior_cov);
    }
    for (v, &s) in prior_cov[..noise.len()].iter_mut().zip(noise) {
        *v += s;
    }
}
