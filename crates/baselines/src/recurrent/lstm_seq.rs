//! The whole LSTM recurrence over a sequence as one fused tape operation, the LSTM counterpart
//! of `mts3_nn::layers::GruSeqOp`: mts3-nn fuses the LSTM *cell*, but `mts3_nn::Lstm::forward_seq`
//! records one cell per step on `B × I` inputs the caller slices out step by step, with one
//! small input product per step.
//!
//! Same equations as `mts3_nn::LstmCell` (PyTorch's formulation):
//! `[i, f, g, o] = x W_ihᵀ + b_ih + h W_hhᵀ + b_hh`, i, f, o through σ, g through tanh,
//! `c' = f ⊙ c + i ⊙ g`, `h' = o ⊙ tanh c'`.
//!
//! The schedule is GruSeqOp's: the input projections of a chunk of steps, `X W_ihᵀ`, are one
//! large product before its recurrence, and the gradients `dX = dA W_ih`, `dW_ih = dAᵀ X`,
//! `dW_hh = dAᵀ H_prev` one large product each after it; only `h W_hhᵀ` (forward) and
//! `dA W_hh` (backward) stay inside the time loop. No buffer is taken per step.

use mts3_kernels::{Real, Trans, gemm};
use mts3_nn::{BackwardCtx, CustomOp, InGrads, Inputs, NnError, Outputs, Pool};

/// An LSTM over a whole sequence as a [`CustomOp`]. Inputs: `X (T·B × I)` time-major (rows
/// `t·B..(t+1)·B` are step t), `h0 (B × H)`, `c0 (B × H)`, `W_ih (4H×I)`, `W_hh (4H×H)`,
/// `b_ih (1×4H)`, `b_hh (1×4H)`; output: all hidden states `H (T·B × H)`, time-major.
/// Saves the gates `[i | f | g | o | tanh c']` (`T·B × 5H`) and the cell states (`T·B × H`).
#[derive(Clone, Copy, Debug)]
pub struct LstmSeqOp {
    /// Rows (steps × batch) per chunk of the schedule; the numbers do not depend on it.
    /// Default 1024, so a chunk's pre-activations (1024 × 4H) stay in cache between the
    /// recurrence and the chunk's large products.
    pub chunk_rows: usize,
}

impl Default for LstmSeqOp {
    fn default() -> Self {
        Self { chunk_rows: 1024 }
    }
}

impl LstmSeqOp {
    fn chunk_steps(&self, batch: usize) -> usize {
        (self.chunk_rows / batch.max(1)).max(1)
    }
}

fn shape_err(detail: String) -> NnError {
    NnError::Shape {
        op: "lstm_seq",
        detail,
    }
}

fn col_sums_into<T: Real>(dst: &mut [T], src: &[T]) {
    for row in src.chunks_exact(dst.len()) {
        for (d, s) in dst.iter_mut().zip(row) {
            *d += *s;
        }
    }
}

/// One step's gates from the pre-activations `ga` (B×4H, order i, f, g, o) and the previous
/// cell state; writes h', c' and the saved `[i | f | g | o | tanh c']`.
fn forward_kernel<T: Real>(ga: &[T], c: &[T], sv: &mut [T], ho: &mut [T], co: &mut [T], hd: usize) {
    let rows = ga.chunks_exact(4 * hd).zip(c.chunks_exact(hd));
    let rows = rows.zip(sv.chunks_exact_mut(5 * hd));
    let rows = rows.zip(ho.chunks_exact_mut(hd).zip(co.chunks_exact_mut(hd)));
    for (((gar, cr), svr), (hor, cor)) in rows {
        // Exact-length slices let the compiler drop the bounds checks and vectorise.
        let (ai, af) = (&gar[..hd], &gar[hd..2 * hd]);
        let (ag, ao) = (&gar[2 * hd..3 * hd], &gar[3 * hd..4 * hd]);
        let (cr, hor, cor) = (&cr[..hd], &mut hor[..hd], &mut cor[..hd]);
        let (si, rest) = svr.split_at_mut(hd);
        let (sf, rest) = rest.split_at_mut(hd);
        let (sg, rest) = rest.split_at_mut(hd);
        let (so, stc) = rest.split_at_mut(hd);
        let stc = &mut stc[..hd];
        for j in 0..hd {
            let i = ai[j].sigmoid();
            let f = af[j].sigmoid();
            let g = ag[j].tanh();
            let o = ao[j].sigmoid();
            let cn = f * cr[j] + i * g;
            let tc = cn.tanh();
            si[j] = i;
            sf[j] = f;
            sg[j] = g;
            so[j] = o;
            stc[j] = tc;
            cor[j] = cn;
            hor[j] = o * tc;
        }
    }
}

