//! Model hyperparameters, validated once (`ModelConfig` → [`ModelConfig::check`] →
//! [`CheckedModelConfig`]); defaults are the paper's (docs/math.md §7–§10, §16).

use serde::{Deserialize, Serialize};

use mts3_train::{ModelError, Preset, Result};

/// How the task-coupling matrices `C` (fast scale) and the abstract-action matrices `Y` (slow
/// scale) start. The paper is silent (docs/math.md (M38)).
///
/// We start them at zero (default): with the public code's choice (the same near-identity
/// blocks as `A`), every fast step adds the task mean to the state, so an unobserved horizon
/// integrates it and open-loop predictions drift far in the first epochs (measured with
/// `cargo run --release -p mts3-ssm --example switching_lds`: validation NLL above 10⁶ at
/// epoch 5 with `SameAsTransition`). At zero the gradients of `C` and `Y` are still non-zero,
/// so the coupling is learned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CouplingInit {
    /// All zeros: the task and the abstract action enter only as training makes them (default).
    #[default]
    Zero,
    /// The same block form and values as the transition `A` (the public code's choice).
    SameAsTransition,
}

/// How `stable_transitions` brings a transition whose spectral radius crossed
/// [`STABLE_RADIUS`](crate::stable::STABLE_RADIUS) back inside it (docs/math.md §11). Not the
/// paper's (it has no bound).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StableProjection {
    /// Every entry times `r / ρ` ([`mts3_belief::limit_factorized_transition`]): all
    /// eigenvalues shrink by one factor (default).
    #[default]
    Rescale,
    /// Only the eigenvalues outside the circle are pulled onto it, the others and every
    /// eigenvector kept ([`mts3_belief::clip_factorized_transition`]).
    ClipEigenvalues,
}

/// Behaviours of the authors' public PyTorch code that differ from the paper (docs/math.md §17).
/// Every field defaults to `false` (= the paper); [`Compat::public_code`] turns all on.
///
/// docs/math.md §17, option 5 (a fixed per-step drop rate of 0.15, the curriculum acting on window
/// masks only) has no field: it is exactly what docs/math.md (M45) prescribes for the paper (steps
/// observed with p = 0.85, the curriculum on whole windows), so a flag for it could change nothing.
/// Files written while it existed still load: the key `fixed_obs_mask_rate` is accepted and ignored
/// (the private `CompatFile` reads it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(from = "CompatFile")]
pub struct Compat {
    /// 1. The fast scale of window k conditions on the task *posterior* of window k (which has
    ///    seen that window's later observations) instead of the task prior.
    pub task_posterior: bool,
    /// 2. The task predict drops `fact(Y, Σα)`: the abstract action's covariance is lost.
    pub drop_action_covariance: bool,
    /// 3. Transitions initialised `[[0, 0.2I], [−0.2I, 0]]` (no identity) instead of
    ///    `[[I, 0.2I], [−0.2I, I]]`.
    pub transition_init: bool,
    /// 4. Initial beliefs with `σs = 1` instead of 0.
    pub initial_cov_ul_one: bool,
    /// 6. NLL epsilon 1e-12 in training and 1e-8 in evaluation (paper: none).
    pub epsilons: bool,
    /// The public code's LayerNorm between the control model's hidden and output layers.
    pub control_layer_norm: bool,
}

/// What a config file or checkpoint may hold under `compat`: [`Compat`]'s fields plus the
/// retired `fixed_obs_mask_rate` key of docs/math.md §17, option 5, read and dropped (unknown keys
/// are still refused).
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct CompatFile {
    task_posterior: bool,
    drop_action_covariance: bool,
    transition_init: bool,
    initial_cov_ul_one: bool,
    /// Retired: the paper's masks already are what it asked for (see [`Compat`]).
    #[allow(dead_code)]
    fixed_obs_mask_rate: Option<bool>,
    epsilons: bool,
    control_layer_norm: bool,
}

