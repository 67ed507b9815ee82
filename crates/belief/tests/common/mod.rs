//! Shared test support: a seeded generator of valid beliefs and sets, dense `faer` references,
//! and a central finite-difference checker.

#![allow(dead_code)]

use faer::Mat;
use faer::linalg::solvers::DenseSolveCore;

/// The source of a case's random inputs: either a *tape* of uniforms drawn by proptest (the
/// property tests: every number on the tape is a value of the case, so a failure shrinks — a
/// uniform shrinks towards 0, which maps to the low end of each range and to a normal of 0 — and
/// a persisted failure replays exactly), or SplitMix64 from a seed (the plain loops of
/// `precision.rs`). A tape shorter than a case's draws is read cyclically.
pub struct Rng {
    state: u64,
    tape: Option<(Vec<f64>, usize)>,
}

/// Length of a proptest case's tape of uniforms.
pub const TAPE: usize = 1024;

/// A tape of [`TAPE`] uniforms in `[0, 1)`: the structured input of a property-test case.
pub fn tape() -> impl proptest::strategy::Strategy<Value = Vec<f64>> {
    proptest::collection::vec(0.0f64..1.0, TAPE)
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
            tape: None,
        }
    }
    /// Reads its draws from `tape` (see [`tape`]).
    pub fn from_tape(tape: Vec<f64>) -> Self {
        assert!(!tape.is_empty());
        Self {
            state: 0,
            tape: Some((tape, 0)),
        }
    }
    pub fn next_u64(&mut self) -> u64 {
        if self.tape.is_some() {
            return (self.unit() * (1u64 << 53) as f64) as u64;
        }
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        if let Some((t, i)) = &mut self.tape {
            let v = t[*i % t.len()];
            *i += 1;
            return v;
        }
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Log-uniform in `[lo, hi]`: variances spread over orders of magnitude.
    pub fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        (lo.ln() + (hi.ln() - lo.ln()) * self.unit()).exp()
    }
    pub fn normal(&mut self) -> f64 {
        // On a tape, `1 − u` so that the shrunk draw u = 0 gives the normal 0, not the tail.
        let u = self.unit();
        let u1 = if self.tape.is_some() { 1.0 - u } else { u }.max(1e-300);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
    pub fn normals(&mut self, n: usize, scale: f64) -> Vec<f64> {
        (0..n).map(|_| scale * self.normal()).collect()
    }
    pub fn variances(&mut self, n: usize, lo: f64, hi: f64) -> Vec<f64> {
        (0..n).map(|_| self.log_uniform(lo, hi)).collect()
    }
    pub fn bools(&mut self, n: usize, p_true: f64) -> Vec<bool> {
        (0..n).map(|_| self.unit() < p_true).collect()
    }
}

/// A random valid batch of beliefs: variances log-uniform in [0.05, 10], correlation of the two
/// halves in (−0.9, 0.9). Returns `(mean B×2m, cov B×3m)`.
pub fn random_belief(rng: &mut Rng, batch: usize, m: usize) -> (Vec<f64>, Vec<f64>) {
    let mean = rng.normals(batch * 2 * m, 1.0);
    let mut cov = vec![0.0; batch * 3 * m];
    for b in 0..batch {
        for i in 0..m {
            let su = rng.log_uniform(0.05, 10.0);
            let sl = rng.log_uniform(0.05, 10.0);
            let rho = rng.uniform(-0.9, 0.9);
            cov[b * 3 * m + i] = su;
            cov[b * 3 * m + m + i] = sl;
            cov[b * 3 * m + 2 * m + i] = rho * (su * sl).sqrt();
        }
    }
    (mean, cov)
}

/// Dense `2m × 2m` covariance of row `b` of a factorized belief.
pub fn dense_cov(cov: &[f64], m: usize, b: usize) -> Mat<f64> {
    let row = &cov[b * 3 * m..(b + 1) * 3 * m];
    Mat::from_fn(2 * m, 2 * m, |i, j| {
        if i == j {
            row[i]
        } else if i + m == j {
            row[2 * m + i]
        } else if j + m == i {
            row[2 * m + j]
        } else {
            0.0
        }
    })
}

pub fn dense_inverse(a: &Mat<f64>) -> Mat<f64> {
    a.as_ref().partial_piv_lu().inverse()
}

/// Reads the factorized diagonals back out of a dense covariance and returns the largest
/// magnitude of any entry outside those three diagonals (which must be zero for the factorized
/// representation to be exact).
pub fn factor_dense(c: &Mat<f64>, m: usize) -> (Vec<f64>, f64) {
    let mut row = vec![0.0; 3 * m];
    let mut off = 0.0f64;
    for i in 0..2 * m {
        for j in 0..2 * m {
            let v = c[(i, j)];
            if i == j {
                row[i] = v;
            } else if i + m == j {
                row[2 * m + i] = v;
            } else if j + m == i {
                // Symmetry partner of σs.
                off = off.max((v - c[(j, i)]).abs());
            } else {
                off = off.max(v.abs());
            }
        }
    }
    (row, off)
}

/// Largest absolute difference, relative to `max(1, max |b|)`.
pub fn max_rel_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1.0f64, |s, x| s.max(x.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f64, |d, (x, y)| d.max((x - y).abs()))
        / scale
}

/// Norm-wise relative error `‖a − b‖ / max(‖a‖, ‖b‖, 1e-12)`.
pub fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    rel_err_floor(a, b, 1e-12)
}

