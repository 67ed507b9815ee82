//! The spectral radius of a transition and its projection, against matrices whose eigenvalues
//! are known by construction: `A = L B L⁻¹` with `B` block upper triangular (real eigenvalues
//! and scaled rotations `r·[[cos θ, −sin θ], [sin θ, cos θ]]` on its diagonal, arbitrary entries
//! above) and `L` a random unit lower triangular matrix, inverted densely here in `f64`.

use mts3_belief::{limit_spectral_radius, spectral_radius};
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