impl From<CompatFile> for Compat {
    fn from(f: CompatFile) -> Self {
        Self {
            task_posterior: f.task_posterior,
            drop_action_covariance: f.drop_action_covariance,
            transition_init: f.transition_init,
            initial_cov_ul_one: f.initial_cov_ul_one,
            epsilons: f.epsilons,
            control_layer_norm: f.control_layer_norm,
        }
    }
}

impl Compat {
    /// Every public-code behaviour on: the settings of `shared/parity/`.
    pub fn public_code() -> Self {
        Self {
            task_posterior: true,
            drop_action_covariance: true,
            transition_init: true,
            initial_cov_ul_one: true,
            epsilons: true,
            control_layer_norm: true,
        }
    }
    /// NLL epsilon in training.
    pub fn train_nll_eps(&self) -> f64 {
        if self.epsilons { 1e-12 } else { 0.0 }
    }
    /// NLL epsilon in evaluation.
    pub fn eval_nll_eps(&self) -> f64 {
        if self.epsilons { 1e-8 } else { 0.0 }
    }
}

/// For `skip_serializing_if`: the options that are on by default are written only when off, so
/// the config files of the paper's model stay as they were before the option existed.
fn is_true(b: &bool) -> bool {
    *b
}

fn is_rescale(p: &StableProjection) -> bool {
    *p == StableProjection::Rescale
}

/// The model's shape and hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Observation channels `D`.
    pub obs_dim: usize,
    /// Action channels.
    pub act_dim: usize,
    /// Latent observation size `m` ("lod"); states are `2m`.
    pub latent: usize,
    /// Window lengths of the slow levels in base steps, increasing, each a multiple of the one
    /// before: `[75]` is the paper's two-level model, `[]` the one-level model (MTS3 without the slow scale),
    /// `[15, 75]` three levels (docs/math.md (M32)).
    pub strides: Vec<usize>,
    /// Hidden width of the observation encoder (paper 120).
    pub encoder_hidden: usize,
    /// Hidden width of the control model `b(a)` (paper 120).
    pub control_hidden: usize,
    /// Hidden width of the abstract-observation and abstract-action encoders (paper 240).
    pub abstract_hidden: usize,
    /// Hidden width of the decoders (paper 240).
    pub decoder_hidden: usize,
    /// Initial variances `σu = σl` of every level's first belief (paper 10).
    pub initial_variance: f64,
    /// Initial process noise `Q = S` after `elu + 1` (paper 0.1).
    pub noise_init: f64,
    /// Initialisation of `C` and `Y`.
    pub coupling_init: CouplingInit,
    /// Truncated back-propagation (docs/math.md (M25)): the fast state's gradient is cut at window
    /// boundaries (the first slow level's stride; for a one-level model, every `tbptt` steps).
    /// `false` back-propagates through the whole sequence (used by the gradient checks).
    pub truncate_gradients: bool,
    /// Truncation window of a one-level model in steps (0 = whole sequence).
    pub tbptt: usize,
    /// Keep every transition stable (not in the paper; `false` here, the paper's model, while a
    /// run's config defaults to `true`: `mts3_run::network::user_mts3`): after initialisation
    /// and after every optimiser step, the fast transition `A` and each slow level's `X` are
    /// rescaled so that their mean map has spectral radius at most
    /// [`STABLE_RADIUS`](crate::stable::STABLE_RADIUS) `< 1` and their factorized covariance map
    /// at most its square ([`limit_transition`](crate::stable::limit_transition), a projection
    /// outside the gradient). An open loop under bounded inputs is then bounded, however long
    /// the horizon; the paper's initial `A` has radius √1.04 ≈ 1.02 per step (10²⁵ over 3000
    /// steps). Always written, so that every file records the choice; a file of an older
    /// version without it (written only when on) means `false`, the serde default.
    pub stable_transitions: bool,
    /// How `stable_transitions` projects a transition back inside the bound (default
    /// [`StableProjection::Rescale`]; written to config files only when another). Refused
    /// without `stable_transitions`, where it would do nothing.
    #[serde(skip_serializing_if = "is_rescale")]
    pub stable_projection: StableProjection,
    /// Public-code behaviours.
    pub compat: Compat,
    /// Action abstraction (paper §4.2, default `true`). `false` is the paper's ablation (§6.3,
    /// Figure 3(c)) "no action abstractions": the slow levels have no abstract-action encoder
    /// and no `Y`, and their task predict is `X·l (+ C·upper)`, `fact(X, Σl) (+ …) + diag(S)`.
    /// Needs a slow level (refused with `strides = []`). Written to config files only when off.
    #[serde(skip_serializing_if = "is_true")]
    pub action_abstraction: bool,
    /// The memory half of the state (paper §4, `H = [I, 0]`; default `true`). `false` is the
    /// paper's ablation (§6.3) "observation model `h = I` and a pure diagonal matrix
    /// representation for the covariance matrices": the state keeps its `2m` (`u` and `l`), but
    /// the observation encoders emit `2m` means and variances that observe all of it, the
    /// updates are element-wise, and `σs = 0` after every update and predict. Written to
    /// config files only when off.
    #[serde(skip_serializing_if = "is_true")]
    pub memory: bool,
}

