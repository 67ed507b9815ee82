//! The streaming filter's network layers (docs/math.md §1, §7–§8): `Linear` layers and Gaussian encoders
//! packed for batch-1 products (`mts3-belief`'s [`RowProduct`]), all `#[inline(always)]`, so
//! that each instruction set's copy of the step (`isa.rs`) compiles them with its features.
//! Their multiply–adds are fused ([`RowProduct::apply_fused`]) in every copy, the portable one
//! included (the FMA rule of `mts3_kernels::simd`). The Gaussian algebra of the step is not
//! here: it is `mts3-belief`'s row kernels.

use faer::Accum;
use mts3_belief::RowProduct;
use mts3_kernels::Real;
use mts3_nn::{GaussianEncoder, Linear, ParamId, ParamStore};

use mts3_train::{ModelError, Result};

/// Softplus floor of every variance head (docs/math.md §1), as in the batch path.
/// [`mts3_nn::VAR_FLOOR`] in the step's precision.
pub(super) const VAR_FLOOR: f32 = mts3_nn::VAR_FLOOR as f32;

pub(super) fn value(store: &ParamStore<f32>, id: ParamId) -> Result<&[f32]> {
    Ok(store.value(id)?.as_slice())
}

/// ELU + 1, the positivity transform of the process noise (docs/math.md §1).
pub(super) fn elu1(v: f32) -> f32 {
    if v > 0.0 { v + 1.0 } else { Real::exp(v) }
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
        *v = mts3_kernels::fastmath::softplus_f32(*v) + VAR_FLOOR;
    }
}

// ---------------------------------------------------------------------------------------------
// Packed layers.

/// A `Linear` layer packed for batch-1 products: `y = W x + b`, a [`RowProduct`].
#[derive(Debug, Clone)]
pub(super) struct Dense {
    w: RowProduct<f32>,
    pub(super) output: usize,
    /// The input comes out of a ReLU: list and skip its zeros.
    sparse: bool,
}

impl Dense {
    /// Packs `heads` (same input size) as one layer whose outputs are theirs, concatenated.
    fn stack(store: &ParamStore<f32>, heads: &[&Linear], sparse: bool) -> Result<Self> {
        let input = heads[0].in_dim;
        let output: usize = heads.iter().map(|l| l.out_dim).sum();
        // PyTorch's output-major rows of all heads, `output × input`.
        let (mut rows, mut b) = (
            Vec::with_capacity(input * output),
            Vec::with_capacity(output),
        );
        for l in heads {
            if l.in_dim != input {
                return Err(ModelError::Weights(format!(
                    "stacked heads with inputs {} and {input}",
                    l.in_dim
                )));
            }
            let w = value(store, l.weight)?;
            if w.len() != l.in_dim * l.out_dim {
                return Err(ModelError::Weights(format!(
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
        Ok(Self {
            w: RowProduct::from_output_major(&rows, input, output)?.with_bias(&b)?,
            output,
            sparse,
        })
    }

    pub(super) fn new(store: &ParamStore<f32>, l: &Linear, sparse: bool) -> Result<Self> {
        Self::stack(store, &[l], sparse)
    }

    pub(super) fn macs(&self) -> usize {
        self.w.macs()
    }

    #[inline(always)]
    pub(super) fn forward(&self, x: &[f32], idx: &mut [u32], y: &mut [f32]) {
        let x = &x[..self.w.input()];
        let nz = self.sparse.then(|| {
            let n = RowProduct::nonzeros(x, idx);
            &idx[..n]
        });
        self.w
            .apply_fused(x, nz, &mut y[..self.output], Accum::Replace);
    }
}

/// A Gaussian encoder (docs/math.md §7–§8): hidden ReLU layer, then the mean and variance heads as one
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
