//! Shared pieces of the model-level proofs: the proptest configuration and a
//! dense f64 Kalman filter written the straightforward way (full `2m × 2m` covariances, no
//! factorization), which the model's factorized filters are compared with.
//!
//! Layouts follow `mts3-belief`: a mean row is `[μu | μl]`, a factorized covariance row is
//! `[σu | σl | σs]`, a transition is row-major `2m × 2m`.

#![allow(dead_code)] // each test binary uses its own part of this module

use proptest::prelude::*;
use proptest::test_runner::FileFailurePersistence;

/// Cases from `PROPTEST_CASES` (so `cargo xtask prove --cases N` can raise it), 16 by default
/// to keep `cargo test` fast; a failure is persisted (shrunk) in
/// `tests/<test file>.proptest-regressions` and replayed first on the next run: commit that file
/// with the fix.
pub fn config() -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(16);
    ProptestConfig {
        cases,
        failure_persistence: Some(Box::new(FileFailurePersistence::SourceParallel(
            "proptest-regressions",
        ))),
        ..ProptestConfig::default()
    }
}

/// `n` values drawn uniformly from `range`, shrinking element-wise.
pub fn values(range: std::ops::Range<f64>, n: usize) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(range, n)
}

/// `n` observation flags, about three in four observed.
pub fn flags(n: usize) -> impl Strategy<Value = Vec<bool>> {
    prop::collection::vec(prop::bool::weighted(0.75), n)
}

/// The four diagonals `[d11 | d12 | d21 | d22]` (`4m` values) of a transition in the model's
/// block form (each `m × m` block diagonal; see `transition()` in `crates/ssm/src/model/mod.rs`).
pub fn block_diagonals(m: usize) -> impl Strategy<Value = Vec<f64>> {
    values(-1.2..1.2, 4 * m)
}

/// The dense row-major `2m × 2m` matrix of block diagonals `d` (from [`block_diagonals`]).
pub fn block_matrix(m: usize, d: &[f64]) -> Vec<f64> {
    let n = 2 * m;
    let mut a = vec![0.0; n * n];
    for i in 0..m {
        for (block, (bi, bj)) in [(0, 0), (0, 1), (1, 0), (1, 1)].into_iter().enumerate() {
            a[(bi * m + i) * n + bj * m + i] = d[block * m + i];
        }
    }
    a
}

/// `elu(θ) + 1`, the positivity transform of the process noise parameters.
pub fn elu1(theta: &[f64]) -> Vec<f64> {
    theta
        .iter()
        .map(|&v| if v > 0.0 { v + 1.0 } else { v.exp() })
        .collect()
}

/// `A (n × k) · B (k × p)`, row-major.
pub fn matmul(a: &[f64], b: &[f64], (n, k, p): (usize, usize, usize)) -> Vec<f64> {
    let mut c = vec![0.0; n * p];
    for i in 0..n {
        for l in 0..k {
            let x = a[i * k + l];
            for j in 0..p {
                c[i * p + j] += x * b[l * p + j];
            }
        }
    }
    c
}

pub fn transpose(a: &[f64], (n, p): (usize, usize)) -> Vec<f64> {
    let mut t = vec![0.0; n * p];
    for i in 0..n {
        for j in 0..p {
            t[j * n + i] = a[i * p + j];
        }
    }
    t
}

/// `M Σ Mᵀ` for square `n × n` matrices.
pub fn sandwich(mat: &[f64], cov: &[f64], n: usize) -> Vec<f64> {
    let mc = matmul(mat, cov, (n, n, n));
    matmul(&mc, &transpose(mat, (n, n)), (n, n, n))
}

/// Inverse of a small dense matrix by Gauss–Jordan elimination with partial pivoting.
pub fn inverse(a: &[f64], n: usize) -> Vec<f64> {
    let mut w = a.to_vec();
    let mut inv = vec![0.0; n * n];
    for i in 0..n {
        inv[i * n + i] = 1.0;
    }
    for col in 0..n {
        let pivot = (col..n)
            .max_by(|&x, &y| w[x * n + col].abs().total_cmp(&w[y * n + col].abs()))
            .unwrap();
        for j in 0..n {
            w.swap(col * n + j, pivot * n + j);
            inv.swap(col * n + j, pivot * n + j);
        }
        let d = w[col * n + col];
        assert!(d.abs() > 1e-300, "singular matrix");
        for j in 0..n {
            w[col * n + j] /= d;
            inv[col * n + j] /= d;
        }
        for r in 0..n {
            if r != col {
                let f = w[r * n + col];
                for j in 0..n {
                    w[r * n + j] -= f * w[col * n + j];
                    inv[r * n + j] -= f * inv[col * n + j];
                }
            }
        }
    }
    inv
}

/// A dense Gaussian `N(mean, cov)` over `n = 2m` dimensions.
#[derive(Debug, Clone)]
pub struct Dense {
    pub mean: Vec<f64>,
    pub cov: Vec<f64>,
}

impl Dense {
    /// The dense form of one factorized belief row.
    pub fn from_factorized(mean: &[f64], cov: &[f64], m: usize) -> Self {
        let n = 2 * m;
        let mut c = vec![0.0; n * n];
        for i in 0..m {
            c[i * n + i] = cov[i];
            c[(m + i) * n + m + i] = cov[m + i];
            c[i * n + m + i] = cov[2 * m + i];
            c[(m + i) * n + i] = cov[2 * m + i];
        }
        Self {
            mean: mean.to_vec(),
            cov: c,
        }
    }

