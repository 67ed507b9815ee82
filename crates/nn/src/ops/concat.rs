//! Concatenation along the feature dimension and its inverse, column slicing.

use super::Builtin;
use crate::custom::{BackwardCtx, InGrads, Inputs, Outputs};
use crate::error::{NnError, Result, shape_err};
use crate::tape::{Tape, Var};
use mts3_kernels::Real;

pub(super) fn concat_forward<T: Real>(ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()> {
    if ins.is_empty() {
        return Err(NnError::Empty {
            what: "concat inputs",
        });
    }
    let rows = ins.get(0).rows();
    let mut cols = 0;
    for k in 0..ins.len() {
        let t = ins.get(k);
        if t.rows() != rows {
            return Err(shape_err(
                "concat",
                format!("input {k} has {} rows, input 0 has {rows}", t.rows()),
            ));
        }
        cols += t.cols();
    }
    let o = out.alloc_uninit(rows, cols);
    let (outs, _) = out.buffers();
    let y = outs[o].as_mut_slice();
    let mut off = 0;
    for k in 0..ins.len() {
        let t = ins.get(k);
        let c = t.cols();
        for i in 0..rows {
            y[i * cols + off..i * cols + off + c]
                .copy_from_slice(&t.as_slice()[i * c..(i + 1) * c]);
        }
        off += c;
    }
    Ok(())
}

pub(super) fn concat_backward<T: Real>(ctx: &BackwardCtx<'_, T>, g: &mut InGrads<'_, T>) {
    let Some(dy) = ctx.out_grad(0) else { return };
    let (rows, cols) = dy.shape();
    let mut off = 0;
    for k in 0..ctx.n_inputs() {
        let c = ctx.input(k).cols();
        if let Some(dx) = g.get_mut(k) {
            for i in 0..rows {
                let src = &dy.as_slice()[i * cols + off..i * cols + off + c];
                for (d, s) in dx[i * c..(i + 1) * c].iter_mut().zip(src) {
                    *d += *s;
                }
            }
        }
        off += c;
    }
}

pub(super) fn slice_forward<T: Real>(
    start: usize,
    len: usize,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
    let x = ins.get(0);
    let (rows, cols) = x.shape();
    if start + len > cols {
        return Err(shape_err(
            "slice_cols",
            format!("columns {start}..{} of {cols}", start + len),
        ));
    }
    let o = out.alloc_uninit(rows, len);
    let (outs, _) = out.buffers();
    let y = outs[o].as_mut_slice();
    for i in 0..rows {
        y[i * len..(i + 1) * len]
            .copy_from_slice(&x.as_slice()[i * cols + start..i * cols + start + len]);
    }
    Ok(())
}

pub(super) fn slice_backward<T: Real>(
    start: usize,
    len: usize,
    ctx: &BackwardCtx<'_, T>,
    g: &mut InGrads<'_, T>,
) {
    let (Some(dy), Some(dx)) = (ctx.out_grad(0), g.get_mut(0)) else {
        return;
    };
    let cols = ctx.input(0).cols();
    for i in 0..dy.rows() {
        for (d, s) in dx[i * cols + start..i * cols + start + len]
            .iter_mut()
            .zip(&dy.as_slice()[i * len..(i + 1) * len])
        {
            *d += *s;
        }
    }
}

impl<T: Real> Tape<T> {
    /// Concatenates along columns: `[x₀ | x₁ | …]`, all with the same number of rows.
    pub fn concat(&mut self, xs: &[Var]) -> Result<Var> {
        self.apply(Builtin::Concat, xs)
    }
    /// Columns `start..start+len` of `x`.
    pub fn slice_cols(&mut self, x: Var, start: usize, len: usize) -> Result<Var> {
        self.apply(Builtin::SliceCols { start, len }, &[x])
    }
    /// Splits `x` into consecutive column blocks of the given widths (which must sum to its width).
    pub fn split_cols<const N: usize>(&mut self, x: Var, widths: [usize; N]) -> Result<[Var; N]> {
        let cols = self.shape(x)?.1;
        if widths.iter().sum::<usize>() != cols {
            return Err(shape_err(
                "split_cols",
                format!("widths {widths:?} for {cols} columns"),
            ));
        }
        let mut out = [x; N];
        let mut off = 0;
        for (o, w) in out.iter_mut().zip(widths) {
            *o = self.slice_cols(x, off, w)?;
            off += w;
        }
        Ok(out)
    }
}

pub(super) fn slice_rows_forward<T: Real>(
    start: usize,
    len: usize,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
    let x = ins.get(0);
    let (rows, cols) = x.shape();
    if start + len > rows {
        return Err(shape_err(
            "slice_rows",
            format!("rows {start}..{} of {rows}", start + len),
        ));
    }
    let o = out.alloc_uninit(len, cols);
    let (outs, _) = out.buffers();
    outs[o]
        .as_mut_slice()
        .copy_from_slice(&x.as_slice()[start * cols..(start + len) * cols]);
    Ok(())
}

pub(super) fn slice_rows_backward<T: Real>(
    start: usize,
    ctx: &BackwardCtx<'_, T>,
    g: &mut InGrads<'_, T>,
) {
    let (Some(dy), Some(dx)) = (ctx.out_grad(0), g.get_mut(0)) else {
        return;
    };
    let cols = dy.cols();
    for (d, s) in dx[start * cols..].iter_mut().zip(dy.as_slice()) {
        *d += *s;
    }
}

impl<T: Real> Tape<T> {
    /// Rows `start..start+len` of `x` (e.g. one time step of a time-major sequence).
    pub fn slice_rows(&mut self, x: Var, start: usize, len: usize) -> Result<Var> {
        self.apply(Builtin::SliceRows { start, len }, &[x])
    }
}