/// One step backwards: the pre-activation gradients `da` (B×4H) from the total gradients `dh`
/// of h' and `dc` of c' (the loss's plus the next step's), and the gradient `dc_prev = f ⊙ dc̄`
/// of the previous cell state, where `dc̄ = dc + dh ⊙ o ⊙ (1 − tanh² c')`.
fn backward_kernel<T: Real>(
    sv: &[T],
    c: &[T],
    dh: &[T],
    dc: &[T],
    da: &mut [T],
    dc_prev: &mut [T],
    hd: usize,
) {
    let one = T::one();
    let rows = sv.chunks_exact(5 * hd).zip(c.chunks_exact(hd));
    let rows = rows.zip(dh.chunks_exact(hd).zip(dc.chunks_exact(hd)));
    let rows = rows.zip(
        da.chunks_exact_mut(4 * hd)
            .zip(dc_prev.chunks_exact_mut(hd)),
    );
    for (((svr, cr), (dhr, dcr)), (dar, dcpr)) in rows {
        let (si, sf, sg) = (&svr[..hd], &svr[hd..2 * hd], &svr[2 * hd..3 * hd]);
        let (so, stc) = (&svr[3 * hd..4 * hd], &svr[4 * hd..5 * hd]);
        let (cr, dhr, dcr, dcpr) = (&cr[..hd], &dhr[..hd], &dcr[..hd], &mut dcpr[..hd]);
        let (di, rest) = dar.split_at_mut(hd);
        let (df, rest) = rest.split_at_mut(hd);
        let (dg, do_) = rest.split_at_mut(hd);
        let do_ = &mut do_[..hd];
        for j in 0..hd {
            let (i, f, g, o, tc) = (si[j], sf[j], sg[j], so[j], stc[j]);
            let dcn = dcr[j] + dhr[j] * o * (one - tc * tc);
            di[j] = dcn * g * i * (one - i);
            df[j] = dcn * cr[j] * f * (one - f);
            dg[j] = dcn * i * (one - g * g);
            do_[j] = dhr[j] * tc * o * (one - o);
            dcpr[j] = dcn * f;
        }
    }
}

/// What the backward pass reads from the tape: the inputs, the hidden states, the saved gates
/// and cell states, and ∂L/∂H, with the sizes.
struct LstmTape<'a, T> {
    x: &'a [T],
    h0: &'a [T],
    c0: &'a [T],
    wih: &'a [T],
    whh: &'a [T],
    hs: &'a [T],
    sv: &'a [T],
    cs: &'a [T],
    dhs: &'a [T],
    b: usize,
    hd: usize,
    i_dim: usize,
}

/// The buffers of the backward pass, taken once before the reverse chunk loop.
struct LstmScratch<T> {
    /// Pre-activation gradients of the chunk's steps (`chunk·B × 4H`).
    da: Vec<T>,
    /// Total ∂L/∂h_t of the current step.
    dh: Vec<T>,
    /// Gradients reaching h_t and c_t from step t + 1 (zero after the last step).
    carry_h: Vec<T>,
    carry_c: Vec<T>,
    /// ∂L/∂c_{t−1} being written, swapped into `carry_c`.
    next_c: Vec<T>,
}

