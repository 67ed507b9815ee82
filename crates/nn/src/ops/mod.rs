//! Built-in operations of the tape. Each file holds one family, with its forward, its backward
//! and the `Tape` method that records it.

mod concat;
mod elementwise;
mod layer_norm;
mod matmul;
mod reduce;
mod rows;
mod softmax;

pub use elementwise::Unary;
pub use rows::RowIndex;

use crate::custom::{BackwardCtx, InGrads, Inputs, Outputs};
use crate::error::Result;
use crate::pool::Pool;
use mts3_kernels::Real;
use mts3_kernels::Trans;

/// The built-in operations: a small `Copy` enum, so recording one allocates nothing.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Builtin {
    Unary(Unary),
    Binary(elementwise::Binary),
    RowBroadcast(elementwise::RowOp),
    MatMul { ta: Trans, tb: Trans },
    Linear { bias: bool },
    LinearRelu { bias: bool },
    LayerNorm { eps: f64 },
    Softmax,
    LogSoftmax,
    Concat,
    SliceCols { start: usize, len: usize },
    SliceRows { start: usize, len: usize },
    Reduce(reduce::Reduce),
}

impl Builtin {
    pub(crate) fn name(&self) -> &'static str {
        match self {
            Builtin::Unary(u) => u.name(),
            Builtin::Binary(b) => b.name(),
            Builtin::RowBroadcast(_) => "row_broadcast",
            Builtin::MatMul { .. } => "matmul",
            Builtin::Linear { .. } => "linear",
            Builtin::LinearRelu { .. } => "linear_relu",
            Builtin::LayerNorm { .. } => "layer_norm",
            Builtin::Softmax => "softmax",
            Builtin::LogSoftmax => "log_softmax",
            Builtin::Concat => "concat",
            Builtin::SliceCols { .. } => "slice_cols",
            Builtin::SliceRows { .. } => "slice_rows",
            Builtin::Reduce(r) => r.name(),
        }
    }

    pub(crate) fn forward<T: Real>(
        &self,
        ins: &Inputs<'_, T>,
        out: &mut Outputs<'_, T>,
    ) -> Result<()> {
        match *self {
            Builtin::Unary(u) => elementwise::unary_forward(u, ins, out),
            Builtin::Binary(b) => elementwise::binary_forward(b, ins, out),
            Builtin::RowBroadcast(r) => elementwise::row_forward(r, ins, out),
            Builtin::MatMul { ta, tb } => matmul::matmul_forward(ta, tb, ins, out),
            Builtin::Linear { bias } => matmul::linear_forward(bias, ins, out),
            Builtin::LinearRelu { bias } => matmul::linear_relu_forward(bias, ins, out),
            Builtin::LayerNorm { eps } => layer_norm::forward(eps, ins, out),
            Builtin::Softmax => softmax::forward(ins, out),
            Builtin::LogSoftmax => softmax::log_forward(ins, out),
            Builtin::Concat => concat::concat_forward(ins, out),
            Builtin::SliceCols { start, len } => concat::slice_forward(start, len, ins, out),
            Builtin::SliceRows { start, len } => concat::slice_rows_forward(start, len, ins, out),
            Builtin::Reduce(r) => reduce::forward(r, ins, out),
        }
    }

    /// Whether the forward tests its outputs for NaN/∞ itself (inside the kernel that writes
    /// them, while they are in cache), so the tape can skip its separate pass over them.
    pub(crate) fn checks_own_outputs(&self) -> bool {
        matches!(
            self,
            Builtin::LinearRelu { .. } | Builtin::Linear { bias: true }
        )
    }

    /// Whether the backward overwrites (rather than adds into) an input-gradient buffer marked
    /// fresh, so the tape can hand it a stale buffer instead of zeroing one.
    pub(crate) fn overwrites_fresh_grads(&self) -> bool {
        matches!(
            self,
            Builtin::Unary(_)
                | Builtin::MatMul { .. }
                | Builtin::Linear { .. }
                | Builtin::LinearRelu { .. }
        )
    }

    /// Whether the backward takes its (single) output's gradient buffer mutably and may
    /// overwrite it: the tape hands it over when the output has a gradient.
    pub(crate) fn rewrites_out_grad(&self) -> bool {
        matches!(self, Builtin::LinearRelu { .. })
    }

    /// `out_grad`: the output's gradient buffer when [`Self::rewrites_out_grad`] (then
    /// `ctx.out_grad(0)` is not to be read).
    /// `fresh[i]`: input `i`'s gradient buffer is stale and must be overwritten (only set when
    /// [`Self::overwrites_fresh_grads`]).
    pub(crate) fn backward<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        g: &mut InGrads<'_, T>,
        fresh: &[bool],
        out_grad: Option<&mut [T]>,
        ws: &mut Pool<T>,
    ) -> Result<()> {
        match *self {
            Builtin::Unary(u) => elementwise::unary_backward(u, ctx, g, fresh),
            Builtin::Binary(b) => elementwise::binary_backward(b, ctx, g),
            Builtin::RowBroadcast(r) => elementwise::row_backward(r, ctx, g),
            Builtin::MatMul { ta, tb } => matmul::matmul_backward(ta, tb, ctx, g, fresh),
            Builtin::Linear { bias } => matmul::linear_backward(bias, ctx, g, fresh),
            Builtin::LinearRelu { bias } => {
                matmul::linear_relu_backward(bias, ctx, g, fresh, out_grad)
            }
            Builtin::LayerNorm { .. } => layer_norm::backward(ctx, g, ws),
            Builtin::Softmax => softmax::backward(ctx, g),
            Builtin::LogSoftmax => softmax::log_backward(ctx, g),
            Builtin::Concat => concat::concat_backward(ctx, g),
            Builtin::SliceCols { start, len } => concat::slice_backward(start, len, ctx, g),
            Builtin::SliceRows { start, .. } => concat::slice_rows_backward(start, ctx, g),
            Builtin::Reduce(r) => reduce::backward(r, ctx, g),
        }
        Ok(())
    }
}
