//! Row-wise softmax: y_ij = e^{x_ij − max_j x_ij} / Σ_k e^{x_ik − max_j x_ij}.

use super::Builtin;
use crate::custom::{BackwardCtx, InGrads, Inputs, Outputs};
use crate::error::{Result, shape_err};
use crate::float::Float;
use crate::tape::{Tape, Var};

pub(super) fn forward<T: Float>(ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()> {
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
        let mut s = T::ZERO;
        for j in 0..n {
            yr[j] = (xr[j] - m).exp();
            s += yr[j];
        }
        let inv = T::ONE / s;
        yr.iter_mut().for_each(|v| *v *= inv);
    }
    Ok(())
}

pub(super) fn backward<T: Float>(ctx: &BackwardCtx<'_, T>, g: &mut InGrads<'_, T>) {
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

impl<T: Float> Tape<T> {
    /// Softmax of each row.
    pub fn softmax(&mut self, x: Var) -> Result<Var> {
        self.apply(Builtin::Softmax, &[x])
    }
}
