//! Long open loops on the built-in simulators: a short context (two windows by default) and a
//! horizon of at least 100 windows (3000 steps, 30 s at 100 Hz with the simulators' window of 30
//! steps), on fresh trajectories of the simulator a model was trained on, scored as
//! [`evaluate_model`] scores a test split — and [`diagnose`], what a model's long-horizon loss
//! comes from: the learned transitions' growth and the calibration of the predicted variance per
//! horizon bin.
//!
//! ```no_run
//! # fn main() -> mts3_run::Result<()> {
//! use mts3_run::long_horizon::{LongHorizon, diagnose, evaluate_long_horizon};
//!
//! let model = mts3_run::Model::load("run/checkpoint.safetensors".as_ref())?;
//! let setting = LongHorizon::default(); // 2 windows observed, 100 predicted, 32 sequences
//! let ev = evaluate_long_horizon(&model, "payload-arm", &setting)?;
//! println!("{}", ev.to_markdown("MTS3, long open loop"));
//! let why = diagnose(&model, &ev)?;
//! println!("{}", serde_json::to_string_pretty(&why).unwrap());
//! # Ok(()) }
//! ```

use mts3_data::Dataset;
use mts3_nn::Tensor;
use serde::Serialize;

use crate::config::EvalConfig;
use crate::error::Result;
use crate::eval::{Evaluation, evaluate_model};
use crate::model::Model;

/// Seed of the long trajectories by default: not a seed the presets train on (they draw their
/// data from seed 0 unless told otherwise); [`evaluate_long_horizon`] refuses the training
/// data's own seed.
pub const DEFAULT_SEED: u64 = 0x4c6f_6e67; // "Long"

/// Most values (`steps × sequences × (observation + action + condition channels)`) one setting
/// may draw: 2²⁷ values, 512 MiB of `f32` per copy of the data (the simulator's buffers, the
/// dataset, its normalized copy and the forecast each hold about one).
pub const MAX_VALUES: usize = 1 << 27;

/// Most bytes of attention weights a Transformer baseline may hold over one predicted sequence
/// (all heads and attention layers, the softmax weights saved, every prediction thread): 8 GiB.
/// Attention is quadratic in the sequence length, so a horizon a recurrent model predicts in
/// megabytes needs gigabytes there.
pub const MAX_ATTENTION_BYTES: u64 = 8 << 30;

/// A long open-loop setting: how much is observed and predicted, on how many fresh sequences.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LongHorizon {
    /// Observed windows at the start of every sequence (default 2).
    pub context_windows: usize,
    /// Predicted windows after the context (default 100).
    pub horizon_windows: usize,
    /// Sequences drawn (default 32).
    pub sequences: usize,
    /// Seed of the drawn trajectories (default [`DEFAULT_SEED`]); must differ from the training
    /// data's.
    pub seed: u64,
    /// Horizon bins of the tables (default 10): the bin width is the horizon over this, rounded
    /// up, so the last bin may be shorter.
    pub bins: usize,
    /// Central-interval levels whose coverage is reported (default 0.5, 0.9, 0.95).
    pub coverage_levels: Vec<f64>,
    /// Prediction threads (default 1; the numbers do not depend on it).
    pub threads: usize,
}

impl Default for LongHorizon {
    fn default() -> Self {
        Self {
            context_windows: 2,
            horizon_windows: 100,
            sequences: 32,
            seed: DEFAULT_SEED,
            bins: 10,
            coverage_levels: EvalConfig::default().coverage_levels,
            threads: 1,
        }
    }
}

pub use crate::error::LongHorizonError;

fn setting(reason: impl Into<String>) -> crate::Error {
    LongHorizonError::Setting(reason.into()).into()
}

/// The checked shape of a setting for one model on one simulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LongHorizonShape {
    /// The model's window `H` in steps.
    pub window: usize,
    /// Observed steps `context_windows · H`.
    pub context: usize,
    /// Predicted steps `horizon_windows · H`.
    pub horizon: usize,
    /// Width of the horizon bins in steps.
    pub bin_width: usize,
}

impl LongHorizonShape {
    /// Steps per sequence, context and horizon.
    pub fn steps(&self) -> usize {
        self.context + self.horizon
    }
}

