//! The operation interface of the tape: how any operation (built-in, hand-fused cell, or a fused
//! Gaussian operation of another crate) enters the graph.
//!
//! An operation takes N input tensors and returns M output tensors. Its forward may save extra
//! tensors for its backward. Its backward receives the M output gradients (any may be absent,
//! meaning zero) and adds the N input gradients into buffers the tape provides. All buffers come
//! from the tape's [`Pool`], so once warmed up an operation allocates nothing.

use crate::error::Result;
use crate::pool::Pool;
use crate::tensor::{Tensor, TensorRef};
use mts3_kernels::Real;

/// A differentiable operation with a hand-written backward.
///
/// Implementations must be deterministic and must write every element of each output they
/// allocate. An op states how many inputs it reads ([`arity`](Self::arity)), and
/// [`Tape::custom`](crate::Tape::custom) refuses any other count before `forward` runs, so
/// `forward` and `backward` may read `ins.get(i)` for every `i < arity()`. Shape errors are
/// reported from `forward` as [`crate::NnError::Shape`].
///
/// ```
/// use std::sync::Arc;
/// use mts3_nn::{BackwardCtx, CustomOp, InGrads, Inputs, Outputs, Pool, Result, Tape, Tensor};
///
/// /// y = x², elementwise.
/// struct Square;
/// impl CustomOp<f64> for Square {
///     fn name(&self) -> &'static str { "square" }
///     fn arity(&self) -> usize { 1 }
///     fn forward(&self, ins: &Inputs<'_, f64>, out: &mut Outputs<'_, f64>) -> Result<()> {
///         let x = ins.get(0);
///         let y = out.alloc(x.rows(), x.cols());
///         let (outs, _saved) = out.buffers();
///         for (y, x) in outs[y].as_mut_slice().iter_mut().zip(x.as_slice()) { *y = x * x; }
///         Ok(())
///     }
///     fn backward(&self, ctx: &BackwardCtx<'_, f64>, g: &mut InGrads<'_, f64>, _ws: &mut Pool<f64>) -> Result<()> {
///         let (Some(dy), Some(dx)) = (ctx.out_grad(0), g.get_mut(0)) else { return Ok(()) };
///         for ((dx, dy), x) in dx.iter_mut().zip(dy.as_slice()).zip(ctx.input(0).as_slice()) {
///             *dx += 2.0 * x * dy;
///         }
///         Ok(())
///     }
/// }
///
/// let op: Arc<dyn CustomOp<f64>> = Arc::new(Square);
/// let mut tape = Tape::<f64>::new();
/// let x = tape.leaf(&Tensor::from_slice(1, 2, &[3.0, -1.0])?, true)?;
/// let y = tape.custom(&op, &[x])?.get(0);
/// let loss = tape.sum(y)?;
/// tape.backward(loss)?;
/// assert_eq!(tape.grad(x).unwrap().as_slice(), &[6.0, -2.0]);
/// # Ok::<(), mts3_nn::NnError>(())
/// ```
pub trait CustomOp<T: Real>: Send + Sync {
    /// Short name for errors and debugging.
    fn name(&self) -> &'static str;
    /// The number of inputs the op reads (for an op with optional inputs, this instance's
    /// count): the tape checks it before [`forward`](Self::forward).
    fn arity(&self) -> usize;
    /// Computes the outputs (allocated with [`Outputs::alloc`]) and saves what the backward
    /// needs (with [`Outputs::save`]). Inputs are always available again in the backward.
    fn forward(&self, inputs: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()>;
    /// Adds ∂L/∂input_i into `grads.get_mut(i)` for every input that needs it, given the output
    /// gradients `ctx.out_grad(j)` (`None` = zero). `ws` lends scratch buffers (give them back).
    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        grads: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> Result<()>;
}

/// The input tensors of an operation.
#[derive(Debug)]
pub struct Inputs<'a, T> {
    pub(crate) vals: &'a [Tensor<T>],
    pub(crate) ids: &'a [u32],
}

impl<'a, T: Real> Inputs<'a, T> {
    /// Number of inputs.
    pub fn len(&self) -> usize {
        self.ids.len()
    }
    /// `true` when the operation has no inputs.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }
    /// Input `i` (panics when `i >= len()`, a bug in the operation, not bad data).
    pub fn get(&self, i: usize) -> TensorRef<'a, T> {
        self.vals[self.ids[i] as usize].view()
    }
}

/// Where an operation's forward puts its outputs and saved tensors.
#[derive(Debug)]
pub struct Outputs<'a, T> {
    pub(crate) pool: &'a mut Pool<T>,
    pub(crate) outs: &'a mut Vec<Tensor<T>>,
    pub(crate) saved: &'a mut Vec<Tensor<T>>,
    pub(crate) saved_start: usize,
}

