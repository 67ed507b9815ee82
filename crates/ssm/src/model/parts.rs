//! The model's building blocks (docs/math.md §7–§9): the Gaussian encoders, the control model, the
//! decoder, and the parameters of the fast level and of each slow level.

use mts3_nn::{LayerNorm, Linear, ParamId, ParamStore, RowIndex, Tape, Var};
use rand_chacha::ChaCha8Rng;

use crate::error::Result;
use crate::scalar::Scalar;

/// Softplus floor of every variance head (docs/math.md (M4)).
pub(super) const VAR_FLOOR: f64 = 1e-4;

/// Linear → ReLU → two heads: a mean and a variance (`softplus + 1e-4`).
#[derive(Debug, Clone)]
pub struct GaussianEncoder {
    /// Hidden layer.
    pub hidden: Linear,
    /// Mean head.
    pub mean: Linear,
    /// Variance head (before softplus).
    pub var: Linear,
}

impl GaussianEncoder {
    pub(super) fn new<T: Scalar>(
        store: &mut ParamStore<T>,
        name: &str,
        (input, hidden, out): (usize, usize, usize),
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        Ok(Self {
            hidden: Linear::new(store, &format!("{name}.hidden"), input, hidden, true, rng)?,
            mean: Linear::new(store, &format!("{name}.mean"), hidden, out, true, rng)?,
            var: Linear::new(store, &format!("{name}.var"), hidden, out, true, rng)?,
        })
    }

    /// `(mean, variance)` of `x` (`N × input`).
    pub fn forward<T: Scalar>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
    ) -> Result<(Var, Var)> {
        // Linear + ReLU as one op: one pass over the hidden layer instead of three.
        let h = self.hidden.forward_relu(tape, store, x)?;
        let mean = self.mean.forward(tape, store, h)?;
        let v = self.var.forward(tape, store, h)?;
        let var = tape.softplus(v, VAR_FLOOR)?;
        Ok((mean, var))
    }

    /// [`forward`](Self::forward) on the rows `rows` of `x` only, the other rows of both outputs
    /// zero (`None`: every row). The observation updates read an encoding only where the step
    /// is observed (`mts3_belief::observation_update`, `set_update`), so the filters' results
    /// are the same; the encoder's work shrinks by the fraction of missing steps.
    pub(super) fn forward_rows<T: Scalar>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        rows: Option<&RowIndex>,
    ) -> Result<(Var, Var)> {
        let Some(rows) = rows else {
            return self.forward(tape, store, x);
        };
        let x = tape.gather_rows(x, rows)?;
        let (mean, var) = self.forward(tape, store, x)?;
        Ok((
            tape.scatter_rows(mean, rows)?,
            tape.scatter_rows(var, rows)?,
        ))
    }
}

/// Which rows the observation encoders run on (the fast `w`, `r` and every slow level's
/// `β`, `ν`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Encodings {
    /// Every step: the [`Trace`] API, so that an unobserved step's encoding can be inspected
    /// (the parity test compares them with the public code's).
    Every,
    /// The observed steps only, zero elsewhere: training and prediction
    /// ([`Forecaster`](crate::Forecaster)), where nothing reads the others.
    Observed,
}

/// The control model `b(a)`: Linear → ReLU (→ LayerNorm, public code) → Linear, deterministic.
#[derive(Debug, Clone)]
pub struct ControlModel {
    /// Hidden layer.
    pub hidden: Linear,
    /// Optional LayerNorm after the ReLU (compat).
    pub norm: Option<LayerNorm>,
    /// Output layer (`2m`).
    pub out: Linear,
}

/// Decoder of the prior: mean MLP on `μ⁻` and variance MLP on `[σu, σl, σs]⁻` (docs/math.md (M24)).
#[derive(Debug, Clone)]
pub struct Decoder {
    /// Mean hidden layer (`2m → hidden`).
    pub mean_hidden: Linear,
    /// Mean output (`hidden → D`).
    pub mean_out: Linear,
    /// Variance hidden layer (`3m → hidden`).
    pub var_hidden: Linear,
    /// Variance output (`hidden → D`, softplus + 1e-4).
    pub var_out: Linear,
}

/// The fast time scale (level 0).
#[derive(Debug, Clone)]
pub struct FastLevel {
    /// Observation encoder `(w, r) = enc(o)`.
    pub encoder: GaussianEncoder,
    /// Control model.
    pub control: ControlModel,
    /// Transition `A` (`2m × 2m`).
    pub a: ParamId,
    /// Task coupling `C` (absent in a one-level model).
    pub c: Option<ParamId>,
    /// Process noise parameter θ (`1 × 2m`), `Q = elu(θ) + 1`.
    pub noise: ParamId,
    /// Decoder.
    pub decoder: Decoder,
}

/// A slow level `i ≥ 1` with window `stride`.
#[derive(Debug, Clone)]
pub struct SlowLevel {
    /// Window length in base steps.
    pub stride: usize,
    /// Abstract-observation encoder on `[o, τ]`.
    pub obs_encoder: GaussianEncoder,
    /// Abstract-action encoder on `[a, τ]` (absent without action abstraction).
    pub act_encoder: Option<GaussianEncoder>,
    /// Task transition `X`.
    pub x: ParamId,
    /// Abstract-action matrix `Y` (absent without action abstraction).
    pub y: Option<ParamId>,
    /// Coupling to the level above (absent at the top).
    pub c: Option<ParamId>,
    /// Process noise parameter θ_s (`1 × 2m`).
    pub noise: ParamId,
}
