//! Row-wise softmax: y_ij = e^{x_ij − max_j x_ij} / Σ_k e^{x_ik − max_j x_ij}.

use super::Builtin;
use crate::custom::{BackwardCtx, InGrads, Inputs, Outputs};
use crate::error::{Result, shape_err};
use crate::tape::{Tape, Var};
use mts3_kernels::Real;

pub(super) fn forward<T: Real>(ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()> {
    let x = ins.get(0);
    let (b, n) = x.shape();
    if n == 0 {
        return Err(shape_err("softmax", "no columns".into()));
    }
    let o = out.alloc_uninit(b, n);
    let (outs, _) = out.buffers();
    let y = outs[o].as_mut_slice();
    for (yr, xr) in y.chunks_exact_mut(n).zip(x.as_slice().chunks_exact(n)) {
        // Subtracting the row maximum keeps e^x ≤ 1; an all −∞ row cannot occur (inputs finite).
        let m = xr.iter().copied().fold(xr[0], T::max);
        let mut s = T::zero();
        for j in 0..n {
            yr[j] = (xr[j] - m).exp();
            s += yr[j];
        }
        let inv = T::one() / s;
        yr.iter_mut().for_each(|v| *v *= inv);
    }
    Ok(())
}

pub(super) fn backward<T: Real>(ctx: &BackwardCtx<'_, T>, g: &mut InGrads<'_, T>) {
    let (Some(dy), Some(dx)) = (ctx.out_grad(0), g.get_mut(0)) else {
        return;
    };
    let n = dy.cols();
    let y = ctx.output(0);
    // dx = y ⊙ (dy − ⟨dy, y⟩) per row.
    for ((dxr, dyr), yr) in dx
        .chunks_exact_mut(n)
        .zip(dy.as_slice().chunks_exact(n))
        .zip(y.as_slice().chunks_exact(n))
    {
        let dot = (0..n).map(|j| dyr[j] * yr[j]).sum::<T>();
        for j in 0..n {
            dxr[j] += yr[j] * (dyr[j] - dot);
        }
    }
}

impl<T: Real> Tape<T> {
    /// Softmax of each row.
    pub fn softmax(&mut self, x: Var) -> Result<Var> {
        self.apply(Builtin::Softmax, &[x])
    }
}

pub(super) fn log_forward<T: Real>(ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()> {
    let x = ins.get(0);
    let (b, n) = x.shape();
    if n == 0 {
        return Err(shape_err("log_softmax", "no columns".into()));
    }
    let o = out.alloc_uninit(b, n);
    let (outs, _) = out.buffers();
    for (yr, xr) in outs[o]
        .as_mut_slice()
        .chunks_exact_mut(n)
        .zip(x.as_slice().chunks_exact(n))
    {
        let m = xr.iter().copied().fold(xr[0], T::max);
        let lse = m + xr.iter().map(|&v| (v - m).exp()).sum::<T>().ln();
        for j in 0..n {
            yr[j] = xr[j] - lse;
        }
    }
    Ok(())
}

pub(super) fn log_backward<T: Real>(ctx: &BackwardCtx<'_, T>, g: &mut InGrads<'_, T>) {
    let (Some(dy), Some(dx)) = (ctx.out_grad(0), g.get_mut(0)) else {
        return;
    };
    let n = dy.cols();
    let y = ctx.output(0);
    // dx = dy − softmax(x) · Σ dy, with softmax(x) = e^y.
    for ((dxr, dyr), yr) in dx
        .chunks_exact_mut(n)
        .zip(dy.as_slice().chunks_exact(n))
        .zip(y.as_slice().chunks_exact(n))
    {
        let s = dyr.iter().copied().sum::<T>();
        for j in 0..n {
            dxr[j] += dyr[j] - yr[j].exp() * s;
        }
    }
}

impl<T: Real> Tape<T> {
    /// log softmax of each row, computed stably as x − max − ln Σ e^{x − max}.
    pub fn log_softmax(&mut self, x: Var) -> Result<Var> {
        self.apply(Builtin::LogSoftmax, &[x])
    }

    /// Mean cross-entropy −(1/B) Σ_b Σ_j target_bj · log softmax(logits)_bj (targets are
    /// one-hot or probability rows, `B × V`).
    pub fn cross_entropy(&mut self, logits: Var, targets: Var) -> Result<Var> {
        let v = self.shape(logits)?.1;
        let lp = self.log_softmax(logits)?;
        let prod = self.mul(lp, targets)?;
        let m = self.mean(prod)?;
        // `mean` divides by B·V; the loss is per row, so multiply V back.
        self.scale(m, -(v as f64))
    }
}
