//! Matrix products into preallocated buffers through faer, sequential.
//!
//! `Par::Seq` always: at our sizes (64 × 64 × 192) faer's global parallelism costs more than it
//! gains; parallelism, where wanted, comes from splitting the batch. Every product of the
//! workspace into a buffer of its own goes through [`gemm_mat`] (most of them through
//! [`gemm`], its form for whole row-major buffers), so these choices are made once.

use faer::{Accum, MatMut, MatRef, Par};

use crate::Real;

/// Whether an operand enters the product as stored or transposed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Trans {
    /// As stored.
    No,
    /// Transposed.
    Yes,
}

/// `dst (m×n) ← [dst +] alpha · op(a) · op(b)` with `a` stored `ar × ac` and `b` stored `br × bc`,
/// all row-major and contiguous. `accumulate` adds to `dst` instead of overwriting it.
///
/// Shapes are the caller's responsibility (checked by faer's preconditions, which panic): every
/// public operation checks shapes before it gets here. With an empty inner dimension the
/// product is zero: `dst` is zeroed (`accumulate == false`) or left as it is.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn gemm<T: Real>(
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
    let a = MatRef::from_row_major_slice(a, ar, ac);
    let a = if ta == Trans::Yes { a.transpose() } else { a };
    let b = MatRef::from_row_major_slice(b, br, bc);
    let b = if tb == Trans::Yes { b.transpose() } else { b };
    gemm_mat(
        MatMut::from_row_major_slice_mut(dst, m, n),
        accumulate,
        a,
        b,
        alpha,
    );
}

/// `dst ← [dst +] alpha · a · b` on faer views: for operands that are blocks of larger matrices
/// (one attention head's columns of a row-major `B·T × d` matrix), which [`gemm`]'s contiguous
/// buffers cannot name. Same rules as [`gemm`]: sequential, shapes checked by faer, an empty
/// inner dimension zeroes `dst` or leaves it.
#[inline]
pub fn gemm_mat<T: Real>(
    mut dst: MatMut<'_, T>,
    accumulate: bool,
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    alpha: T,
) {
    if dst.nrows() == 0 || dst.ncols() == 0 {
        return;
    }
    if a.ncols() == 0 {
        // Stated here rather than left to faer: a sum of no products is zero.
        if !accumulate {
            dst.fill(T::zero());
        }
        return;
    }
    let accum = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    faer::linalg::matmul::matmul(dst, accum, a, b, alpha, Par::Seq);
}
