//! A trained model with everything needed to use it on raw data: the network, the normalizer and
//! what the data was; saved and loaded as one checkpoint file.

use std::path::Path;

use mts3_data::Normalizer;
use mts3_metrics::{Forecast, Layout};
use mts3_ssm::Mts3;
use mts3_train::{Forecaster, TrainConfig};

use crate::checkpoint::{Checkpoint, DataDescription};
use crate::error::{Error, Result};
use crate::network::Network;

/// A trained model (MTS3 or a baseline) in the data's own units.
///
/// ```no_run
/// # fn main() -> mts3_run::Result<()> {
/// let model = mts3_run::Model::load("mts3-demo/checkpoint.safetensors".as_ref())?;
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
                calibration: None,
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

    /// The variance calibration applied to its predictions, if one was fitted.
    pub fn calibration(&self) -> Option<&mts3_metrics::VarianceCalibration> {
        self.checkpoint.calibration.as_ref()
    }

    /// Sets (or, with `None`, removes) the variance calibration applied to its predictions.
    ///
    /// # Errors
    /// [`Error::Usage`] for scales of another channel count or outside
    /// [`mts3_metrics::SCALE_RANGE`].
    pub fn set_calibration(
        &mut self,
        calibration: Option<mts3_metrics::VarianceCalibration>,
    ) -> Result<()> {
        if let Some(c) = &calibration
            && (c.variance_scale.len() != self.obs_dim()
                || c.variance_scale.iter().any(|s| {
                    !(mts3_metrics::SCALE_RANGE.0..=mts3_metrics::SCALE_RANGE.1).contains(s)
                }))
        {
            return Err(Error::Usage(format!(
                "a calibration of {} variance scales for a model of {} channels (each within {:?})",
                c.variance_scale.len(),
                self.obs_dim(),
                mts3_metrics::SCALE_RANGE
            )));
        }
        self.checkpoint.calibration = calibration;
        Ok(())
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

    /// Observed steps of the long-horizon protocol for sequences of `steps` steps, as this
    /// model was trained and selected: its training settings' `context_steps`, or their
    /// `context_windows` windows of its window `H` ([`TrainConfig::context`]; 2 windows for a
    /// checkpoint without training settings).
    pub fn context_steps(&self, steps: usize) -> usize {
        let h = self.forecaster().window(steps);
        match &self.checkpoint.train {
            Some(t) => t.context(h),
            None => 2 * h,
        }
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
        // The caller's arrays as a dataset (batch-major, as given), normalized, the unobserved
        // steps zero, through the core's protocol (`mts3_train::predict_horizon`: `predict_steps`,
        // the one that validation and `mts3 eval` run, reading the rows from `o_C` on).
        let mut obs = mts3_train::bounds::try_zeroed::<f32>(n * t * d, "the prediction's inputs")?;
        for j in 0..n {
            obs[j * t * d..(j * t + c) * d].copy_from_slice(&context[j * c * d..(j + 1) * c * d]);
        }
        let mut act = mts3_train::bounds::try_zeroed::<f32>(n * t * a, "the prediction's actions")?;
        act.copy_from_slice(actions);
        self.normalizer().obs.apply(&mut obs);
        self.normalizer().act.apply(&mut act);
        for j in 0..n {
            obs[(j * t + c) * d..(j + 1) * t * d].fill(0.0);
        }
        let targets = mts3_train::bounds::try_zeroed::<f32>(n * t * d, "the prediction's targets")?;
        let meta = mts3_data::Metadata::new(
            self.data().obs_channels.clone(),
            self.data().act_channels.clone(),
            self.data().rate_hz,
            "the caller's arrays",
        );
        let data = mts3_data::Dataset::new(n, t, obs, act, targets, meta)?;
        let threads = std::thread::available_parallelism().map_or(1, |k| k.get().min(8));
        // The checked prediction: a level whose belief overflows or leaves the plausible range
        // stops it with the step and the level (`ModelError::RolloutDiverged`), before any
        // filter op's own "NaN or infinity" and before an absurd mean reaches the user.
        let f = mts3_train::predict_horizon(self.forecaster(), &data, c, threads)?;
        let steps = t - c + 1;
        let len = n.saturating_mul(steps).saturating_mul(d);
        let mut mean = mts3_train::bounds::try_zeroed::<f32>(len, "the predicted means")?;
        let mut var = mts3_train::bounds::try_zeroed::<f32>(len, "the predicted variances")?;
        // Row `s` of the forecast (time-major) predicts `o_{s+1}`: keep rows `c − 1 …`.
        let from = (c - 1) * n * d;
        mean.copy_from_slice(&f.mean[from..]);
        var.copy_from_slice(&f.var[from..]);
        if let Some(c) = self.calibration() {
            for (i, v) in var.iter_mut().enumerate() {
                *v *= c.variance_scale[i % d] as f32;
            }
        }
        self.normalizer().targets.invert(&mut mean);
        self.normalizer().targets.invert_variance(&mut var);
        // Inverting the normalization can still overflow `f32` for a data scale near its limit.
        if let Some(i) = mean.iter().chain(&var).position(|v| !v.is_finite()) {
            let i = i % mean.len();
            return Err(Error::Model(mts3_train::ModelError::RolloutDiverged {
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
