//! Elementwise operations: activations (ReLU, ELU+1, softplus+ε, sigmoid, tanh, exp, ln, square,
//! affine maps), binary add/sub/mul/div, and row-vector broadcasts.

use super::Builtin;
use crate::custom::{BackwardCtx, InGrads, Inputs, Outputs};
use crate::error::{Result, shape_err};
use crate::tape::{Tape, Var};
use mts3_kernels::Real;
use mts3_kernels::multiversion;

/// One-input elementwise functions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Unary {
    /// max(x, 0).
    Relu,
    /// ELU(x) + 1: x + 1 for x > 0, e^x otherwise; a positive output (RKN/MTS3 variance head).
    Elu1,
    /// softplus(x) + ε, a strictly positive output.
    Softplus {
        /// Added constant ε.
        eps: f64,
    },
    /// 1/(1 + e^{−x}).
    Sigmoid,
    /// tanh x.
    Tanh,
    /// e^x.
    Exp,
    /// ln x (inputs must be positive).
    Ln,
    /// x².
    Square,
    /// a·x + b.
    Affine {
        /// Scale a.
        a: f64,
        /// Offset b.
        b: f64,
    },
}

impl Unary {
    pub(crate) fn name(&self) -> &'static str {
        match self {
            Unary::Relu => "relu",
            Unary::Elu1 => "elu_plus_one",
            Unary::Softplus { .. } => "softplus",
            Unary::Sigmoid => "sigmoid",
            Unary::Tanh => "tanh",
            Unary::Exp => "exp",
            Unary::Ln => "ln",
            Unary::Square => "square",
            Unary::Affine { .. } => "affine",
        }
    }
}

// Monomorphised per function so each loop is a straight-line, vectorisable kernel.
#[inline(always)]
fn map<T: Real>(x: &[T], y: &mut [T], f: impl Fn(T) -> T) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = f(x);
    }
}

pub(super) fn unary_forward<T: Real>(
    u: Unary,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
    let x = ins.get(0);
    let o = out.alloc_uninit(x.rows(), x.cols());
    let (outs, _) = out.buffers();
    unary_forward_kernel(u, x.as_slice(), outs[o].as_mut_slice());
    Ok(())
}

multiversion! {
    fn unary_forward_kernel<T: Real>(u: Unary, x: &[T], y: &mut [T]) {
        let zero = T::zero();
        let one = T::one();
        match u {
            Unary::Relu => map(x, y, |v| v.max(zero)),
            Unary::Elu1 => map(x, y, |v| if v > zero { v + one } else { v.exp() }),
            Unary::Softplus { eps } => {
                let e = T::from_f64(eps);
                map(x, y, |v| v.softplus() + e)
            }
            Unary::Sigmoid => map(x, y, |v| v.sigmoid()),
            Unary::Tanh => map(x, y, |v| v.tanh()),
            Unary::Exp => map(x, y, |v| v.exp()),
            Unary::Ln => map(x, y, |v| v.ln()),
            Unary::Square => map(x, y, |v| v * v),
            Unary::Affine { a, b } => {
                let (a, b) = (T::from_f64(a), T::from_f64(b));
                map(x, y, |v| a * v + b)
            }
        }
    }
}

pub(super) fn unary_backward<T: Real>(
    u: Unary,
    ctx: &BackwardCtx<'_, T>,
    g: &mut InGrads<'_, T>,
    fresh: &[bool],
) {
    let (Some(dy), Some(dx)) = (ctx.out_grad(0), g.get_mut(0)) else {
        return;
    };
    unary_backward_kernel(
        u,
        ctx.input(0).as_slice(),
        ctx.output(0).as_slice(),
        dy.as_slice(),
        dx,
        !fresh[0],
    );
}

/// `dx[i] (+)= f(x[i], y[i], dy[i])`: adds when `acc`, else overwrites (a fresh buffer, no
/// zero-fill needed).
///
/// Zipped slices, not a closure indexing captured slices: with indices the compiler kept the
/// bounds checks and reloaded the captured slices every element (they might alias `dx`), and the
/// softplus backward ran scalar at about 7 ns per element, 5 % of a training step.
#[inline(always)]
fn update<T: Real>(
    dx: &mut [T],
    (x, y, dy): (&[T], &[T], &[T]),
    acc: bool,
    f: impl Fn(T, T, T) -> T,
) {
    let it = dx.iter_mut().zip(x).zip(y).zip(dy);
    if acc {
        it.for_each(|(((d, &x), &y), &g)| *d += f(x, y, g));
    } else {
        it.for_each(|(((d, &x), &y), &g)| *d = f(x, y, g));
    }
}

