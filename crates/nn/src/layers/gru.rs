//! Gated recurrent unit (Cho et al., 2014) in PyTorch's formulation, as one fused tape operation:
//!
//! r = σ(x W_irᵀ + b_ir + h W_hrᵀ + b_hr)
//! z = σ(x W_izᵀ + b_iz + h W_hzᵀ + b_hz)
//! n = tanh(x W_inᵀ + b_in + r ⊙ (h W_hnᵀ + b_hn))
//! h' = (1 − z) ⊙ n + z ⊙ h
//!
//! with W_ih = [W_ir; W_iz; W_in] (`3H × I`) and W_hh = [W_hr; W_hz; W_hn] (`3H × H`).
//! The fused backward does two products for the gates and four for the gradients, and one pass
//! over the elements; [`GruCell::forward_reference`] builds the same cell from generic tape
//! operations and is the reference the fused version is tested against.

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

/// The fused GRU step as a [`CustomOp`]. Inputs: `x (B×I), h (B×H), W_ih (3H×I), W_hh (3H×H),
/// b_ih (1×3H), b_hh (1×3H)`; output: `h' (B×H)`. Saves `[r | z | n | h W_hnᵀ + b_hn]` (B×4H).
#[derive(Clone, Copy, Debug)]
pub struct GruCellOp;

impl<T: Real> CustomOp<T> for GruCellOp {
    fn name(&self) -> &'static str {
        "gru_cell"
    }

    fn arity(&self) -> usize {
        6
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()> {
        let (x, h, wih, whh, bih, bhh) = (
            ins.get(0),
            ins.get(1),
            ins.get(2),
            ins.get(3),
            ins.get(4),
            ins.get(5),
        );
        let (b, i_dim) = x.shape();
        let hd = h.cols();
        let g3 = 3 * hd;
        if hd == 0
            || h.rows() != b
            || wih.shape() != (g3, i_dim)
            || whh.shape() != (g3, hd)
            || bih.shape() != (1, g3)
            || bhh.shape() != (1, g3)
        {
            return Err(shape_err(
                "gru_cell",
                format!(
                    "x {:?}, h {:?}, W_ih {:?}, W_hh {:?}, b_ih {:?}, b_hh {:?}",
                    x.shape(),
                    h.shape(),
                    wih.shape(),
                    whh.shape(),
                    bih.shape(),
                    bhh.shape()
                ),
            ));
        }
        let o = out.alloc_uninit(b, hd);
        let s = out.save_uninit(b, 4 * hd);
        let pool = out.pool();
        let mut gi = pool.take(b * g3);
        let mut gh = pool.take(b * g3);
        for row in gi.chunks_exact_mut(g3) {
            row.copy_from_slice(bih.as_slice());
        }
        for row in gh.chunks_exact_mut(g3) {
            row.copy_from_slice(bhh.as_slice());
        }
        gemm(
            &mut gi,
            b,
            g3,
            true,
            x.as_slice(),
            b,
            i_dim,
            Trans::No,
            wih.as_slice(),
            g3,
            i_dim,
            Trans::Yes,
            T::one(),
        );
        gemm(
            &mut gh,
            b,
            g3,
            true,
            h.as_slice(),
            b,
            hd,
            Trans::No,
            whh.as_slice(),
            g3,
            hd,
            Trans::Yes,
            T::one(),
        );
        {
            let (outs, saved) = out.buffers();
            gru_forward_kernel(
                &gi,
                &gh,
                h.as_slice(),
                saved[s].as_mut_slice(),
                outs[o].as_mut_slice(),
                hd,
            );
        }
        let pool = out.pool();
        pool.give(gi);
        pool.give(gh);
        Ok(())
    }

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        g: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> Result<()> {
        let Some(dy) = ctx.out_grad(0) else {
            return Ok(());
        };
        let (x, h, wih, whh) = (ctx.input(0), ctx.input(1), ctx.input(2), ctx.input(3));
        let (b, i_dim) = x.shape();
        let hd = h.cols();
        let g3 = 3 * hd;
        let sv = ctx.saved(0).as_slice();
        let mut dgi = ws.take(b * g3);
        let mut dgh = ws.take(b * g3);
        let one = T::one();
        let need_h = g.needs(1);
        gru_backward_kernel(
            sv,
            dy.as_slice(),
            h.as_slice(),
            &mut dgi,
            &mut dgh,
            g.get_mut(1),
            hd,
        );
        if let Some(dx) = g.get_mut(0) {
            gemm(
                dx,
                b,
                i_dim,
                true,
                &dgi,
                b,
                g3,
                Trans::No,
                wih.as_slice(),
                g3,
                i_dim,
                Trans::No,
                one,
            );
        }
        if need_h && let Some(dh) = g.get_mut(1) {
            gemm(
                dh,
                b,
                hd,
                true,
                &dgh,
                b,
                g3,
                Trans::No,
                whh.as_slice(),
                g3,
                hd,
                Trans::No,
                one,
            );
        }
        if let Some(dw) = g.get_mut(2) {
            gemm(
                dw,
                g3,
                i_dim,
                true,
                &dgi,
                b,
                g3,
                Trans::Yes,
                x.as_slice(),
                b,
                i_dim,
                Trans::No,
                one,
            );
        }
        if let Some(dw) = g.get_mut(3) {
            gemm(
                dw,
                g3,
                hd,
                true,
                &dgh,
                b,
                g3,
                Trans::Yes,
                h.as_slice(),
                b,
                hd,
                Trans::No,
                one,
            );
        }
        for (k, src) in [(4, &dgi), (5, &dgh)] {
            if let Some(db) = g.get_mut(k) {
                for row in src.chunks_exact(g3) {
                    for (d, s) in db.iter_mut().zip(row) {
                        *d += *s;
                    }
                }
            }
        }
        ws.give(dgi);
        ws.give(dgh);
        Ok(())
    }
}

