//! The per-step products of a filter at a few rows: faer's `(B × n)·(n × n)` with the right-hand
//! matrix as stored or through a transposed view, and the outer product `(n × B)·(B × n)` of a
//! per-step parameter gradient, for `n = 2m = 60` and `n = 3m = 90` (the Schunk setting's mean and
//! covariance widths).
//!
//! Why it exists: `FactorizedTransition` keeps `Mᵀ` and `Wᵀ` so that every per-step product reads
//! its right-hand matrix as stored, and the filters accumulate `∂L/∂M` once over all steps instead
//! of per step; this prints the numbers behind both choices.
//!
//! ```sh
//! cargo run --release -p mts3-belief --example small_products
//! ```

use std::hint::black_box;
use std::time::Instant;

use faer::{Accum, MatMut, MatRef, Par};

/// `dst (r × c) += a · op(b)`, row-major, with `b` stored `k × c` or (`b_t`) `c × k`.
fn product(dst: &mut [f32], (r, k, c): (usize, usize, usize), a: &[f32], b: &[f32], b_t: bool) {
    let dst = MatMut::from_row_major_slice_mut(dst, r, c);
    let a = MatRef::from_row_major_slice(a, r, k);
    let b = if b_t {
        MatRef::from_row_major_slice(b, c, k).transpose()
    } else {
        MatRef::from_row_major_slice(b, k, c)
    };
    faer::linalg::matmul::matmul(dst, Accum::Add, a, b, 1.0f32, Par::Seq);
}

/// Mean seconds of `f` over `reps` calls.
fn time(reps: usize, mut f: impl FnMut()) -> f64 {
    let start = Instant::now();
    for _ in 0..reps {
        f();
    }
    start.elapsed().as_secs_f64() / reps as f64
}

fn main() {
    let reps = 20_000;
    println!("rows  n   stored (µs)  transposed (µs)  outer product (µs)");
    for rows in [1usize, 2, 4, 8, 16, 32] {
        for n in [60usize, 90] {
            let x = vec![0.5f32; rows * n];
            let w = vec![0.01f32; n * n];
            let mut y = vec![0.0f32; rows * n];
            let mut g = vec![0.0f32; n * n];
            let stored = time(reps, || {
                product(&mut y, (rows, n, n), &x, &w, false);
                black_box(&y);
            });
            let transposed = time(reps, || {
                product(&mut y, (rows, n, n), &x, &w, true);
                black_box(&y);
            });
            let xt = MatRef::from_row_major_slice(&x, rows, n).transpose();
            let outer = time(reps, || {
                let dst = MatMut::from_row_major_slice_mut(&mut g, n, n);
                let a = MatRef::from_row_major_slice(&x, rows, n);
                faer::linalg::matmul::matmul(dst, Accum::Add, xt, a, 1.0f32, Par::Seq);
                black_box(&g);
            });
            println!(
                "{rows:>4} {n:>3} {:>12.2} {:>16.2} {:>19.2}",
                stored * 1e6,
                transposed * 1e6,
                outer * 1e6
            );
        }
    }
}