impl ModelConfig {
    /// The window `H` of the protocol's context and of the masks, for sequences of `steps`
    /// steps: the first slow level's stride, or for a one-level model its `tbptt` window (else a
    /// sixth of the sequence, at least 1 and at most 75 steps: 75 for the paper's 450-step
    /// windows, and a context of two windows still leaves two thirds of a short sequence to
    /// predict), capped at `steps`, so that one- and two-level models of the same `H` are
    /// trained and scored alike.
    pub fn window(&self, steps: usize) -> usize {
        match (self.strides.first(), self.tbptt) {
            (Some(&h), _) => h,
            (None, 0) => (steps / 6).clamp(1, 75),
            (None, h) => h.min(steps),
        }
    }

    /// The two-level model of the dataset setting `preset` (`mts3_train::preset`) for data with
    /// `obs_dim` observation and `act_dim` action channels (paper hidden sizes and compat
    /// defaults).
    pub fn from_preset(preset: &Preset, obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            latent: preset.latent,
            strides: vec![preset.window],
            tbptt: preset.window,
            ..Self::default()
        }
    }

    /// The one-level model (MTS3 without the slow scale) of `preset`, with the same window for
    /// masks and truncation.
    pub fn one_level_from_preset(preset: &Preset, obs_dim: usize, act_dim: usize) -> Self {
        Self {
            strides: vec![],
            ..Self::from_preset(preset, obs_dim, act_dim)
        }
    }
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            obs_dim: 0,
            act_dim: 0,
            latent: 30,
            strides: vec![75],
            encoder_hidden: 120,
            control_hidden: 120,
            abstract_hidden: 240,
            decoder_hidden: 240,
            initial_variance: 10.0,
            noise_init: 0.1,
            coupling_init: CouplingInit::Zero,
            truncate_gradients: true,
            tbptt: 0,
            stable_transitions: false,
            stable_projection: StableProjection::Rescale,
            compat: Compat::default(),
            action_abstraction: true,
            memory: true,
        }
    }
}

/// A [`ModelConfig`] whose values have been checked.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedModelConfig(ModelConfig);

impl std::ops::Deref for CheckedModelConfig {
    type Target = ModelConfig;
    fn deref(&self) -> &ModelConfig {
        &self.0
    }
}

fn bad(field: &'static str, reason: impl Into<String>) -> ModelError {
    ModelError::Config {
        field,
        reason: reason.into(),
    }
}