multiversion! {
    /// Gates and new state from the pre-activations `gi = x W_ihᵀ + b_ih`, `gh = h W_hhᵀ + b_hh`;
    /// writes `[r | z | n | gh_n]` into `sv` and h' into `out`, row by row.
    pub(crate) fn gru_forward_kernel<T: Real>(gi: &[T], gh: &[T], h: &[T], sv: &mut [T], out: &mut [T], hd: usize) {
        let one = T::one();
        let rows = gi.chunks_exact(3 * hd).zip(gh.chunks_exact(3 * hd));
        let rows = rows.zip(h.chunks_exact(hd).zip(out.chunks_exact_mut(hd))).zip(sv.chunks_exact_mut(4 * hd));
        for (((gir, ghr), (hr, outr)), svr) in rows {
            // Exact-length slices let the compiler drop every bounds check and vectorise.
            let (ir, iz, in_) = (&gir[..hd], &gir[hd..2 * hd], &gir[2 * hd..3 * hd]);
            let (hr_, hz, hn) = (&ghr[..hd], &ghr[hd..2 * hd], &ghr[2 * hd..3 * hd]);
            let (hprev, outr) = (&hr[..hd], &mut outr[..hd]);
            let (r_, rest) = svr.split_at_mut(hd);
            let (z_, rest) = rest.split_at_mut(hd);
            let (n_, ghn_) = rest.split_at_mut(hd);
            let ghn_ = &mut ghn_[..hd];
            for j in 0..hd {
                let r = (ir[j] + hr_[j]).sigmoid();
                let z = (iz[j] + hz[j]).sigmoid();
                let n = (in_[j] + r * hn[j]).tanh();
                r_[j] = r;
                z_[j] = z;
                n_[j] = n;
                ghn_[j] = hn[j];
                outr[j] = (one - z) * n + z * hprev[j];
            }
        }
    }
}

