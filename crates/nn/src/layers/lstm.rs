//! Long short-term memory cell (Hochreiter & Schmidhuber, 1997) in PyTorch's formulation, as one
//! fused tape operation with two outputs:
//!
//! [i, f, g, o] = x W_ihᵀ + b_ih + h W_hhᵀ + b_hh, gates i, f, o through σ, g through tanh,
//! c' = f ⊙ c + i ⊙ g,  h' = o ⊙ tanh(c').
//!
//! [`LstmCell::forward_reference`] builds the same cell from generic tape operations.

use std::sync::Arc;

use rand::Rng;

use super::uniform_init;
use crate::custom::{BackwardCtx, CustomOp, InGrads, Inputs, Outputs};
use crate::error::{NnError, Result, shape_err};
use crate::params::{ParamId, ParamStore};
use crate::pool::Pool;
use crate::tape::{Tape, Var};
use mts3_kernels::Real;
use mts3_kernels::multiversion;
use mts3_kernels::{Trans, gemm};

/// The fused LSTM step as a [`CustomOp`]. Inputs: `x (B×I), h (B×H), c (B×H), W_ih (4H×I),
/// W_hh (4H×H), b_ih (1×4H), b_hh (1×4H)`; outputs: `h' (B×H), c' (B×H)`.
/// Saves `[i | f | g | o | tanh c']` (B×5H).
#[derive(Clone, Copy, Debug)]
pub struct LstmCellOp;