impl ModelConfig {
    /// A short description of the model: `"2 levels"` (`"1 level"`), and the ablations in
    /// effect (`"2 levels, no action abstraction"`).
    pub fn describe(&self) -> String {
        let levels = self.strides.len() + 1;
        let mut s = format!("{levels} level{}", if levels == 1 { "" } else { "s" });
        if !self.action_abstraction {
            s.push_str(", no action abstraction");
        }
        if !self.memory {
            s.push_str(", no memory");
        }
        s
    }
    /// Validates every field once.
    pub fn check(self) -> Result<CheckedModelConfig> {
        for (field, v) in [
            ("obs_dim", self.obs_dim),
            ("act_dim", self.act_dim),
            ("latent", self.latent),
            ("encoder_hidden", self.encoder_hidden),
            ("control_hidden", self.control_hidden),
            ("abstract_hidden", self.abstract_hidden),
            ("decoder_hidden", self.decoder_hidden),
        ] {
            if v == 0 {
                return Err(bad(field, "must be positive"));
            }
        }
        // A stride of 1 (H = 1: one observation per window) is allowed: it is the model the
        // Kalman-equivalence proof compares with a dense filter (`tests/kalman_h1.rs`). `below`
        // starts at `None` so that no stride is ever divided by zero.
        let mut below: Option<usize> = None;
        for &h in &self.strides {
            let fits = h >= 1 && below.is_none_or(|b| h > b && h % b == 0);
            if !fits {
                return Err(bad(
                    "strides",
                    format!(
                        "stride {h}: each stride must be ≥ 1 and exceed and be a multiple of the one below"
                    ),
                ));
            }
            below = Some(h);
        }
        if !(self.initial_variance.is_finite() && self.initial_variance > 0.0) {
            return Err(bad("initial_variance", "must be finite and positive"));
        }
        if !(self.noise_init.is_finite() && self.noise_init > 0.0) {
            return Err(bad("noise_init", "must be finite and positive"));
        }
        if self.compat.initial_cov_ul_one && self.initial_variance <= 1.0 {
            return Err(bad(
                "initial_variance",
                "must exceed 1 with compat.initial_cov_ul_one (σu·σl > σs² = 1)",
            ));
        }
        if !self.stable_transitions && self.stable_projection != StableProjection::Rescale {
            return Err(bad(
                "stable_projection",
                "needs stable_transitions = true: without it no transition is projected",
            ));
        }
        if !self.action_abstraction {
            if self.strides.is_empty() {
                return Err(bad(
                    "action_abstraction",
                    "false needs a slow level: the one-level model (strides = []) has no \
                     abstract action to leave out",
                ));
            }
            if self.compat.drop_action_covariance {
                return Err(bad(
                    "compat.drop_action_covariance",
                    "acts on the abstract action, which action_abstraction = false removes",
                ));
            }
        }
        if !self.memory && self.compat.initial_cov_ul_one {
            return Err(bad(
                "compat.initial_cov_ul_one",
                "a diagonal belief (memory = false) has σs = 0; it cannot start at 1",
            ));
        }
        self.check_memory(mts3_train::bounds::available_memory())?;
        Ok(CheckedModelConfig(self))
    }