multiversion! {
    /// Pre-activation gradients `dgi = [da_r | da_z | da_n]`, `dgh = [da_r | da_z | da_n ⊙ r]`,
    /// and the direct part z ⊙ dh' of dh, from the saved gates.
    pub(crate) fn gru_backward_kernel<T: Real>(
        sv: &[T],
        dy: &[T],
        h: &[T],
        dgi: &mut [T],
        dgh: &mut [T],
        dh: Option<&mut [T]>,
        hd: usize,
    ) {
        let one = T::one();
        let rows = sv.chunks_exact(4 * hd).zip(dy.chunks_exact(hd)).zip(h.chunks_exact(hd));
        let rows = rows.zip(dgi.chunks_exact_mut(3 * hd).zip(dgh.chunks_exact_mut(3 * hd)));
        for (((svr, dyr), hr), (dgir, dghr)) in rows {
            let (r_, z_, n_, ghn_) = (&svr[..hd], &svr[hd..2 * hd], &svr[2 * hd..3 * hd], &svr[3 * hd..4 * hd]);
            let (dyr, hr) = (&dyr[..hd], &hr[..hd]);
            let (gr, rest) = dgir.split_at_mut(hd);
            let (gz, gn) = rest.split_at_mut(hd);
            let gn = &mut gn[..hd];
            let (hr2, rest) = dghr.split_at_mut(hd);
            let (hz2, hn2) = rest.split_at_mut(hd);
            let hn2 = &mut hn2[..hd];
            for j in 0..hd {
                let (r, z, n) = (r_[j], z_[j], n_[j]);
                let d = dyr[j];
                let dan = d * (one - z) * (one - n * n);
                let daz = d * (hr[j] - n) * z * (one - z);
                let dar = dan * ghn_[j] * r * (one - r);
                gr[j] = dar;
                gz[j] = daz;
                gn[j] = dan;
                hr2[j] = dar;
                hz2[j] = daz;
                hn2[j] = dan * r;
            }
        }
        if let Some(dh) = dh {
            for ((dhr, svr), dyr) in dh.chunks_exact_mut(hd).zip(sv.chunks_exact(4 * hd)).zip(dy.chunks_exact(hd)) {
                let (dhr, z_, dyr) = (&mut dhr[..hd], &svr[hd..2 * hd], &dyr[..hd]);
                for j in 0..hd {
                    dhr[j] += dyr[j] * z_[j];
                }
            }
        }
    }
}

/// A GRU cell with parameters `"{name}.weight_ih"`, `.weight_hh`, `.bias_ih`, `.bias_hh`
/// (PyTorch's names and layout, init U(−1/√H, 1/√H)).
#[derive(Clone)]
pub struct GruCell<T: Real> {
    /// W_ih, `3H × I`.
    pub weight_ih: ParamId,
    /// W_hh, `3H × H`.
    pub weight_hh: ParamId,
    /// b_ih, `1 × 3H`.
    pub bias_ih: ParamId,
    /// b_hh, `1 × 3H`.
    pub bias_hh: ParamId,
    /// Input width I.
    pub input: usize,
    /// Hidden width H.
    pub hidden: usize,
    op: Arc<dyn CustomOp<T>>,
    seq_op: Arc<dyn CustomOp<T>>,
}

impl<T: Real> std::fmt::Debug for GruCell<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GruCell")
            .field("input", &self.input)
            .field("hidden", &self.hidden)
            .finish()
    }
}