impl<T: Real> CustomOp<T> for LstmCellOp {
    fn name(&self) -> &'static str {
        "lstm_cell"
    }

    fn arity(&self) -> usize {
        7
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()> {
        let (x, h, c, wih, whh, bih, bhh) = (
            ins.get(0),
            ins.get(1),
            ins.get(2),
            ins.get(3),
            ins.get(4),
            ins.get(5),
            ins.get(6),
        );
        let (b, i_dim) = x.shape();
        let hd = h.cols();
        let g4 = 4 * hd;
        if hd == 0
            || h.rows() != b
            || c.shape() != (b, hd)
            || wih.shape() != (g4, i_dim)
            || whh.shape() != (g4, hd)
            || bih.shape() != (1, g4)
            || bhh.shape() != (1, g4)
        {
            return Err(shape_err(
                "lstm_cell",
                format!(
                    "x {:?}, h {:?}, c {:?}, W_ih {:?}, W_hh {:?}, b_ih {:?}, b_hh {:?}",
                    x.shape(),
                    h.shape(),
                    c.shape(),
                    wih.shape(),
                    whh.shape(),
                    bih.shape(),
                    bhh.shape()
                ),
            ));
        }
        let oh = out.alloc_uninit(b, hd);
        let oc = out.alloc_uninit(b, hd);
        let s = out.save_uninit(b, 5 * hd);
        let pool = out.pool();
        let mut ga = pool.take(b * g4);
        for row in ga.chunks_exact_mut(g4) {
            for j in 0..g4 {
                row[j] = bih.as_slice()[j] + bhh.as_slice()[j];
            }
        }
        gemm(
            &mut ga,
            b,
            g4,
            true,
            x.as_slice(),
            b,
            i_dim,
            Trans::No,
            wih.as_slice(),
            g4,
            i_dim,
            Trans::Yes,
            T::one(),
        );
        gemm(
            &mut ga,
            b,
            g4,
            true,
            h.as_slice(),
            b,
            hd,
            Trans::No,
            whh.as_slice(),
            g4,
            hd,
            Trans::Yes,
            T::one(),
        );
        {
            let (outs, saved) = out.buffers();
            let (ho, co) = outs.split_at_mut(oc);
            let (ho, co) = (ho[oh].as_mut_slice(), co[0].as_mut_slice());
            lstm_forward_kernel(&ga, c.as_slice(), saved[s].as_mut_slice(), ho, co, hd);
        }
        out.pool().give(ga);
        Ok(())
    }

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        g: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> Result<()> {
        let (dh_out, dc_out) = (ctx.out_grad(0), ctx.out_grad(1));
        if dh_out.is_none() && dc_out.is_none() {
            return Ok(());
        }
        let (x, h, c, wih, whh) = (
            ctx.input(0),
            ctx.input(1),
            ctx.input(2),
            ctx.input(3),
            ctx.input(4),
        );
        let (b, i_dim) = x.shape();
        let hd = h.cols();
        let g4 = 4 * hd;
        let sv = ctx.saved(0).as_slice();
        let one = T::one();
        let mut da = ws.take(b * g4);
        // An absent output gradient is zero: lend a zero buffer so the kernel has no branches.
        let zeros = if dh_out.is_none() || dc_out.is_none() {
            Some(ws.take_zeroed(b * hd))
        } else {
            None
        };
        {
            let z: &[T] = zeros.as_deref().unwrap_or(&[]);
            let dh = dh_out.map_or(z, |d| d.as_slice());
            let dc = dc_out.map_or(z, |d| d.as_slice());
            lstm_backward_kernel(sv, c.as_slice(), dh, dc, &mut da, g.get_mut(2), hd);
        }
        if let Some(z) = zeros {
            ws.give(z);
        }
        if let Some(dx) = g.get_mut(0) {
            gemm(
                dx,
                b,
                i_dim,
                true,
                &da,
                b,
                g4,
                Trans::No,
                wih.as_slice(),
                g4,
                i_dim,
                Trans::No,
                one,
            );
        }
        if let Some(dh) = g.get_mut(1) {
            gemm(
                dh,
                b,
                hd,
                true,
                &da,
                b,
                g4,
                Trans::No,
                whh.as_slice(),
                g4,
                hd,
                Trans::No,
                one,
            );
        }
        if let Some(dw) = g.get_mut(3) {
            gemm(
                dw,
                g4,
                i_dim,
                true,
                &da,
                b,
                g4,
                Trans::Yes,
                x.as_slice(),
                b,
                i_dim,
                Trans::No,
                one,
            );
        }
        if let Some(dw) = g.get_mut(4) {
            gemm(
                dw,
                g4,
                hd,
                true,
                &da,
                b,
                g4,
                Trans::Yes,
                h.as_slice(),
                b,
                hd,
                Trans::No,
                one,
            );
        }
        for k in [5, 6] {
            if let Some(db) = g.get_mut(k) {
                for row in da.chunks_exact(g4) {
                    for (d, s) in db.iter_mut().zip(row) {
                        *d += *s;
                    }
                }
            }
        }
        ws.give(da);
        Ok(())
    }
}

multiversion! {
    /// Gates from the pre-activations `ga` (B×4H, order i, f, g, o); writes h', c' and the saved
    /// `[i | f | g | o | tanh c']`.
    fn lstm_forward_kernel<T: Real>(ga: &[T], c: &[T], sv: &mut [T], ho: &mut [T], co: &mut [T], hd: usize) {
        let rows = ga.chunks_exact(4 * hd).zip(c.chunks_exact(hd)).zip(sv.chunks_exact_mut(5 * hd));
        let rows = rows.zip(ho.chunks_exact_mut(hd).zip(co.chunks_exact_mut(hd)));
        for (((gar, cr), svr), (hor, cor)) in rows {
            let (ai, af, ag, ao) = (&gar[..hd], &gar[hd..2 * hd], &gar[2 * hd..3 * hd], &gar[3 * hd..4 * hd]);
            let (cr, hor, cor) = (&cr[..hd], &mut hor[..hd], &mut cor[..hd]);
            let (si, rest) = svr.split_at_mut(hd);
            let (sf, rest) = rest.split_at_mut(hd);
            let (sg, rest) = rest.split_at_mut(hd);
            let (so, stc) = rest.split_at_mut(hd);
            let stc = &mut stc[..hd];
            for j in 0..hd {
                let i = ai[j].sigmoid();
                let f = af[j].sigmoid();
                let gg = ag[j].tanh();
                let o = ao[j].sigmoid();
                let cn = f * cr[j] + i * gg;
                let tc = cn.tanh();
                si[j] = i;
                sf[j] = f;
                sg[j] = gg;
                so[j] = o;
                stc[j] = tc;
                cor[j] = cn;
                hor[j] = o * tc;
            }
        }
    }
}

