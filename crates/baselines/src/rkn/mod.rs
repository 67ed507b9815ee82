//! The Recurrent Kalman Network baseline (Becker et al., ICML 2019; the MTS3 paper's §5
//! "Baseline Dynamics Models", kind `"rkn"`), action-conditional as in the paper's comparison.
//!
//! The latent state `z = [u; l]` (`2m`) carries MTS3's factorized belief (mean `2m`, covariance
//! the three diagonals `σu, σl, σs`, docs/math.md §1). Per step `t`:
//!
//! 1. **Observation update** (docs/math.md (M7), `mts3_belief::observation_update`) with the encoder's
//!    `(w_t, r_t)` — the same encoder as MTS3's fast level (one hidden layer of 120 ReLU units,
//!    linear mean head, `softplus + 1e-4` variance head). A step whose flag is clear skips the
//!    update (prior = posterior), as in MTS3's fast filter.
//! 2. **Locally linear transition** (RKN §3.2): `K` basis matrices `A⁽ᵏ⁾` (`2m × 2m`, MTS3's
//!    four-block form, each initialised as MTS3's `A`, `[[I, 0.2I], [−0.2I, I]]`, plus a uniform
//!    ±0.01 perturbation drawn from the seed so that the bases are not identical), mixed by
//!    `α_t = softmax(W μ⁺_t + b)` of the posterior mean (no hidden layer, as the paper's tables
//!    say): `A_t = Σ_k α_tk A⁽ᵏ⁾`, `μ⁻ = A_t μ⁺ + b(a_t)`, `Σ⁻ = fact(A_t, Σ⁺) + Q`
//!    (`mts3_belief::mixed_transition_predict`), with MTS3's control model `b(a)` (120 ReLU,
//!    linear) and a learned diagonal `Q = elu(θ) + 1` (initially 0.1) as MTS3's fast level.
//! 3. **Decoder** as MTS3's: mean MLP on `μ⁻`, variance MLP on `[σu, σl, σs]⁻` (120 ReLU each,
//!    variance `softplus + 1e-4`). Row `t` decodes the prior of step `t + 1`, the prediction of
//!    `o_{t+1}`; it depends on the observations of steps `≤ t` whose flag is set and on the
//!    actions of steps `≤ t` only.
//!
//! The whole recurrence is one tape operation ([`RknFilter`]) whose backward runs the reverse
//! recurrence from `mts3-belief`'s adjoints; back-propagation runs through the whole sequence.
//! HiP-RSSM ([`HipRssm`]) is this model with a task term added to every predict.

mod hip;
mod op;

pub use hip::{CheckedHipRssmConfig, HipRssm, HipRssmConfig, HipTaskOp};
pub use op::{RknFilter, RknIn, RknOut};

use std::sync::Arc;

use mts3_kernels::Real;
use mts3_nn::{ControlModel, Decoder, GaussianEncoder};
use mts3_nn::{CustomOp, Linear, ParamId, ParamStore, Tape, Tensor, Var};
use mts3_train::rollout::{Divergence, ROLLOUT_MEAN_BOUND, ROLLOUT_VAR_BOUND, check_rollout};
use mts3_train::{Forecaster, ModelError, Result, SeqBatch};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::window::{Window, check_steps};

/// Largest accepted size of any width (a typo guard, not a model limit).
const MAX_SIZE: usize = 1_000_000;

/// The RKN's hyperparameters; `Default` is the paper's appendix E (Half-Cheetah column): latent
/// observation 15 (state 30), 32 bases, encoder / control / decoder widths 120.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RknConfig {
    /// Observation channels `D`.
    pub obs_dim: usize,
    /// Action channels `A`.
    pub act_dim: usize,
    /// The window `H` of the imputation masks and the evaluation context.
    pub window: usize,
    /// Latent observation size `m`; the state has `2m` entries (paper: "latent observation
    /// dimension" 15 or 30, "latent state dimension" 30 or 60).
    pub latent: usize,
    /// Number of basis transitions `K` (paper 32 or 15).
    pub bases: usize,
    /// Hidden width of the observation encoder (paper 120).
    pub encoder_hidden: usize,
    /// Hidden width of the control model `b(a)` (paper 120).
    pub control_hidden: usize,
    /// Hidden width of the decoder's two MLPs (paper 120).
    pub decoder_hidden: usize,
    /// Initial variances `σu = σl` of the first belief (MTS3's 10; `σs = 0`).
    pub initial_variance: f64,
    /// Initial process noise `Q` after `elu + 1` (MTS3's 0.1).
    pub noise_init: f64,
    /// Keep every basis transition of spectral norm at most
    /// [`STABLE_RADIUS`](mts3_belief::STABLE_RADIUS) `< 1` (not in the paper; `false` here, the
    /// paper's RKN, while a run's config defaults to `true`), after initialisation and after
    /// every optimiser step (a projection outside the gradient). Every mixture `A_t` is then
    /// contractive, its mean map and its factorized covariance map alike, so an open loop under
    /// bounded inputs is bounded for any horizon (docs/math.md (M42a)). Always written; a file
    /// without it (written before it existed) means `false`.
    pub stable_transitions: bool,
}

