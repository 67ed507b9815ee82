//! Matrix products into preallocated row-major buffers through faer, sequential.
//!
//! `Par::Seq` always: at our sizes (64 × 64 × 192) faer's global parallelism costs more than it
//! gains; parallelism, where wanted, comes from splitting the batch.

use crate::float::Float;

/// Whether an operand enters the product as stored or transposed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Trans {
    /// As stored.
    No,
    /// Transposed.
    Yes,
}

/// `dst (m×n) ← [dst +] alpha · op(a) · op(b)` with `a` stored `ar × ac` and `b` stored `br × bc`,
/// all row-major. `accumulate` adds to `dst` instead of overwriting it.
///
/// Shapes are the caller's responsibility (checked by faer's preconditions, which panic): every
/// public operation checks shapes before it gets here.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn gemm<T: Float>(
    dst: &mut [T],
    m: usize,
    n: usize,
    accumulate: bool,
    a: &[T],
    ar: usize,
    ac: usize,
    ta: Trans,
    b: &[T],
    br: usize,
    bc: usize,
    tb: Trans,
    alpha: T,
) {
    if m == 0 || n == 0 {
        return;
    }
    let a = faer::MatRef::from_row_major_slice(a, ar, ac);
    let a = if ta == Trans::Yes { a.transpose() } else { a };
    let b = faer::MatRef::from_row_major_slice(b, br, bc);
    let b = if tb == Trans::Yes { b.transpose() } else { b };
    if a.ncols() == 0 {
        if !accumulate {
            dst.iter_mut().for_each(|v| *v = T::ZERO);
        }
        return;
    }
    let d = faer::MatMut::from_row_major_slice_mut(dst, m, n);
    let accum = if accumulate {
        faer::Accum::Add
    } else {
        faer::Accum::Replace
    };
    faer::linalg::matmul::matmul(d, accum, a, b, alpha, faer::Par::Seq);
}