    /// The initial belief `N(0, [[v I, s I], [s I, v I]])`.
    pub fn isotropic(m: usize, (v, s): (f64, f64)) -> Self {
        let cov: Vec<f64> = [vec![v; m], vec![v; m], vec![s; m]].concat();
        Self::from_factorized(&vec![0.0; 2 * m], &cov, m)
    }

    /// The Kalman update with observation model `H = [I, 0]`, observation `w` and noise
    /// `R = diag(r)`: `K = Σ Hᵀ (H Σ Hᵀ + R)⁻¹`, `μ += K (w − H μ)`, `Σ = (I − K H) Σ`.
    pub fn update(&self, w: &[f64], r: &[f64]) -> Self {
        let m = w.len();
        let n = 2 * m;
        let mut s = vec![0.0; m * m];
        for i in 0..m {
            for j in 0..m {
                s[i * m + j] = self.cov[i * n + j];
            }
            s[i * m + i] += r[i];
        }
        let s_inv = inverse(&s, m);
        // Σ Hᵀ: the first m columns of Σ.
        let mut sh = vec![0.0; n * m];
        for i in 0..n {
            for j in 0..m {
                sh[i * m + j] = self.cov[i * n + j];
            }
        }
        let k = matmul(&sh, &s_inv, (n, m, m));
        let e: Vec<f64> = (0..m).map(|i| w[i] - self.mean[i]).collect();
        let ke = matmul(&k, &e, (n, m, 1));
        let mean = self.mean.iter().zip(&ke).map(|(a, b)| a + b).collect();
        // (I − K H) Σ = Σ − K (H Σ), H Σ = the first m rows of Σ.
        let khs = matmul(&k, &self.cov[..m * n], (n, m, n));
        let mut cov: Vec<f64> = self.cov.iter().zip(&khs).map(|(a, b)| a - b).collect();
        symmetrize(&mut cov, n);
        Self { mean, cov }
    }

    /// The update where `observed`, else the belief unchanged (a missing observation).
    pub fn update_if(&self, observed: bool, w: &[f64], r: &[f64]) -> Self {
        if observed {
            self.update(w, r)
        } else {
            self.clone()
        }
    }

    /// The predict `μ' = M μ + Σ offsets`, `Σ' = M Σ Mᵀ + Σ extra covariances + diag(noise)`.
    pub fn predict(
        &self,
        mat: &[f64],
        offsets: &[&[f64]],
        extra: &[&[f64]],
        noise: &[f64],
    ) -> Self {
        let n = self.mean.len();
        let mut mean = matmul(mat, &self.mean, (n, n, 1));
        for o in offsets {
            for (a, b) in mean.iter_mut().zip(o.iter()) {
                *a += b;
            }
        }
        let mut cov = sandwich(mat, &self.cov, n);
        for e in extra {
            for (a, b) in cov.iter_mut().zip(e.iter()) {
                *a += b;
            }
        }
        for i in 0..n {
            cov[i * n + i] += noise[i];
        }
        symmetrize(&mut cov, n);
        Self { mean, cov }
    }
}

fn symmetrize(c: &mut [f64], n: usize) {
    for i in 0..n {
        for j in 0..i {
            let v = 0.5 * (c[i * n + j] + c[j * n + i]);
            c[i * n + j] = v;
            c[j * n + i] = v;
        }
    }
}

/// `|a − b| ≤ tol · max(1, |a|, |b|)`.
pub fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * 1f64.max(a.abs()).max(b.abs())
}

/// Checks one factorized belief row (`mean` `2m`, `cov` `3m`) against a dense Gaussian: the
/// means, the three block diagonals, and that every other entry of the dense covariance is zero
/// (the block form makes the factorization exact, so nothing is dropped).
pub fn check_row(
    what: &str,
    (mean, cov): (&[f64], &[f64]),
    dense: &Dense,
    m: usize,
    tol: f64,
) -> Result<(), TestCaseError> {
    let n = 2 * m;
    for i in 0..n {
        prop_assert!(
            close(mean[i], dense.mean[i], tol),
            "{what}: mean[{i}] {} against dense {}",
            mean[i],
            dense.mean[i]
        );
    }
    for i in 0..m {
        for (name, got, want) in [
            ("σu", cov[i], dense.cov[i * n + i]),
            ("σl", cov[m + i], dense.cov[(m + i) * n + m + i]),
            ("σs", cov[2 * m + i], dense.cov[i * n + m + i]),
        ] {
            prop_assert!(
                close(got, want, tol),
                "{what}: {name}[{i}] {got} against dense {want}"
            );
        }
    }
    let scale = dense.cov.iter().fold(1f64, |a, v| a.max(v.abs()));
    for i in 0..n {
        for j in 0..n {
            if i % m != j % m {
                prop_assert!(
                    dense.cov[i * n + j].abs() <= tol * scale,
                    "{what}: dense covariance ({i}, {j}) = {} outside the block diagonals",
                    dense.cov[i * n + j]
                );
            }
        }
    }
    Ok(())
}

/// Checks two vectors element-wise to `tol` relative.
pub fn check_all(what: &str, got: &[f64], want: &[f64], tol: f64) -> Result<(), TestCaseError> {
    prop_assert_eq!(got.len(), want.len(), "{}: lengths", what);
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        prop_assert!(close(*a, *b, tol), "{what}[{i}]: {a} against {b}");
    }
    Ok(())
}
