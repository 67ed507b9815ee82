//! The whole GRU recurrence over a sequence as one fused tape operation.
//!
//! Same equations as [`super::GruCell`]; what changes is the schedule. The input projections of
//! all steps, X W_ihᵀ, are one large product before the recurrence, and their gradients
//! dX = dG_i W_ih, dW_ih = dG_iᵀ X, dW_hh = dG_hᵀ H_prev are large products after it. Only
//! h W_hhᵀ (forward) and dG_h W_hh (backward) stay inside the time loop, on operands still in
//! cache. Large products run near the machine's peak; the per-step ones cannot.

use crate::custom::{BackwardCtx, CustomOp, InGrads, Inputs, Outputs};
use crate::error::{Result, shape_err};
use crate::layers::gru::{gru_backward_kernel, gru_forward_kernel};
use crate::pool::Pool;
use mts3_kernels::Real;
use mts3_kernels::{Trans, gemm};

/// A GRU over a whole sequence as a [`CustomOp`]. Inputs: `X (T·B × I)` time-major (rows
/// `t·B..(t+1)·B` are step t), `h0 (B × H)`, `W_ih (3H×I)`, `W_hh (3H×H)`, `b_ih (1×3H)`,
/// `b_hh (1×3H)`; output: all hidden states `H (T·B × H)`, time-major. T = rows(X) / B.
#[derive(Clone, Copy, Debug)]
pub struct GruSeqOp {
    /// Rows (steps × batch) per chunk of the schedule; the numbers do not depend on it.
    /// Default 1024, so a chunk's gate buffers (1024 × 3H) stay in cache between the
    /// recurrence and the chunk's large products.
    pub chunk_rows: usize,
}

impl Default for GruSeqOp {
    fn default() -> Self {
        Self { chunk_rows: 1024 }
    }
}

impl GruSeqOp {
    fn chunk_steps(&self, batch: usize) -> usize {
        (self.chunk_rows / batch.max(1)).max(1)
    }
}

fn add_bias_rows<T: Real>(dst: &mut [T], bias: &[T]) {
    for row in dst.chunks_exact_mut(bias.len()) {
        row.copy_from_slice(bias);
    }
}

fn col_sums_into<T: Real>(dst: &mut [T], src: &[T]) {
    for row in src.chunks_exact(dst.len()) {
        for (d, s) in dst.iter_mut().zip(row) {
            *d += *s;
        }
    }
}

/// What the backward pass reads from the tape: the inputs, the hidden states, the saved gates
/// and ∂L/∂H, with the sizes.
struct GruTape<'a, T> {
    x: &'a [T],
    h0: &'a [T],
    wih: &'a [T],
    whh: &'a [T],
    hs: &'a [T],
    sv: &'a [T],
    dhs: &'a [T],
    b: usize,
    hd: usize,
    i_dim: usize,
}

/// The buffers of the backward pass, taken once before the reverse chunk loop.
struct GruScratch<T> {
    /// Gradients of the chunk's input and hidden pre-activations (`chunk·B × 3H` each).
    dgi: Vec<T>,
    dgh: Vec<T>,
    /// Total ∂L/∂h_t of the current step.
    dy: Vec<T>,
    /// ∂L/∂h_t from step t + 1 (zero after the last step).
    carry: Vec<T>,
    /// ∂L/∂h_{t−1} being written, swapped into `carry`.
    next: Vec<T>,
}