impl Default for RknConfig {
    fn default() -> Self {
        Self {
            obs_dim: 0,
            act_dim: 0,
            window: 30,
            latent: 15,
            bases: 32,
            encoder_hidden: 120,
            control_hidden: 120,
            decoder_hidden: 120,
            initial_variance: 10.0,
            noise_init: 0.1,
            stable_transitions: false,
        }
    }
}

/// The paper's per-dataset values for RKN and HiP-RSSM (appendix E tables): dataset, latent
/// observation size `m`, number of bases `K`, learning rate.
const PAPER: &[(&str, usize, usize, f64)] = &[
    ("half-cheetah", 15, 32, 1e-3),
    ("franka-kitchen", 30, 15, 9e-4),
    ("maze2d", 30, 15, 9e-4),
    ("panda", 15, 32, 9e-4),
    ("hydraulic", 15, 15, 8e-4),
    ("mobile-robot", 30, 15, 8e-4),
];

/// The learning rate of the paper's tables for RKN and HiP-RSSM on dataset `name` (the
/// trainer's `TrainConfig::lr`), or `None` for a dataset the tables do not list.
pub fn paper_lr(name: &str) -> Option<f64> {
    PAPER.iter().find(|r| r.0 == name).map(|r| r.3)
}

pub(crate) fn bad(field: &'static str, reason: impl Into<String>) -> ModelError {
    ModelError::Config {
        field,
        reason: reason.into(),
    }
}

pub(crate) fn check_size(field: &'static str, v: usize) -> Result<()> {
    if v == 0 {
        return Err(bad(field, "must be positive"));
    }
    if v > MAX_SIZE {
        return Err(bad(field, format!("{v} exceeds {MAX_SIZE}")));
    }
    Ok(())
}

pub(crate) fn check_positive_f64(field: &'static str, v: f64) -> Result<()> {
    if !(v.is_finite() && v > 0.0) {
        return Err(bad(field, "must be finite and positive"));
    }
    Ok(())
}

/// Refuses a basis that would not fit in memory: `bases` transitions of `2m × 2m`, in `f32`
/// with their gradients (8 bytes a value), against the machine's memory ([`mts3_train::bounds`]).
/// `latent` and `bases` pass [`check_size`] one by one at 10⁶; `K · 4m²` need not.
pub(crate) fn check_basis_memory(latent: usize, bases: usize) -> Result<()> {
    use mts3_train::bounds::{check_bytes, product};
    let (field, value) = if bases as u128 > (latent as u128).pow(2) {
        ("bases", bases)
    } else {
        ("latent", latent)
    };
    check_bytes(
        field,
        value,
        &format!(
            "{bases} basis transitions of {0} × {0} and their gradients",
            2 * latent as u128
        ),
        product(&[bases, latent, latent, 4, 8]),
        mts3_train::bounds::available_memory(),
    )
}

impl RknConfig {
    /// The paper's values for dataset `name` (latent size and bases from appendix E, the window
    /// `H` of `mts3_train::preset`), with `obs_dim = act_dim = 0` to fill in; `None` for a dataset
    /// the tables do not list. The learning rate is [`paper_lr`].
    pub fn for_dataset(name: &str) -> Option<Self> {
        let &(_, latent, bases, _) = PAPER.iter().find(|r| r.0 == name)?;
        let window = mts3_train::preset(name).ok()?.window;
        Some(Self {
            window,
            latent,
            bases,
            ..Self::default()
        })
    }