multiversion! {
    /// dx (+)= dy · f'(x), with f' written in terms of y where that is cheaper; adds when `acc`.
    fn unary_backward_kernel<T: Real>(u: Unary, x: &[T], y: &[T], dy: &[T], dx: &mut [T], acc: bool) {
        let n = dx.len();
        let s = (&x[..n], &y[..n], &dy[..n]);
        let zero = T::zero();
        let one = T::one();
        let two = T::from_f64(2.0);
        match u {
            Unary::Relu => update(dx, s, acc, |x, _, g| if x > zero { g } else { zero }),
            Unary::Elu1 => update(dx, s, acc, |x, y, g| if x > zero { g } else { g * y }),
            Unary::Softplus { .. } => update(dx, s, acc, |x, _, g| g * x.sigmoid()),
            Unary::Sigmoid => update(dx, s, acc, |_, y, g| g * y * (one - y)),
            Unary::Tanh => update(dx, s, acc, |_, y, g| g * (one - y * y)),
            Unary::Exp => update(dx, s, acc, |_, y, g| g * y),
            Unary::Ln => update(dx, s, acc, |x, _, g| g / x),
            Unary::Square => update(dx, s, acc, |x, _, g| two * x * g),
            Unary::Affine { a, .. } => {
                let a = T::from_f64(a);
                update(dx, s, acc, |_, _, g| a * g)
            }
        }
    }
}

multiversion! {
    /// `y = max(y + b, 0)` row by row (`b` empty: no bias), testing the pre-activations for
    /// NaN/∞ while the row is in L1 (a NaN would otherwise vanish: `max(NaN, 0) = 0`). Clears
    /// `*finite` when one is not finite.
    pub(super) fn bias_relu_in_place_checked<T: Real>(y: &mut [T], b: &[T], cols: usize, finite: &mut bool) {
        let zero = T::zero();
        let mut ok = true;
        for row in y.chunks_exact_mut(cols.max(1)) {
            if !b.is_empty() {
                row.iter_mut().zip(b).for_each(|(v, &bj)| *v += bj);
            }
            ok &= T::all_finite(row);
            row.iter_mut().for_each(|v| *v = v.max(zero));
        }
        *finite = ok;
    }
}

multiversion! {
    /// `y += b` on every row, testing each row for NaN/∞ while it is in L1; clears `*finite`
    /// when one is not finite.
    pub(super) fn add_bias_rows_checked<T: Real>(y: &mut [T], b: &[T], finite: &mut bool) {
        let mut ok = true;
        for row in y.chunks_exact_mut(b.len().max(1)) {
            row.iter_mut().zip(b).for_each(|(v, &bj)| *v += bj);
            ok &= T::all_finite(row);
        }
        *finite = ok;
    }
}

multiversion! {
    /// `db (+)= Σ_rows dy` (overwrites when `!acc`).
    pub(super) fn column_sums<T: Real>(dy: &[T], db: &mut [T], acc: bool) {
        if !acc {
            db.iter_mut().for_each(|d| *d = T::zero());
        }
        for row in dy.chunks_exact(db.len().max(1)) {
            db.iter_mut().zip(row).for_each(|(d, &r)| *d += r);
        }
    }
}

multiversion! {
    /// The ReLU backward in one pass, in place: `dy = 0` where the output `y` is not positive
    /// (`y > 0` exactly when its input was), and, when `db` is not empty, `db (+)= Σ_rows dy`
    /// (overwritten when `!acc`).
    pub(super) fn relu_mask_bias_grad<T: Real>(y: &[T], dy: &mut [T], cols: usize, db: &mut [T], acc: bool) {
        let zero = T::zero();
        if !db.is_empty() && !acc {
            db.iter_mut().for_each(|d| *d = zero);
        }
        let c = cols.max(1);
        for (zr, yr) in dy.chunks_exact_mut(c).zip(y.chunks_exact(c)) {
            for (z, &yv) in zr.iter_mut().zip(yr) {
                *z = if yv > zero { *z } else { zero };
            }
            if !db.is_empty() {
                db.iter_mut().zip(zr.iter()).for_each(|(d, &z)| *d += z);
            }
        }
    }
}

