//! Reductions to a scalar loss: sum, mean, mean squared error; and column sums.

use super::Builtin;
use crate::custom::{BackwardCtx, InGrads, Inputs, Outputs};
use crate::error::{NnError, Result, shape_err};
use crate::tape::{Tape, Var};
use mts3_kernels::Real;

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Reduce {
    Sum,
    Mean,
    /// Mean of (a − b)² over all elements.
    Mse,
    /// `B × n → 1 × n`.
    SumRows,
}

impl Reduce {
    pub(crate) fn name(&self) -> &'static str {
        match self {
            Reduce::Sum => "sum",
            Reduce::Mean => "mean",
            Reduce::Mse => "mse",
            Reduce::SumRows => "sum_rows",
        }
    }
}

pub(super) fn forward<T: Real>(
    r: Reduce,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
    let x = ins.get(0);
    let n = x.as_slice().len();
    if n == 0 && r != Reduce::SumRows {
        return Err(NnError::Empty {
            what: "reduction input",
        });
    }
    let o = match r {
        Reduce::SumRows => out.alloc(1, x.cols()),
        _ => out.alloc_uninit(1, 1),
    };
    let (outs, _) = out.buffers();
    let y = outs[o].as_mut_slice();
    match r {
        Reduce::Sum => y[0] = x.as_slice().iter().copied().sum(),
        Reduce::Mean => y[0] = x.as_slice().iter().copied().sum::<T>() / T::from_f64(n as f64),
        Reduce::Mse => {
            let z = ins.get(1);
            if z.shape() != x.shape() {
                return Err(shape_err(
                    "mse",
                    format!("{:?} vs {:?}", x.shape(), z.shape()),
                ));
            }
            let s: T = x
                .as_slice()
                .iter()
                .zip(z.as_slice())
                .map(|(&a, &b)| (a - b) * (a - b))
                .sum();
            y[0] = s / T::from_f64(n as f64);
        }
        Reduce::SumRows => {
            let c = x.cols().max(1);
            for row in x.as_slice().chunks_exact(c) {
                for (a, b) in y.iter_mut().zip(row) {
                    *a += *b;
                }
            }
        }
    }
    Ok(())
}

pub(super) fn backward<T: Real>(r: Reduce, ctx: &BackwardCtx<'_, T>, g: &mut InGrads<'_, T>) {
    let Some(dy) = ctx.out_grad(0) else { return };
    let dy = dy.as_slice();
    let x = ctx.input(0);
    let n = x.as_slice().len();
    match r {
        Reduce::Sum => {
            if let Some(dx) = g.get_mut(0) {
                dx.iter_mut().for_each(|d| *d += dy[0]);
            }
        }
        Reduce::Mean => {
            if let Some(dx) = g.get_mut(0) {
                let s = dy[0] / T::from_f64(n as f64);
                dx.iter_mut().for_each(|d| *d += s);
            }
        }
        Reduce::Mse => {
            let z = ctx.input(1);
            let s = T::from_f64(2.0) * dy[0] / T::from_f64(n as f64);
            let (xs, zs) = (x.as_slice(), z.as_slice());
            if let Some(dx) = g.get_mut(0) {
                (0..n).for_each(|i| dx[i] += s * (xs[i] - zs[i]));
            }
            if let Some(dz) = g.get_mut(1) {
                (0..n).for_each(|i| dz[i] -= s * (xs[i] - zs[i]));
            }
        }
        Reduce::SumRows => {
            if let Some(dx) = g.get_mut(0) {
                let c = x.cols().max(1);
                for row in dx.chunks_exact_mut(c) {
                    for (a, b) in row.iter_mut().zip(dy) {
                        *a += *b;
                    }
                }
            }
        }
    }
}

impl<T: Real> Tape<T> {
    /// Sum of all elements (1×1).
    pub fn sum(&mut self, x: Var) -> Result<Var> {
        self.apply(Builtin::Reduce(Reduce::Sum), &[x])
    }
    /// Mean of all elements (1×1).
    pub fn mean(&mut self, x: Var) -> Result<Var> {
        self.apply(Builtin::Reduce(Reduce::Mean), &[x])
    }
    /// Mean squared error between same-shape `a` and `b` (1×1).
    pub fn mse(&mut self, a: Var, b: Var) -> Result<Var> {
        self.apply(Builtin::Reduce(Reduce::Mse), &[a, b])
    }
    /// Column sums: `B × n → 1 × n`.
    pub fn sum_rows(&mut self, x: Var) -> Result<Var> {
        self.apply(Builtin::Reduce(Reduce::SumRows), &[x])
    }
}