    /// Validates every field once.
    ///
    /// # Errors
    /// [`ModelError::Config`] naming the field: a zero or absurd (> 10⁶) size, a non-positive or
    /// non-finite variance.
    pub fn check(self) -> Result<CheckedRknConfig> {
        for (field, v) in [
            ("obs_dim", self.obs_dim),
            ("act_dim", self.act_dim),
            ("window", self.window),
            ("latent", self.latent),
            ("bases", self.bases),
            ("encoder_hidden", self.encoder_hidden),
            ("control_hidden", self.control_hidden),
            ("decoder_hidden", self.decoder_hidden),
        ] {
            check_size(field, v)?;
        }
        check_positive_f64("initial_variance", self.initial_variance)?;
        check_positive_f64("noise_init", self.noise_init)?;
        Window::new(self.window, "window")?;
        check_basis_memory(self.latent, self.bases)?;
        Ok(CheckedRknConfig(self))
    }
}

/// An [`RknConfig`] whose values have been checked.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedRknConfig(RknConfig);

impl std::ops::Deref for CheckedRknConfig {
    type Target = RknConfig;
    fn deref(&self) -> &RknConfig {
        &self.0
    }
}

impl CheckedRknConfig {
    /// The unchecked config (e.g. to save it).
    pub fn as_config(&self) -> &RknConfig {
        &self.0
    }
}

/// The parameters shared by RKN and HiP-RSSM: encoder, control model, basis, coefficient net,
/// process noise, decoder. Names start with `prefix` (`"rkn"` or `"hip_rssm"`).
#[derive(Debug, Clone)]
pub struct RknParts {
    /// Observation encoder `(w, r) = enc(o)`.
    pub encoder: GaussianEncoder,
    /// Control model `b(a)`.
    pub control: ControlModel,
    /// Basis transitions, `K × 4m²`.
    pub basis: ParamId,
    /// Coefficient net `α = softmax(W μ⁺ + b)`, `2m → K`.
    pub coef: Linear,
    /// Process noise parameter θ (`1 × 2m`), `Q = elu(θ) + 1`.
    pub noise: ParamId,
    /// Decoder.
    pub decoder: Decoder,
}

fn linear<T: Real>(
    s: &mut ParamStore<T>,
    name: String,
    (i, o): (usize, usize),
    rng: &mut ChaCha8Rng,
) -> Result<Linear> {
    Ok(Linear::new(s, &name, i, o, true, rng)?)
}

impl RknParts {
    /// Rescales every basis transition of `store` whose spectral norm exceeds
    /// [`STABLE_RADIUS`](mts3_belief::STABLE_RADIUS) to it (`stable_transitions`).
    ///
    /// # Errors
    /// [`ModelError::Belief`] for a basis with a non-finite entry; a store of another model.
    pub fn limit_bases<T: Real>(&self, store: &mut ParamStore<T>) -> Result<()> {
        let basis = store.value_mut(self.basis)?;
        let n2 = (basis.cols() as f64).sqrt().round() as usize;
        for k in 0..basis.rows() {
            let a = &mut basis.as_mut_slice()[k * n2 * n2..(k + 1) * n2 * n2];
            mts3_belief::limit_spectral_norm(a, n2, mts3_belief::STABLE_RADIUS)?;
        }
        Ok(())
    }