impl LongHorizon {
    /// Checks the setting against `model` and the simulator `simulator` without drawing or
    /// allocating anything: counts positive, the simulator known and the one the model's
    /// channels and rate are of, the seed not the training data's, the sizes under
    /// [`MAX_VALUES`] (and [`MAX_ATTENTION_BYTES`] for a Transformer), the length one the model
    /// takes.
    ///
    /// # Errors
    /// [`LongHorizonError`] (in [`Error::LongHorizon`](crate::Error::LongHorizon)) saying which;
    /// [`Error::Sim`](crate::Error::Sim) for an unknown simulator.
    pub fn check(&self, model: &Model, simulator: &str) -> Result<LongHorizonShape> {
        for (what, n) in [
            ("context_windows", self.context_windows),
            ("horizon_windows", self.horizon_windows),
            ("sequences", self.sequences),
            ("bins", self.bins),
        ] {
            if n == 0 {
                return Err(setting(format!("{what} must be at least 1")));
            }
        }
        if let Some(l) = self
            .coverage_levels
            .iter()
            .find(|l| !(**l > 0.0 && **l < 1.0))
        {
            return Err(setting(format!("coverage level {l} is not in (0, 1)")));
        }
        let sim = mts3_sim::by_name(simulator)?;
        let spec = sim.spec();
        let data = model.data();
        if spec.observations != data.obs_channels || spec.actions != data.act_channels {
            return Err(setting(format!(
                "the model was trained on other channels than simulator {simulator}'s (its data: \
                 {})",
                data.source
            )));
        }
        if spec.rate_hz != data.rate_hz {
            return Err(setting(format!(
                "the model was trained at {} Hz, simulator {simulator} logs at {} Hz",
                data.rate_hz, spec.rate_hz
            )));
        }
        if data.source.starts_with(&format!("simulator {simulator}:"))
            && data.source.ends_with(&format!(", seed {}", self.seed))
        {
            return Err(setting(format!(
                "seed {} is the seed of the model's training data ({}): draw the long \
                 trajectories from another",
                self.seed, data.source
            )));
        }
        let net = model.forecaster();
        let kind = net.kind();
        let limit = |steps: usize, reason: String| -> crate::Error {
            LongHorizonError::ModelLimit {
                kind,
                steps,
                reason,
            }
            .into()
        };
        let h = net.window(data.seq_len.max(1));
        let windows = self.context_windows.checked_add(self.horizon_windows);
        let Some(steps) = windows.and_then(|w| w.checked_mul(h)) else {
            return Err(LongHorizonError::TooLarge {
                steps: usize::MAX,
                sequences: self.sequences,
                channels: spec.obs_dim() + spec.act_dim() + spec.cond_dim(),
                values: None,
                limit: MAX_VALUES,
            }
            .into());
        };
        let channels = spec.obs_dim() + spec.act_dim() + spec.cond_dim();
        let values = (steps + 1)
            .checked_mul(self.sequences)
            .and_then(|v| v.checked_mul(channels));
        if values.is_none_or(|v| v > MAX_VALUES) {
            return Err(LongHorizonError::TooLarge {
                steps,
                sequences: self.sequences,
                channels,
                values,
                limit: MAX_VALUES,
            }
            .into());
        }
        if net.window(steps) != h {
            return Err(limit(
                steps,
                format!(
                    "its window is {} steps on sequences of {steps} steps but {h} on its training \
                     sequences of {} steps, so the context would not be {} windows of {h}",
                    net.window(steps),
                    data.seq_len,
                    self.context_windows
                ),
            ));
        }
        net.check_steps(steps)
            .map_err(|e| limit(steps, e.to_string()))?;
        if let Some(bytes) = net
            .attention_bytes(steps)
            .map(|b| b.saturating_mul(self.threads.max(1) as u64))
            && bytes > MAX_ATTENTION_BYTES
        {
            return Err(limit(
                steps,
                format!(
                    "its attention over {steps} steps needs about {:.1} GiB (limit {} GiB): \
                     predict fewer windows",
                    bytes as f64 / (1u64 << 30) as f64,
                    MAX_ATTENTION_BYTES >> 30
                ),
            ));
        }
        let horizon = self.horizon_windows * h;
        Ok(LongHorizonShape {
            window: h,
            context: self.context_windows * h,
            horizon,
            bin_width: horizon.div_ceil(self.bins).max(1),
        })
    }
}