    /// The parameters of the model of this configuration by the key that sizes them (`latent`:
    /// the transitions and noises; each width: its layers), counted with checked arithmetic
    /// (`None` where a count overflows a `u64`), exactly as [`Mts3::new`](crate::Mts3::new)
    /// creates them.
    pub fn parameter_parts(&self) -> [(&'static str, Option<u64>); 5] {
        use mts3_train::bounds::{product, sum};
        let (d, a, m) = (self.obs_dim, self.act_dim, self.latent);
        let m2 = m.checked_mul(2);
        let m3 = m.checked_mul(3);
        let ow = if self.memory { Some(m) } else { m2 };
        // A linear layer with bias: i·o + o.
        let lin = |i: Option<usize>, o: Option<usize>| -> Option<u64> {
            let (i, o) = (i?, o?);
            sum(&[product(&[i, o]), product(&[o])])
        };
        let levels = self.strides.len();
        let up = |x: usize| x.checked_add(1);
        let aa = usize::from(self.action_abstraction);
        // Fast A, C (with a slow level) and per slow level X, Y (with action abstraction) and C
        // (below the top): 4m² each; a noise of 2m per level.
        let matrices = 1 + usize::from(levels > 0) + levels * (1 + aa) + levels.saturating_sub(1);
        let latent = sum(&[product(&[matrices, m, m, 4]), product(&[levels + 1, m, 2])]);
        let encoder = sum(&[
            lin(Some(d), Some(self.encoder_hidden)),
            lin(Some(self.encoder_hidden), ow).and_then(|x| x.checked_mul(2)),
        ]);
        let ch = self.control_hidden;
        let norm = if self.compat.control_layer_norm {
            product(&[ch, 2])
        } else {
            Some(0)
        };
        let control = sum(&[lin(Some(a), Some(ch)), norm, lin(Some(ch), m2)]);
        let ah = self.abstract_hidden;
        let per_level = sum(&[
            lin(up(d), Some(ah)),
            lin(Some(ah), ow).and_then(|x| x.checked_mul(2)),
            if self.action_abstraction {
                sum(&[
                    lin(up(a), Some(ah)),
                    lin(Some(ah), m2).and_then(|x| x.checked_mul(2)),
                ])
            } else {
                Some(0)
            },
        ]);
        let abstract_ = per_level.and_then(|p| p.checked_mul(levels as u64));
        let dh = self.decoder_hidden;
        let decoder = sum(&[
            lin(m2, Some(dh)),
            lin(Some(dh), Some(d)),
            lin(m3, Some(dh)),
            lin(Some(dh), Some(d)),
        ]);
        [
            ("latent", latent),
            ("encoder_hidden", encoder),
            ("control_hidden", control),
            ("abstract_hidden", abstract_),
            ("decoder_hidden", decoder),
        ]
    }

    /// Scalars of the model's parameters (`None` when the count overflows a `u64`).
    pub fn parameter_count(&self) -> Option<u64> {
        mts3_train::bounds::sum(&self.parameter_parts().map(|p| p.1))
    }

    /// Bytes the model needs before it predicts anything: its parameters and their gradients in
    /// `f32` (a parameter store holds both), 8 bytes per parameter; `None` on overflow.
    pub fn model_bytes(&self) -> Option<u64> {
        self.parameter_count()?.checked_mul(8)
    }

    /// Refuses a model whose parameters would not fit in `available` bytes (or the hard cap),
    /// naming the key that contributes most.
    ///
    /// # Errors
    /// [`ModelError::TooLarge`].
    pub fn check_memory(&self, available: Option<u64>) -> Result<()> {
        let parts = self.parameter_parts();
        // Blame the key whose layers hold most (an overflowing count first).
        let (field, _) = parts
            .iter()
            .copied()
            .rev()
            .max_by_key(|p| p.1.map_or(u128::MAX, u128::from))
            .unwrap_or(parts[0]);
        let value = match field {
            "latent" => self.latent,
            "encoder_hidden" => self.encoder_hidden,
            "control_hidden" => self.control_hidden,
            "abstract_hidden" => self.abstract_hidden,
            _ => self.decoder_hidden,
        };
        let what = match self.parameter_count() {
            Some(n) => format!("the model's {n} parameters and their gradients"),
            None => "the model's parameters".to_string(),
        };
        mts3_train::bounds::check_bytes(field, value, &what, self.model_bytes(), available)
    }
}

impl CheckedModelConfig {
    /// Number of levels (1 + slow levels).
    pub fn levels(&self) -> usize {
        1 + self.strides.len()
    }
    /// The sequence length must be a multiple of the top stride.
    pub fn check_steps(&self, steps: usize) -> Result<()> {
        if steps == 0 {
            return Err(ModelError::Shape {
                what: "sequence",
                detail: "no time steps".into(),
            });
        }
        if let Some(&top) = self.strides.last()
            && steps % top != 0
        {
            return Err(ModelError::Shape {
                what: "sequence length",
                detail: format!("T = {steps} is not a multiple of the top stride {top}"),
            });
        }
        Ok(())
    }
    /// Initial belief `(σu = σl, σs)`.
    pub fn initial_belief(&self) -> (f64, f64) {
        let s = if self.compat.initial_cov_ul_one {
            1.0
        } else {
            0.0
        };
        (self.initial_variance, s)
    }
    /// Blocks `[d11, d12, d21, d22]` of the transition initialisation.
    pub fn transition_blocks(&self) -> [f64; 4] {
        if self.compat.transition_init {
            [0.0, 0.2, -0.2, 0.0]
        } else {
            [1.0, 0.2, -0.2, 1.0]
        }
    }
    /// Width of an (abstract) observation: `m` (`H = [I, 0]`), or `2m` without memory (`H = I`).
    pub fn obs_width(&self) -> usize {
        if self.memory {
            self.latent
        } else {
            2 * self.latent
        }
    }
    /// The unchecked config (e.g. to save it).
    pub fn as_config(&self) -> &ModelConfig {
        &self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_defaults_on_and_its_ablation_refuses_a_correlated_start() {
        let cfg: ModelConfig = toml::from_str("obs_dim = 1\nact_dim = 1").unwrap();
        assert!(cfg.memory);
        let off = |compat: Compat| {
            ModelConfig {
                obs_dim: 1,
                act_dim: 1,
                latent: 4,
                compat,
                memory: false,
                ..ModelConfig::default()
            }
            .check()
        };
        let c = off(Compat::default()).unwrap();
        assert_eq!(
            (c.describe().as_str(), c.obs_width()),
            ("2 levels, no memory", 8)
        );
        match off(Compat::public_code()) {
            Err(ModelError::Config { field, .. }) => assert_eq!(field, "compat.initial_cov_ul_one"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn action_abstraction_defaults_on_and_its_ablation_needs_a_slow_level() {
        // An old file without the key reads as the paper's model.
        let cfg: ModelConfig = toml::from_str("obs_dim = 1\nact_dim = 1").unwrap();
        assert!(cfg.action_abstraction);
        let off = |strides: Vec<usize>, compat: Compat| {
            ModelConfig {
                obs_dim: 1,
                act_dim: 1,
                strides,
                compat,
                action_abstraction: false,
                ..ModelConfig::default()
            }
            .check()
        };
        let c = off(vec![5], Compat::default()).unwrap();
        assert_eq!(c.describe(), "2 levels, no action abstraction");
        for (strides, compat, want) in [
            (vec![], Compat::default(), "action_abstraction"),
            (
                vec![5],
                Compat::public_code(),
                "compat.drop_action_covariance",
            ),
        ] {
            match off(strides, compat) {
                Err(ModelError::Config { field, .. }) => assert_eq!(field, want),
                other => panic!("{other:?}"),
            }
        }
    }

    fn with_strides(strides: Vec<usize>) -> Result<CheckedModelConfig> {
        ModelConfig {
            obs_dim: 1,
            act_dim: 1,
            strides,
            ..ModelConfig::default()
        }
        .check()
    }

    #[test]
    fn stride_one_is_a_two_level_model_and_zero_a_typed_error() {
        assert_eq!(with_strides(vec![1]).unwrap().levels(), 2);
        assert_eq!(with_strides(vec![1, 3, 6]).unwrap().levels(), 4);
        for bad in [
            vec![0],
            vec![0, 5],
            vec![5, 0],
            vec![1, 1],
            vec![4, 6],
            vec![6, 3],
        ] {
            match with_strides(bad.clone()) {
                Err(ModelError::Config { field, .. }) => assert_eq!(field, "strides", "{bad:?}"),
                other => panic!("{bad:?}: {other:?}"),
            }
        }
    }
}
