//! MTS3 as a [`Forecaster`]: what the trainer, the prediction protocol and the program of
//! `mts3-train` ask of a model, answered by [`Mts3::forecast_with`].

use mts3_nn::{ParamStore, Tape, Var};
use mts3_train::{Forecaster, Result, SeqBatch};

use crate::Mts3;

impl Forecaster for Mts3<f32> {
    fn kind(&self) -> &'static str {
        "mts3"
    }

    fn obs_dim(&self) -> usize {
        self.config().obs_dim
    }

    fn act_dim(&self) -> usize {
        self.config().act_dim
    }

    fn store(&self) -> &ParamStore<f32> {
        &self.store
    }

    fn store_mut(&mut self) -> &mut ParamStore<f32> {
        &mut self.store
    }

    /// [`ModelConfig::window`](crate::ModelConfig::window).
    fn window(&self, steps: usize) -> usize {
        self.config().window(steps)
    }

    fn check_steps(&self, steps: usize) -> Result<()> {
        self.config().check_steps(steps)
    }

    fn forward_with(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
    ) -> Result<(Var, Var)> {
        Ok(self.forecast_with(store, tape, batch, false, 0)?.pred)
    }

    fn predict_with(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
    ) -> Result<(Var, Var)> {
        Ok(self.forecast_with(store, tape, batch, true, 0)?.pred)
    }

    /// Without the decoders on the steps before `read_from`.
    fn forecast_from(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
        rollout: bool,
        read_from: usize,
    ) -> Result<(Var, Var)> {
        Ok(self
            .forecast_with(store, tape, batch, rollout, read_from)?
            .pred)
    }

    fn config_value(&self) -> Result<serde_json::Value> {
        serde_json::to_value(self.config().as_config()).map_err(mts3_train::ModelError::config_json)
    }

    fn train_nll_eps(&self) -> f64 {
        self.config().compat.train_nll_eps()
    }

    fn eval_nll_eps(&self) -> f64 {
        self.config().compat.eval_nll_eps()
    }

    fn constrain(&mut self) -> Result<()> {
        self.limit_transitions()
    }
}