/// The built-in simulator `model` was trained on, from its data description
/// (`simulator NAME: …`, as a run on a simulator records it); `None` for other data.
pub fn simulator_of(model: &Model) -> Option<String> {
    let rest = model.data().source.strip_prefix("simulator ")?;
    let name = &rest[..rest.find(':')?];
    mts3_sim::preset(name).is_ok().then(|| name.to_string())
}

/// Draws the setting's fresh trajectories from `simulator`, in the data's units: `sequences`
/// sequences of `(context_windows + horizon_windows) · H` steps, seed `setting.seed`, after
/// [`LongHorizon::check`].
///
/// # Errors
/// Those of [`LongHorizon::check`]; the simulator's.
pub fn long_horizon_data(model: &Model, simulator: &str, setting: &LongHorizon) -> Result<Dataset> {
    let shape = setting.check(model, simulator)?;
    draw(simulator, setting, &shape)
}

fn draw(simulator: &str, setting: &LongHorizon, shape: &LongHorizonShape) -> Result<Dataset> {
    Ok(mts3_sim::by_name(simulator)?
        .simulate(setting.sequences, shape.steps(), setting.seed)?
        .to_dataset()?)
}

/// Scores `model` on the long open loop of `setting` on fresh trajectories of `simulator`:
/// normalized with the model's own normalizer, the first `context_windows` windows observed,
/// the rest predicted open loop under the simulator's actions, and scored with
/// [`evaluate_model`] (the model's RMSE, NLL, coverage and CRPS and "hold the last
/// observation", in about `setting.bins` horizon bins).
///
/// # Errors
/// Those of [`LongHorizon::check`], before anything is drawn; [`LongHorizonError::Diverged`]
/// when the model's open-loop prediction overflows over the horizon.
pub fn evaluate_long_horizon(
    model: &Model,
    simulator: &str,
    setting: &LongHorizon,
) -> Result<Evaluation> {
    let shape = setting.check(model, simulator)?;
    let raw = draw(simulator, setting, &shape)?;
    let eval = EvalConfig {
        bin_width: shape.bin_width,
        coverage_levels: setting.coverage_levels.clone(),
        ..EvalConfig::default()
    };
    // The long open loop is an experiment on stability: a forecast that leaves the rollout
    // bounds is its finding, stated with the transitions' growth, not a partial score (the
    // evaluation's own warning line is left out: the error says it).
    let (evaluation, _warning) = crate::warnings::collect(|| {
        evaluate_model(
            model.forecaster(),
            model.normalizer(),
            &raw,
            shape.context,
            &eval,
            setting.threads.max(1),
            model.calibration(),
        )
    });
    let diverged = |mut reason: String| -> Result<Evaluation> {
        for t in transition_growth(model, shape.horizon)? {
            reason.push_str(&format!(
                "; {} has spectral radius {:.4} (10^{:.1} over {} applications)",
                t.name, t.spectral_radius, t.log10_growth_over_horizon, t.applications_over_horizon
            ));
        }
        Err(LongHorizonError::Diverged {
            kind: model.forecaster().kind(),
            horizon: shape.horizon,
            reason,
        }
        .into())
    };
    match evaluation {
        Ok(ev) => match &ev.model.diverged {
            Some(d) => diverged(d.sentence(ev.sequences)),
            None => Ok(ev),
        },
        Err(crate::Error::Model(e)) if e.is_overflow() => diverged(e.to_string()),
        // Diverged before the first predicted step: nothing to score.
        Err(crate::Error::Metrics(mts3_metrics::MetricsError::Empty { what }))
            if what.contains("left the bounds") =>
        {
            diverged(what)
        }
        Err(e) => Err(e),
    }
}

/// The growth of MTS3's learned transitions over `horizon` predicted steps: the fast transition
/// `fast.A` (applied every step), then each slow level's task transition `levelK.X` (applied
/// once a window); empty for a baseline.
///
/// # Errors
/// Parameter errors of a corrupt store.
pub fn transition_growth(model: &Model, horizon: usize) -> Result<Vec<TransitionGrowth>> {
    let Some(m) = model.mts3() else {
        return Ok(Vec::new());
    };
    let one = |id, every: usize| -> Result<TransitionGrowth> {
        let name = m.store.name(id)?.to_string();
        Ok(growth(name, m.store.value(id)?, every, horizon))
    };
    let mut out = vec![one(m.fast.a, 1)?];
    for level in &m.slow {
        out.push(one(level.x, level.stride)?);
    }
    Ok(out)
}

