//! The streaming filter's network layers (SPEC §1, §3–4): `Linear` layers and Gaussian encoders
//! packed for batch-1 products, and their kernels. Written so the compiler vectorises them
//! (slice zips of equal length), all `#[inline(always)]`, so that the AVX2 and AVX-512 copies of
//! the step (`isa.rs`) compile them wide. The Gaussian algebra of the step is not here: it is
//! `mts3-belief`'s row kernels.

use mts3_nn::{Float, Linear, ParamId, ParamStore};

use crate::error::{Result, SsmError};
use crate::model::GaussianEncoder;

/// Softplus floor of every variance head (SPEC §1), as in the batch path.
pub(super) const VAR_FLOOR: f32 = 1e-4;

/// Layers with at least this many outputs are stored input-major (one output row per input,
/// accumulated `y += x_i · row_i`); narrower ones (the decoders' `D` outputs) output-major, as
/// dot products.
const ROW_MIN: usize = 8;

pub(super) fn value(store: &ParamStore<f32>, id: ParamId) -> Result<&[f32]> {
    Ok(store.value(id)?.as_slice())
}

/// ELU + 1, the positivity transform of the process noise (SPEC §1).
pub(super) fn elu1(v: f32) -> f32 {
    if v > 0.0 { v + 1.0 } else { Float::exp(v) }
}

// Kernels: batch-1 products.

/// `y += x0·r0 + x1·r1 + x2·r2 + x3·r3`: four rows per pass over `y`, a quarter of the loads
/// and stores of `y` of one row at a time.
#[inline(always)]
fn add_rows4(y: &mut [f32], x: [f32; 4], r: [&[f32]; 4]) {
    for ((((yj, a), b), c), d) in y.iter_mut().zip(r[0]).zip(r[1]).zip(r[2]).zip(r[3]) {
        *yj += (x[0] * a + x[1] * b) + (x[2] * c + x[3] * d);
    }
}

#[inline(always)]
fn add_row(y: &mut [f32], x: f32, r: &[f32]) {
    for (yj, a) in y.iter_mut().zip(r) {
        *yj += x * a;
    }
}

/// `y += Σ_i x_i · w[i, ..]` for an input-major `w` (`len(x) × len(y)`), skipping the inputs
/// that are exactly zero (after a ReLU, about half). The non-zero inputs are first listed
/// without branches (`idx`), so the skip costs no mispredicted branches.
#[inline(always)]
fn add_rows_sparse(w: &[f32], x: &[f32], idx: &mut [u32], y: &mut [f32]) {
    let out = y.len();
    let mut n = 0;
    for (i, &v) in x.iter().enumerate() {
        idx[n] = i as u32;
        n += usize::from(v != 0.0);
    }
    let row = |i: u32| &w[i as usize * out..(i as usize + 1) * out];
    let mut quads = idx[..n].chunks_exact(4);
    for q in &mut quads {
        let x4 = [
            x[q[0] as usize],
            x[q[1] as usize],
            x[q[2] as usize],
            x[q[3] as usize],
        ];
        add_rows4(y, x4, [row(q[0]), row(q[1]), row(q[2]), row(q[3])]);
    }
    for &i in quads.remainder() {
        add_row(y, x[i as usize], row(i));
    }
}

/// `y += Σ_i x_i · w[i, ..]` for dense inputs (no zeros to skip), four rows per pass.
#[inline(always)]
fn add_rows_dense(w: &[f32], x: &[f32], y: &mut [f32]) {
    let out = y.len();
    let mut quads = w.chunks_exact(4 * out).zip(x.chunks_exact(4));
    for (r, x4) in &mut quads {
        let (r0, rest) = r.split_at(out);
        let (r1, rest) = rest.split_at(out);
        let (r2, r3) = rest.split_at(out);
        add_rows4(y, [x4[0], x4[1], x4[2], x4[3]], [r0, r1, r2, r3]);
    }
    let done = x.len() / 4 * 4;
    for (i, &xi) in x.iter().enumerate().skip(done) {
        add_row(y, xi, &w[i * out..(i + 1) * out]);
    }
}

/// Dot product with eight partial sums (vectorises; the order differs from a plain sum only by
/// rounding).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7])) + tail
}