multiversion! {
    /// Pre-activation gradients `da` (B×4H) from dh', dc' and the saved gates; adds f ⊙ dc_total
    /// into the gradient of c when wanted.
    fn lstm_backward_kernel<T: Real>(
        sv: &[T],
        c: &[T],
        dh: &[T],
        dc: &[T],
        da: &mut [T],
        dc_prev: Option<&mut [T]>,
        hd: usize,
    ) {
        let one = T::one();
        let rows = sv.chunks_exact(5 * hd).zip(c.chunks_exact(hd)).zip(dh.chunks_exact(hd).zip(dc.chunks_exact(hd)));
        for (((svr, cr), (dhr, dcr)), dar) in rows.zip(da.chunks_exact_mut(4 * hd)) {
            let (si, sf, sg, so, stc) =
                (&svr[..hd], &svr[hd..2 * hd], &svr[2 * hd..3 * hd], &svr[3 * hd..4 * hd], &svr[4 * hd..5 * hd]);
            let (cr, dhr, dcr) = (&cr[..hd], &dhr[..hd], &dcr[..hd]);
            let (di, rest) = dar.split_at_mut(hd);
            let (df, rest) = rest.split_at_mut(hd);
            let (dg, do_) = rest.split_at_mut(hd);
            let do_ = &mut do_[..hd];
            for j in 0..hd {
                let (i, f, gg, o, tc) = (si[j], sf[j], sg[j], so[j], stc[j]);
                let dcn = dcr[j] + dhr[j] * o * (one - tc * tc);
                di[j] = dcn * gg * i * (one - i);
                df[j] = dcn * cr[j] * f * (one - f);
                dg[j] = dcn * i * (one - gg * gg);
                do_[j] = dhr[j] * tc * o * (one - o);
            }
        }
        if let Some(dcp) = dc_prev {
            let rows = dcp.chunks_exact_mut(hd).zip(sv.chunks_exact(5 * hd)).zip(dh.chunks_exact(hd).zip(dc.chunks_exact(hd)));
            for ((dcpr, svr), (dhr, dcr)) in rows {
                let (dcpr, sf, so, stc) = (&mut dcpr[..hd], &svr[hd..2 * hd], &svr[3 * hd..4 * hd], &svr[4 * hd..5 * hd]);
                let (dhr, dcr) = (&dhr[..hd], &dcr[..hd]);
                for j in 0..hd {
                    let dcn = dcr[j] + dhr[j] * so[j] * (one - stc[j] * stc[j]);
                    dcpr[j] += dcn * sf[j];
                }
            }
        }
    }
}

/// An LSTM cell with parameters `"{name}.weight_ih"`, `.weight_hh`, `.bias_ih`, `.bias_hh`
/// (PyTorch's names, layout and init U(−1/√H, 1/√H)).
#[derive(Clone)]
pub struct LstmCell<T: Real> {
    /// W_ih, `4H × I`.
    pub weight_ih: ParamId,
    /// W_hh, `4H × H`.
    pub weight_hh: ParamId,
    /// b_ih, `1 × 4H`.
    pub bias_ih: ParamId,
    /// b_hh, `1 × 4H`.
    pub bias_hh: ParamId,
    /// Input width I.
    pub input: usize,
    /// Hidden width H.
    pub hidden: usize,
    op: Arc<dyn CustomOp<T>>,
}

impl<T: Real> std::fmt::Debug for LstmCell<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LstmCell")
            .field("input", &self.input)
            .field("hidden", &self.hidden)
            .finish()
    }
}