/// How fast a learned linear transition `M` grows or shrinks a state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TransitionGrowth {
    /// The parameter's name in the checkpoint (`fast.A`, `level1.X`, …).
    pub name: String,
    /// Base steps between two applications of `M` (1 for the fast level, the window for a
    /// slow one).
    pub steps_per_application: usize,
    /// Side of the square matrix (`2m`).
    pub size: usize,
    /// Spectral radius `ρ(M) = max |λ|` (see [`spectral_radius`]): the rate of growth (`> 1`) or
    /// decay (`< 1`) of the undriven state per application, in the long run.
    pub spectral_radius: f64,
    /// Largest singular value `‖M‖₂` (power iteration on `MᵀM`): the most one application can
    /// amplify any state.
    pub largest_singular_value: f64,
    /// Largest absolute row sum `‖M‖∞`.
    pub max_row_sum: f64,
    /// Applications over the evaluated horizon (`horizon / steps_per_application`).
    pub applications_over_horizon: usize,
    /// `log₁₀ ρ^applications`: orders of magnitude the undriven state grows (`> 0`) or decays
    /// (`< 0`) over the horizon (floored at `-300` for a nilpotent `M`).
    pub log10_growth_over_horizon: f64,
}

/// How well the predicted variance matches the error in one horizon bin.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BinCalibration {
    /// First horizon step of the bin (1 = the first predicted step).
    pub first: usize,
    /// Last horizon step, inclusive.
    pub last: usize,
    /// Mean predicted variance `σ²` over the bin's values, in the data's units.
    pub mean_variance: f64,
    /// Mean squared error of the predicted mean (the report's RMSE²), in the data's units.
    pub mse: f64,
    /// `mean_variance / mse`: 1 calibrated, `< 1` overconfident (the variance collapsed below
    /// the error), `> 1` underconfident (it exploded above it).
    pub variance_over_mse: f64,
    /// The model's mean squared error over hold-last's: `> 1` where it loses to holding the last
    /// observation.
    pub mse_over_hold_last: f64,
    /// Coverage of each configured central interval (nominal: the level).
    pub coverage: Option<Vec<f64>>,
}

/// The trend of [`BinCalibration::variance_over_mse`] at the end of the horizon.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum VarianceBehaviour {
    /// In the last bin the predicted variance is within a factor 4 of the squared error.
    Calibrated,
    /// In the last bin it is below a quarter of the squared error: the model is overconfident.
    Collapses,
    /// In the last bin it is above four times the squared error: the model is underconfident.
    Explodes,
}

/// What a model's long-horizon scores come from: for MTS3, the growth of its learned fast and
/// slow (task) transitions; for every model, the calibration of its variance per horizon bin.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagnostics {
    /// The model's kind (`[model] kind`).
    pub kind: &'static str,
    /// Predicted steps of the evaluation.
    pub horizon: usize,
    /// MTS3's transitions, fast first (`fast.A`), then each slow level's task transition
    /// (`levelK.X`); empty for a baseline.
    pub transitions: Vec<TransitionGrowth>,
    /// Calibration in each horizon bin of the evaluation.
    pub calibration: Vec<BinCalibration>,
    /// The variance's behaviour at the end of the horizon.
    pub variance: VarianceBehaviour,
    /// Mean predicted variance in the last bin over that in the first.
    pub variance_growth: f64,
    /// First horizon step of the first bin where the model's MSE exceeds hold-last's (`None`:
    /// it never does).
    pub loses_to_hold_last_from: Option<usize>,
}

/// [`Diagnostics`] of `model` from `evaluation` (one of [`evaluate_long_horizon`] or
/// [`evaluate_model`] of the same model).
///
/// # Errors
/// [`LongHorizonError::Setting`] when the evaluation has no scored bin, or its forecast is not
/// of the model's channels; parameter errors of a corrupt MTS3 store.
pub fn diagnose(model: &Model, evaluation: &Evaluation) -> Result<Diagnostics> {
    let net = model.forecaster();
    if evaluation.forecast.layout.channels() != model.obs_dim() {
        return Err(setting(format!(
            "the evaluation has {} channels, the model {}",
            evaluation.forecast.layout.channels(),
            model.obs_dim()
        )));
    }
    let horizon = evaluation.horizon;
    let transitions = transition_growth(model, horizon)?;
    let calibration = calibration(evaluation)?;
    let (Some(first), Some(last)) = (calibration.first(), calibration.last()) else {
        return Err(setting("the evaluation has no scored horizon bin"));
    };
    let variance = match last.variance_over_mse {
        r if r < 0.25 => VarianceBehaviour::Collapses,
        r if r > 4.0 => VarianceBehaviour::Explodes,
        _ => VarianceBehaviour::Calibrated,
    };
    Ok(Diagnostics {
        kind: net.kind(),
        horizon,
        variance,
        variance_growth: last.mean_variance / first.mean_variance,
        loses_to_hold_last_from: calibration
            .iter()
            .find(|b| b.mse_over_hold_last > 1.0)
            .map(|b| b.first),
        transitions,
        calibration,
    })
}

