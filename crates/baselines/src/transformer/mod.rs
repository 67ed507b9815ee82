//! The paper's two Transformer baselines (§5 (c), appendix E.5): the GPT-like
//! [`ArTransformer`] that rolls out on its own predictions, and the direct multi-step
//! [`MultiTransformer`] of Algorithm 1.
//!
//! Both read one token per step, `x_t = [o_t·m_t, m_t, a_t]` (the observation times its
//! observed flag, the flag, the action), embedded by a linear layer plus the sinusoidal
//! positional encoding of Vaswani et al. (2017, §3.5), and end in a Gaussian head (mean, and a
//! variance `softplus + 1e-4` as MTS3's decoder) on every step's row: row `t` predicts
//! `o_{t+1}`. The layers are post-norm as in Algorithm 1 (`x ← LN(x + Attn(x))`,
//! `x ← LN(x + FFN(x))`), built from `mts3-nn`'s [`MultiHeadAttention`] projections, [`Linear`]
//! and [`LayerNorm`] with PyTorch's parameter names. They do not use `mts3-nn`'s
//! `TransformerEncoderBlock` / `TransformerDecoderBlock` because those fix the number of
//! sequences per call at construction and the decoder's cross-attention is never causal; here
//! the batch size is the caller's and every attention is causal (see [`multi`] for why the
//! cross-attention must be).
//!
//! Inside, sequences are batch-major (`B·T` rows, sequence `b` at rows `b·T..(b+1)·T`, as the
//! attention operation wants); [`batch_to_time_major`] turns the last hidden states into the
//! forecaster contract's time-major rows before the head.

pub mod ar;
pub mod multi;

use std::sync::Arc;

use mts3_kernels::Real;
use mts3_nn::layers::{AttentionOp, MultiHeadAttention};
use mts3_nn::{
    BackwardCtx, CustomOp, InGrads, Inputs, LayerNorm, Linear, Outputs, ParamStore, Pool, Tape,
    Tensor, Var,
};
use mts3_train::{ModelError, Result, SeqBatch};
use rand::Rng;

pub use ar::{ArTransformer, ArTransformerConfig, CheckedArTransformerConfig};
pub use multi::{CheckedMultiTransformerConfig, MultiTransformer, MultiTransformerConfig};

/// Largest size any architecture field may take: beyond it a config is a typo, not a model.
pub(crate) const MAX_SIZE: usize = 1_000_000;

pub(crate) fn bad(field: &'static str, reason: impl Into<String>) -> ModelError {
    ModelError::Config {
        field,
        reason: reason.into(),
    }
}

