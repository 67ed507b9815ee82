//! Matrix products: general `op(A)·op(B)` and the fused Linear layer product `x Wᵀ + b`.

use super::Builtin;
use super::elementwise::{
    add_bias_rows_checked, bias_relu_in_place_checked, column_sums, relu_mask_bias_grad,
};
use crate::custom::{BackwardCtx, InGrads, Inputs, Outputs};
use crate::error::{NnError, Result, shape_err};
use crate::tape::{Tape, Var};
use mts3_kernels::Real;
use mts3_kernels::{Trans, gemm};

fn flip(t: Trans) -> Trans {
    match t {
        Trans::No => Trans::Yes,
        Trans::Yes => Trans::No,
    }
}

fn op_shape(s: (usize, usize), t: Trans) -> (usize, usize) {
    if t == Trans::Yes { (s.1, s.0) } else { s }
}

pub(super) fn matmul_forward<T: Real>(
    ta: Trans,
    tb: Trans,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
    let (a, b) = (ins.get(0), ins.get(1));
    let (m, k) = op_shape(a.shape(), ta);
    let (k2, n) = op_shape(b.shape(), tb);
    if k != k2 {
        return Err(shape_err(
            "matmul",
            format!("op(A) is {m}x{k}, op(B) is {k2}x{n}"),
        ));
    }
    let o = out.alloc_uninit(m, n);
    let (outs, _) = out.buffers();
    let (ar, ac) = a.shape();
    let (br, bc) = b.shape();
    gemm(
        outs[o].as_mut_slice(),
        m,
        n,
        false,
        a.as_slice(),
        ar,
        ac,
        ta,
        b.as_slice(),
        br,
        bc,
        tb,
        T::one(),
    );
    Ok(())
}

pub(super) fn matmul_backward<T: Real>(
    ta: Trans,
    tb: Trans,
    ctx: &BackwardCtx<'_, T>,
    g: &mut InGrads<'_, T>,
    fresh: &[bool],
) {
    let Some(dc) = ctx.out_grad(0) else { return };
    let (a, b) = (ctx.input(0), ctx.input(1));
    let (m, n) = dc.shape();
    let (ar, ac) = a.shape();
    let (br, bc) = b.shape();
    let (dcs, as_, bs) = (dc.as_slice(), a.as_slice(), b.as_slice());
    if let Some(da) = g.get_mut(0) {
        let acc = !fresh[0];
        match ta {
            // dA = dC · op(B)ᵀ
            Trans::No => gemm(
                da,
                ar,
                ac,
                acc,
                dcs,
                m,
                n,
                Trans::No,
                bs,
                br,
                bc,
                flip(tb),
                T::one(),
            ),
            // A stored transposed: dA = op(B) · dCᵀ
            Trans::Yes => gemm(
                da,
                ar,
                ac,
                acc,
                bs,
                br,
                bc,
                tb,
                dcs,
                m,
                n,
                Trans::Yes,
                T::one(),
            ),
        }
    }
    if let Some(db) = g.get_mut(1) {
        let acc = !fresh[1];
        match tb {
            // dB = op(A)ᵀ · dC
            Trans::No => gemm(
                db,
                br,
                bc,
                acc,
                as_,
                ar,
                ac,
                flip(ta),
                dcs,
                m,
                n,
                Trans::No,
                T::one(),
            ),
            // B stored transposed: dB = dCᵀ · op(A)
            Trans::Yes => gemm(
                db,
                br,
                bc,
                acc,
                dcs,
                m,
                n,
                Trans::Yes,
                as_,
                ar,
                ac,
                ta,
                T::one(),
            ),
        }
    }
}