fn growth(name: String, t: &Tensor<f32>, every: usize, horizon: usize) -> TransitionGrowth {
    let n = t.rows();
    let m: Vec<f64> = t.as_slice().iter().map(|v| f64::from(*v)).collect();
    let rho = spectral_radius(&m, n);
    let applications = horizon / every.max(1);
    TransitionGrowth {
        name,
        steps_per_application: every,
        size: n,
        spectral_radius: rho,
        largest_singular_value: largest_singular_value(&m, n),
        max_row_sum: (0..n)
            .map(|i| m[i * n..(i + 1) * n].iter().map(|v| v.abs()).sum::<f64>())
            .fold(0.0, f64::max),
        applications_over_horizon: applications,
        log10_growth_over_horizon: (applications as f64 * rho.log10()).max(-300.0),
    }
}

fn calibration(ev: &Evaluation) -> Result<Vec<BinCalibration>> {
    let f = &ev.forecast;
    let (n, d) = (f.layout.sequences(), f.layout.channels());
    let origin = ev.model.origin;
    let mut out = Vec::new();
    for (b, h) in ev.model.bins.iter().zip(&ev.hold_last.bins) {
        let (Some(s), Some(hs)) = (&b.scores, &h.scores) else {
            continue;
        };
        let rows = (origin + b.bin.first - 1)..(origin + b.bin.last).min(f.layout.steps());
        let span = f.layout.index(rows.start, 0, 0)..f.layout.index(rows.end, 0, 0);
        let values = (rows.len() * n * d).max(1);
        let mean_variance = f.var[span].iter().map(|v| f64::from(*v)).sum::<f64>() / values as f64;
        let mse = s.rmse * s.rmse;
        out.push(BinCalibration {
            first: b.bin.first,
            last: b.bin.last,
            mean_variance,
            mse,
            variance_over_mse: mean_variance / mse,
            mse_over_hold_last: mse / (hs.rmse * hs.rmse),
            coverage: s.coverage.clone(),
        });
    }
    Ok(out)
}

fn frobenius(a: &[f64]) -> f64 {
    a.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// The spectral radius `max |λ|` of the row-major `n × n` matrix `m`
/// ([`mts3_belief::spectral_radius`]: Gelfand's formula, forty squarings); NaN for a matrix
/// with a non-finite entry or of the wrong size.
pub fn spectral_radius(m: &[f64], n: usize) -> f64 {
    mts3_belief::spectral_radius(m, n).unwrap_or(f64::NAN)
}

/// The largest singular value of the row-major `n × n` matrix `m`: power iteration on `MᵀM`.
fn largest_singular_value(m: &[f64], n: usize) -> f64 {
    // A start with a component along every direction (not orthogonal to the top one).
    let mut v: Vec<f64> = (0..n).map(|i| 1.0 + 0.1 * i as f64).collect();
    let mut sigma = 0.0;
    for _ in 0..500 {
        let mv: Vec<f64> = (0..n)
            .map(|i| (0..n).map(|j| m[i * n + j] * v[j]).sum())
            .collect();
        let w: Vec<f64> = (0..n)
            .map(|j| (0..n).map(|i| m[i * n + j] * mv[i]).sum())
            .collect();
        let norm = frobenius(&w);
        if norm == 0.0 || !norm.is_finite() {
            return if norm == 0.0 { 0.0 } else { f64::NAN };
        }
        let next = norm.sqrt() / frobenius(&v).sqrt();
        v = w.iter().map(|x| x / norm).collect();
        let done = (next - sigma).abs() <= 1e-12 * next;
        sigma = next;
        if done {
            break;
        }
    }
    sigma
}
