//! The parameters of the fast level and of each slow level (docs/math.md §7–§9), built of the shared
//! blocks of `mts3_nn::blocks` (the Gaussian encoders, the control model, the decoder).

use mts3_nn::{ControlModel, Decoder, GaussianEncoder, ParamId};

/// Which rows the observation encoders run on (the fast `w`, `r` and every slow level's
/// `β`, `ν`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Encodings {
    /// Every step: the [`Trace`] API, so that an unobserved step's encoding can be inspected
    /// (the parity test compares them with the public code's).
    Every,
    /// The observed steps only, zero elsewhere: training and prediction
    /// ([`Forecaster`](mts3_train::Forecaster)), where nothing reads the others.
    Observed,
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
