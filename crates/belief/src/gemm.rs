//! Row-major products through faer, single-threaded: we parallelise across the batch ourselves,
//! and at our sizes faer's global parallelism costs more than it gains.

use faer::{Accum, MatMut, MatRef, Par};

use crate::Real;

/// `dst (r × c) [+]= alpha · op(a) · op(b)` on row-major buffers; `op(x)` is `x` or `xᵀ`.
/// `a` is stored `r × k` (or `k × r` when `a_t`), `b` is stored `k × c` (or `c × k` when `b_t`).
#[inline]
pub(crate) fn gemm<T: Real>(
    dst: &mut [T],
    (r, k, c): (usize, usize, usize),
    accum: Accum,
    a: &[T],
    a_t: bool,
    b: &[T],
    b_t: bool,
    alpha: T,
) {
    debug_assert_eq!(dst.len(), r * c);
    debug_assert_eq!(a.len(), r * k);
    debug_assert_eq!(b.len(), k * c);
    if r == 0 || c == 0 {
        return;
    }
    let dst = MatMut::from_row_major_slice_mut(dst, r, c);
    let a = if a_t {
        MatRef::from_row_major_slice(a, k, r).transpose()
    } else {
        MatRef::from_row_major_slice(a, r, k)
    };
    let b = if b_t {
        MatRef::from_row_major_slice(b, c, k).transpose()
    } else {
        MatRef::from_row_major_slice(b, k, c)
    };
    faer::linalg::matmul::matmul(dst, accum, a, b, alpha, Par::Seq);
}