impl<T: Real> LstmTape<'_, T> {
    /// The reverse recurrence over steps `t0..t0+n` (last first): per step the total ∂L/∂h_t,
    /// the cell's backward (gates and ∂L/∂c_{t−1}), then `dA W_hh` into ∂L/∂h_{t−1}.
    fn chunk_recurrence_backward(&self, t0: usize, n: usize, sc: &mut LstmScratch<T>) {
        let (b, hd) = (self.b, self.hd);
        let (g4, bh) = (4 * hd, b * hd);
        for t in (t0..t0 + n).rev() {
            let dhs_t = &self.dhs[t * bh..(t + 1) * bh];
            for ((d, a), c) in sc.dh.iter_mut().zip(dhs_t).zip(&sc.carry_h) {
                *d = *a + *c;
            }
            let cprev = if t == 0 {
                self.c0
            } else {
                &self.cs[(t - 1) * bh..t * bh]
            };
            let da_t = &mut sc.da[(t - t0) * b * g4..(t - t0 + 1) * b * g4];
            backward_kernel(
                &self.sv[t * b * 5 * hd..(t + 1) * b * 5 * hd],
                cprev,
                &sc.dh,
                &sc.carry_c,
                da_t,
                &mut sc.next_c,
                hd,
            );
            std::mem::swap(&mut sc.carry_c, &mut sc.next_c);
            gemm(
                &mut sc.carry_h,
                b,
                hd,
                false,
                da_t,
                b,
                g4,
                Trans::No,
                self.whh,
                g4,
                hd,
                Trans::No,
                T::one(),
            );
        }
    }

    /// The chunk's share of the non-recurrent gradients from its pre-activation gradients
    /// `dac`, one large product each: `dX = dA W_ih`, `dW_ih = dAᵀ X`, `dW_hh = dAᵀ H_prev`
    /// and the bias column sums.
    fn chunk_param_grads(&self, t0: usize, n: usize, dac: &[T], g: &mut InGrads<'_, T>) {
        let (b, hd, i_dim) = (self.b, self.hd, self.i_dim);
        let (g4, rows) = (4 * hd, n * b);
        let xc = &self.x[t0 * b * i_dim..(t0 + n) * b * i_dim];
        if let Some(dx) = g.get_mut(0) {
            let dxc = &mut dx[t0 * b * i_dim..(t0 + n) * b * i_dim];
            gemm(
                dxc,
                rows,
                i_dim,
                true,
                dac,
                rows,
                g4,
                Trans::No,
                self.wih,
                g4,
                i_dim,
                Trans::No,
                T::one(),
            );
        }
        if let Some(dw) = g.get_mut(3) {
            gemm(
                dw,
                g4,
                i_dim,
                true,
                dac,
                rows,
                g4,
                Trans::Yes,
                xc,
                rows,
                i_dim,
                Trans::No,
                T::one(),
            );
        }
        if let Some(dw) = g.get_mut(4) {
            self.chunk_whh_grad(t0, n, dac, dw);
        }
        for i in [5, 6] {
            if let Some(db) = g.get_mut(i) {
                col_sums_into(db, dac);
            }
        }
    }

    /// `dW_hh += dAᵀ H_prev` of the chunk at steps `t0..t0+n`.
    fn chunk_whh_grad(&self, t0: usize, n: usize, dac: &[T], dw: &mut [T]) {
        let (b, hd) = (self.b, self.hd);
        let g4 = 4 * hd;
        // H_prev of this chunk is H's rows from (t0 − 1)·B on (contiguous), except that
        // step 0 starts from h0, which lives in another buffer.
        let skip = usize::from(t0 == 0);
        if t0 == 0 {
            gemm(
                dw,
                g4,
                hd,
                true,
                &dac[..b * g4],
                b,
                g4,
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
            gemm(
                dw,
                g4,
                hd,
                true,
                &dac[skip * b * g4..],
                m,
                g4,
                Trans::Yes,
                &self.hs[start..start + m * hd],
                m,
                hd,
                Trans::No,
                T::one(),
            );
        }
    }
}

