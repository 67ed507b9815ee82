//! The reverse-mode tape: records layer-level operations, then runs their backwards in reverse.

use std::sync::Arc;

use crate::custom::{BackwardCtx, CustomOp, InGrads, Inputs, Outputs};
use crate::error::{NnError, Result, shape_err};
use crate::ops::Builtin;
use crate::params::{ParamId, ParamStore};
use crate::pool::Pool;
use crate::tensor::{Tensor, TensorRef};
use mts3_kernels::Real;

/// A value on the tape. Cheap to copy; only valid until the tape's next [`Tape::reset`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Var {
    pub(crate) id: u32,
    pub(crate) epoch: u32,
}

/// The outputs of a multi-output operation: `first..first+len` on the tape.
#[derive(Clone, Copy, Debug)]
pub struct OutVars {
    first: u32,
    len: u32,
    epoch: u32,
}

impl OutVars {
    /// Output `j` (panics when out of range, a bug in the caller).
    pub fn get(&self, j: usize) -> Var {
        assert!(j < self.len as usize, "output {j} of {}", self.len);
        Var {
            id: self.first + j as u32,
            epoch: self.epoch,
        }
    }
    /// Number of outputs.
    pub fn len(&self) -> usize {
        self.len as usize
    }
    /// `true` when there are no outputs.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

pub(crate) enum Op<T> {
    Builtin(Builtin),
    Custom(Arc<dyn CustomOp<T>>),
}

struct Record<T> {
    op: Op<T>,
    args: (u32, u32),
    first_out: u32,
    n_out: u32,
    saved: (u32, u32),
}

const NONE: u32 = u32::MAX;

/// Recording identifiers are drawn from one process-wide counter, so a `Var` is rejected both
/// after a reset and on a different tape.
static NEXT_EPOCH: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(1);

fn next_epoch() -> u32 {
    NEXT_EPOCH.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

/// Records operations on 2-D tensors and differentiates a scalar loss with respect to every leaf
/// that requires a gradient (inputs made with [`Tape::leaf`] and parameters from [`Tape::param`]).
///
/// Buffers for values, gradients, saved tensors and scratch come from an internal [`Pool`];
/// [`Tape::reset`] returns them, so a training loop that resets the same tape every step performs
/// no heap allocation per operation after the first step.
///
/// Never a silent NaN: leaves are checked when they enter, the loss and the seed when
/// [`Tape::backward`] starts, and every recorded output is tested for NaN/∞, where a failure is
/// an error of the recording call. Most ops are tested by one pass of the tape over their
/// outputs; the wide layers (`linear` with a bias, [`Tape::linear_relu`]) test each row inside
/// the kernel that adds the bias, while it is in L1, and the tape skips its own pass for them in
/// release builds (debug builds run both). The pre-activation is tested, so a NaN that a ReLU
/// would turn into 0 is still caught.
pub struct Tape<T: Real> {
    epoch: u32,
    vals: Vec<Tensor<T>>,
    requires: Vec<bool>,
    grads: Vec<Tensor<T>>,
    has_grad: Vec<bool>,
    records: Vec<Record<T>>,
    args: Vec<u32>,
    saved: Vec<Tensor<T>>,
    /// `(var, param)` for every parameter leaf.
    param_leaves: Vec<(u32, u32)>,
    /// param index → var id, `NONE` when not on the tape yet.
    param_var: Vec<u32>,
    store_id: Option<u64>,
    backward_done: bool,
    pool: Pool<T>,
    staging: Vec<Tensor<T>>,
    scratch: Vec<Tensor<T>>,
    scratch_need: Vec<bool>,
    scratch_own: Vec<bool>,
    /// Per input of the op being differentiated: its buffer is stale and the op overwrites it.
    scratch_fresh: Vec<bool>,
}

impl<T: Real> std::fmt::Debug for Tape<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tape")
            .field("vars", &self.vals.len())
            .field("records", &self.records.len())
            .field("pooled_buffers", &self.pool.held())
            .finish()
    }
}