/// `‖a − b‖ / max(‖a‖, ‖b‖, floor, 1e-12)`: [`rel_err`] with a larger floor, for a gradient
/// that is tiny beside the other inputs' of the same function. A central difference's error is
/// absolute (the rounding of the function's value over the step), the same for every input, so
/// a gradient 10⁻⁴ of the largest one cannot be checked to the same relative precision.
pub fn rel_err_floor(a: &[f64], b: &[f64], floor: f64) -> f64 {
    assert_eq!(a.len(), b.len());
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let d: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt();
    d / norm(a).max(norm(b)).max(floor).max(1e-12)
}

/// Central finite differences of a scalar function of several flat inputs: returns, for each
/// input, the numerical gradient (step `h` relative to the entry's size).
pub fn finite_diff(
    inputs: &[Vec<f64>],
    f: &mut dyn FnMut(&[Vec<f64>]) -> f64,
    h: f64,
) -> Vec<Vec<f64>> {
    let mut x: Vec<Vec<f64>> = inputs.to_vec();
    let mut grads = Vec::with_capacity(inputs.len());
    for k in 0..inputs.len() {
        let mut g = vec![0.0; inputs[k].len()];
        for i in 0..inputs[k].len() {
            let x0 = x[k][i];
            let step = h * x0.abs().max(1.0);
            x[k][i] = x0 + step;
            let fp = f(&x);
            x[k][i] = x0 - step;
            let fm = f(&x);
            x[k][i] = x0;
            g[i] = (fp - fm) / (2.0 * step);
        }
        grads.push(g);
    }
    grads
}

pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

// ---------------------------------------------------------------------------------------------
// Structured proptest strategies: every drawn number is a value of the case, so a failing case
// shrinks towards small sizes and simple values, and persisted failures replay exactly.

use proptest::prelude::*;
use proptest::test_runner::{Config as ProptestConfig, FileFailurePersistence};

/// The proptest configuration of this crate's tests: `default_cases` cases unless
/// `PROPTEST_CASES` says otherwise (`cargo xtask prove --cases N` sets it), failures persisted
/// beside the test's file as `tests/<file>.proptest-regressions` (proptest's `SourceParallel`
/// falls back to that because no `lib.rs` or `main.rs` is above the test file: the test
/// binary's root is `tests/integration.rs`).
pub fn config(default_cases: u32) -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default_cases);
    ProptestConfig {
        cases,
        failure_persistence: Some(Box::new(FileFailurePersistence::SourceParallel(
            "proptest-regressions",
        ))),
        ..ProptestConfig::default()
    }
}

/// `n` values uniform in `[−scale, scale]` (shrink towards 0).
pub fn values(n: usize, scale: f64) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(-scale..=scale, n)
}

/// `n` variances log-uniform in `[lo, hi]`.
pub fn variances(n: usize, lo: f64, hi: f64) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec((lo.ln()..=hi.ln()).prop_map(f64::exp), n)
}

/// A valid batch of factorized beliefs `(mean B×2m, cov B×3m)`: means in [−2, 2], variances
/// log-uniform in [0.05, 10], correlation of the halves in [−0.9, 0.9].
pub fn beliefs(batch: usize, m: usize) -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
    let parts = prop::collection::vec(
        (
            (0.05f64.ln()..=10f64.ln()),
            (0.05f64.ln()..=10f64.ln()),
            -0.9f64..=0.9,
        ),
        batch * m,
    );
    (values(batch * 2 * m, 2.0), parts).prop_map(move |(mean, parts)| {
        let mut cov = vec![0.0; batch * 3 * m];
        for b in 0..batch {
            for i in 0..m {
                let (lu, ll, rho) = parts[b * m + i];
                let (su, sl) = (lu.exp(), ll.exp());
                cov[b * 3 * m + i] = su;
                cov[b * 3 * m + m + i] = sl;
                cov[b * 3 * m + 2 * m + i] = rho * (su * sl).sqrt();
            }
        }
        (mean, cov)
    })
}

/// A transition matrix `2m × 2m` with entries in [−0.8, 0.8].
pub fn matrix(m: usize) -> impl Strategy<Value = Vec<f64>> {
    values(4 * m * m, 0.8)
}

/// `n` flags, each true with probability `p`.
pub fn flags(n: usize, p: f64) -> impl Strategy<Value = Vec<bool>> {
    prop::collection::vec(prop::bool::weighted(p), n)
}

/// The dense `2m × 2m` matrix of a row-major buffer.
pub fn dense(matrix: &[f64], m: usize) -> Mat<f64> {
    Mat::from_fn(2 * m, 2 * m, |i, j| matrix[i * 2 * m + j])
}

/// Dense reference of `fact(M, Σ)` for row `b`: the three block diagonals of `M Σ Mᵀ`.
pub fn dense_fact(matrix: &[f64], cov: &[f64], m: usize, b: usize) -> Vec<f64> {
    let mm = dense(matrix, m);
    let p = &mm * dense_cov(cov, m, b) * mm.transpose();
    factor_dense(&p, m).0
}

/// Dense reference of `M μ` for row `b`.
pub fn dense_mean(matrix: &[f64], mean: &[f64], m: usize, b: usize) -> Vec<f64> {
    let n2 = 2 * m;
    (0..n2)
        .map(|i| (0..n2).map(|j| matrix[i * n2 + j] * mean[b * n2 + j]).sum())
        .collect()
}