impl<T: Real> GruTape<'_, T> {
    /// The reverse recurrence over steps `t0..t0+n` (last first): per step the total ∂L/∂h_t,
    /// the cell's backward (gate gradients and the direct part of ∂L/∂h_{t−1}), then
    /// `dG_h W_hh` into ∂L/∂h_{t−1}.
    fn chunk_recurrence_backward(&self, t0: usize, n: usize, sc: &mut GruScratch<T>) {
        let (b, hd) = (self.b, self.hd);
        let (g3, bh) = (3 * hd, b * hd);
        for t in (t0..t0 + n).rev() {
            // Total gradient reaching h_t: from the loss directly and from step t + 1.
            let dhs_t = &self.dhs[t * bh..(t + 1) * bh];
            for ((d, a), cr) in sc.dy.iter_mut().zip(dhs_t).zip(&sc.carry) {
                *d = *a + *cr;
            }
            let hprev = if t == 0 {
                self.h0
            } else {
                &self.hs[(t - 1) * bh..t * bh]
            };
            sc.next.iter_mut().for_each(|v| *v = T::zero());
            let k = t - t0;
            let dgh_t = &mut sc.dgh[k * b * g3..(k + 1) * b * g3];
            gru_backward_kernel(
                &self.sv[t * b * 4 * hd..(t + 1) * b * 4 * hd],
                &sc.dy,
                hprev,
                &mut sc.dgi[k * b * g3..(k + 1) * b * g3],
                dgh_t,
                Some(&mut sc.next),
                hd,
            );
            gemm(
                &mut sc.next,
                b,
                hd,
                true,
                dgh_t,
                b,
                g3,
                Trans::No,
                self.whh,
                g3,
                hd,
                Trans::No,
                T::one(),
            );
            std::mem::swap(&mut sc.carry, &mut sc.next);
        }
    }

    /// The chunk's share of the non-recurrent gradients, one large product each:
    /// `dX = dG_i W_ih`, `dW_ih = dG_iᵀ X`, `dW_hh = dG_hᵀ H_prev` and the bias column sums.
    fn chunk_param_grads(
        &self,
        t0: usize,
        n: usize,
        dgi_c: &[T],
        dgh_c: &[T],
        g: &mut InGrads<'_, T>,
    ) {
        let (b, hd, i_dim) = (self.b, self.hd, self.i_dim);
        let (g3, rows) = (3 * hd, n * b);
        let xc = &self.x[t0 * b * i_dim..(t0 + n) * b * i_dim];
        if let Some(dx) = g.get_mut(0) {
            let dxc = &mut dx[t0 * b * i_dim..(t0 + n) * b * i_dim];
            gemm(
                dxc,
                rows,
                i_dim,
                true,
                dgi_c,
                rows,
                g3,
                Trans::No,
                self.wih,
                g3,
                i_dim,
                Trans::No,
                T::one(),
            );
        }
        if let Some(dw) = g.get_mut(2) {
            gemm(
                dw,
                g3,
                i_dim,
                true,
                dgi_c,
                rows,
                g3,
                Trans::Yes,
                xc,
                rows,
                i_dim,
                Trans::No,
                T::one(),
            );
        }
        if let Some(dw) = g.get_mut(3) {
            self.chunk_whh_grad(t0, n, dgh_c, dw);
        }
        if let Some(db) = g.get_mut(4) {
            col_sums_into(db, dgi_c);
        }
        if let Some(db) = g.get_mut(5) {
            col_sums_into(db, dgh_c);
        }
    }

    /// `dW_hh += dG_hᵀ H_prev` of the chunk at steps `t0..t0+n`.
    fn chunk_whh_grad(&self, t0: usize, n: usize, dgh_c: &[T], dw: &mut [T]) {
        let (b, hd) = (self.b, self.hd);
        let g3 = 3 * hd;
        // H_prev of this chunk is H rows (t0−1)·B.. (contiguous), except that step 0
        // starts from h0, which lives in another buffer.
        let skip = usize::from(t0 == 0);
        if t0 == 0 {
            gemm(
                dw,
                g3,
                hd,
                true,
                &dgh_c[..b * g3],
                b,
                g3,
                Trans::Yes,
                self.h0,
                b,
                hd,
                Trans::No,
                T::one(),
            );
        }
        let m = (n - skip) * b;
        if m > 0 {
            let start = if t0 == 0 { 0 } else { (t0 - 1) * b * hd };
            let hp = &self.hs[start..start + m * hd];
            gemm(
                dw,
                g3,
                hd,
                true,
                &dgh_c[skip * b * g3..],
                m,
                g3,
                Trans::Yes,
                hp,
                m,
                hd,
                Trans::No,
                T::one(),
            );
        }
    }
}