    /// Registers the parameters in `store` (names `"{prefix}.…"`), drawing from `rng`.
    pub(crate) fn new<T: Real>(
        store: &mut ParamStore<T>,
        prefix: &str,
        cfg: &RknConfig,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let (d, a, m, k) = (cfg.obs_dim, cfg.act_dim, cfg.latent, cfg.bases);
        let s = store;
        let encoder = GaussianEncoder {
            hidden: linear(
                s,
                format!("{prefix}.obs_encoder.hidden"),
                (d, cfg.encoder_hidden),
                rng,
            )?,
            mean: linear(
                s,
                format!("{prefix}.obs_encoder.mean"),
                (cfg.encoder_hidden, m),
                rng,
            )?,
            var: linear(
                s,
                format!("{prefix}.obs_encoder.var"),
                (cfg.encoder_hidden, m),
                rng,
            )?,
        };
        let control = ControlModel {
            hidden: linear(
                s,
                format!("{prefix}.control.hidden"),
                (a, cfg.control_hidden),
                rng,
            )?,
            norm: None,
            out: linear(
                s,
                format!("{prefix}.control.out"),
                (cfg.control_hidden, 2 * m),
                rng,
            )?,
        };
        let dh = cfg.decoder_hidden;
        let decoder = Decoder {
            mean_hidden: linear(s, format!("{prefix}.decoder.mean_hidden"), (2 * m, dh), rng)?,
            mean_out: linear(s, format!("{prefix}.decoder.mean_out"), (dh, d), rng)?,
            var_hidden: linear(s, format!("{prefix}.decoder.var_hidden"), (3 * m, dh), rng)?,
            var_out: linear(s, format!("{prefix}.decoder.var_out"), (dh, d), rng)?,
        };
        let n2 = 2 * m;
        let blocks = [1.0, 0.2, -0.2, 1.0];
        let basis = Tensor::from_fn(k, n2 * n2, |_, e| {
            let (i, j) = (e / n2, e % n2);
            let base = if i % m == j % m {
                blocks[(i / m) * 2 + j / m]
            } else {
                0.0
            };
            T::from_f64(base + rng.random_range(-0.01..0.01))
        });
        let basis = s.add(format!("{prefix}.basis"), basis)?;
        let coef = linear(s, format!("{prefix}.coef"), (n2, k), rng)?;
        // elu(θ) + 1 = q: θ = ln q for q ≤ 1, else q − 1 (as MTS3).
        let q = cfg.noise_init;
        let theta = if q <= 1.0 { q.ln() } else { q - 1.0 };
        let noise = s.add(
            format!("{prefix}.noise"),
            Tensor::from_fn(1, n2, |_, _| T::from_f64(theta)),
        )?;
        Ok(Self {
            encoder,
            control,
            basis,
            coef,
            noise,
            decoder,
        })
    }

    /// Records encoder, control model, the filter op (with the task inputs of HiP-RSSM) and the
    /// decoder; returns the filter's outputs and the prediction `(mean, var)`.
    pub(crate) fn forward<T: Real>(
        &self,
        cfg: &RknConfig,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
        task: Option<(usize, [Var; 3])>,
        rollout: bool,
    ) -> Result<RknTrace> {
        let (b, steps, m) = (batch.batch, batch.steps, cfg.latent);
        let obs = tape.input(&batch.obs)?;
        let act = tape.input(&batch.act)?;
        let (w, r) = self.encoder.forward(tape, store, obs)?;
        let control = self.control.forward(tape, store, act)?;
        let basis = tape.param(store, self.basis)?;
        let coef_w = tape.param(store, self.coef.weight)?;
        let coef_b = match self.coef.bias {
            Some(id) => tape.param(store, id)?,
            None => {
                return Err(ModelError::Weights(
                    "the coefficient net has no bias".into(),
                ));
            }
        };
        let theta = tape.param(store, self.noise)?;
        let q = tape.elu1(theta)?;
        let mut inputs = vec![w, r, control, basis, coef_w, coef_b, q];
        let window = match task {
            Some((window, vars)) => {
                inputs.extend(vars);
                window
            }
            None => steps,
        };
        // A prediction is held to the rollout bounds step by step; training to finiteness.
        let divergence = if rollout {
            Divergence::within(ROLLOUT_MEAN_BOUND, ROLLOUT_VAR_BOUND)
        } else {
            Divergence::default()
        };
        let op: Arc<dyn CustomOp<T>> = Arc::new(RknFilter {
            batch: b,
            steps,
            m,
            bases: cfg.bases,
            window,
            observed: batch.observed.clone(),
            init: (cfg.initial_variance, 0.0),
            has_task: task.is_some(),
            divergence: divergence.clone(),
        });
        let o = match tape.custom(&op, &inputs) {
            Ok(o) => o,
            // A prediction names the step, as MTS3's does (docs/math.md (M50)), not the op.
            Err(e) => {
                return Err(match (rollout, divergence.get()) {
                    (true, Some((t, row, value))) => ModelError::RolloutDiverged {
                        level: "the latent state".into(),
                        step: t,
                        steps,
                        sequence: row,
                        value: format!("latent {value}"),
                    },
                    _ => e.into(),
                });
            }
        };
        let get = |j: RknOut| o.get(j.at());
        let prior = (get(RknOut::PriorMean), get(RknOut::PriorCov));
        let post = (get(RknOut::PostMean), get(RknOut::PostCov));
        let (pred_mean, pred_var) = self.decoder.forward(tape, store, prior)?;
        Ok(RknTrace {
            enc: (w, r),
            prior,
            post,
            weights: get(RknOut::Weights),
            pred: (pred_mean, pred_var),
        })
    }
}