impl<T: Real> Default for Tape<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real> Tape<T> {
    /// An empty tape.
    pub fn new() -> Self {
        Self {
            epoch: next_epoch(),
            vals: Vec::new(),
            requires: Vec::new(),
            grads: Vec::new(),
            has_grad: Vec::new(),
            records: Vec::new(),
            args: Vec::new(),
            saved: Vec::new(),
            param_leaves: Vec::new(),
            param_var: Vec::new(),
            store_id: None,
            backward_done: false,
            pool: Pool::new(),
            staging: Vec::new(),
            scratch: Vec::new(),
            scratch_need: Vec::new(),
            scratch_own: Vec::new(),
            scratch_fresh: Vec::new(),
        }
    }

    /// Forgets the recording and returns every buffer to the pool. Vars from before are stale.
    pub fn reset(&mut self) {
        self.epoch = next_epoch();
        for t in self.vals.drain(..) {
            self.pool.give(t.into_data());
        }
        for (t, h) in self.grads.drain(..).zip(self.has_grad.drain(..)) {
            if h {
                self.pool.give(t.into_data());
            }
        }
        for t in self.saved.drain(..) {
            self.pool.give(t.into_data());
        }
        self.requires.clear();
        self.records.clear();
        self.args.clear();
        self.param_leaves.clear();
        self.param_var.iter_mut().for_each(|v| *v = NONE);
        self.store_id = None;
        self.backward_done = false;
    }

    /// Number of values recorded.
    pub fn len(&self) -> usize {
        self.vals.len()
    }
    /// `true` when nothing is recorded.
    pub fn is_empty(&self) -> bool {
        self.vals.is_empty()
    }
    /// Bytes of the values recorded now (each value and each buffer an op saved for its
    /// backward, by length): what a recording of this size holds, for memory checks that
    /// extrapolate a short recording to a long one.
    pub fn recorded_bytes(&self) -> u64 {
        let values: usize = self.vals.iter().map(|t| t.as_slice().len()).sum();
        let saved: usize = self.saved.iter().map(|t| t.as_slice().len()).sum();
        ((values + saved) * std::mem::size_of::<T>()) as u64
    }

    /// Number of buffers waiting in the pool (for diagnostics).
    pub fn pooled_buffers(&self) -> usize {
        self.pool.held()
    }

    fn check(&self, v: Var) -> Result<usize> {
        if v.epoch != self.epoch || v.id as usize >= self.vals.len() {
            return Err(NnError::StaleVar { id: v.id });
        }
        Ok(v.id as usize)
    }

    fn push_leaf(&mut self, rows: usize, cols: usize, data: &[T], requires: bool) -> Var {
        let mut buf = self.pool.take(rows * cols);
        buf.copy_from_slice(data);
        self.vals
            .push(Tensor::from_parts_unchecked(rows, cols, buf));
        self.requires.push(requires);
        self.grads.push(Tensor::default());
        self.has_grad.push(false);
        Var {
            id: (self.vals.len() - 1) as u32,
            epoch: self.epoch,
        }
    }

    /// Puts a copy of `t` on the tape as a leaf; `requires_grad` makes [`Tape::grad`] available
    /// for it after [`Tape::backward`]. Rejects NaN and infinities.
    pub fn leaf(&mut self, t: &Tensor<T>, requires_grad: bool) -> Result<Var> {
        self.leaf_from_slice(t.rows(), t.cols(), t.as_slice(), requires_grad)
    }

    /// Like [`Tape::leaf`] from a row-major slice.
    pub fn leaf_from_slice(
        &mut self,
        rows: usize,
        cols: usize,
        data: &[T],
        requires_grad: bool,
    ) -> Result<Var> {
        if data.len() != rows * cols {
            return Err(NnError::BufferLength {
                rows,
                cols,
                len: data.len(),
            });
        }
        if !data.iter().all(|v| v.is_finite()) {
            return Err(NnError::NonFinite { what: "tape leaf" });
        }
        Ok(self.push_leaf(rows, cols, data, requires_grad))
    }

    /// A constant input (no gradient), e.g. a data batch.
    pub fn input(&mut self, t: &Tensor<T>) -> Result<Var> {
        self.leaf(t, false)
    }

