//! Row selection: gathering the rows of a tensor listed by a [`RowIndex`], and scattering rows
//! back into a taller zero tensor — so that a network runs on the rows whose output is read
//! (MTS3's encoders on the observed steps only) and the rest cost nothing.
//!
//! Both are custom operations holding their index list; their backwards are each other's
//! forwards (scatter-add for the gather, gather for the scatter).

use std::sync::Arc;

use crate::custom::{BackwardCtx, CustomOp, InGrads, Inputs, Outputs};
use crate::error::{Result, shape_err};
use crate::pool::Pool;
use crate::tape::{Tape, Var};
use mts3_kernels::Real;

/// Strictly increasing row indices into a tensor of `total` rows: the rows a
/// [`Tape::gather_rows`] keeps and a [`Tape::scatter_rows`] fills.
///
/// Cloning shares the list, so one index serves every gather and scatter of a forward pass.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RowIndex {
    rows: Arc<[u32]>,
    total: usize,
}

impl RowIndex {
    /// The rows `i` of `0..keep.len()` with `keep[i]`.
    ///
    /// # Errors
    /// [`crate::NnError::Shape`] for more than `u32::MAX` rows.
    pub fn from_mask(keep: &[bool]) -> Result<Self> {
        if u32::try_from(keep.len()).is_err() {
            return Err(shape_err(
                "row index",
                format!("{} rows (at most {})", keep.len(), u32::MAX),
            ));
        }
        let rows: Arc<[u32]> = keep
            .iter()
            .enumerate()
            .filter(|&(_, &k)| k)
            .map(|(i, _)| i as u32)
            .collect();
        Ok(Self {
            rows,
            total: keep.len(),
        })
    }

    /// Number of rows kept.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether no row is kept.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Whether every row is kept (a gather would copy the tensor unchanged).
    pub fn is_all(&self) -> bool {
        self.rows.len() == self.total
    }

    /// Rows of the full tensor.
    pub fn total(&self) -> usize {
        self.total
    }

    /// The kept rows, increasing.
    pub fn rows(&self) -> &[u32] {
        &self.rows
    }
}

/// Copies row `rows[i]` of `src` (`cols` wide) to row `i` of `dst`.
fn gather<T: Real>(src: &[T], rows: &[u32], cols: usize, dst: &mut [T]) {
    for (d, &r) in dst.chunks_exact_mut(cols).zip(rows) {
        let r = r as usize;
        d.copy_from_slice(&src[r * cols..(r + 1) * cols]);
    }
}

/// Adds row `rows[i]` of `src` (`cols` wide) into row `i` of `dst`: the backward of a scatter.
fn gather_add<T: Real>(src: &[T], rows: &[u32], cols: usize, dst: &mut [T]) {
    for (d, &r) in dst.chunks_exact_mut(cols).zip(rows) {
        let r = r as usize;
        for (d, s) in d.iter_mut().zip(&src[r * cols..(r + 1) * cols]) {
            *d += *s;
        }
    }
}

/// Adds row `i` of `src` into row `rows[i]` of `dst`.
fn scatter_add<T: Real>(src: &[T], rows: &[u32], cols: usize, dst: &mut [T]) {
    for (s, &r) in src.chunks_exact(cols).zip(rows) {
        let r = r as usize;
        for (d, s) in dst[r * cols..(r + 1) * cols].iter_mut().zip(s) {
            *d += *s;
        }
    }
}

struct GatherRows(RowIndex);

impl<T: Real> CustomOp<T> for GatherRows {
    fn name(&self) -> &'static str {
        "gather_rows"
    }

    fn arity(&self) -> usize {
        1
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()> {
        let x = ins.get(0);
        let (rows, cols) = x.shape();
        if rows != self.0.total {
            return Err(shape_err(
                "gather_rows",
                format!("an index into {} rows for {rows} rows", self.0.total),
            ));
        }
        let o = out.alloc_uninit(self.0.len(), cols);
        let (outs, _) = out.buffers();
        gather(x.as_slice(), self.0.rows(), cols, outs[o].as_mut_slice());
        Ok(())
    }

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        g: &mut InGrads<'_, T>,
        _ws: &mut Pool<T>,
    ) -> Result<()> {
        let (Some(dy), Some(dx)) = (ctx.out_grad(0), g.get_mut(0)) else {
            return Ok(());
        };
        scatter_add(dy.as_slice(), self.0.rows(), dy.cols(), dx);
        Ok(())
    }
}

struct ScatterRows(RowIndex);

impl<T: Real> CustomOp<T> for ScatterRows {
    fn name(&self) -> &'static str {
        "scatter_rows"
    }

    fn arity(&self) -> usize {
        1
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()> {
        let x = ins.get(0);
        let (rows, cols) = x.shape();
        if rows != self.0.len() {
            return Err(shape_err(
                "scatter_rows",
                format!("{rows} rows for an index of {}", self.0.len()),
            ));
        }
        let o = out.alloc(self.0.total, cols);
        let (outs, _) = out.buffers();
        scatter_add(x.as_slice(), self.0.rows(), cols, outs[o].as_mut_slice());
        Ok(())
    }

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        g: &mut InGrads<'_, T>,
        _ws: &mut Pool<T>,
    ) -> Result<()> {
        let (Some(dy), Some(dx)) = (ctx.out_grad(0), g.get_mut(0)) else {
            return Ok(());
        };
        gather_add(dy.as_slice(), self.0.rows(), dy.cols(), dx);
        Ok(())
    }
}

impl<T: Real> Tape<T> {
    /// The rows `index.rows()` of `x` (`index.total() × C`), in order: an `index.len() × C`
    /// tensor.
    ///
    /// # Errors
    /// [`crate::NnError::Shape`] when `x` does not have `index.total()` rows.
    pub fn gather_rows(&mut self, x: Var, index: &RowIndex) -> Result<Var> {
        let op: Arc<dyn CustomOp<T>> = Arc::new(GatherRows(index.clone()));
        Ok(self.custom(&op, &[x])?.get(0))
    }

    /// `x` (`index.len() × C`) placed at the rows `index.rows()` of an `index.total() × C`
    /// tensor whose other rows are zero: the inverse of [`gather_rows`](Self::gather_rows) on
    /// the kept rows.
    ///
    /// # Errors
    /// [`crate::NnError::Shape`] when `x` does not have `index.len()` rows.
    pub fn scatter_rows(&mut self, x: Var, index: &RowIndex) -> Result<Var> {
        let op: Arc<dyn CustomOp<T>> = Arc::new(ScatterRows(index.clone()));
        Ok(self.custom(&op, &[x])?.get(0))
    }
}