/// Two same-shape inputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Binary {
    Add,
    Sub,
    Mul,
    Div,
}

impl Binary {
    pub(crate) fn name(&self) -> &'static str {
        match self {
            Binary::Add => "add",
            Binary::Sub => "sub",
            Binary::Mul => "mul",
            Binary::Div => "div",
        }
    }
}

pub(super) fn binary_forward<T: Real>(
    b: Binary,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
    let (x, z) = (ins.get(0), ins.get(1));
    if x.shape() != z.shape() {
        return Err(shape_err(
            b.name(),
            format!("{:?} vs {:?}", x.shape(), z.shape()),
        ));
    }
    let o = out.alloc_uninit(x.rows(), x.cols());
    let (outs, _) = out.buffers();
    let y = outs[o].as_mut_slice();
    let (x, z) = (x.as_slice(), z.as_slice());
    let n = y.len();
    match b {
        Binary::Add => (0..n).for_each(|i| y[i] = x[i] + z[i]),
        Binary::Sub => (0..n).for_each(|i| y[i] = x[i] - z[i]),
        Binary::Mul => (0..n).for_each(|i| y[i] = x[i] * z[i]),
        Binary::Div => (0..n).for_each(|i| y[i] = x[i] / z[i]),
    }
    Ok(())
}

pub(super) fn binary_backward<T: Real>(
    b: Binary,
    ctx: &BackwardCtx<'_, T>,
    g: &mut InGrads<'_, T>,
) {
    let Some(dy) = ctx.out_grad(0) else { return };
    let dy = dy.as_slice();
    let (x, z) = (ctx.input(0).as_slice(), ctx.input(1).as_slice());
    let n = dy.len();
    if let Some(dx) = g.get_mut(0) {
        match b {
            Binary::Add | Binary::Sub => (0..n).for_each(|i| dx[i] += dy[i]),
            Binary::Mul => (0..n).for_each(|i| dx[i] += dy[i] * z[i]),
            Binary::Div => (0..n).for_each(|i| dx[i] += dy[i] / z[i]),
        }
    }
    if let Some(dz) = g.get_mut(1) {
        match b {
            Binary::Add => (0..n).for_each(|i| dz[i] += dy[i]),
            Binary::Sub => (0..n).for_each(|i| dz[i] -= dy[i]),
            Binary::Mul => (0..n).for_each(|i| dz[i] += dy[i] * x[i]),
            Binary::Div => (0..n).for_each(|i| dz[i] -= dy[i] * x[i] / (z[i] * z[i])),
        }
    }
}

/// A `B × n` input combined with a `1 × n` row vector repeated over the rows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum RowOp {
    Add,
    Mul,
}

pub(super) fn row_forward<T: Real>(
    r: RowOp,
    ins: &Inputs<'_, T>,
    out: &mut Outputs<'_, T>,
) -> Result<()> {
    let (x, v) = (ins.get(0), ins.get(1));
    if v.rows() != 1 || v.cols() != x.cols() {
        return Err(shape_err(
            "row_broadcast",
            format!("row vector {:?} for {:?}", v.shape(), x.shape()),
        ));
    }
    let o = out.alloc_uninit(x.rows(), x.cols());
    let (outs, _) = out.buffers();
    let c = x.cols();
    let v = v.as_slice();
    for (yr, xr) in outs[o]
        .as_mut_slice()
        .chunks_exact_mut(c.max(1))
        .zip(x.as_slice().chunks_exact(c.max(1)))
    {
        match r {
            RowOp::Add => (0..c).for_each(|j| yr[j] = xr[j] + v[j]),
            RowOp::Mul => (0..c).for_each(|j| yr[j] = xr[j] * v[j]),
        }
    }
    Ok(())
}