impl<T: Real> GruCell<T> {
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
                name: "gru dims",
                reason: format!("input {input}, hidden {hidden}"),
            });
        }
        let k = 1.0 / (hidden as f64).sqrt();
        let weight_ih = store.add(
            format!("{name}.weight_ih"),
            uniform_init(3 * hidden, input, k, rng),
        )?;
        let weight_hh = store.add(
            format!("{name}.weight_hh"),
            uniform_init(3 * hidden, hidden, k, rng),
        )?;
        let bias_ih = store.add(
            format!("{name}.bias_ih"),
            uniform_init(1, 3 * hidden, k, rng),
        )?;
        let bias_hh = store.add(
            format!("{name}.bias_hh"),
            uniform_init(1, 3 * hidden, k, rng),
        )?;
        Ok(Self {
            weight_ih,
            weight_hh,
            bias_ih,
            bias_hh,
            input,
            hidden,
            op: Arc::new(GruCellOp),
            seq_op: Arc::new(super::GruSeqOp::default()),
        })
    }

    /// The whole recurrence as one fused operation ([`super::GruSeqOp`]): `xs` is `T·B × I`
    /// time-major (rows `t·B..(t+1)·B` are step t), `h0` is `B × H`; returns all hidden states,
    /// `T·B × H`. Same numbers as T calls of [`GruCell::forward`], faster for long sequences.
    pub fn forward_fused(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        xs: Var,
        h0: Var,
    ) -> Result<Var> {
        let [wi, wh, bi, bh] = self.params(tape, store)?;
        Ok(tape.custom(&self.seq_op, &[xs, h0, wi, wh, bi, bh])?.get(0))
    }

    fn params(&self, tape: &mut Tape<T>, store: &ParamStore<T>) -> Result<[Var; 4]> {
        Ok([
            tape.param(store, self.weight_ih)?,
            tape.param(store, self.weight_hh)?,
            tape.param(store, self.bias_ih)?,
            tape.param(store, self.bias_hh)?,
        ])
    }

    /// One fused step: h' from input `x` (`B × I`) and state `h` (`B × H`).
    pub fn forward(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        h: Var,
    ) -> Result<Var> {
        let [wi, wh, bi, bh] = self.params(tape, store)?;
        Ok(tape.custom(&self.op, &[x, h, wi, wh, bi, bh])?.get(0))
    }

    /// The same step from generic tape operations (slower; the reference for tests).
    pub fn forward_reference(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        h: Var,
    ) -> Result<Var> {
        let [wi, wh, bi, bh] = self.params(tape, store)?;
        let hd = self.hidden;
        let gi = tape.linear(x, wi, Some(bi))?;
        let gh = tape.linear(h, wh, Some(bh))?;
        let [ir, iz, in_] = tape.split_cols(gi, [hd, hd, hd])?;
        let [hr, hz, hn] = tape.split_cols(gh, [hd, hd, hd])?;
        let ar = tape.add(ir, hr)?;
        let r = tape.sigmoid(ar)?;
        let az = tape.add(iz, hz)?;
        let z = tape.sigmoid(az)?;
        let rhn = tape.mul(r, hn)?;
        let an = tape.add(in_, rhn)?;
        let n = tape.tanh(an)?;
        // h' = n + z ⊙ (h − n)
        let hmn = tape.sub(h, n)?;
        let zh = tape.mul(z, hmn)?;
        tape.add(n, zh)
    }
}

/// A GRU over a sequence: the cell applied step by step.
#[derive(Clone, Debug)]
pub struct Gru<T: Real> {
    /// The cell.
    pub cell: GruCell<T>,
}

impl<T: Real> Gru<T> {
    /// Registers a cell called `name`.
    pub fn new(
        store: &mut ParamStore<T>,
        name: &str,
        input: usize,
        hidden: usize,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        Ok(Self {
            cell: GruCell::new(store, name, input, hidden, rng)?,
        })
    }

    /// Runs over `xs` (one `B × I` Var per step) from `h0`, pushing every hidden state into
    /// `hs` (cleared first; pass the same Vec each step to avoid allocating).
    pub fn forward_seq(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        xs: &[Var],
        h0: Var,
        hs: &mut Vec<Var>,
    ) -> Result<()> {
        if xs.is_empty() {
            return Err(NnError::Empty {
                what: "GRU input sequence",
            });
        }
        hs.clear();
        let mut h = h0;
        for &x in xs {
            h = self.cell.forward(tape, store, x, h)?;
            hs.push(h);
        }
        Ok(())
    }
}
