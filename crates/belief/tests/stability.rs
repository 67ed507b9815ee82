//! The spectral radius of a transition and its projection, against matrices whose eigenvalues
//! are known by construction: `A = L B L⁻¹` with `B` block upper triangular (real eigenvalues
//! and scaled rotations `r·[[cos θ, −sin θ], [sin θ, cos θ]]` on its diagonal, arbitrary entries
//! above) and `L` a random unit lower triangular matrix, inverted densely here in `f64`.

use mts3_belief::{
    clip_eigenvalues, clip_factorized_transition, covariance_map_radius, limit_spectral_radius,
    spectral_radius,
};
use proptest::prelude::*;

/// `(A, ρ)`: an `n × n` matrix (`n = 2·pairs + singles`) and its spectral radius.
fn known(
    pairs: &[(f64, f64)],
    singles: &[f64],
    upper: &[f64],
    lower: &[f64],
) -> (Vec<f64>, usize, f64) {
    let n = 2 * pairs.len() + singles.len();
    let mut b = vec![0.0; n * n];
    let mut rho: f64 = 0.0;
    let mut k = 0;
    for &(r, th) in pairs {
        let (c, s) = (th.cos(), th.sin());
        b[k * n + k] = r * c;
        b[k * n + k + 1] = -r * s;
        b[(k + 1) * n + k] = r * s;
        b[(k + 1) * n + k + 1] = r * c;
        rho = rho.max(r.abs());
        k += 2;
    }
    for &v in singles {
        b[k * n + k] = v;
        rho = rho.max(v.abs());
        k += 1;
    }
    // Strictly above the diagonal blocks: anything (it does not change the eigenvalues).
    let mut u = upper.iter().cycle();
    for i in 0..n {
        let first = if i < 2 * pairs.len() {
            (i / 2) * 2 + 2
        } else {
            i + 1
        };
        for j in first..n {
            b[i * n + j] = *u.next().unwrap();
        }
    }
    // L unit lower triangular, and its inverse by forward substitution.
    let mut l = vec![0.0; n * n];
    let mut w = lower.iter().cycle();
    for i in 0..n {
        l[i * n + i] = 1.0;
        for j in 0..i {
            l[i * n + j] = *w.next().unwrap();
        }
    }
    let mut linv = vec![0.0; n * n];
    for col in 0..n {
        for i in 0..n {
            let mut v = if i == col { 1.0 } else { 0.0 };
            for j in 0..i {
                v -= l[i * n + j] * linv[j * n + col];
            }
            linv[i * n + col] = v;
        }
    }
    let mul = |a: &[f64], c: &[f64]| {
        let mut o = vec![0.0; n * n];
        for i in 0..n {
            for k in 0..n {
                for j in 0..n {
                    o[i * n + j] += a[i * n + k] * c[k * n + j];
                }
            }
        }
        o
    };
    (mul(&mul(&l, &b), &linv), n, rho)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn radius_is_the_largest_eigenvalue_modulus(
        pairs in prop::collection::vec((0.05f64..1.5, 0.1f64..3.0), 0..4),
        singles in prop::collection::vec(-1.5f64..1.5, 1..5),
        upper in prop::collection::vec(-0.5f64..0.5, 1..8),
        lower in prop::collection::vec(-0.5f64..0.5, 1..8),
    ) {
        let (a, n, rho) = known(&pairs, &singles, &upper, &lower);
        let got = spectral_radius(&a, n).unwrap();
        prop_assert!((got - rho).abs() <= 1e-6 * rho.max(1e-3), "ρ = {got}, expected {rho}");
        // f32 storage of the same matrix: the radius of what the model holds.
        let a32: Vec<f32> = a.iter().map(|&v| v as f32).collect();
        let got32 = spectral_radius(&a32, n).unwrap();
        prop_assert!((got32 - rho).abs() <= 1e-3 * rho.max(1e-2), "f32: ρ = {got32}, expected {rho}");
    }

    #[test]
    fn limit_rescales_only_what_is_above_the_bound(
        pairs in prop::collection::vec((0.05f64..1.5, 0.1f64..3.0), 1..3),
        singles in prop::collection::vec(-1.5f64..1.5, 1..3),
        upper in prop::collection::vec(-0.5f64..0.5, 1..8),
        lower in prop::collection::vec(-0.5f64..0.5, 1..8),
        bound in 0.5f64..1.2,
    ) {
        let (a, n, rho) = known(&pairs, &singles, &upper, &lower);
        let mut b = a.clone();
        let before = limit_spectral_radius(&mut b, n, bound).unwrap();
        prop_assert!((before - rho).abs() <= 1e-6 * rho.max(1e-3));
        let after = spectral_radius(&b, n).unwrap();
        if rho > bound {
            prop_assert!((after - bound).abs() <= 1e-6 * bound, "after {after}, bound {bound}");
            // A rescaling: every entry by the same factor.
            let s = bound / before;
            for (x, y) in a.iter().zip(&b) {
                prop_assert!((x * s - y).abs() <= 1e-12 * x.abs().max(1.0));
            }
        } else {
            prop_assert_eq!(&a, &b);
        }
    }
}