pub(super) fn row_backward<T: Real>(r: RowOp, ctx: &BackwardCtx<'_, T>, g: &mut InGrads<'_, T>) {
    let Some(dy) = ctx.out_grad(0) else { return };
    let (x, v) = (ctx.input(0), ctx.input(1));
    let c = x.cols().max(1);
    let v = v.as_slice();
    if let Some(dx) = g.get_mut(0) {
        for (dxr, dyr) in dx.chunks_exact_mut(c).zip(dy.as_slice().chunks_exact(c)) {
            match r {
                RowOp::Add => (0..c).for_each(|j| dxr[j] += dyr[j]),
                RowOp::Mul => (0..c).for_each(|j| dxr[j] += dyr[j] * v[j]),
            }
        }
    }
    if let Some(dv) = g.get_mut(1) {
        for (xr, dyr) in x
            .as_slice()
            .chunks_exact(c)
            .zip(dy.as_slice().chunks_exact(c))
        {
            match r {
                RowOp::Add => (0..c).for_each(|j| dv[j] += dyr[j]),
                RowOp::Mul => (0..c).for_each(|j| dv[j] += dyr[j] * xr[j]),
            }
        }
    }
}

impl<T: Real> Tape<T> {
    /// Elementwise function `u` of `x`.
    pub fn unary(&mut self, u: Unary, x: Var) -> Result<Var> {
        self.apply(Builtin::Unary(u), &[x])
    }
    /// max(x, 0).
    pub fn relu(&mut self, x: Var) -> Result<Var> {
        self.unary(Unary::Relu, x)
    }
    /// ELU(x) + 1 (positive).
    pub fn elu1(&mut self, x: Var) -> Result<Var> {
        self.unary(Unary::Elu1, x)
    }
    /// softplus(x) + ε (positive).
    pub fn softplus(&mut self, x: Var, eps: f64) -> Result<Var> {
        self.unary(Unary::Softplus { eps }, x)
    }
    /// Logistic sigmoid.
    pub fn sigmoid(&mut self, x: Var) -> Result<Var> {
        self.unary(Unary::Sigmoid, x)
    }
    /// tanh.
    pub fn tanh(&mut self, x: Var) -> Result<Var> {
        self.unary(Unary::Tanh, x)
    }
    /// e^x.
    pub fn exp(&mut self, x: Var) -> Result<Var> {
        self.unary(Unary::Exp, x)
    }
    /// ln x; a non-positive element makes the recording fail (non-finite output).
    pub fn ln(&mut self, x: Var) -> Result<Var> {
        self.unary(Unary::Ln, x)
    }
    /// x².
    pub fn square(&mut self, x: Var) -> Result<Var> {
        self.unary(Unary::Square, x)
    }
    /// a·x + b with scalars a, b.
    pub fn affine(&mut self, x: Var, a: f64, b: f64) -> Result<Var> {
        self.unary(Unary::Affine { a, b }, x)
    }
    /// c·x.
    pub fn scale(&mut self, x: Var, c: f64) -> Result<Var> {
        self.affine(x, c, 0.0)
    }
    /// x + z (same shape).
    pub fn add(&mut self, x: Var, z: Var) -> Result<Var> {
        self.apply(Builtin::Binary(Binary::Add), &[x, z])
    }
    /// x − z (same shape).
    pub fn sub(&mut self, x: Var, z: Var) -> Result<Var> {
        self.apply(Builtin::Binary(Binary::Sub), &[x, z])
    }
    /// x ⊙ z (same shape).
    pub fn mul(&mut self, x: Var, z: Var) -> Result<Var> {
        self.apply(Builtin::Binary(Binary::Mul), &[x, z])
    }
    /// x ⊘ z (same shape); a zero divisor makes the recording fail (non-finite output).
    pub fn div(&mut self, x: Var, z: Var) -> Result<Var> {
        self.apply(Builtin::Binary(Binary::Div), &[x, z])
    }
    /// x + v with the `1 × n` row `v` added to every row of `x`.
    pub fn add_row(&mut self, x: Var, v: Var) -> Result<Var> {
        self.apply(Builtin::RowBroadcast(RowOp::Add), &[x, v])
    }
    /// x ⊙ v with the `1 × n` row `v` multiplied into every row of `x`.
    pub fn mul_row(&mut self, x: Var, v: Var) -> Result<Var> {
        self.apply(Builtin::RowBroadcast(RowOp::Mul), &[x, v])
    }
}
