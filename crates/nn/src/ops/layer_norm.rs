//! Layer normalisation over the feature dimension (Ba et al., 2016):
//! y = γ ⊙ (x − μ)/√(σ² + ε) + β, with μ, σ² the (biased) mean and variance of each row.

use super::Builtin;
use crate::custom::{BackwardCtx, InGrads, Inputs, Outputs};
use crate::error::{Result, shape_err};
use crate::pool::Pool;
use crate::tape::{Tape, Var};
use mts3_kernels::Real;

pub(super) fn forward<T: Real>(
    eps: f64,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
    let (x, gamma, beta) = (ins.get(0), ins.get(1), ins.get(2));
    let (b, n) = x.shape();
    if n == 0 {
        return Err(shape_err("layer_norm", "no features".into()));
    }
    if gamma.shape() != (1, n) || beta.shape() != (1, n) {
        return Err(shape_err(
            "layer_norm",
            format!(
                "gamma {:?}, beta {:?} for x {b}x{n}",
                gamma.shape(),
                beta.shape()
            ),
        ));
    }
    let o = out.alloc_uninit(b, n);
    // Saved: x̂ (B × n) and 1/σ (B × 1), all the backward needs besides γ.
    let sx = out.save(b, n);
    let sr = out.save(b, 1);
    let (outs, saved) = out.buffers();
    let (xh_all, rs_all) = {
        let (l, r) = saved.split_at_mut(sr);
        (l[sx].as_mut_slice(), r[0].as_mut_slice())
    };
    let inv_n = T::from_f64(1.0 / n as f64);
    let eps = T::from_f64(eps);
    let (g, be) = (gamma.as_slice(), beta.as_slice());
    for i in 0..b {
        let xr = &x.as_slice()[i * n..(i + 1) * n];
        let mu = xr.iter().copied().sum::<T>() * inv_n;
        let var = xr.iter().map(|&v| (v - mu) * (v - mu)).sum::<T>() * inv_n;
        let rstd = T::one() / (var + eps).sqrt();
        rs_all[i] = rstd;
        let xh = &mut xh_all[i * n..(i + 1) * n];
        let y = &mut outs[o].as_mut_slice()[i * n..(i + 1) * n];
        for j in 0..n {
            xh[j] = (xr[j] - mu) * rstd;
            y[j] = g[j] * xh[j] + be[j];
        }
    }
    Ok(())
}

pub(super) fn backward<T: Real>(
    ctx: &BackwardCtx<'_, T>,
    g: &mut InGrads<'_, T>,
    _ws: &mut Pool<T>,
) {
    let Some(dy) = ctx.out_grad(0) else { return };
    let (b, n) = dy.shape();
    let gamma = ctx.input(1);
    let (xh, rs) = (ctx.saved(0).as_slice(), ctx.saved(1).as_slice());
    let dy = dy.as_slice();
    if let Some(dg) = g.get_mut(1) {
        for i in 0..b {
            for j in 0..n {
                dg[j] += dy[i * n + j] * xh[i * n + j];
            }
        }
    }
    if let Some(db) = g.get_mut(2) {
        for i in 0..b {
            for j in 0..n {
                db[j] += dy[i * n + j];
            }
        }
    }
    if let Some(dx) = g.get_mut(0) {
        // dx = (1/σ)(dx̂ − mean(dx̂) − x̂ · mean(dx̂ ⊙ x̂)), dx̂ = γ ⊙ dy.
        let inv_n = T::from_f64(1.0 / n as f64);
        let gm = gamma.as_slice();
        for i in 0..b {
            let (dyr, xhr) = (&dy[i * n..(i + 1) * n], &xh[i * n..(i + 1) * n]);
            let mut m1 = T::zero();
            let mut m2 = T::zero();
            for j in 0..n {
                let d = gm[j] * dyr[j];
                m1 += d;
                m2 += d * xhr[j];
            }
            m1 *= inv_n;
            m2 *= inv_n;
            let dxr = &mut dx[i * n..(i + 1) * n];
            for j in 0..n {
                dxr[j] += rs[i] * (gm[j] * dyr[j] - m1 - xhr[j] * m2);
            }
        }
    }
}

impl<T: Real> Tape<T> {
    /// Layer normalisation of each row of `x` with `1 × n` scale `gamma` and shift `beta`.
    pub fn layer_norm(&mut self, x: Var, gamma: Var, beta: Var, eps: f64) -> Result<Var> {
        self.apply(Builtin::LayerNorm { eps }, &[x, gamma, beta])
    }
}