impl<T: Real> CustomOp<T> for LstmSeqOp {
    fn name(&self) -> &'static str {
        "lstm_seq"
    }

    fn arity(&self) -> usize {
        7
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> mts3_nn::Result<()> {
        let (x, h0, c0) = (ins.get(0), ins.get(1), ins.get(2));
        let (wih, whh, bih, bhh) = (ins.get(3), ins.get(4), ins.get(5), ins.get(6));
        let (b, hd) = h0.shape();
        let (tb, i_dim) = x.shape();
        let t_len = tb.checked_div(b).unwrap_or(0);
        let g4 = 4 * hd;
        if t_len == 0 || hd == 0 || tb % b != 0 {
            return Err(shape_err(format!("X {:?}, h0 {:?}", x.shape(), h0.shape())));
        }
        if c0.shape() != (b, hd)
            || wih.shape() != (g4, i_dim)
            || whh.shape() != (g4, hd)
            || bih.shape() != (1, g4)
            || bhh.shape() != (1, g4)
        {
            return Err(shape_err(format!(
                "{t_len} steps: X {:?}, h0 {:?}, c0 {:?}, W_ih {:?}, W_hh {:?}, b_ih {:?}, b_hh {:?}",
                x.shape(),
                h0.shape(),
                c0.shape(),
                wih.shape(),
                whh.shape(),
                bih.shape(),
                bhh.shape()
            )));
        }
        let o = out.alloc_uninit(tb, hd);
        let s_gates = out.save(tb, 5 * hd);
        let s_cells = out.save(tb, hd);
        let ch = self.chunk_steps(b).min(t_len);
        let mut ga = out.pool().take(ch * b * g4);
        let mut bias = out.pool().take(g4);
        for ((d, p), q) in bias.iter_mut().zip(bih.as_slice()).zip(bhh.as_slice()) {
            *d = *p + *q;
        }
        {
            let (outs, saved) = out.buffers();
            let hs = outs[o].as_mut_slice();
            let (gates, cells) = saved.split_at_mut(s_cells);
            let (sv, cs) = (gates[s_gates].as_mut_slice(), cells[0].as_mut_slice());
            let bh = b * hd;
            for t0 in (0..t_len).step_by(ch) {
                let n = ch.min(t_len - t0);
                let gac = &mut ga[..n * b * g4];
                for row in gac.chunks_exact_mut(g4) {
                    row.copy_from_slice(&bias);
                }
                let xc = &x.as_slice()[t0 * b * i_dim..(t0 + n) * b * i_dim];
                gemm(
                    gac,
                    n * b,
                    g4,
                    true,
                    xc,
                    n * b,
                    i_dim,
                    Trans::No,
                    wih.as_slice(),
                    g4,
                    i_dim,
                    Trans::Yes,
                    T::one(),
                );
                for t in t0..t0 + n {
                    let (h_done, h_rest) = hs.split_at_mut(t * bh);
                    let (c_done, c_rest) = cs.split_at_mut(t * bh);
                    let (hprev, cprev) = if t == 0 {
                        (h0.as_slice(), c0.as_slice())
                    } else {
                        (&h_done[(t - 1) * bh..], &c_done[(t - 1) * bh..])
                    };
                    let ga_t = &mut gac[(t - t0) * b * g4..(t - t0 + 1) * b * g4];
                    gemm(
                        ga_t,
                        b,
                        g4,
                        true,
                        hprev,
                        b,
                        hd,
                        Trans::No,
                        whh.as_slice(),
                        g4,
                        hd,
                        Trans::Yes,
                        T::one(),
                    );
                    forward_kernel(
                        ga_t,
                        cprev,
                        &mut sv[t * b * 5 * hd..(t + 1) * b * 5 * hd],
                        &mut h_rest[..bh],
                        &mut c_rest[..bh],
                        hd,
                    );
                }
            }
        }
        let pool = out.pool();
        pool.give(ga);
        pool.give(bias);
        Ok(())
    }

    /// The reverse chunk loop: per chunk (last first), the reverse recurrence of its steps, then
    /// its share of the parameter and input gradients; `h0`'s and `c0`'s gradients after it.
    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        g: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> mts3_nn::Result<()> {
        let Some(dhs) = ctx.out_grad(0) else {
            return Ok(());
        };
        let (x, h0) = (ctx.input(0), ctx.input(1));
        let (b, hd) = h0.shape();
        let (tb, i_dim) = x.shape();
        let tape = LstmTape {
            x: x.as_slice(),
            h0: h0.as_slice(),
            c0: ctx.input(2).as_slice(),
            wih: ctx.input(3).as_slice(),
            whh: ctx.input(4).as_slice(),
            hs: ctx.output(0).as_slice(),
            sv: ctx.saved(0).as_slice(),
            cs: ctx.saved(1).as_slice(),
            dhs: dhs.as_slice(),
            b,
            hd,
            i_dim,
        };
        let t_len = tb / b;
        let bh = b * hd;
        let ch = self.chunk_steps(b).min(t_len);
        let mut sc = LstmScratch {
            da: ws.take(ch * b * 4 * hd),
            dh: ws.take(bh),
            carry_h: ws.take_zeroed(bh),
            carry_c: ws.take_zeroed(bh),
            next_c: ws.take(bh),
        };
        for k in (0..t_len.div_ceil(ch)).rev() {
            let t0 = k * ch;
            let n = ch.min(t_len - t0);
            tape.chunk_recurrence_backward(t0, n, &mut sc);
            // This chunk's share of the non-recurrent gradients, while its buffers are in cache.
            tape.chunk_param_grads(t0, n, &sc.da[..n * b * 4 * hd], g);
        }
        if let Some(dh0) = g.get_mut(1) {
            for (d, c) in dh0.iter_mut().zip(&sc.carry_h) {
                *d += *c;
            }
        }
        if let Some(dc0) = g.get_mut(2) {
            for (d, c) in dc0.iter_mut().zip(&sc.carry_c) {
                *d += *c;
            }
        }
        for v in [sc.da, sc.dh, sc.carry_h, sc.carry_c, sc.next_c] {
            ws.give(v);
        }
        Ok(())
    }
}