/// Checks the Linear op's shapes: x `B × in`, W `out × in`, b `1 × out`.
fn linear_shapes<T: Real>(bias: bool, ins: &Inputs<'_, T>) -> Result<(usize, usize, usize)> {
    let (x, w) = (ins.get(0), ins.get(1));
    let (bn, din) = x.shape();
    let (dout, din2) = w.shape();
    if din != din2 {
        return Err(shape_err(
            "linear",
            format!("input {bn}x{din}, weight {dout}x{din2}"),
        ));
    }
    if bias {
        let b = ins.get(2);
        if b.shape() != (1, dout) {
            return Err(shape_err(
                "linear",
                format!("bias {:?}, expected (1, {dout})", b.shape()),
            ));
        }
    }
    Ok((bn, din, dout))
}

/// The product `x Wᵀ` into a new output (the bias is added by the caller).
fn linear_product<T: Real>(
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
    (bn, din, dout): (usize, usize, usize),
) -> usize {
    let (x, w) = (ins.get(0), ins.get(1));
    let o = out.alloc_uninit(bn, dout);
    let (outs, _) = out.buffers();
    gemm(
        outs[o].as_mut_slice(),
        bn,
        dout,
        false,
        x.as_slice(),
        bn,
        din,
        Trans::No,
        w.as_slice(),
        dout,
        din,
        Trans::Yes,
        T::one(),
    );
    o
}

/// y = x Wᵀ (+ b): x is `B × in`, W is `out × in` (PyTorch's layout), b is `1 × out`.
pub(super) fn linear_forward<T: Real>(
    bias: bool,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
    let dims = linear_shapes(bias, ins)?;
    let o = linear_product(ins, out, dims);
    if bias {
        // The product overwrites (no pre-filled bias rows: a row-by-row memcpy was ~5 % of a
        // training step), then the bias is added in one vectorised pass.
        // The NaN/∞ test rides along (the tape skips its own pass for a Linear with bias).
        let (outs, _) = out.buffers();
        let mut finite = true;
        add_bias_rows_checked(outs[o].as_mut_slice(), ins.get(2).as_slice(), &mut finite);
        if !finite {
            return Err(NnError::CustomOp {
                op: "linear",
                detail: "forward produced NaN or infinity".into(),
            });
        }
    }
    Ok(())
}

pub(super) fn linear_backward<T: Real>(
    bias: bool,
    ctx: &BackwardCtx<'_, T>,
    g: &mut InGrads<'_, T>,
    fresh: &[bool],
) {
    let Some(dy) = ctx.out_grad(0) else { return };
    linear_backward_from(bias, ctx, dy.as_slice(), g, fresh);
}

/// The Linear backward for a given ∂y (the output's gradient, or its ReLU-masked copy).
fn linear_backward_from<T: Real>(
    bias: bool,
    ctx: &BackwardCtx<'_, T>,
    dys: &[T],
    g: &mut InGrads<'_, T>,
    fresh: &[bool],
) {
    let (x, w) = (ctx.input(0), ctx.input(1));
    let (bn, din) = x.shape();
    let dout = w.rows();
    if let Some(dx) = g.get_mut(0) {
        gemm(
            dx,
            bn,
            din,
            !fresh[0],
            dys,
            bn,
            dout,
            Trans::No,
            w.as_slice(),
            dout,
            din,
            Trans::No,
            T::one(),
        );
    }
    if let Some(dw) = g.get_mut(1) {
        gemm(
            dw,
            dout,
            din,
            !fresh[1],
            dys,
            bn,
            dout,
            Trans::Yes,
            x.as_slice(),
            bn,
            din,
            Trans::No,
            T::one(),
        );
    }
    if bias && let Some(db) = g.get_mut(2) {
        column_sums(dys, db, !fresh[2]);
    }
}

/// y = max(x Wᵀ + b, 0) in one op: the ReLU runs in place on the product's output, with the
/// NaN/∞ test of the pre-activations folded into the same pass, and only y is kept (its sign is
/// the mask the backward needs).
pub(super) fn linear_relu_forward<T: Real>(
    bias: bool,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
    let dims = linear_shapes(bias, ins)?;
    let o = linear_product(ins, out, dims);
    let (outs, _) = out.buffers();
    let b = if bias { ins.get(2).as_slice() } else { &[] };
    let mut finite = true;
    bias_relu_in_place_checked(outs[o].as_mut_slice(), b, dims.2, &mut finite);
    if finite {
        Ok(())
    } else {
        Err(NnError::CustomOp {
            op: "linear_relu",
            detail: "forward produced NaN or infinity".into(),
        })
    }
}

