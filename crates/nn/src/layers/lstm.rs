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
use crate::float::Float;
use crate::gemm::{Trans, gemm};
use crate::params::{ParamId, ParamStore};
use crate::pool::Pool;
use crate::tape::{Tape, Var};

/// The fused LSTM step as a [`CustomOp`]. Inputs: `x (B×I), h (B×H), c (B×H), W_ih (4H×I),
/// W_hh (4H×H), b_ih (1×4H), b_hh (1×4H)`; outputs: `h' (B×H), c' (B×H)`.
/// Saves `[i | f | g | o | tanh c']` (B×5H).
#[derive(Clone, Copy, Debug)]
pub struct LstmCellOp;

impl<T: Float> CustomOp<T> for LstmCellOp {
    fn name(&self) -> &'static str {
        "lstm_cell"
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
        if h.rows() != b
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
        let oh = out.alloc(b, hd);
        let oc = out.alloc(b, hd);
        let s = out.save(b, 5 * hd);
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
            T::ONE,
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
            T::ONE,
        );
        {
            let (outs, saved) = out.buffers();
            let (ho, co) = outs.split_at_mut(oc);
            let (ho, co) = (ho[oh].as_mut_slice(), co[0].as_mut_slice());
            let sv = saved[s].as_mut_slice();
            for row in 0..b {
                let gar = &ga[row * g4..(row + 1) * g4];
                let cr = &c.as_slice()[row * hd..(row + 1) * hd];
                let svr = &mut sv[row * 5 * hd..(row + 1) * 5 * hd];
                for j in 0..hd {
                    let i = gar[j].sigmoid();
                    let f = gar[hd + j].sigmoid();
                    let gg = gar[2 * hd + j].tanh();
                    let o = gar[3 * hd + j].sigmoid();
                    let cn = f * cr[j] + i * gg;
                    let tc = cn.tanh();
                    svr[j] = i;
                    svr[hd + j] = f;
                    svr[2 * hd + j] = gg;
                    svr[3 * hd + j] = o;
                    svr[4 * hd + j] = tc;
                    co[row * hd + j] = cn;
                    ho[row * hd + j] = o * tc;
                }
            }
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
        let one = T::ONE;
        let mut da = ws.take(b * g4);
        {
            let mut dc_prev = g.get_mut(2);
            for row in 0..b {
                let svr = &sv[row * 5 * hd..(row + 1) * 5 * hd];
                let cr = &c.as_slice()[row * hd..(row + 1) * hd];
                let dar = &mut da[row * g4..(row + 1) * g4];
                for j in 0..hd {
                    let (i, f, gg, o, tc) = (
                        svr[j],
                        svr[hd + j],
                        svr[2 * hd + j],
                        svr[3 * hd + j],
                        svr[4 * hd + j],
                    );
                    let dh = dh_out.map_or(T::ZERO, |d| d.as_slice()[row * hd + j]);
                    let dcn = dc_out.map_or(T::ZERO, |d| d.as_slice()[row * hd + j])
                        + dh * o * (one - tc * tc);
                    dar[j] = dcn * gg * i * (one - i);
                    dar[hd + j] = dcn * cr[j] * f * (one - f);
                    dar[2 * hd + j] = dcn * i * (one - gg * gg);
                    dar[3 * hd + j] = dh * tc * o * (one - o);
                    if let Some(dcp) = dc_prev.as_deref_mut() {
                        dcp[row * hd + j] += dcn * f;
                    }
                }
            }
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

/// An LSTM cell with parameters `"{name}.weight_ih"`, `.weight_hh`, `.bias_ih`, `.bias_hh`
/// (PyTorch's names, layout and init U(−1/√H, 1/√H)).
#[derive(Clone)]
pub struct LstmCell<T: Float> {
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

impl<T: Float> std::fmt::Debug for LstmCell<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LstmCell")
            .field("input", &self.input)
            .field("hidden", &self.hidden)
            .finish()
    }
}

impl<T: Float> LstmCell<T> {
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
pub struct Lstm<T: Float> {
    /// The cell.
    pub cell: LstmCell<T>,
}

impl<T: Float> Lstm<T> {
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
