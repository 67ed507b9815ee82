//! A trained model with everything needed to use it on raw data: the network, the normalizer and
//! what the data was; saved and loaded as one checkpoint file.

use std::path::Path;

use mts3_data::Normalizer;
use mts3_metrics::{Forecast, Layout};
use mts3_nn::Tensor;
use mts3_ssm::{Forecaster, Mts3, SeqBatch, TrainConfig};

use crate::checkpoint::{Checkpoint, DataDescription};
use crate::error::{Error, Result};
use crate::network::Network;

/// A trained model (MTS3 or a baseline) in the data's own units.
///
/// ```no_run
/// # fn main() -> mts3::Result<()> {
/// let model = mts3::Model::load("mts3-demo/checkpoint.safetensors".as_ref())?;
/// let (d, a) = (model.obs_dim(), model.act_dim());
/// // One sequence: 60 observed steps, then actions for the whole 300-step plan.
/// let context = vec![0.0f32; 60 * d];
/// let actions = vec![0.0f32; 300 * a];
/// let f = model.predict(&context, &actions, 1)?; // rows o_60 … o_300
/// let last = f.layout.index(f.layout.steps() - 1, 0, 0);
/// println!("o_300 ≈ {:?} ± {:?}", &f.mean[last..last + d], &f.var[last..last + d]);
/// # Ok(()) }
/// ```
#[derive(Debug)]
pub struct Model {
    checkpoint: Checkpoint,
}

impl Model {
    /// A model of a trained network, its normalizer and a description of its data.
    pub fn new(
        net: Network,
        normalizer: Normalizer,
        data: DataDescription,
        train: Option<TrainConfig>,
    ) -> Self {
        Self {
            checkpoint: Checkpoint {
                model: net,
                normalizer,
                data,
                train,
                crate_version: env!("CARGO_PKG_VERSION").to_string(),
            },
        }
    }

    /// Loads a checkpoint written by [`Model::save`] or `mts3 train`; checks format version,
    /// names and shapes of every tensor.
    pub fn load(path: &Path) -> Result<Self> {
        Ok(Self {
            checkpoint: Checkpoint::load(path)?,
        })
    }