/// The known eigenvalues of `known`'s matrix, as `(re, im)`.
fn eigenvalues(pairs: &[(f64, f64)], singles: &[f64]) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for &(r, th) in pairs {
        out.push((r * th.cos(), r * th.sin()));
        out.push((r * th.cos(), -r * th.sin()));
    }
    out.extend(singles.iter().map(|&v| (v, 0.0)));
    out
}

fn matmul(a: &[f64], b: &[f64], n: usize) -> Vec<f64> {
    let mut o = vec![0.0; n * n];
    for i in 0..n {
        for k in 0..n {
            for j in 0..n {
                o[i * n + j] += a[i * n + k] * b[k * n + j];
            }
        }
    }
    o
}

/// `Σᵢ λᵢᵏ` (real: the eigenvalues come in conjugate pairs).
fn power_sum(eig: &[(f64, f64)], k: usize) -> f64 {
    eig.iter()
        .map(|&(re, im)| {
            let (mut pr, mut pi) = (1.0, 0.0);
            for _ in 0..k {
                (pr, pi) = (pr * re - pi * im, pr * im + pi * re);
            }
            pr
        })
        .sum()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Against the eigenvalues known by construction: `tr(M'ᵏ) = Σ λ'ᵢᵏ` for `k = 1 … n` (the
    /// power sums fix the whole multiset, Newton's identities) with `λ' = λ·r/|λ|` outside the
    /// circle and `λ` inside, and `M M' = M' M` (for distinct eigenvalues: the same
    /// eigenvectors).
    #[test]
    fn clip_moves_only_the_eigenvalues_outside_the_circle(
        pairs in prop::collection::vec((0.05f64..1.5, 0.3f64..2.8), 0..3),
        singles in prop::collection::vec(-1.5f64..1.5, 1..4),
        upper in prop::collection::vec(-0.5f64..0.5, 1..8),
        lower in prop::collection::vec(-0.5f64..0.5, 1..8),
        bound in 0.5f64..1.2,
    ) {
        let eig = eigenvalues(&pairs, &singles);
        // Distinct eigenvalues, apart from the circle: a well-conditioned eigenbasis.
        for (i, a) in eig.iter().enumerate() {
            prop_assume!(((a.0 * a.0 + a.1 * a.1).sqrt() - bound).abs() > 1e-3);
            for b in &eig[i + 1..] {
                prop_assume!(((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt() > 0.05);
            }
        }
        let (a, n, rho) = known(&pairs, &singles, &upper, &lower);
        let mut b = a.clone();
        let before = clip_eigenvalues(&mut b, n, bound).unwrap();
        prop_assert!((before - rho).abs() <= 1e-6 * rho.max(1e-3));
        let after = spectral_radius(&b, n).unwrap();
        prop_assert!(after <= bound * (1.0 + 1e-9), "after {after}, bound {bound}");
        let want: Vec<(f64, f64)> = eig
            .iter()
            .map(|&(re, im)| {
                let r = (re * re + im * im).sqrt();
                if r > bound { (re * bound / r, im * bound / r) } else { (re, im) }
            })
            .collect();
        let mut p = b.clone();
        for k in 1..=n {
            let tr: f64 = (0..n).map(|i| p[i * n + i]).sum();
            let expected = power_sum(&want, k);
            prop_assert!(
                (tr - expected).abs() <= 1e-6 * (1.0 + power_sum(&eig.iter().map(|&(re, im)| ((re * re + im * im).sqrt(), 0.0)).collect::<Vec<_>>(), k)),
                "tr(M'^{k}) = {tr}, expected {expected}"
            );
            p = matmul(&p, &b, n);
        }
        let (ab, ba) = (matmul(&a, &b, n), matmul(&b, &a, n));
        for (x, y) in ab.iter().zip(&ba) {
            prop_assert!((x - y).abs() <= 1e-8 * (1.0 + x.abs()), "M M' ≠ M' M");
        }
        if rho <= bound {
            prop_assert_eq!(&a, &b);
        }
    }

    /// The bound holds for every input, the `f32` matrices a model holds and nearly defective
    /// ones among them (the rescale behind the clip catches what rounding leaves outside), and
    /// the factorized form bounds the covariance map too.
    #[test]
    fn clip_holds_the_bound_for_any_matrix(
        entries in prop::collection::vec(-1.5f32..1.5, 16),
        bound in 0.5f64..1.2,
        diagonal in any::<bool>(),
    ) {
        let mut m = entries.clone();
        clip_eigenvalues(&mut m, 4, bound).unwrap();
        prop_assert!(spectral_radius(&m, 4).unwrap() <= bound * (1.0 + 1e-6));
        let mut f = entries;
        clip_factorized_transition(&mut f, 2, diagonal, bound).unwrap();
        prop_assert!(spectral_radius(&f, 4).unwrap() <= bound * (1.0 + 1e-6));
        prop_assert!(covariance_map_radius(&f, 2, diagonal).unwrap() <= bound * bound * (1.0 + 1e-6));
    }
}

#[test]
fn clip_of_a_jordan_block_holds_the_bound() {
    // Defective: one eigenvalue 1.2 of multiplicity 3, one eigenvector.
    let mut m = [1.2f64, 1.0, 0.0, 0.0, 1.2, 1.0, 0.0, 0.0, 1.2];
    let before = clip_eigenvalues(&mut m, 3, 0.9).unwrap();
    assert!((before - 1.2).abs() < 1e-6, "{before}");
    let after = spectral_radius(&m, 3).unwrap();
    assert!(after <= 0.9 * (1.0 + 1e-9), "{after}");
    assert!(clip_eigenvalues(&mut [1.0f64], 1, -1.0).is_err());
    assert!(clip_eigenvalues(&mut [f64::NAN], 1, 0.9).is_err());
}

#[test]
fn the_paper_initial_transition_grows_and_is_brought_to_one() {
    // [[I, 0.2 I], [−0.2 I, I]]: eigenvalues 1 ± 0.2i, |λ| = √1.04.
    let m = 3;
    let n = 2 * m;
    let mut a = vec![0.0f32; n * n];
    for i in 0..m {
        a[i * n + i] = 1.0;
        a[(m + i) * n + m + i] = 1.0;
        a[i * n + m + i] = 0.2;
        a[(m + i) * n + i] = -0.2;
    }
    let rho = spectral_radius(&a, n).unwrap();
    assert!((rho - 1.04f64.sqrt()).abs() < 1e-6, "{rho}");
    limit_spectral_radius(&mut a, n, 1.0).unwrap();
    assert!((spectral_radius(&a, n).unwrap() - 1.0).abs() < 1e-6);
}

#[test]
fn nilpotent_zero_and_bad_inputs() {
    assert_eq!(spectral_radius(&[0.0f64, 1.0, 0.0, 0.0], 2).unwrap(), 0.0);
    assert_eq!(spectral_radius(&[0.0f64; 4], 2).unwrap(), 0.0);
    assert!(spectral_radius(&[0.0f64; 3], 2).is_err());
    assert!(spectral_radius(&[f64::NAN, 0.0, 0.0, 1.0], 2).is_err());
    assert!(limit_spectral_radius(&mut [1.0f64], 1, 0.0).is_err());
    assert!(limit_spectral_radius(&mut [1.0f64], 1, f64::INFINITY).is_err());
}
