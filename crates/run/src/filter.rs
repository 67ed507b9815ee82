//! The streaming filter in the data's units: [`mts3_ssm::StreamingFilter`] behind the model's normalizer.
//!
//! Queue the planned actions with [`Filter::push_actions`], then call [`Filter::step`] once per
//! control step with the new observation (or `None` when it is missing) and read the predicted
//! next observation. A window's first step needs that whole window's actions queued (the slow
//! scale summarises each window's plan; see [`mts3_ssm::stream`]). No allocation per step.

use mts3_data::Normalizer;

use crate::error::{Error, Result};
use crate::model::Model;

/// One step's prediction of the next observation, in the data's units.
#[derive(Debug, Clone, Copy)]
pub struct StepOutput<'a> {
    /// Index `t` of the step just taken; the prediction is of `o_{t+1}`.
    pub step: usize,
    /// Mean, `D`.
    pub mean: &'a [f32],
    /// Variance, `D`.
    pub var: &'a [f32],
}

/// A trained model run online, one step at a time (see the [module docs](self)).
#[derive(Debug, Clone)]
pub struct Filter {
    inner: mts3_ssm::StreamingFilter,
    normalizer: Normalizer,
    obs: Vec<f32>,
    act: Vec<f32>,
    mean: Vec<f32>,
    var: Vec<f32>,
    /// The model's variance calibration (1 per channel without one).
    variance_scale: Vec<f32>,
}

impl Filter {
    /// A filter of `model` whose queue holds twice the top window of planned actions.
    pub fn new(model: &Model) -> Result<Self> {
        let net = model.mts3().ok_or_else(|| {
            Error::Usage(format!(
                "the streaming filter runs MTS3 models; this checkpoint holds a `{}` model",
                model.forecaster().kind()
            ))
        })?;
        let inner = mts3_ssm::StreamingFilter::new(net)?;
        let (d, a) = (model.obs_dim(), model.act_dim());
        let capacity = inner.capacity();
        Ok(Self {
            inner,
            normalizer: model.normalizer().clone(),
            obs: vec![0.0; d],
            act: vec![0.0; capacity * a],
            mean: vec![0.0; d],
            var: vec![0.0; d],
            variance_scale: match model.calibration() {
                Some(c) => c.variance_scale.iter().map(|&s| s as f32).collect(),
                None => vec![1.0; d],
            },
        })
    }

    /// Queues planned actions (`n × A` row-major, the data's units), applied at the next `n`
    /// steps. All or nothing.
    pub fn push_actions(&mut self, actions: &[f32]) -> Result<()> {
        if actions.len() > self.act.len() {
            return Err(Error::Usage(format!(
                "{} action values overflow the queue of {} steps",
                actions.len(),
                self.inner.capacity()
            )));
        }
        let buf = &mut self.act[..actions.len()];
        buf.copy_from_slice(actions);
        self.normalizer.act.apply(buf);
        Ok(self.inner.push_actions(buf)?)
    }

    /// Advances one step with `obs` (`D` values in the data's units, `None` = missing) and the
    /// next queued action; returns the prediction of the next observation.
    pub fn step(&mut self, obs: Option<&[f32]>) -> Result<StepOutput<'_>> {
        let obs = match obs {
            Some(o) => {
                if o.len() != self.obs.len() {
                    return Err(Error::Usage(format!(
                        "observation: expected {} values, got {}",
                        self.obs.len(),
                        o.len()
                    )));
                }
                self.obs.copy_from_slice(o);
                self.normalizer.obs.apply(&mut self.obs);
                Some(&self.obs[..])
            }
            None => None,
        };
        let p = self.inner.step(obs)?;
        let step = p.step;
        self.mean.copy_from_slice(p.mean);
        self.var.copy_from_slice(p.var);
        data_units(
            &self.variance_scale,
            &self.normalizer,
            &mut self.mean,
            &mut self.var,
        );
        Ok(StepOutput {
            step,
            mean: &self.mean,
            var: &self.var,
        })
    }

    /// Observation channels `D`.
    pub fn obs_dim(&self) -> usize {
        self.obs.len()
    }

    /// Action channels `A`.
    pub fn act_dim(&self) -> usize {
        self.normalizer.act.mean.len()
    }

    /// Actions in the data's units to the model's (in place).
    pub(crate) fn normalize_actions(&self, act: &mut [f32]) {
        self.normalizer.act.apply(act);
    }

    /// An observation in the data's units to the model's (in place).
    pub(crate) fn normalize_observation(&self, obs: &mut [f32]) {
        self.normalizer.obs.apply(obs);
    }

    /// One step's prediction in the model's units to the data's (in place): the variance
    /// calibration, then the normalizer's inverse.
    pub(crate) fn to_data_units(&self, mean: &mut [f32], var: &mut [f32]) {
        data_units(&self.variance_scale, &self.normalizer, mean, var);
    }

    /// Starts a new sequence: initial beliefs, empty queue.
    pub fn reset(&mut self) {
        self.inner.reset();
    }

    /// The filter in the model's normalized units (beliefs, queue, cost).
    pub fn inner(&self) -> &mts3_ssm::StreamingFilter {
        &self.inner
    }
}

/// A prediction in the model's units to the data's (in place): the variance calibration
/// `scale`, then the normalizer's inverse.
fn data_units(scale: &[f32], normalizer: &Normalizer, mean: &mut [f32], var: &mut [f32]) {
    for (v, s) in var.iter_mut().zip(scale) {
        *v *= s;
    }
    normalizer.targets.invert(mean);
    normalizer.targets.invert_variance(var);
}

impl Model {
    /// A streaming filter of this model (see [`Filter`]).
    pub fn filter(&self) -> Result<Filter> {
        Filter::new(self)
    }
}