/// `dy` is the output's gradient buffer, lent by the tape: it is masked in place (it is not
/// read again after this op), which saves a third buffer stream over the widest layers.
pub(super) fn linear_relu_backward<T: Real>(
    bias: bool,
    ctx: &BackwardCtx<'_, T>,
    g: &mut InGrads<'_, T>,
    fresh: &[bool],
    dy: Option<&mut [T]>,
) {
    let Some(dy) = dy else { return };
    let dout = ctx.input(1).rows();
    // The mask and the bias gradient in one pass over ∂y.
    let acc_b = !(bias && fresh[2]);
    let db: &mut [T] = match bias.then(|| g.get_mut(2)).flatten() {
        Some(db) => db,
        None => &mut [],
    };
    relu_mask_bias_grad(ctx.output(0).as_slice(), dy, dout, db, acc_b);
    linear_backward_from(false, ctx, dy, g, fresh);
}

impl<T: Real> Tape<T> {
    /// op(A)·op(B), where op transposes when the flag says so.
    pub fn matmul_t(&mut self, a: Var, ta: Trans, b: Var, tb: Trans) -> Result<Var> {
        self.apply(Builtin::MatMul { ta, tb }, &[a, b])
    }
    /// A·B.
    pub fn matmul(&mut self, a: Var, b: Var) -> Result<Var> {
        self.matmul_t(a, Trans::No, b, Trans::No)
    }
    /// x Wᵀ + b with W stored `out × in` (PyTorch's `nn.Linear` layout) and b `1 × out`.
    pub fn linear(&mut self, x: Var, w: Var, b: Option<Var>) -> Result<Var> {
        match b {
            Some(b) => self.apply(Builtin::Linear { bias: true }, &[x, w, b]),
            None => self.apply(Builtin::Linear { bias: false }, &[x, w]),
        }
    }
    /// max(x Wᵀ + b, 0): [`Tape::linear`] then [`Tape::relu`] as one operation, the same
    /// values and gradients with two fewer passes over the output and no stored pre-activation.
    pub fn linear_relu(&mut self, x: Var, w: Var, b: Option<Var>) -> Result<Var> {
        match b {
            Some(b) => self.apply(Builtin::LinearRelu { bias: true }, &[x, w, b]),
            None => self.apply(Builtin::LinearRelu { bias: false }, &[x, w]),
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    use crate::error::NnError;
    use crate::gradcheck::{GradCheckConfig, assert_gradients};
    use crate::params::ParamStore;
    use crate::tape::{Tape, Var};
    use crate::tensor::Tensor;

    fn rand_t(rng: &mut impl Rng, r: usize, c: usize) -> Tensor<f64> {
        Tensor::from_fn(r, c, |_, _| rng.random_range(-1.5..1.5))
    }

    fn wsum(tape: &mut Tape<f64>, y: Var) -> crate::Result<Var> {
        let (r, c) = tape.shape(y)?;
        let w = Tensor::from_fn(r, c, |i, j| 0.3 + ((i * 7 + j * 3) % 5) as f64 * 0.37);
        let w = tape.input(&w)?;
        let p = tape.mul(y, w)?;
        tape.sum(p)
    }

    /// The fused op against `relu(linear(..))`: the same values and the same gradients, with
    /// `x` and `W` also used by a second op so both the fresh (overwrite) and the accumulating
    /// gradient paths run.
    #[test]
    fn linear_relu_equals_linear_then_relu() {
        let mut g = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for bias in [true, false] {
            let (x, w, b) = (
                rand_t(&mut g, 7, 5),
                rand_t(&mut g, 4, 5),
                rand_t(&mut g, 1, 4),
            );
            let run = |fused: bool| {
                let mut t = Tape::<f64>::new();
                let xv = t.leaf(&x, true).unwrap();
                let wv = t.leaf(&w, true).unwrap();
                let bv = t.leaf(&b, true).unwrap();
                let bo = bias.then_some(bv);
                let y = if fused {
                    t.linear_relu(xv, wv, bo).unwrap()
                } else {
                    let z = t.linear(xv, wv, bo).unwrap();
                    t.relu(z).unwrap()
                };
                let y2 = t.linear(xv, wv, None).unwrap();
                let y2 = t.tanh(y2).unwrap();
                let s = t.add(y, y2).unwrap();
                let loss = wsum(&mut t, s).unwrap();
                t.backward(loss).unwrap();
                let val = t.value(y).unwrap().to_tensor();
                let grads: Vec<Tensor<f64>> = [xv, wv, bv]
                    .iter()
                    .filter_map(|&v| t.grad(v).map(|g| g.to_tensor()))
                    .collect();
                (val, grads)
            };
            let (v0, g0) = run(false);
            let (v1, g1) = run(true);
            assert!(v0.max_abs_diff(&v1) == 0.0);
            assert_eq!(g0.len(), g1.len());
            assert!(v1.as_slice().contains(&0.0) && v1.as_slice().iter().any(|&v| v > 0.0));
            for (a, b) in g0.iter().zip(&g1) {
                assert!(a.max_abs_diff(b) < 1e-14, "{}", a.max_abs_diff(b));
            }
        }
    }

    #[test]
    fn linear_relu_gradcheck() {
        let mut g = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let inputs = [
            rand_t(&mut g, 6, 3),
            rand_t(&mut g, 5, 3),
            rand_t(&mut g, 1, 5),
        ];
        let mut store = ParamStore::new();
        assert_gradients(
            &mut store,
            &inputs,
            |t, _, v| {
                let y = t.linear_relu(v[0], v[1], Some(v[2]))?;
                // x and W in a second consumer: one fresh and one accumulated contribution
                let y2 = t.linear_relu(v[0], v[1], None)?;
                let s = t.add(y, y2)?;
                wsum(t, s)
            },
            GradCheckConfig::default(),
        )
        .unwrap();
    }

    #[test]
    fn linear_relu_rejects_overflow() {
        let mut t = Tape::<f32>::new();
        let x = t
            .input(&Tensor::from_slice(1, 2, &[3e38, 3e38]).unwrap())
            .unwrap();
        let w = t
            .leaf(&Tensor::from_slice(1, 2, &[-1.0, -1.0]).unwrap(), true)
            .unwrap();
        // x·wᵀ = −6e38 = −∞ in f32: ReLU would hide it as 0, the fused op must refuse it.
        let b = t
            .leaf(&Tensor::from_slice(1, 1, &[0.5]).unwrap(), true)
            .unwrap();
        for bias in [None, Some(b)] {
            let r = t.linear(x, w, bias);
            assert!(
                matches!(r, Err(NnError::CustomOp { op: "linear", .. })),
                "{r:?}"
            );
        }
        let r = t.linear_relu(x, w, Some(b));
        assert!(
            matches!(
                r,
                Err(NnError::CustomOp {
                    op: "linear_relu",
                    ..
                })
            ),
            "{r:?}"
        );
        let r = t.linear_relu(x, w, None);
        assert!(
            matches!(
                r,
                Err(NnError::CustomOp {
                    op: "linear_relu",
                    ..
                })
            ),
            "{r:?}"
        );
        let ok = t
            .input(&Tensor::from_slice(1, 2, &[1.0, -2.0]).unwrap())
            .unwrap();
        let y = t.linear_relu(ok, w, None).unwrap();
        assert_eq!(t.value(y).unwrap().as_slice(), &[1.0]);
    }
}
