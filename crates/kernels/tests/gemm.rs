//! `gemm` and `gemm_mat` against a dense f64 triple loop: every transpose, both accumulation
//! modes, empty dimensions.

use faer::{MatMut, MatRef};
use mts3_kernels::{Trans, gemm, gemm_mat};
use proptest::prelude::*;

/// `dst (m×n) ← [dst +] alpha · op(a) · op(b)` by the definition, in f64.
#[allow(clippy::too_many_arguments)]
fn reference(
    dst: &mut [f64],
    (m, k, n): (usize, usize, usize),
    accumulate: bool,
    a: &[f64],
    ta: Trans,
    b: &[f64],
    tb: Trans,
    alpha: f64,
) {
    let at = |i: usize, l: usize| {
        if ta == Trans::Yes {
            a[l * m + i]
        } else {
            a[i * k + l]
        }
    };
    let bt = |l: usize, j: usize| {
        if tb == Trans::Yes {
            b[j * k + l]
        } else {
            b[l * n + j]
        }
    };
    for i in 0..m {
        for j in 0..n {
            let s: f64 = (0..k).map(|l| at(i, l) * bt(l, j)).sum();
            let d = &mut dst[i * n + j];
            *d = if accumulate {
                *d + alpha * s
            } else {
                alpha * s
            };
        }
    }
}

fn stored((m, k, n): (usize, usize, usize), ta: Trans, tb: Trans) -> [usize; 4] {
    let (ar, ac) = if ta == Trans::Yes { (k, m) } else { (m, k) };
    let (br, bc) = if tb == Trans::Yes { (n, k) } else { (k, n) };
    [ar, ac, br, bc]
}

fn trans() -> impl Strategy<Value = Trans> {
    prop_oneof![Just(Trans::No), Just(Trans::Yes)]
}

/// Sizes `(m, k, n)` (each may be 0), `a` (`m·k`), `b` (`k·n`) and a start `dst` (`m·n`).
type Case = ((usize, usize, usize), Vec<f64>, Vec<f64>, Vec<f64>);

fn case() -> impl Strategy<Value = Case> {
    (0usize..7, 0usize..7, 0usize..7).prop_flat_map(|(m, k, n)| {
        let v = |len| proptest::collection::vec(-2.0f64..2.0, len);
        (Just((m, k, n)), v(m * k), v(k * n), v(m * n))
    })
}

proptest! {
    #[test]
    fn gemm_is_the_triple_loop(
        (shape, a, b, d0) in case(),
        ta in trans(),
        tb in trans(),
        accumulate in any::<bool>(),
        alpha in -2.0f64..2.0,
    ) {
        let (m, _, n) = shape;
        let [ar, ac, br, bc] = stored(shape, ta, tb);
        let mut want = d0.clone();
        reference(&mut want, shape, accumulate, &a, ta, &b, tb, alpha);

        let mut got = d0.clone();
        gemm(&mut got, m, n, accumulate, &a, ar, ac, ta, &b, br, bc, tb, alpha);
        for (g, w) in got.iter().zip(&want) {
            prop_assert!((g - w).abs() <= 1e-12 * (1.0 + w.abs()), "f64 {g} vs {w}");
        }

        let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
        let mut got = f(&d0);
        gemm(&mut got, m, n, accumulate, &f(&a), ar, ac, ta, &f(&b), br, bc, tb, alpha as f32);
        for (g, w) in got.iter().zip(&want) {
            prop_assert!((f64::from(*g) - w).abs() <= 1e-5 * (1.0 + w.abs()), "f32 {g} vs {w}");
        }
    }

    /// A block of a larger row-major matrix (one attention head's columns) through faer views:
    /// the block is the product, the rest of `dst` is untouched.
    #[test]
    fn gemm_mat_writes_only_its_block(
        (shape, a, b, d0) in case(),
        accumulate in any::<bool>(),
    ) {
        let (m, k, n) = shape;
        let (pad, width) = (2, n + 3);
        let mut big = vec![f64::NAN; m * width];
        for i in 0..m {
            big[i * width + pad..i * width + pad + n].copy_from_slice(&d0[i * n..(i + 1) * n]);
        }
        let mut want = d0.clone();
        reference(&mut want, shape, accumulate, &a, Trans::No, &b, Trans::No, 0.5);
        let dst = MatMut::from_row_major_slice_mut(&mut big, m, width).submatrix_mut(0, pad, m, n);
        gemm_mat(
            dst,
            accumulate,
            MatRef::from_row_major_slice(&a, m, k),
            MatRef::from_row_major_slice(&b, k, n),
            0.5,
        );
        for i in 0..m {
            for j in 0..width {
                let g = big[i * width + j];
                if (pad..pad + n).contains(&j) {
                    let w = want[i * n + j - pad];
                    prop_assert!((g - w).abs() <= 1e-12 * (1.0 + w.abs()), "{g} vs {w}");
                } else {
                    prop_assert!(g.is_nan(), "({i}, {j}) outside the block was written");
                }
            }
        }
    }
}

/// An empty inner dimension: the product is zero, so `dst` is zeroed or left as it is, whatever
/// it held (NaN included).
#[test]
fn an_empty_inner_dimension_is_a_zero_product() {
    for (ta, tb) in [(Trans::No, Trans::No), (Trans::Yes, Trans::Yes)] {
        let mut d = vec![f32::NAN; 6];
        let [ar, ac, br, bc] = stored((2, 0, 3), ta, tb);
        gemm(&mut d, 2, 3, false, &[], ar, ac, ta, &[], br, bc, tb, 1.0);
        assert_eq!(d, [0.0; 6]);
        let mut d = vec![1.5f64; 6];
        gemm(&mut d, 2, 3, true, &[], ar, ac, ta, &[], br, bc, tb, 1.0);
        assert_eq!(d, [1.5; 6]);
    }
}

/// An empty output is a no-op, whatever the operands' shapes.
#[test]
fn an_empty_output_is_a_no_op() {
    let mut d: Vec<f64> = Vec::new();
    gemm(
        &mut d,
        0,
        3,
        false,
        &[],
        0,
        4,
        Trans::No,
        &[1.0; 12],
        4,
        3,
        Trans::No,
        1.0,
    );
    gemm(
        &mut d,
        3,
        0,
        true,
        &[1.0; 12],
        3,
        4,
        Trans::No,
        &[],
        4,
        0,
        Trans::No,
        1.0,
    );
    assert!(d.is_empty());
}
