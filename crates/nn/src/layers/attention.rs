//! Scaled dot-product attention (Vaswani et al., 2017, eq. 1) with several heads, as one fused
//! tape operation, and the multi-head attention layer built on it.
//!
//! Attention(Q, K, V) = softmax(Q Kᵀ/√d_k + M) V per head, where the mask M is −∞ above the
//! diagonal for causal attention. Sequences are stored batch-major as 2-D tensors: `B·T × d`,
//! rows `b·T..(b+1)·T` are sequence b; head h uses columns `h·d_k..(h+1)·d_k`.

use std::sync::Arc;

use rand::Rng;

use super::Linear;
use crate::custom::{BackwardCtx, CustomOp, InGrads, Inputs, Outputs};
use crate::error::{NnError, Result, shape_err};
use crate::params::ParamStore;
use crate::pool::Pool;
use crate::tape::{Tape, Var};
use mts3_kernels::{Real, gemm_mat};

/// Multi-head scaled dot-product attention as a [`CustomOp`]. Inputs: `Q (B·Tq × d)`,
/// `K (B·Tk × d)`, `V (B·Tk × d)`; output `O (B·Tq × d)`. Saves the attention weights P.
#[derive(Clone, Copy, Debug)]
pub struct AttentionOp {
    /// Number of sequences B.
    pub batch: usize,
    /// Number of heads (must divide d).
    pub heads: usize,
    /// Causal mask: query i attends to keys j ≤ i (self-attention, Tq = Tk).
    pub causal: bool,
}

type M<'a, T> = faer::MatRef<'a, T>;

impl<T: Real> CustomOp<T> for AttentionOp {
    fn name(&self) -> &'static str {
        "attention"
    }

    fn arity(&self) -> usize {
        3
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> Result<()> {
        let (q, k, v) = (ins.get(0), ins.get(1), ins.get(2));
        let (bq, d) = q.shape();
        let b = self.batch;
        if b == 0 || self.heads == 0 || d % self.heads != 0 || bq % b != 0 || k.rows() % b != 0 {
            return Err(shape_err(
                "attention",
                format!("Q {:?} with batch {b}, heads {}", q.shape(), self.heads),
            ));
        }
        if k.cols() != d || v.shape() != k.shape() {
            return Err(shape_err(
                "attention",
                format!("Q {:?}, K {:?}, V {:?}", q.shape(), k.shape(), v.shape()),
            ));
        }
        let (tq, tk) = (bq / b, k.rows() / b);
        if self.causal && tq != tk {
            return Err(shape_err(
                "attention",
                format!("causal mask needs Tq = Tk, got {tq} and {tk}"),
            ));
        }
        let dk = d / self.heads;
        let scale = T::from_f64(1.0 / (dk as f64).sqrt());
        let o = out.alloc(bq, d);
        let p = out.save(b * self.heads * tq, tk);
        let (outs, saved) = out.buffers();
        let (qm, km, vm) = (q.mat(), k.mat(), v.mat());
        let mut om = faer::MatMut::from_row_major_slice_mut(outs[o].as_mut_slice(), bq, d);
        let ps = saved[p].as_mut_slice();
        for bi in 0..b {
            for h in 0..self.heads {
                let qb = qm.submatrix(bi * tq, h * dk, tq, dk);
                let kb = km.submatrix(bi * tk, h * dk, tk, dk);
                let vb = vm.submatrix(bi * tk, h * dk, tk, dk);
                let off = (bi * self.heads + h) * tq * tk;
                let pr = &mut ps[off..off + tq * tk];
                gemm_mat(
                    faer::MatMut::from_row_major_slice_mut(pr, tq, tk),
                    false,
                    qb,
                    kb.transpose(),
                    scale,
                );
                for (i, row) in pr.chunks_exact_mut(tk).enumerate() {
                    // Masked entries get weight exactly 0 (e^{−∞}), written directly.
                    let live = if self.causal { i + 1 } else { tk };
                    let m = row[..live].iter().copied().fold(row[0], T::max);
                    let mut s = T::zero();
                    for x in &mut row[..live] {
                        *x = (*x - m).exp();
                        s += *x;
                    }
                    let inv = T::one() / s;
                    row[..live].iter_mut().for_each(|x| *x *= inv);
                    row[live..].iter_mut().for_each(|x| *x = T::zero());
                }
                let pm = M::from_row_major_slice(pr, tq, tk);
                gemm_mat(
                    om.as_mut().submatrix_mut(bi * tq, h * dk, tq, dk),
                    false,
                    pm,
                    vb,
                    T::one(),
                );
            }
        }
        Ok(())
    }

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        g: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> Result<()> {
        let Some(dout) = ctx.out_grad(0) else {
            return Ok(());
        };
        let (q, k, v) = (ctx.input(0), ctx.input(1), ctx.input(2));
        let (bq, d) = q.shape();
        let b = self.batch;
        let (tq, tk) = (bq / b, k.rows() / b);
        let dk = d / self.heads;
        let scale = T::from_f64(1.0 / (dk as f64).sqrt());
        let ps = ctx.saved(0).as_slice();
        let (qm, km, vm, dom) = (q.mat(), k.mat(), v.mat(), dout.mat());
        let mut ds = ws.take(tq * tk);
        // Gradients of the three inputs are computed one after another: each needs dS.
        for bi in 0..b {
            for h in 0..self.heads {
                let off = (bi * self.heads + h) * tq * tk;
                let pm = M::from_row_major_slice(&ps[off..off + tq * tk], tq, tk);
                let dob = dom.submatrix(bi * tq, h * dk, tq, dk);
                let vb = vm.submatrix(bi * tk, h * dk, tk, dk);
                // dV = Pᵀ dO
                if let Some(dv) = g.get_mut(2) {
                    let dvm = faer::MatMut::from_row_major_slice_mut(dv, k.rows(), d);
                    gemm_mat(
                        dvm.submatrix_mut(bi * tk, h * dk, tk, dk),
                        true,
                        pm.transpose(),
                        dob,
                        T::one(),
                    );
                }
                if !g.needs(0) && !g.needs(1) {
                    continue;
                }
                // dP = dO Vᵀ, then dS = P ⊙ (dP − rowsum(dP ⊙ P)) (softmax backward).
                gemm_mat(
                    faer::MatMut::from_row_major_slice_mut(&mut ds, tq, tk),
                    false,
                    dob,
                    vb.transpose(),
                    T::one(),
                );
                let pr = &ps[off..off + tq * tk];
                for (dsr, prr) in ds.chunks_exact_mut(tk).zip(pr.chunks_exact(tk)) {
                    let dot = dsr.iter().zip(prr).map(|(a, p)| *a * *p).sum::<T>();
                    for (a, p) in dsr.iter_mut().zip(prr) {
                        *a = *p * (*a - dot);
                    }
                }
                let dsm = M::from_row_major_slice(&ds, tq, tk);
                if let Some(dq) = g.get_mut(0) {
                    let kb = km.submatrix(bi * tk, h * dk, tk, dk);
                    let dqm = faer::MatMut::from_row_major_slice_mut(dq, bq, d);
                    gemm_mat(
                        dqm.submatrix_mut(bi * tq, h * dk, tq, dk),
                        true,
                        dsm,
                        kb,
                        scale,
                    );
                }
                if let Some(dkk) = g.get_mut(1) {
                    let qb = qm.submatrix(bi * tq, h * dk, tq, dk);
                    let dkm = faer::MatMut::from_row_major_slice_mut(dkk, k.rows(), d);
                    gemm_mat(
                        dkm.submatrix_mut(bi * tk, h * dk, tk, dk),
                        true,
                        dsm.transpose(),
                        qb,
                        scale,
                    );
                }
            }
        }
        ws.give(ds);
        Ok(())
    }
}