    /// Stop-gradient: a new leaf with the value of `v` through which no gradient flows back
    /// (truncated backpropagation through time).
    pub fn detach(&mut self, v: Var) -> Result<Var> {
        let i = self.check(v)?;
        let (r, c) = self.vals[i].shape();
        let mut buf = self.pool.take(r * c);
        buf.copy_from_slice(self.vals[i].as_slice());
        self.vals.push(Tensor::from_parts_unchecked(r, c, buf));
        self.requires.push(false);
        self.grads.push(Tensor::default());
        self.has_grad.push(false);
        Ok(Var {
            id: (self.vals.len() - 1) as u32,
            epoch: self.epoch,
        })
    }

    /// The parameter `id` of `store` as a leaf. Repeated calls in one recording return the same
    /// `Var`, so a layer applied at every time step reads its weights once.
    pub fn param(&mut self, store: &ParamStore<T>, id: ParamId) -> Result<Var> {
        match self.store_id {
            None => self.store_id = Some(store.uid()),
            Some(s) if s != store.uid() => {
                return Err(NnError::UnknownParam(format!(
                    "{} (from a different store than this recording's)",
                    id.0
                )));
            }
            Some(_) => {}
        }
        let value = store.value(id)?;
        let p = id.0 as usize;
        if self.param_var.len() < store.len() {
            self.param_var.resize(store.len(), NONE);
        }
        if self.param_var[p] != NONE {
            return Ok(Var {
                id: self.param_var[p],
                epoch: self.epoch,
            });
        }
        let v = self.push_leaf(value.rows(), value.cols(), value.as_slice(), true);
        self.param_var[p] = v.id;
        self.param_leaves.push((v.id, id.0));
        Ok(v)
    }

