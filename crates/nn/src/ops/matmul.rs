//! Matrix products: general `op(A)·op(B)` and the fused Linear layer product `x Wᵀ + b`.

use super::Builtin;
use crate::custom::{BackwardCtx, InGrads, Inputs, Outputs};
use crate::error::{Result, shape_err};
use crate::float::Float;
use crate::gemm::{Trans, gemm};
use crate::tape::{Tape, Var};

fn flip(t: Trans) -> Trans {
    match t {
        Trans::No => Trans::Yes,
        Trans::Yes => Trans::No,
    }
}

fn op_shape(s: (usize, usize), t: Trans) -> (usize, usize) {
    if t == Trans::Yes { (s.1, s.0) } else { s }
}

pub(super) fn matmul_forward<T: Float>(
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
        T::ONE,
    );
    Ok(())
}

pub(super) fn matmul_backward<T: Float>(
    ta: Trans,
    tb: Trans,
    ctx: &BackwardCtx<'_, T>,
    g: &mut InGrads<'_, T>,
) {
    let Some(dc) = ctx.out_grad(0) else { return };
    let (a, b) = (ctx.input(0), ctx.input(1));
    let (m, n) = dc.shape();
    let (ar, ac) = a.shape();
    let (br, bc) = b.shape();
    let (dcs, as_, bs) = (dc.as_slice(), a.as_slice(), b.as_slice());
    if let Some(da) = g.get_mut(0) {
        match ta {
            // dA = dC · op(B)ᵀ
            Trans::No => gemm(
                da,
                ar,
                ac,
                true,
                dcs,
                m,
                n,
                Trans::No,
                bs,
                br,
                bc,
                flip(tb),
                T::ONE,
            ),
            // A stored transposed: dA = op(B) · dCᵀ
            Trans::Yes => gemm(
                da,
                ar,
                ac,
                true,
                bs,
                br,
                bc,
                tb,
                dcs,
                m,
                n,
                Trans::Yes,
                T::ONE,
            ),
        }
    }
    if let Some(db) = g.get_mut(1) {
        match tb {
            // dB = op(A)ᵀ · dC
            Trans::No => gemm(
                db,
                br,
                bc,
                true,
                as_,
                ar,
                ac,
                flip(ta),
                dcs,
                m,
                n,
                Trans::No,
                T::ONE,
            ),
            // B stored transposed: dB = dCᵀ · op(A)
            Trans::Yes => gemm(
                db,
                br,
                bc,
                true,
                dcs,
                m,
                n,
                Trans::Yes,
                as_,
                ar,
                ac,
                ta,
                T::ONE,
            ),
        }
    }
}

/// y = x Wᵀ (+ b): x is `B × in`, W is `out × in` (PyTorch's layout), b is `1 × out`.
pub(super) fn linear_forward<T: Float>(
    bias: bool,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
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
    let o = out.alloc_uninit(bn, dout);
    let (outs, _) = out.buffers();
    let y = outs[o].as_mut_slice();
    if bias {
        // Start from the bias rows and accumulate the product: one pass over y instead of two.
        let b = ins.get(2);
        for row in y.chunks_exact_mut(dout.max(1)) {
            row.copy_from_slice(b.as_slice());
        }
    }
    gemm(
        y,
        bn,
        dout,
        bias,
        x.as_slice(),
        bn,
        din,
        Trans::No,
        w.as_slice(),
        dout,
        din,
        Trans::Yes,
        T::ONE,
    );
    Ok(())
}

pub(super) fn linear_backward<T: Float>(
    bias: bool,
    ctx: &BackwardCtx<'_, T>,
    g: &mut InGrads<'_, T>,
) {
    let Some(dy) = ctx.out_grad(0) else { return };
    let (x, w) = (ctx.input(0), ctx.input(1));
    let (bn, din) = x.shape();
    let dout = w.rows();
    let dys = dy.as_slice();
    if let Some(dx) = g.get_mut(0) {
        gemm(
            dx,
            bn,
            din,
            true,
            dys,
            bn,
            dout,
            Trans::No,
            w.as_slice(),
            dout,
            din,
            Trans::No,
            T::ONE,
        );
    }
    if let Some(dw) = g.get_mut(1) {
        gemm(
            dw,
            dout,
            din,
            true,
            dys,
            bn,
            dout,
            Trans::Yes,
            x.as_slice(),
            bn,
            din,
            Trans::No,
            T::ONE,
        );
    }
    if bias && let Some(db) = g.get_mut(2) {
        for row in dys.chunks_exact(dout.max(1)) {
            for (d, r) in db.iter_mut().zip(row) {
                *d += *r;
            }
        }
    }
}

impl<T: Float> Tape<T> {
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
}