/// Checks that every `(field, value)` is in `1..=MAX_SIZE`.
pub(crate) fn check_sizes(fields: &[(&'static str, usize)]) -> Result<()> {
    for &(field, v) in fields {
        if v == 0 {
            return Err(bad(field, "must be positive"));
        }
        if v > MAX_SIZE {
            return Err(bad(field, format!("{v} exceeds {MAX_SIZE}")));
        }
    }
    Ok(())
}

/// Refuses a Transformer whose layers would not fit in memory: per layer at least four
/// `embed × embed` attention projections and two `embed × ff_hidden` feed-forward matrices, in
/// `f32` with their gradients (8 bytes a parameter), against the machine's memory
/// ([`mts3_train::bounds`]). Each size alone passes `check_sizes` at 10⁶; their products need not.
pub(crate) fn check_memory(embed: usize, layers: usize, ff: usize) -> Result<()> {
    use mts3_train::bounds::{check_bytes, product, sum};
    let per_layer = sum(&[product(&[4, embed, embed]), product(&[2, embed, ff])]);
    let bytes = per_layer.and_then(|p| p.checked_mul(layers as u64)?.checked_mul(8));
    let (field, value) = if ff >= embed {
        ("ff_hidden", ff)
    } else {
        ("embed", embed)
    };
    check_bytes(
        field,
        value,
        &format!("the {layers} layers' parameters and their gradients"),
        bytes,
        mts3_train::bounds::available_memory(),
    )
}

/// Checks that `heads` divides the model width `dim` (each head gets `dim / heads` columns).
pub(crate) fn check_heads(dim: usize, heads: usize) -> Result<()> {
    if dim % heads != 0 {
        return Err(bad(
            "heads",
            format!("{heads} heads do not divide the embedding width {dim}"),
        ));
    }
    Ok(())
}

/// Width of a token `[o·m, m, a]`.
pub(crate) fn token_width(obs_dim: usize, act_dim: usize) -> usize {
    obs_dim + 1 + act_dim
}

/// The tokens `[o_t·m_t, m_t, a_t]` of `batch` (time-major rows `t·B + b`), batch-major:
/// `B·T × (D + 1 + A)`, row `b·T + t`. An unobserved step's observation columns are zero (the
/// value is never read), which is Algorithm 1's `Zeros(O, C)` for a step to be predicted.
pub(crate) fn tokens<T: Real>(batch: &SeqBatch<T>) -> Tensor<T> {
    let (b_len, t_len) = (batch.batch, batch.steps);
    let (d, a) = (batch.obs.cols(), batch.act.cols());
    let w = d + 1 + a;
    let mut x = Tensor::zeros(b_len * t_len, w);
    let xs = x.as_mut_slice();
    for t in 0..t_len {
        for b in 0..b_len {
            let src = t * b_len + b;
            let row = &mut xs[(b * t_len + t) * w..(b * t_len + t + 1) * w];
            if batch.observed[src] {
                row[..d].copy_from_slice(batch.obs.row(src));
                row[d] = T::one();
            }
            row[d + 1..].copy_from_slice(batch.act.row(src));
        }
    }
    x
}

/// The positional encodings of steps `0..steps` for `batch` sequences, batch-major.
pub(crate) fn positions<T: Real>(batch: usize, steps: usize, dim: usize) -> Tensor<T> {
    mts3_nn::layers::sinusoidal_encoding(batch, steps, dim)
}

/// Reorders rows from batch-major (`b·T + t`) to time-major (`t·B + b`): the forecaster
/// contract's layout. Its backward scatters the gradient rows back (a permutation: each input
/// row receives exactly one output row's gradient).
#[derive(Clone, Copy, Debug)]
pub struct BatchToTimeMajor {
    /// Sequences `B`.
    pub batch: usize,
    /// Steps `T`.
    pub steps: usize,
}

impl<T: Real> CustomOp<T> for BatchToTimeMajor {
    fn name(&self) -> &'static str {
        "batch_to_time_major"
    }

    fn arity(&self) -> usize {
        1
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> mts3_nn::Result<()> {
        let x = ins.get(0);
        let (rows, cols) = x.shape();
        if rows != self.batch * self.steps {
            return Err(mts3_nn::NnError::Shape {
                op: "batch_to_time_major",
                detail: format!("{rows} rows for {} × {} steps", self.batch, self.steps),
            });
        }
        let o = out.alloc_uninit(rows, cols);
        let (outs, _) = out.buffers();
        let dst = outs[o].as_mut_slice();
        let src = x.as_slice();
        for b in 0..self.batch {
            for t in 0..self.steps {
                let (i, j) = (b * self.steps + t, t * self.batch + b);
                dst[j * cols..(j + 1) * cols].copy_from_slice(&src[i * cols..(i + 1) * cols]);
            }
        }
        Ok(())
    }

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        g: &mut InGrads<'_, T>,
        _ws: &mut Pool<T>,
    ) -> mts3_nn::Result<()> {
        let (Some(dy), Some(dx)) = (ctx.out_grad(0), g.get_mut(0)) else {
            return Ok(());
        };
        let cols = dy.cols();
        let dys = dy.as_slice();
        for b in 0..self.batch {
            for t in 0..self.steps {
                let (i, j) = (b * self.steps + t, t * self.batch + b);
                for (a, d) in dx[i * cols..(i + 1) * cols]
                    .iter_mut()
                    .zip(&dys[j * cols..(j + 1) * cols])
                {
                    *a += *d;
                }
            }
        }
        Ok(())
    }
}

/// Records [`BatchToTimeMajor`] of `x` (`B·T × d`).
pub fn batch_to_time_major<T: Real>(
    tape: &mut Tape<T>,
    x: Var,
    batch: usize,
    steps: usize,
) -> Result<Var> {
    let op: Arc<dyn CustomOp<T>> = Arc::new(BatchToTimeMajor { batch, steps });
    Ok(tape.custom(&op, &[x])?.get(0))
}

/// Multi-head attention of queries from `x` over keys and values from `memory` for `batch`
/// sequences: `mha`'s projections around a fused [`AttentionOp`] made for this call's batch.
/// `causal` lets query `i` see keys `j ≤ i` only (`x` and `memory` of the same length; the
/// op's causal mask serves cross-attention as well as self-attention).
pub(crate) fn attend<T: Real>(
    tape: &mut Tape<T>,
    store: &ParamStore<T>,
    mha: &MultiHeadAttention<T>,
    x: Var,
    memory: Var,
    batch: usize,
    causal: bool,
) -> Result<Var> {
    let q = mha.q.forward(tape, store, x)?;
    let k = mha.k.forward(tape, store, memory)?;
    let v = mha.v.forward(tape, store, memory)?;
    // The op is two words: made per call, so the caller's batch size need not be fixed.
    let op: Arc<dyn CustomOp<T>> = Arc::new(AttentionOp {
        batch,
        heads: mha.heads,
        causal,
    });
    let a = tape.custom(&op, &[q, k, v])?.get(0);
    Ok(mha.out.forward(tape, store, a)?)
}

/// One post-norm Transformer layer: causal self-attention, optionally a causal cross-attention
/// over an encoder's memory (a decoder layer), and the feed-forward network
/// `FFN(x) = W₂ ReLU(W₁x + b₁) + b₂`, each added to its input and layer-normalised
/// (Algorithm 1, lines 7–8 and 11–13).
#[derive(Clone, Debug)]
pub(crate) struct Layer<T: Real> {
    self_attn: MultiHeadAttention<T>,
    norm_self: LayerNorm,
    cross: Option<(MultiHeadAttention<T>, LayerNorm)>,
    ff1: Linear,
    ff2: Linear,
    norm_ff: LayerNorm,
}

impl<T: Real> Layer<T> {
    /// Registers `"{name}.self_attn"`, (`"{name}.multihead_attn"` when `cross`),
    /// `"{name}.linear1"`, `"{name}.linear2"` and the norms `"{name}.norm1"`… as PyTorch's
    /// `TransformerEncoderLayer` / `TransformerDecoderLayer` name them.
    pub(crate) fn new(
        store: &mut ParamStore<T>,
        name: &str,
        dim: usize,
        heads: usize,
        ff: usize,
        cross: bool,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        // The batch given to MultiHeadAttention only sizes its own fused op, which is not used
        // (see `attend`).
        let self_attn =
            MultiHeadAttention::new(store, &format!("{name}.self_attn"), dim, heads, 1, rng)?;
        let cross_attn = if cross {
            let n = format!("{name}.multihead_attn");
            Some(MultiHeadAttention::new(store, &n, dim, heads, 1, rng)?)
        } else {
            None
        };
        let ff1 = Linear::new(store, &format!("{name}.linear1"), dim, ff, true, rng)?;
        let ff2 = Linear::new(store, &format!("{name}.linear2"), ff, dim, true, rng)?;
        let norm_self = LayerNorm::new(store, &format!("{name}.norm1"), dim, 1e-5)?;
        let cross = match cross_attn {
            Some(mha) => Some((
                mha,
                LayerNorm::new(store, &format!("{name}.norm2"), dim, 1e-5)?,
            )),
            None => None,
        };
        let last = if cross.is_some() { "norm3" } else { "norm2" };
        let norm_ff = LayerNorm::new(store, &format!("{name}.{last}"), dim, 1e-5)?;
        Ok(Self {
            self_attn,
            norm_self,
            cross,
            ff1,
            ff2,
            norm_ff,
        })
    }

    /// The layer over whole sequences `x` (`B·T × dim`, batch-major), with the encoder output
    /// `memory` (`B·T × dim`) for a decoder layer.
    pub(crate) fn forward(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        memory: Option<Var>,
        batch: usize,
    ) -> Result<Var> {
        let a = attend(tape, store, &self.self_attn, x, x, batch, true)?;
        let mut x = self.residual_norm(tape, store, x, a, self.norm_self)?;
        if let Some((mha, norm)) = &self.cross {
            let memory = memory.ok_or_else(|| ModelError::Shape {
                what: "decoder layer",
                detail: "a decoder layer needs the encoder's memory".into(),
            })?;
            let c = attend(tape, store, mha, x, memory, batch, true)?;
            x = self.residual_norm(tape, store, x, c, *norm)?;
        }
        self.feed_forward(tape, store, x)
    }

    /// The layer for steps `t0..t0 + len` of every sequence (`x`: `B·len × dim`,
    /// batch-major within the block), attending over the keys and values of steps `≤ t` kept
    /// in `cache` (this call appends the block's). Values only: for the rollout of
    /// [`ArTransformer`], on a scratch tape.
    pub(crate) fn block(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        cache: &mut KvCache<T>,
        t0: usize,
        len: usize,
    ) -> Result<Var> {
        let mha = &self.self_attn;
        let q = mha.q.forward(tape, store, x)?;
        let k = mha.k.forward(tape, store, x)?;
        let v = mha.v.forward(tape, store, x)?;
        cache.push(
            t0,
            len,
            tape.value(k)?.as_slice(),
            tape.value(v)?.as_slice(),
        );
        let a = cache.attend(tape.value(q)?.as_slice(), t0, len, mha.heads);
        let a = tape.input(&Tensor::new(cache.batch * len, cache.dim, a)?)?;
        let a = mha.out.forward(tape, store, a)?;
        let x = self.residual_norm(tape, store, x, a, self.norm_self)?;
        self.feed_forward(tape, store, x)
    }

    fn residual_norm(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        y: Var,
        norm: LayerNorm,
    ) -> Result<Var> {
        let s = tape.add(x, y)?;
        Ok(norm.forward(tape, store, s)?)
    }

    fn feed_forward(&self, tape: &mut Tape<T>, store: &ParamStore<T>, x: Var) -> Result<Var> {
        let h = self.ff1.forward_relu(tape, store, x)?;
        let f = self.ff2.forward(tape, store, h)?;
        self.residual_norm(tape, store, x, f, self.norm_ff)
    }
}

/// The keys and values of one layer's self-attention for steps `0..len` of `batch` sequences,
/// batch-major (`b·T + t`), filled a block of steps at a time by [`Layer::block`].
#[derive(Debug)]
pub(crate) struct KvCache<T> {
    batch: usize,
    steps: usize,
    dim: usize,
    k: Vec<T>,
    v: Vec<T>,
}

impl<T: Real> KvCache<T> {
    pub(crate) fn new(batch: usize, steps: usize, dim: usize) -> Self {
        Self {
            batch,
            steps,
            dim,
            k: vec![T::zero(); batch * steps * dim],
            v: vec![T::zero(); batch * steps * dim],
        }
    }

    /// Stores the keys and values of steps `t0..t0 + len` (`B·len × dim` each, batch-major).
    fn push(&mut self, t0: usize, len: usize, k: &[T], v: &[T]) {
        let d = self.dim;
        for b in 0..self.batch {
            let dst = (b * self.steps + t0) * d;
            let src = b * len * d;
            self.k[dst..dst + len * d].copy_from_slice(&k[src..src + len * d]);
            self.v[dst..dst + len * d].copy_from_slice(&v[src..src + len * d]);
        }
    }

    /// softmax(q Kᵀ/√d_k) V per head for the queries `q` of steps `t0..t0 + len`
    /// (`B·len × dim`, batch-major), the query of step `t` over the cached keys of steps
    /// `0..=t`: the values of [`AttentionOp`] with its causal mask, read in place from the
    /// cache instead of copying every step's prefix onto a tape.
    fn attend(&self, q: &[T], t0: usize, len: usize, heads: usize) -> Vec<T> {
        use faer::{MatMut, MatRef};
        use mts3_kernels::gemm_mat;
        let (d, dk) = (self.dim, self.dim / heads);
        let keys = t0 + len;
        let scale = T::from_f64(1.0 / (dk as f64).sqrt());
        let mut out = vec![T::zero(); self.batch * len * d];
        let mut p = vec![T::zero(); len * keys];
        for b in 0..self.batch {
            let kv = b * self.steps * d..(b * self.steps + keys) * d;
            let km = MatRef::from_row_major_slice(&self.k[kv.clone()], keys, d);
            let vm = MatRef::from_row_major_slice(&self.v[kv], keys, d);
            let qm = MatRef::from_row_major_slice(&q[b * len * d..(b + 1) * len * d], len, d);
            let mut om =
                MatMut::from_row_major_slice_mut(&mut out[b * len * d..(b + 1) * len * d], len, d);
            for h in 0..heads {
                let (c, kh) = (h * dk, km.submatrix(0, h * dk, keys, dk));
                let pm = MatMut::from_row_major_slice_mut(&mut p, len, keys);
                gemm_mat(
                    pm,
                    false,
                    qm.submatrix(0, c, len, dk),
                    kh.transpose(),
                    scale,
                );
                for (i, row) in p.chunks_exact_mut(keys).enumerate() {
                    let live = t0 + i + 1;
                    let m = row[..live].iter().copied().fold(row[0], T::max);
                    let mut sum = T::zero();
                    for x in &mut row[..live] {
                        *x = (*x - m).exp();
                        sum += *x;
                    }
                    let inv = T::one() / sum;
                    row[..live].iter_mut().for_each(|x| *x *= inv);
                    row[live..].iter_mut().for_each(|x| *x = T::zero());
                }
                gemm_mat(
                    om.as_mut().submatrix_mut(0, c, len, dk),
                    false,
                    MatRef::from_row_major_slice(&p, len, keys),
                    vm.submatrix(0, c, keys, dk),
                    T::one(),
                );
            }
        }
        out
    }
}

/// The Gaussian output of every row: a mean and a variance `softplus(·) + 1e-4`, each a linear
/// map of the row's hidden state (`"{name}.mean"`, `"{name}.var"`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct GaussianHead {
    mean: Linear,
    var: Linear,
}