    /// The value of `v`.
    pub fn value(&self, v: Var) -> Result<TensorRef<'_, T>> {
        let i = self.check(v)?;
        Ok(self.vals[i].view())
    }

    /// Shape of `v`.
    pub fn shape(&self, v: Var) -> Result<(usize, usize)> {
        let i = self.check(v)?;
        Ok(self.vals[i].shape())
    }

    /// ∂loss/∂v after [`Tape::backward`], for leaves; `None` when no gradient reached `v`
    /// (gradients of intermediate values are recycled during the backward pass).
    pub fn grad(&self, v: Var) -> Option<TensorRef<'_, T>> {
        let i = self.check(v).ok()?;
        self.has_grad[i].then(|| self.grads[i].view())
    }

    /// Adds the gradients of every parameter on the tape into `store`'s gradient buffers.
    pub fn accumulate_param_grads(&self, store: &mut ParamStore<T>) -> Result<()> {
        if let Some(s) = self.store_id
            && s != store.uid()
        {
            return Err(NnError::UnknownParam(
                "gradients belong to a different store".into(),
            ));
        }
        for &(v, p) in &self.param_leaves {
            if self.has_grad[v as usize] {
                let g = store.grad_mut(ParamId(p))?;
                for (a, b) in g
                    .as_mut_slice()
                    .iter_mut()
                    .zip(self.grads[v as usize].as_slice())
                {
                    *a += *b;
                }
            }
        }
        Ok(())
    }

    /// Records a user-defined operation on `inputs`; returns its outputs.
    ///
    /// # Errors
    /// [`NnError::Shape`] naming the op when `inputs` are not [`CustomOp::arity`] many (before
    /// the op sees any of them); the op's own errors.
    pub fn custom(&mut self, op: &Arc<dyn CustomOp<T>>, inputs: &[Var]) -> Result<OutVars> {
        if inputs.len() != op.arity() {
            return Err(NnError::Shape {
                op: op.name(),
                detail: format!("{} inputs, expected {}", inputs.len(), op.arity()),
            });
        }
        self.record(Op::Custom(Arc::clone(op)), inputs)
    }

    pub(crate) fn apply(&mut self, b: Builtin, inputs: &[Var]) -> Result<Var> {
        Ok(self.record(Op::Builtin(b), inputs)?.get(0))
    }

    fn record(&mut self, op: Op<T>, inputs: &[Var]) -> Result<OutVars> {
        let mut any_req = false;
        for &v in inputs {
            let i = self.check(v)?;
            any_req |= self.requires[i];
        }
        let a0 = self.args.len();
        self.args.extend(inputs.iter().map(|v| v.id));
        let s0 = self.saved.len();
        debug_assert!(self.staging.is_empty());
        let res = {
            let ins = Inputs {
                vals: &self.vals,
                ids: &self.args[a0..],
            };
            let mut out = Outputs {
                pool: &mut self.pool,
                outs: &mut self.staging,
                saved: &mut self.saved,
                saved_start: s0,
            };
            match &op {
                Op::Builtin(b) => b.forward(&ins, &mut out),
                Op::Custom(c) => c.forward(&ins, &mut out),
            }
        };
        // Ops that test their outputs inside their own kernels (while the values are in cache)
        // skip the separate pass; release builds trust them, debug builds check again.
        let self_checked = matches!(&op, Op::Builtin(b) if b.checks_own_outputs());
        let res = res.and_then(|()| {
            if (self_checked && !cfg!(debug_assertions))
                || self.staging.iter().all(|t| t.is_finite())
            {
                Ok(())
            } else {
                let name = match &op {
                    Op::Builtin(b) => b.name(),
                    Op::Custom(c) => c.name(),
                };
                Err(NnError::CustomOp {
                    op: name,
                    detail: crate::error::FORWARD_NON_FINITE.into(),
                })
            }
        });
        if let Err(e) = res {
            for t in self.staging.drain(..).chain(self.saved.drain(s0..)) {
                self.pool.give(t.into_data());
            }
            self.args.truncate(a0);
            return Err(e);
        }
        let first = self.vals.len() as u32;
        let n_out = self.staging.len() as u32;
        for t in self.staging.drain(..) {
            self.vals.push(t);
            self.requires.push(any_req);
            self.grads.push(Tensor::default());
            self.has_grad.push(false);
        }
        if any_req {
            self.records.push(Record {
                op,
                args: (a0 as u32, inputs.len() as u32),
                first_out: first,
                n_out,
                saved: (s0 as u32, (self.saved.len() - s0) as u32),
            });
        } else {
            // Nothing upstream needs a gradient: the outputs are constants, keep no record.
            for t in self.saved.drain(s0..) {
                self.pool.give(t.into_data());
            }
            self.args.truncate(a0);
        }
        Ok(OutVars {
            first,
            len: n_out,
            epoch: self.epoch,
        })
    }

    /// Back-propagates from a 1×1 `loss` (seeded with 1). Call once per recording.
    pub fn backward(&mut self, loss: Var) -> Result<()> {
        let i = self.check(loss)?;
        let (r, c) = self.vals[i].shape();
        if (r, c) != (1, 1) {
            return Err(NnError::NotScalar { rows: r, cols: c });
        }
        self.backward_with(loss, &[T::one()])
    }

    /// Back-propagates from `v` with the given output gradient (a vector–Jacobian product).
    pub fn backward_with(&mut self, v: Var, seed: &[T]) -> Result<()> {
        let i = self.check(v)?;
        let (r, c) = self.vals[i].shape();
        if seed.len() != r * c {
            return Err(shape_err(
                "backward",
                format!("seed of length {} for a {r}x{c} value", seed.len()),
            ));
        }
        if !self.vals[i].is_finite() {
            return Err(NnError::NonFinite { what: "loss" });
        }
        if !seed.iter().all(|s| s.is_finite()) {
            return Err(NnError::NonFinite {
                what: "backward seed",
            });
        }
        if self.backward_done {
            return Err(NnError::BackwardTwice);
        }
        self.backward_done = true;
        if !self.requires[i] {
            return Ok(());
        }
        self.add_grad(i, seed);
        for ri in (0..self.records.len()).rev() {
            self.backward_record(ri)?;
        }
        Ok(())
    }

    fn add_grad(&mut self, i: usize, g: &[T]) {
        if self.has_grad[i] {
            for (a, b) in self.grads[i].as_mut_slice().iter_mut().zip(g) {
                *a += *b;
            }
        } else {
            let (r, c) = self.vals[i].shape();
            let mut buf = self.pool.take(r * c);
            buf.copy_from_slice(g);
            self.grads[i] = Tensor::from_parts_unchecked(r, c, buf);
            self.has_grad[i] = true;
        }
    }

    fn backward_record(&mut self, ri: usize) -> Result<()> {
        let rec = &self.records[ri];
        let (a0, na) = (rec.args.0 as usize, rec.args.1 as usize);
        let (f, n) = (rec.first_out as usize, rec.n_out as usize);
        if !self.has_grad[f..f + n].iter().any(|&h| h) {
            return Ok(());
        }
        // Lend each input its gradient buffer: the existing one (moved out, no copy) or a zeroed
        // one from the pool. A Var used twice by the same op gets a private buffer the second time.
        // Built-ins that overwrite a first contribution (`Accum::Replace`) get a stale buffer
        // instead of a zeroed one: the zero-fill was a whole extra pass over every gradient.
        let overwrites = matches!(&rec.op, Op::Builtin(b) if b.overwrites_fresh_grads());
        self.scratch.clear();
        self.scratch_need.clear();
        self.scratch_own.clear();
        self.scratch_fresh.clear();
        for k in 0..na {
            let id = self.args[a0 + k] as usize;
            let need = self.requires[id];
            let dup = self.args[a0..a0 + k].contains(&(id as u32));
            let (buf, own, fresh) = if !need {
                (Tensor::default(), false, false)
            } else if self.has_grad[id] && !dup {
                self.has_grad[id] = false;
                (std::mem::take(&mut self.grads[id]), true, false)
            } else {
                let (r, c) = self.vals[id].shape();
                let data = if overwrites {
                    self.pool.take(r * c)
                } else {
                    self.pool.take_zeroed(r * c)
                };
                (Tensor::from_parts_unchecked(r, c, data), false, overwrites)
            };
            self.scratch.push(buf);
            self.scratch_need.push(need);
            self.scratch_own.push(own);
            self.scratch_fresh.push(fresh);
        }
        let (s0, ns) = (rec.saved.0 as usize, rec.saved.1 as usize);
        // An op that may rewrite its output's gradient in place (it is consumed here and
        // recycled right after) gets the buffer itself, e.g. to mask it without a copy.
        let mut out_grad = if n == 1
            && self.has_grad[f]
            && matches!(&rec.op, Op::Builtin(b) if b.rewrites_out_grad())
        {
            Some(std::mem::take(&mut self.grads[f]))
        } else {
            None
        };
        let res = {
            let ctx = BackwardCtx {
                vals: &self.vals,
                args: &self.args[a0..a0 + na],
                first_out: f,
                n_out: n,
                saved: &self.saved[s0..s0 + ns],
                grads: &self.grads,
                has_grad: &self.has_grad,
            };
            let mut g = InGrads {
                bufs: &mut self.scratch,
                need: &self.scratch_need,
            };
            match &self.records[ri].op {
                Op::Builtin(b) => b.backward(
                    &ctx,
                    &mut g,
                    &self.scratch_fresh,
                    out_grad.as_mut().map(|t| t.as_mut_slice()),
                    &mut self.pool,
                ),
                Op::Custom(c) => c.backward(&ctx, &mut g, &mut self.pool),
            }
        };
        if let Some(t) = out_grad.take() {
            self.grads[f] = t;
        }
        // Return the buffers even on error so the tape stays consistent.
        for k in 0..na {
            if !self.scratch_need[k] {
                continue;
            }
            let id = self.args[a0 + k] as usize;
            let buf = std::mem::take(&mut self.scratch[k]);
            if self.scratch_own[k] || !self.has_grad[id] {
                self.grads[id] = buf;
                self.has_grad[id] = true;
            } else {
                for (a, b) in self.grads[id].as_mut_slice().iter_mut().zip(buf.as_slice()) {
                    *a += *b;
                }
                self.pool.give(buf.into_data());
            }
        }
        // The outputs' gradients are consumed: recycle them for the rest of this backward.
        for id in f..f + n {
            if self.has_grad[id] {
                self.has_grad[id] = false;
                let t = std::mem::take(&mut self.grads[id]);
                self.pool.give(t.into_data());
            }
        }
        res
    }
}