    /// Writes the checkpoint atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        self.checkpoint.save(path)
    }

    /// The network (it works in normalized units).
    pub fn net(&self) -> &Network {
        &self.checkpoint.model
    }

    /// The network as a forecaster (it works in normalized units).
    pub fn forecaster(&self) -> &dyn Forecaster {
        self.checkpoint.model.forecaster()
    }

    /// The MTS3 network, when the model is one (the streaming filter needs it).
    pub fn mts3(&self) -> Option<&Mts3<f32>> {
        self.checkpoint.model.as_mts3()
    }

    /// The normalizer fitted on the training data.
    pub fn normalizer(&self) -> &Normalizer {
        &self.checkpoint.normalizer
    }

    /// What the model was trained on.
    pub fn data(&self) -> &DataDescription {
        &self.checkpoint.data
    }

    /// The checkpoint behind this model.
    pub fn checkpoint(&self) -> &Checkpoint {
        &self.checkpoint
    }

    /// Trainable parameters (every value of the parameter store).
    pub fn parameters(&self) -> usize {
        let store = self.forecaster().store();
        store
            .ids()
            .filter_map(|id| store.value(id).ok())
            .map(|t| t.as_slice().len())
            .sum()
    }

    /// Observation channels.
    pub fn obs_dim(&self) -> usize {
        self.forecaster().obs_dim()
    }

    /// Action channels.
    pub fn act_dim(&self) -> usize {
        self.forecaster().act_dim()
    }

    /// Predicts the observations after an observed context under planned actions.
    ///
    /// `context`: `N × C × D` observations `o_0 … o_{C−1}`; `actions`: `N × T × A` actions
    /// `a_0 … a_{T−1}` with `T ≥ C` (`a_t` acts after `o_t`), all row-major in the data's units.
    /// Returns the predictions of `o_C … o_T` in the data's units: a [`Forecast`] of
    /// `T − C + 1` rows × `N` × `D`, time-major (row `k` of sequence `n` predicts `o_{C+k}`), all
    /// of it horizon (`context` 0). `T` must be a multiple of the top window (the slow scale's
    /// abstract action summarises each window's planned actions).
    pub fn predict(&self, context: &[f32], actions: &[f32], sequences: usize) -> Result<Forecast> {
        let (d, a) = (self.obs_dim(), self.act_dim());
        let n = sequences;
        let shape = |what: &str, detail: String| Error::Usage(format!("{what}: {detail}"));
        if n == 0 {
            return Err(shape("sequences", "need at least one".into()));
        }
        if context.is_empty() || context.len() % (n * d) != 0 {
            return Err(shape(
                "context",
                format!(
                    "{} values is not {n} sequences × C steps × {d} channels (C ≥ 1)",
                    context.len()
                ),
            ));
        }
        if actions.is_empty() || actions.len() % (n * a) != 0 {
            return Err(shape(
                "actions",
                format!(
                    "{} values is not {n} sequences × T steps × {a} channels",
                    actions.len()
                ),
            ));
        }
        let c = context.len() / (n * d);
        let t = actions.len() / (n * a);
        if t < c {
            return Err(shape(
                "actions",
                format!("{t} steps of actions for {c} observed steps: need T ≥ C"),
            ));
        }
        if let Some(top) = self.mts3().and_then(|m| m.config().strides.last().copied())
            && t % top != 0
        {
            return Err(shape(
                "actions",
                format!(
                    "T = {t} steps is not a multiple of the model's top window {top}: plan whole windows"
                ),
            ));
        }
        for (what, buf) in [("context", context), ("actions", actions)] {
            if let Some(i) = buf.iter().position(|v| !v.is_finite()) {
                return Err(shape(
                    what,
                    format!("non-finite value {} at index {i}", buf[i]),
                ));
            }
        }
        // Time-major, normalized model inputs.
        let mut obs = mts3_ssm::bounds::try_zeroed::<f32>(t * n * d, "the prediction's inputs")?;
        let mut act = mts3_ssm::bounds::try_zeroed::<f32>(t * n * a, "the prediction's actions")?;
        for j in 0..n {
            for s in 0..t {
                let row = s * n + j;
                if s < c {
                    obs[row * d..(row + 1) * d]
                        .copy_from_slice(&context[(j * c + s) * d..(j * c + s + 1) * d]);
                }
                act[row * a..(row + 1) * a]
                    .copy_from_slice(&actions[(j * t + s) * a..(j * t + s + 1) * a]);
            }
        }
        self.normalizer().obs.apply(&mut obs);
        self.normalizer().act.apply(&mut act);
        let observed: Vec<bool> = (0..t * n).map(|r| r / n < c).collect();
        for r in 0..t * n {
            if !observed[r] {
                obs[r * d..(r + 1) * d].fill(0.0);
            }
        }
        let batch = SeqBatch {
            batch: n,
            steps: t,
            obs: Tensor::from_slice(t * n, d, &obs)?,
            act: Tensor::from_slice(t * n, a, &act)?,
            observed,
        };
        let mut tape = mts3_nn::Tape::new();
        let net = self.forecaster();
        net.check_steps(t)?;
        // The checked prediction: a level whose belief overflows or leaves the plausible range
        // stops it with the step and the level (`SsmError::RolloutDiverged`), before any
        // filter op's own "NaN or infinity" and before an absurd mean reaches the user.
        let (pred_mean, pred_var) = net.predict_with(net.store(), &mut tape, &batch)?;
        let pm = tape.value(pred_mean)?.as_slice();
        let pv = tape.value(pred_var)?.as_slice();
        let steps = t - c + 1;
        let len = n.saturating_mul(steps).saturating_mul(d);
        let mut mean = mts3_ssm::bounds::try_zeroed::<f32>(len, "the predicted means")?;
        let mut var = mts3_ssm::bounds::try_zeroed::<f32>(len, "the predicted variances")?;
        for j in 0..n {
            for k in 0..steps {
                // Row `s` of the trace predicts `o_{s+1}`.
                let src = ((c - 1 + k) * n + j) * d;
                let dst = (k * n + j) * d;
                mean[dst..dst + d].copy_from_slice(&pm[src..src + d]);
                var[dst..dst + d].copy_from_slice(&pv[src..src + d]);
            }
        }
        self.normalizer().targets.invert(&mut mean);
        self.normalizer().targets.invert_variance(&mut var);
        // Inverting the normalization can still overflow `f32` for a data scale near its limit.
        if let Some(i) = mean.iter().chain(&var).position(|v| !v.is_finite()) {
            let i = i % mean.len();
            return Err(Error::Ssm(mts3_ssm::SsmError::RolloutDiverged {
                level: "the data's units (after inverting the normalization)".into(),
                step: c - 1 + i / (n * d),
                steps: t,
                sequence: (i / d) % n,
                value: "NaN or infinity".into(),
            }));
        }
        Ok(Forecast::new(Layout::new(steps, n, d)?, 0, mean, var)?)
    }
}