impl<T: Real> Outputs<'_, T> {
    /// Allocates the next output, zero-filled; returns its index among the outputs.
    pub fn alloc(&mut self, rows: usize, cols: usize) -> usize {
        let v = self.pool.take_zeroed(rows * cols);
        self.outs.push(Tensor::from_parts_unchecked(rows, cols, v));
        self.outs.len() - 1
    }
    /// Allocates an output without zero-filling it; returns its index among the outputs.
    ///
    /// The buffer is a recycled one from the tape's pool and holds stale values of earlier
    /// tensors (initialised floats, never uninitialised memory), so the operation must write
    /// every element or its results would depend on what ran before. Worth it for large outputs
    /// that are written in full anyway: the fast filter's outputs are 35 MB at the Schunk
    /// setting's full batch.
    pub fn alloc_uninit(&mut self, rows: usize, cols: usize) -> usize {
        let v = self.pool.take(rows * cols);
        self.outs.push(Tensor::from_parts_unchecked(rows, cols, v));
        self.outs.len() - 1
    }
    /// Allocates the next saved tensor, zero-filled; returns its index among the saved tensors.
    pub fn save(&mut self, rows: usize, cols: usize) -> usize {
        let v = self.pool.take_zeroed(rows * cols);
        self.saved.push(Tensor::from_parts_unchecked(rows, cols, v));
        self.saved.len() - 1 - self.saved_start
    }
    /// A saved tensor with stale contents; the operation must overwrite all of it.
    pub(crate) fn save_uninit(&mut self, rows: usize, cols: usize) -> usize {
        let v = self.pool.take(rows * cols);
        self.saved.push(Tensor::from_parts_unchecked(rows, cols, v));
        self.saved.len() - 1 - self.saved_start
    }
    /// Mutable access to the outputs and saved tensors allocated so far.
    pub fn buffers(&mut self) -> (&mut [Tensor<T>], &mut [Tensor<T>]) {
        (
            self.outs.as_mut_slice(),
            &mut self.saved[self.saved_start..],
        )
    }
    /// Scratch buffers for the forward (return them with [`Pool::give`]).
    pub fn pool(&mut self) -> &mut Pool<T> {
        self.pool
    }
}

/// What an operation's backward can read: its inputs, outputs, saved tensors, output gradients.
#[derive(Debug)]
pub struct BackwardCtx<'a, T> {
    pub(crate) vals: &'a [Tensor<T>],
    pub(crate) args: &'a [u32],
    pub(crate) first_out: usize,
    pub(crate) n_out: usize,
    pub(crate) saved: &'a [Tensor<T>],
    pub(crate) grads: &'a [Tensor<T>],
    pub(crate) has_grad: &'a [bool],
}

impl<'a, T: Real> BackwardCtx<'a, T> {
    /// Number of inputs.
    pub fn n_inputs(&self) -> usize {
        self.args.len()
    }
    /// Number of outputs.
    pub fn n_outputs(&self) -> usize {
        self.n_out
    }
    /// Input `i` as it was in the forward.
    pub fn input(&self, i: usize) -> TensorRef<'a, T> {
        self.vals[self.args[i] as usize].view()
    }
    /// Output `j` as computed by the forward.
    pub fn output(&self, j: usize) -> TensorRef<'a, T> {
        assert!(j < self.n_out, "output index out of range");
        self.vals[self.first_out + j].view()
    }
    /// Saved tensor `k`.
    pub fn saved(&self, k: usize) -> TensorRef<'a, T> {
        self.saved[k].view()
    }
    /// ∂L/∂output_j, or `None` when no gradient reached it (it is zero).
    pub fn out_grad(&self, j: usize) -> Option<TensorRef<'a, T>> {
        assert!(j < self.n_out, "output index out of range");
        let id = self.first_out + j;
        self.has_grad[id].then(|| self.grads[id].view())
    }
}

/// The input-gradient buffers of an operation's backward: add into them.
#[derive(Debug)]
pub struct InGrads<'a, T> {
    pub(crate) bufs: &'a mut [Tensor<T>],
    pub(crate) need: &'a [bool],
}

impl<T: Real> InGrads<'_, T> {
    /// Whether input `i` needs a gradient (skip work when it does not).
    pub fn needs(&self, i: usize) -> bool {
        self.need[i]
    }
    /// The buffer to add ∂L/∂input_i into, or `None` when input `i` needs no gradient.
    pub fn get_mut(&mut self, i: usize) -> Option<&mut [T]> {
        if self.need[i] {
            Some(self.bufs[i].as_mut_slice())
        } else {
            None
        }
    }
}