impl<T: Real> CustomOp<T> for GruSeqOp {
    fn name(&self) -> &'static str {
        "gru_seq"
    }

    fn arity(&self) -> usize {
        6
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()> {
        let (x, h0, wih, whh, bih, bhh) = (
            ins.get(0),
            ins.get(1),
            ins.get(2),
            ins.get(3),
            ins.get(4),
            ins.get(5),
        );
        let (b, hd) = h0.shape();
        let (tb, i_dim) = x.shape();
        let t_len = tb.checked_div(b).unwrap_or(0);
        let g3 = 3 * hd;
        if t_len == 0 || hd == 0 || tb % b != 0 {
            return Err(shape_err(
                "gru_seq",
                format!("{t_len} steps, h0 {:?}", h0.shape()),
            ));
        }
        if tb != t_len * b
            || wih.shape() != (g3, i_dim)
            || whh.shape() != (g3, hd)
            || bih.shape() != (1, g3)
            || bhh.shape() != (1, g3)
        {
            return Err(shape_err(
                "gru_seq",
                format!(
                    "{t_len} steps: X {:?}, h0 {:?}, W_ih {:?}, W_hh {:?}, b_ih {:?}, b_hh {:?}",
                    x.shape(),
                    h0.shape(),
                    wih.shape(),
                    whh.shape(),
                    bih.shape(),
                    bhh.shape()
                ),
            ));
        }
        let o = out.alloc_uninit(tb, hd);
        let s = out.save_uninit(tb, 4 * hd);
        let ch = self.chunk_steps(b);
        let pool = out.pool();
        let mut gi = pool.take(ch.min(t_len) * b * g3);
        let mut gh = pool.take(b * g3);
        {
            let (outs, saved) = out.buffers();
            let hs = outs[o].as_mut_slice();
            let sv = saved[s].as_mut_slice();
            for t0 in (0..t_len).step_by(ch) {
                let n = ch.min(t_len - t0);
                let gi = &mut gi[..n * b * g3];
                add_bias_rows(gi, bih.as_slice());
                let xc = &x.as_slice()[t0 * b * i_dim..(t0 + n) * b * i_dim];
                gemm(
                    gi,
                    n * b,
                    g3,
                    true,
                    xc,
                    n * b,
                    i_dim,
                    Trans::No,
                    wih.as_slice(),
                    g3,
                    i_dim,
                    Trans::Yes,
                    T::one(),
                );
                for t in t0..t0 + n {
                    let (done, rest) = hs.split_at_mut(t * b * hd);
                    let hprev = if t == 0 {
                        h0.as_slice()
                    } else {
                        &done[(t - 1) * b * hd..]
                    };
                    add_bias_rows(&mut gh, bhh.as_slice());
                    gemm(
                        &mut gh,
                        b,
                        g3,
                        true,
                        hprev,
                        b,
                        hd,
                        Trans::No,
                        whh.as_slice(),
                        g3,
                        hd,
                        Trans::Yes,
                        T::one(),
                    );
                    gru_forward_kernel(
                        &gi[(t - t0) * b * g3..(t - t0 + 1) * b * g3],
                        &gh,
                        hprev,
                        &mut sv[t * b * 4 * hd..(t + 1) * b * 4 * hd],
                        &mut rest[..b * hd],
                        hd,
                    );
                }
            }
        }
        let pool = out.pool();
        pool.give(gi);
        pool.give(gh);
        Ok(())
    }

    /// The reverse chunk loop: per chunk (last first), the reverse recurrence of its steps, then
    /// its share of the parameter and input gradients; `h0`'s gradient after it.
    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        g: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> Result<()> {
        let Some(dhs) = ctx.out_grad(0) else {
            return Ok(());
        };
        let (x, h0) = (ctx.input(0), ctx.input(1));
        let (b, hd) = h0.shape();
        let (tb, i_dim) = x.shape();
        let tape = GruTape {
            x: x.as_slice(),
            h0: h0.as_slice(),
            wih: ctx.input(2).as_slice(),
            whh: ctx.input(3).as_slice(),
            hs: ctx.output(0).as_slice(),
            sv: ctx.saved(0).as_slice(),
            dhs: dhs.as_slice(),
            b,
            hd,
            i_dim,
        };
        let t_len = tb / b;
        let (g3, bh) = (3 * hd, b * hd);
        let ch = self.chunk_steps(b).min(t_len);
        let mut sc = GruScratch {
            dgi: ws.take(ch * b * g3),
            dgh: ws.take(ch * b * g3),
            dy: ws.take(bh),
            carry: ws.take_zeroed(bh),
            next: ws.take(bh),
        };
        for c in (0..t_len.div_ceil(ch)).rev() {
            let t0 = c * ch;
            let n = ch.min(t_len - t0);
            tape.chunk_recurrence_backward(t0, n, &mut sc);
            // This chunk's share of the non-recurrent gradients, while its buffers are in cache.
            let rows = n * b;
            tape.chunk_param_grads(t0, n, &sc.dgi[..rows * g3], &sc.dgh[..rows * g3], g);
        }
        if let Some(dh0) = g.get_mut(1) {
            for (d, c) in dh0.iter_mut().zip(&sc.carry) {
                *d += *c;
            }
        }
        for v in [sc.dgi, sc.dgh, sc.dy, sc.carry, sc.next] {
            ws.give(v);
        }
        Ok(())
    }
}