impl GaussianHead {
    pub(crate) fn new<T: Real>(
        store: &mut ParamStore<T>,
        name: &str,
        dim: usize,
        obs_dim: usize,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        Ok(Self {
            mean: Linear::new(store, &format!("{name}.mean"), dim, obs_dim, true, rng)?,
            var: Linear::new(store, &format!("{name}.var"), dim, obs_dim, true, rng)?,
        })
    }

    /// `(mean, var)` of hidden rows `h`.
    pub(crate) fn forward<T: Real>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        h: Var,
    ) -> Result<(Var, Var)> {
        let mean = self.mean.forward(tape, store, h)?;
        let v = self.var.forward(tape, store, h)?;
        let var = tape.softplus(v, mts3_nn::VAR_FLOOR)?;
        Ok((mean, var))
    }

    /// The mean alone (the rollout of [`ArTransformer`] feeds nothing else back).
    pub(crate) fn mean<T: Real>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        h: Var,
    ) -> Result<Var> {
        Ok(self.mean.forward(tape, store, h)?)
    }
}

/// `embed(x) + PE` for tokens `x` (`B·T × width`, batch-major).
pub(crate) fn embed<T: Real>(
    tape: &mut Tape<T>,
    store: &ParamStore<T>,
    embedding: &Linear,
    x: &Tensor<T>,
    pe: &Tensor<T>,
) -> Result<Var> {
    let x = tape.input(x)?;
    let e = embedding.forward(tape, store, x)?;
    let p = tape.input(pe)?;
    Ok(tape.add(e, p)?)
}

/// Bytes of attention weights recorded for one sequence of `steps` steps: the softmax weights
/// `P` the attention op saves for its backward (`heads · T²` values of 4 bytes per attention;
/// the scores are computed in place), in the capacity the tape's pool allocates them with (up to
/// 1/8 more, [`Pool::capacity_for`]), saturating. Measured: a 2-head, 1-layer AR-Transformer
/// predicting 30 000 steps peaked at 7.24 GB resident and asked the allocator for 7.5 GB at
/// once; this count is 7.5 GB.
pub(crate) fn attention_bytes(steps: usize, heads: usize, attentions: usize) -> u64 {
    let per_attention = steps
        .checked_mul(steps)
        .and_then(|t2| t2.checked_mul(heads))
        .map_or(u64::MAX, |len| Pool::<f32>::capacity_for(len) as u64);
    per_attention
        .saturating_mul(4)
        .saturating_mul(attentions as u64)
}
