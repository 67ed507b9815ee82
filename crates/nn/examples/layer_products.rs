//! faer's f32 products of the MTS3 model's linear layers (Schunk setting, docs/math.md §16:
//! `D = A = 6`, `m = 30`, hidden 120 / 120 / 240 / 240) at a given number of rows, as `Linear` runs
//! them: forward `Y = X·W`, backward `∂X = ∂Y·Wᵀ` and `∂W = Xᵀ·∂Y`, all row-major.
//!
//! Why it exists: it shows how the products slow down once a layer's activations outgrow the
//! core's L2 cache, the reason for the trainer's micro-batches (`mts3_ssm::micro_batch_rows`,
//! sized from the detected cache, `mts3_nn::CacheSizes`).
//! Compare a worker's whole slice (32 sequences of 450 steps) with a micro-batch of 4:
//!
//! ```sh
//! cargo run --release -p mts3-nn --example layer_products -- 14400
//! cargo run --release -p mts3-nn --example layer_products -- 1800
//! ```

use std::hint::black_box;
use std::time::Instant;

use faer::{Accum, MatMut, MatRef, Par};

/// `dst (r × c) = op(a) · op(b)` on row-major buffers; `a` stored `ar × ac`, `b` stored `br × bc`.
#[allow(clippy::too_many_arguments)]
fn product(
    dst: &mut [f32],
    (r, c): (usize, usize),
    a: &[f32],
    (ar, ac, a_t): (usize, usize, bool),
    b: &[f32],
    (br, bc, b_t): (usize, usize, bool),
) {
    let a = MatRef::from_row_major_slice(a, ar, ac);
    let a = if a_t { a.transpose() } else { a };
    let b = MatRef::from_row_major_slice(b, br, bc);
    let b = if b_t { b.transpose() } else { b };
    let d = MatMut::from_row_major_slice_mut(dst, r, c);
    faer::linalg::matmul::matmul(d, Accum::Replace, a, b, 1.0f32, Par::Seq);
}

fn main() {
    let n: usize = match std::env::args().nth(1).map(|a| a.parse()) {
        Some(Ok(n)) if n > 0 => n,
        _ => {
            eprintln!("usage: layer_products ROWS (e.g. 14400 or 1800)");
            std::process::exit(2);
        }
    };
    // (inputs, outputs, layers of this shape in the model).
    let layers = [
        (6, 120, 2),
        (120, 30, 2),
        (120, 60, 1),
        (7, 240, 2),
        (240, 30, 4),
        (60, 240, 1),
        (90, 240, 1),
        (240, 6, 2),
    ];
    println!("rows = {n}; GFLOP/s of each product (first layers skip ∂X in the model)");
    let mut total = [0.0f64; 3];
    for (i, o, count) in layers {
        let x = vec![0.5f32; n * i];
        let w = vec![0.25f32; i * o];
        let dy = vec![0.1f32; n * o];
        let (mut y, mut dx, mut dw) = (
            vec![1.0f32; n * o],
            vec![1.0f32; n * i],
            vec![1.0f32; i * o],
        );
        let flop = 2.0 * (n * i * o) as f64;
        let reps = (2e9 / flop).max(3.0) as usize;
        let mut secs = [0.0f64; 3];
        for (k, s) in secs.iter_mut().enumerate() {
            let start = Instant::now();
            for _ in 0..reps {
                match k {
                    0 => product(&mut y, (n, o), &x, (n, i, false), &w, (i, o, false)),
                    1 => product(&mut dx, (n, i), &dy, (n, o, false), &w, (i, o, true)),
                    _ => product(&mut dw, (i, o), &x, (n, i, true), &dy, (n, o, false)),
                }
                black_box((&y, &dx, &dw));
            }
            *s = start.elapsed().as_secs_f64() / reps as f64;
        }
        for k in 0..3 {
            total[k] += secs[k] * count as f64;
        }
        println!(
            "{i:>4} → {o:<4} ×{count}  Y = X·W {:6.1}   ∂X {:6.1}   ∂W {:6.1}",
            flop / secs[0] / 1e9,
            flop / secs[1] / 1e9,
            flop / secs[2] / 1e9
        );
    }
    println!(
        "all layers, ms per {n} rows: forward {:.2}, ∂X {:.2}, ∂W {:.2}",
        total[0] * 1e3,
        total[1] * 1e3,
        total[2] * 1e3
    );
}