/// Multi-head attention with input projections W_q, W_k, W_v and output projection W_o
/// (`"{name}.q"`, `.k`, `.v`, `.out`, Linear layers with bias, as `nn.MultiheadAttention`).
#[derive(Clone)]
pub struct MultiHeadAttention<T: Real> {
    /// Query projection.
    pub q: Linear,
    /// Key projection.
    pub k: Linear,
    /// Value projection.
    pub v: Linear,
    /// Output projection.
    pub out: Linear,
    /// Number of heads.
    pub heads: usize,
    ops: [Arc<dyn CustomOp<T>>; 2],
    batch: usize,
}

impl<T: Real> std::fmt::Debug for MultiHeadAttention<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MultiHeadAttention")
            .field("dim", &self.q.in_dim)
            .field("heads", &self.heads)
            .finish()
    }
}

impl<T: Real> MultiHeadAttention<T> {
    /// Registers the projections for model width `dim`, `heads` heads (dividing `dim`) and
    /// `batch` sequences per call.
    pub fn new(
        store: &mut ParamStore<T>,
        name: &str,
        dim: usize,
        heads: usize,
        batch: usize,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        if heads == 0 || dim % heads != 0 || batch == 0 {
            return Err(NnError::InvalidHyper {
                name: "attention",
                reason: format!("dim {dim}, heads {heads}, batch {batch}"),
            });
        }
        let q = Linear::new(store, &format!("{name}.q"), dim, dim, true, rng)?;
        let k = Linear::new(store, &format!("{name}.k"), dim, dim, true, rng)?;
        let v = Linear::new(store, &format!("{name}.v"), dim, dim, true, rng)?;
        let out = Linear::new(store, &format!("{name}.out"), dim, dim, true, rng)?;
        let ops: [Arc<dyn CustomOp<T>>; 2] = [
            Arc::new(AttentionOp {
                batch,
                heads,
                causal: false,
            }),
            Arc::new(AttentionOp {
                batch,
                heads,
                causal: true,
            }),
        ];
        Ok(Self {
            q,
            k,
            v,
            out,
            heads,
            ops,
            batch,
        })
    }

    /// Sequences per call.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Attention of queries from `x` (`B·Tq × d`) over keys and values from `memory`
    /// (`B·Tk × d`); pass `memory = x` for self-attention. `causal` masks future keys.
    pub fn forward(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        memory: Var,
        causal: bool,
    ) -> Result<Var> {
        let q = self.q.forward(tape, store, x)?;
        let k = self.k.forward(tape, store, memory)?;
        let v = self.v.forward(tape, store, memory)?;
        let a = tape
            .custom(&self.ops[usize::from(causal)], &[q, k, v])?
            .get(0);
        self.out.forward(tape, store, a)
    }
}