/// The tape variables of an RKN forward pass.
#[derive(Debug, Clone, Copy)]
pub struct RknTrace {
    /// Encoder `w`, `r` (`T·B × m`).
    pub enc: (Var, Var),
    /// Priors (the predictions into step `t + 1`): mean `T·B × 2m`, cov `T·B × 3m`.
    pub prior: (Var, Var),
    /// Posteriors after step `t`'s update.
    pub post: (Var, Var),
    /// Mixing weights `α_t` (`T·B × K`).
    pub weights: Var,
    /// Decoded prediction of `o_{t+1}`: mean and variance (`T·B × D`).
    pub pred: (Var, Var),
}

/// The RKN baseline with its parameters (module docs).
#[derive(Debug)]
pub struct Rkn<T: Real> {
    config: CheckedRknConfig,
    /// Parameters, by name (`"rkn.…"`).
    pub store: ParamStore<T>,
    /// The layers and parameter handles.
    pub parts: RknParts,
}

impl<T: Real> Rkn<T> {
    /// Builds the model with freshly initialised parameters drawn from `seed`; names and
    /// shapes depend on the config only.
    ///
    /// # Errors
    /// Parameter-store errors (none for a checked config).
    pub fn new(config: CheckedRknConfig, seed: u64) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut store = ParamStore::new();
        let parts = RknParts::new(&mut store, "rkn", &config, &mut rng)?;
        if config.stable_transitions {
            parts.limit_bases(&mut store)?;
        }
        Ok(Self {
            config,
            store,
            parts,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &CheckedRknConfig {
        &self.config
    }

    /// Records the forward pass of `batch` with the parameter values of `store`.
    ///
    /// # Errors
    /// Shape errors for a batch that does not fit; a store of another model.
    pub fn trace_with(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
    ) -> Result<RknTrace> {
        self.trace(store, tape, batch, false)
    }

    /// [`trace_with`](Self::trace_with) of an open-loop prediction: every step's belief held to
    /// the rollout bounds (`mts3_train::rollout`), the first step beyond them an error naming it.
    ///
    /// # Errors
    /// [`ModelError::RolloutDiverged`] naming the step and sequence; those of `trace_with`.
    pub fn trace_prediction_with(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
    ) -> Result<RknTrace> {
        self.trace(store, tape, batch, true)
    }

    fn trace(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
        rollout: bool,
    ) -> Result<RknTrace> {
        check_steps(batch.steps)?;
        batch.check_dims(self.config.obs_dim, self.config.act_dim)?;
        check_store(store, &self.store)?;
        self.parts
            .forward(&self.config, store, tape, batch, None, rollout)
    }
}

pub(crate) fn check_store<T: Real>(store: &ParamStore<T>, own: &ParamStore<T>) -> Result<()> {
    if store.len() != own.len() {
        return Err(ModelError::Weights(format!(
            "parameter store with {} entries for a model of {}",
            store.len(),
            own.len()
        )));
    }
    Ok(())
}

impl Forecaster for Rkn<f32> {
    fn kind(&self) -> &'static str {
        "rkn"
    }

    fn obs_dim(&self) -> usize {
        self.config.obs_dim
    }

    fn act_dim(&self) -> usize {
        self.config.act_dim
    }

    fn store(&self) -> &ParamStore<f32> {
        &self.store
    }

    fn store_mut(&mut self) -> &mut ParamStore<f32> {
        &mut self.store
    }

    fn window(&self, steps: usize) -> usize {
        Window::new(self.config.window, "window")
            .map(|w| w.for_steps(steps))
            .unwrap_or(1)
    }

    fn check_steps(&self, steps: usize) -> Result<()> {
        check_steps(steps)
    }

    fn forward_with(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
    ) -> Result<(Var, Var)> {
        Ok(Rkn::trace_with(self, store, tape, batch)?.pred)
    }

    fn predict_with(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
    ) -> Result<(Var, Var)> {
        let pred = self.trace_prediction_with(store, tape, batch)?.pred;
        check_rollout(tape, pred, batch.batch, batch.steps, "the decoder")?;
        Ok(pred)
    }

    fn config_value(&self) -> Result<serde_json::Value> {
        serde_json::to_value(self.config.as_config()).map_err(ModelError::config_json)
    }

    fn constrain(&mut self) -> Result<()> {
        if self.config.stable_transitions {
            self.parts.limit_bases(&mut self.store)?;
        }
        Ok(())
    }
}