impl<T: Real> LstmCell<T> {
    /// Registers the parameters.
    pub fn new(
        store: &mut ParamStore<T>,
        name: &str,
        input: usize,
        hidden: usize,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        if input == 0 || hidden == 0 {
            return Err(NnError::InvalidHyper {
                name: "lstm dims",
                reason: format!("input {input}, hidden {hidden}"),
            });
        }
        let k = 1.0 / (hidden as f64).sqrt();
        let weight_ih = store.add(
            format!("{name}.weight_ih"),
            uniform_init(4 * hidden, input, k, rng),
        )?;
        let weight_hh = store.add(
            format!("{name}.weight_hh"),
            uniform_init(4 * hidden, hidden, k, rng),
        )?;
        let bias_ih = store.add(
            format!("{name}.bias_ih"),
            uniform_init(1, 4 * hidden, k, rng),
        )?;
        let bias_hh = store.add(
            format!("{name}.bias_hh"),
            uniform_init(1, 4 * hidden, k, rng),
        )?;
        Ok(Self {
            weight_ih,
            weight_hh,
            bias_ih,
            bias_hh,
            input,
            hidden,
            op: Arc::new(LstmCellOp),
        })
    }

    fn params(&self, tape: &mut Tape<T>, store: &ParamStore<T>) -> Result<[Var; 4]> {
        Ok([
            tape.param(store, self.weight_ih)?,
            tape.param(store, self.weight_hh)?,
            tape.param(store, self.bias_ih)?,
            tape.param(store, self.bias_hh)?,
        ])
    }

    /// One fused step: `(h', c')` from `x` (`B × I`) and the state `(h, c)` (`B × H` each).
    pub fn forward(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        h: Var,
        c: Var,
    ) -> Result<(Var, Var)> {
        let [wi, wh, bi, bh] = self.params(tape, store)?;
        let o = tape.custom(&self.op, &[x, h, c, wi, wh, bi, bh])?;
        Ok((o.get(0), o.get(1)))
    }

    /// The same step from generic tape operations (the reference for tests).
    pub fn forward_reference(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        h: Var,
        c: Var,
    ) -> Result<(Var, Var)> {
        let [wi, wh, bi, bh] = self.params(tape, store)?;
        let hd = self.hidden;
        let gi = tape.linear(x, wi, Some(bi))?;
        let gh = tape.linear(h, wh, Some(bh))?;
        let a = tape.add(gi, gh)?;
        let [ai, af, ag, ao] = tape.split_cols(a, [hd, hd, hd, hd])?;
        let i = tape.sigmoid(ai)?;
        let f = tape.sigmoid(af)?;
        let g = tape.tanh(ag)?;
        let o = tape.sigmoid(ao)?;
        let fc = tape.mul(f, c)?;
        let ig = tape.mul(i, g)?;
        let cn = tape.add(fc, ig)?;
        let tc = tape.tanh(cn)?;
        let hn = tape.mul(o, tc)?;
        Ok((hn, cn))
    }
}

/// An LSTM over a sequence.
#[derive(Clone, Debug)]
pub struct Lstm<T: Real> {
    /// The cell.
    pub cell: LstmCell<T>,
}

impl<T: Real> Lstm<T> {
    /// Registers a cell called `name`.
    pub fn new(
        store: &mut ParamStore<T>,
        name: &str,
        input: usize,
        hidden: usize,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        Ok(Self {
            cell: LstmCell::new(store, name, input, hidden, rng)?,
        })
    }

    /// Runs over `xs` from `(h0, c0)`, pushing every hidden state into `hs` (cleared first).
    /// Returns the final cell state.
    pub fn forward_seq(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        xs: &[Var],
        h0: Var,
        c0: Var,
        hs: &mut Vec<Var>,
    ) -> Result<Var> {
        if xs.is_empty() {
            return Err(NnError::Empty {
                what: "LSTM input sequence",
            });
        }
        hs.clear();
        let (mut h, mut c) = (h0, c0);
        for &x in xs {
            (h, c) = self.cell.forward(tape, store, x, h, c)?;
            hs.push(h);
        }
        Ok(c)
    }
}
