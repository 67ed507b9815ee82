//! The training objective: Gaussian negative log-likelihood of the next observations
//! (docs/math.md (M43)).

use mts3_metrics::gaussian::gaussian_nll;
use std::sync::Arc;

use mts3_nn::{BackwardCtx, CustomOp, InGrads, Inputs, NnError, Outputs, Pool, Tape, Tensor, Var};

use crate::error::Result;
use mts3_kernels::Real;

/// Records [`GaussianNll`] of the predictions `(mean, var)` (`N × D`) against `targets` (the
/// next observations) with variance epsilon `eps` on `tape`: the training loss of every
/// [`Forecaster`](crate::Forecaster).
pub fn gaussian_nll_loss<T: Real>(
    tape: &mut Tape<T>,
    mean: Var,
    var: Var,
    targets: &Tensor<T>,
    eps: f64,
) -> Result<Var> {
    let y = tape.input(targets)?;
    let op: Arc<dyn CustomOp<T>> = Arc::new(GaussianNll { eps });
    Ok(tape.custom(&op, &[mean, var, y])?.get(0))
}

/// `L = (1/N) Σ_rows Σ_d ½[ln(v + ε) + ln 2π + (y − μ)²/(v + ε)]` for `N × D` means `μ`,
/// variances `v` and targets `y`: the mean over batch and steps of the per-step NLL, each term
/// [`mts3_metrics::gaussian::gaussian_nll`] (the NLL validation and evaluation use too).
///
/// `ε = 0` is the paper's loss; the public code adds `1e-12` in training and `1e-8` in
/// evaluation (compat option 6). Inputs: `μ`, `v`, `y`; output: `1 × 1`.
#[derive(Debug, Clone, Copy)]
pub struct GaussianNll {
    /// Variance epsilon `ε`.
    pub eps: f64,
}

impl<T: Real> CustomOp<T> for GaussianNll {
    fn name(&self) -> &'static str {
        "gaussian nll"
    }

    fn arity(&self) -> usize {
        3
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> mts3_nn::Result<()> {
        // Three inputs: `Tape::custom` checked `arity` before this runs.
        let (mu, var, y) = (ins.get(0), ins.get(1), ins.get(2));
        if mu.shape() != var.shape() || mu.shape() != y.shape() || mu.rows() == 0 {
            return Err(NnError::Shape {
                op: "gaussian nll",
                detail: format!(
                    "mean {:?}, var {:?}, target {:?}",
                    mu.shape(),
                    var.shape(),
                    y.shape()
                ),
            });
        }
        // The value through the workspace's one NLL formula, in f64 like validation and the
        // metrics; the backward below is its derivative, fused in T.
        let f = T::to_f64;
        let mut total = 0.0f64;
        for ((&m, &v), &t) in mu.as_slice().iter().zip(var.as_slice()).zip(y.as_slice()) {
            total += gaussian_nll(f(t), f(m), f(v) + self.eps);
        }
        let o = out.alloc(1, 1);
        let (outs, _) = out.buffers();
        outs[o].as_mut_slice()[0] = T::from_f64(total / mu.rows() as f64);
        Ok(())
    }

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        grads: &mut InGrads<'_, T>,
        _ws: &mut Pool<T>,
    ) -> mts3_nn::Result<()> {
        let Some(g) = ctx.out_grad(0) else {
            return Ok(());
        };
        let (mu, var, y) = (ctx.input(0), ctx.input(1), ctx.input(2));
        let scale = g.as_slice()[0] / T::from_f64(mu.rows() as f64);
        let (eps, half) = (T::from_f64(self.eps), T::from_f64(0.5));
        if let Some(gm) = grads.get_mut(0) {
            for (((d, &m), &v), &t) in gm
                .iter_mut()
                .zip(mu.as_slice())
                .zip(var.as_slice())
                .zip(y.as_slice())
            {
                *d -= scale * (t - m) / (v + eps);
            }
        }
        if let Some(gv) = grads.get_mut(1) {
            for (((d, &m), &v), &t) in gv
                .iter_mut()
                .zip(mu.as_slice())
                .zip(var.as_slice())
                .zip(y.as_slice())
            {
                let inv = T::one() / (v + eps);
                let e = t - m;
                *d += scale * half * (inv - e * e * inv * inv);
            }
        }
        if let Some(gy) = grads.get_mut(2) {
            for (((d, &m), &v), &t) in gy
                .iter_mut()
                .zip(mu.as_slice())
                .zip(var.as_slice())
                .zip(y.as_slice())
            {
                *d += scale * (t - m) / (v + eps);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use mts3_nn::{CustomOp, NnError, Tape, Tensor};

    use super::GaussianNll;

    /// A wrong number of inputs is a shape error naming the op, not a panic in `forward`.
    #[test]
    fn a_wrong_input_count_is_refused_before_forward() {
        let mut tape = Tape::<f64>::new();
        let x = tape.input(&Tensor::zeros(2, 1)).unwrap();
        let op: Arc<dyn CustomOp<f64>> = Arc::new(GaussianNll { eps: 0.0 });
        for inputs in [vec![x], vec![x, x], vec![x, x, x, x]] {
            match tape.custom(&op, &inputs) {
                Err(NnError::Shape { op, detail }) => {
                    assert_eq!(op, "gaussian nll");
                    assert!(detail.contains("expected 3"), "{detail}");
                }
                other => panic!("{} inputs: {:?}", inputs.len(), other.map(|_| ())),
            }
        }
        let y = tape
            .input(&Tensor::from_slice(2, 1, &[1.0, 2.0]).unwrap())
            .unwrap();
        assert!(tape.custom(&op, &[y, y, y]).is_ok());
    }
}