#[inline(always)]
pub(super) fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

#[inline(always)]
pub(super) fn softplus_floor(x: &mut [f32]) {
    for v in x {
        *v = mts3_nn::fastmath::softplus_f32(*v) + VAR_FLOOR;
    }
}

// ---------------------------------------------------------------------------------------------
// Packed layers.

/// A `Linear` layer packed for batch-1 products: `y = W x + b`.
#[derive(Debug, Clone)]
pub(super) struct Dense {
    input: usize,
    pub(super) output: usize,
    /// Input-major (`input × output`) when `output ≥ ROW_MIN`, else PyTorch's output-major.
    w: Vec<f32>,
    b: Vec<f32>,
    /// The input comes out of a ReLU: list and skip its zeros.
    sparse: bool,
}

impl Dense {
    /// Packs `heads` (same input size) as one layer whose outputs are theirs, concatenated.
    fn stack(store: &ParamStore<f32>, heads: &[&Linear], sparse: bool) -> Result<Self> {
        let input = heads[0].in_dim;
        let output: usize = heads.iter().map(|l| l.out_dim).sum();
        let (mut rows, mut b) = (
            Vec::with_capacity(input * output),
            Vec::with_capacity(output),
        );
        for l in heads {
            if l.in_dim != input {
                return Err(SsmError::Weights(format!(
                    "stacked heads with inputs {} and {input}",
                    l.in_dim
                )));
            }
            let w = value(store, l.weight)?;
            if w.len() != l.in_dim * l.out_dim {
                return Err(SsmError::Weights(format!(
                    "linear weight of {} values for {}×{}",
                    w.len(),
                    l.out_dim,
                    l.in_dim
                )));
            }
            rows.extend_from_slice(w);
            match l.bias {
                Some(id) => b.extend_from_slice(value(store, id)?),
                None => b.extend(std::iter::repeat_n(0.0, l.out_dim)),
            }
        }
        let w = if output >= ROW_MIN {
            let mut t = vec![0.0; input * output];
            for o in 0..output {
                for i in 0..input {
                    t[i * output + o] = rows[o * input + i];
                }
            }
            t
        } else {
            rows
        };
        Ok(Self {
            input,
            output,
            w,
            b,
            sparse,
        })
    }

    pub(super) fn new(store: &ParamStore<f32>, l: &Linear, sparse: bool) -> Result<Self> {
        Self::stack(store, &[l], sparse)
    }

    pub(super) fn macs(&self) -> usize {
        self.input * self.output
    }

    #[inline(always)]
    pub(super) fn forward(&self, x: &[f32], idx: &mut [u32], y: &mut [f32]) {
        let (x, y) = (&x[..self.input], &mut y[..self.output]);
        y.copy_from_slice(&self.b);
        if self.output < ROW_MIN {
            for (yo, w) in y.iter_mut().zip(self.w.chunks_exact(self.input)) {
                *yo += dot(w, x);
            }
        } else if self.sparse {
            add_rows_sparse(&self.w, x, idx, y);
        } else {
            add_rows_dense(&self.w, x, y);
        }
    }
}

/// A Gaussian encoder (SPEC §3–4): hidden ReLU layer, then the mean and variance heads as one
/// stacked layer; `y = [mean | softplus(v) + 1e-4]`.
#[derive(Debug, Clone)]
pub(super) struct Encoder {
    hidden: Dense,
    heads: Dense,
    out: usize,
}

impl Encoder {
    pub(super) fn new(store: &ParamStore<f32>, e: &GaussianEncoder) -> Result<Self> {
        Ok(Self {
            hidden: Dense::new(store, &e.hidden, false)?,
            heads: Dense::stack(store, &[&e.mean, &e.var], true)?,
            out: e.mean.out_dim,
        })
    }

    pub(super) fn macs(&self) -> usize {
        self.hidden.macs() + self.heads.macs()
    }

    #[inline(always)]
    pub(super) fn forward(&self, x: &[f32], h: &mut [f32], idx: &mut [u32], y: &mut [f32]) {
        let h = &mut h[..self.hidden.output];
        self.hidden.forward(x, idx, h);
        relu(h);
        self.heads.forward(h, idx, y);
        softplus_floor(&mut y[self.out..2 * self.out]);
    }
}
