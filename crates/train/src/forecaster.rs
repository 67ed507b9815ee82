//! [`Forecaster`]: what the trainer, the prediction protocol and the program ask of a model —
//! MTS3 and every baseline of `mts3-baselines` alike.
//!
//! A forecaster maps a batch of sequences — observations with their observed flags, and every
//! action — to a Gaussian (mean, variance) prediction of the next observation at every step,
//! recorded on a [`Tape`] so the same trainer can back-propagate through it. Training
//! ([`Training`](crate::Training)) fits it by the Gaussian NLL of the next observation under
//! the imputation masks of docs/math.md §13; [`predict`](crate::predict()) asks it the long-horizon
//! question of docs/math.md §15 by observing the first `context_windows·H` steps only.

use mts3_nn::{ParamStore, Tape, Var};

use crate::batch::SeqBatch;
use crate::error::Result;

/// A model trained by [`Training`](crate::Training) and asked by [`predict`](crate::predict()).
///
/// # Contract
/// [`forward_with`](Self::forward_with) returns `(mean, var)`, each `T·B × D` time-major (row
/// `t·B + b`), row `(t, b)` the Gaussian prediction of sequence `b`'s observation `o_{t+1}` (the
/// training target of step `t`), with every variance positive. Row `t` may depend on
/// every action and on the observations of steps `s ≤ t` whose flag is set; it must not depend
/// on any observation of a step `s > t`, nor on an observation whose flag is clear (so zeroing
/// the observations after the context of [`predict`](crate::predict()) leaves its forecast
/// bit-identical). A model that rolls out on its own predictions does so inside `forward_with`.
///
/// The trait is object-safe: the program holds a `Box<dyn Forecaster>` of the kind its config
/// names.
pub trait Forecaster: Send + Sync {
    /// The model's name as the config writes it (`[model] kind`), e.g. `"mts3"`, `"lstm"`.
    fn kind(&self) -> &'static str;

    /// Observation channels `D`.
    fn obs_dim(&self) -> usize;

    /// Action channels `A`.
    fn act_dim(&self) -> usize;

    /// The trainable parameters, by name.
    fn store(&self) -> &ParamStore<f32>;

    /// The trainable parameters, to update.
    fn store_mut(&mut self) -> &mut ParamStore<f32>;

    /// The window length `H` for sequences of `steps` steps: the unit of the imputation masks
    /// (docs/math.md §13: whole windows are masked) and of the evaluation protocol's context
    /// (`context_windows·H` observed steps, docs/math.md §15). MTS3 uses its first slow level's stride;
    /// a baseline uses the window its config names, so that models compared are trained and
    /// scored on the same masks and contexts.
    fn window(&self, steps: usize) -> usize;

    /// Checks that sequences of `steps` steps fit the model (e.g. a multiple of every stride).
    ///
    /// # Errors
    /// A shape error saying what length would fit.
    fn check_steps(&self, steps: usize) -> Result<()>;

    /// Records the forecast of `batch` on `tape` with the parameter values of `store`, a clone
    /// of [`store`](Self::store) (one per worker thread in training): see the trait's contract.
    ///
    /// # Errors
    /// Shape errors for a batch that does not fit the model; [`ModelError::Nn`] when a layer
    /// overflows.
    ///
    /// [`ModelError::Nn`]: crate::ModelError::Nn
    fn forward_with(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
    ) -> Result<(Var, Var)>;

    /// Records an open-loop prediction of `batch` like [`forward_with`](Self::forward_with) and
    /// checks it: every value finite and within
    /// [`ROLLOUT_MEAN_BOUND`](crate::predict::ROLLOUT_MEAN_BOUND) /
    /// [`ROLLOUT_VAR_BOUND`](crate::predict::ROLLOUT_VAR_BOUND). [`predict`](crate::predict())
    /// and `mts3::Model::predict` call this; training calls `forward_with`. MTS3 checks each
    /// level's beliefs as well, so that its error names the level that diverged.
    ///
    /// # Errors
    /// [`ModelError::RolloutDiverged`](crate::ModelError::RolloutDiverged) naming the first step
    /// and sequence out of range; those of `forward_with`.
    fn predict_with(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
    ) -> Result<(Var, Var)> {
        let out = self.forward_with(store, tape, batch)?;
        crate::rollout::check_rollout(tape, out, batch.batch, batch.steps, "the model's output")?;
        Ok(out)
    }

    /// Records a forecast of `batch` of which only the predictions of steps `read_from..` are
    /// read (the protocol's scoring: validation, [`predict_horizon`](crate::predict_horizon)):
    /// [`predict_with`](Self::predict_with) when `rollout`, else
    /// [`forward_with`](Self::forward_with). A forecaster may leave the earlier rows zero and
    /// skip their work (MTS3 does not decode them); the later rows must be those of the full
    /// forecast. The default records every row.
    ///
    /// # Errors
    /// Those of `predict_with` or `forward_with`.
    fn forecast_from(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
        rollout: bool,
        read_from: usize,
    ) -> Result<(Var, Var)> {
        let _ = read_from;
        if rollout {
            self.predict_with(store, tape, batch)
        } else {
            self.forward_with(store, tape, batch)
        }
    }

    /// The model's configuration as JSON, saved with a training state so that a resume onto a
    /// differently configured model is refused.
    ///
    /// # Errors
    /// [`ModelError::Config`](crate::ModelError::Config) if the configuration cannot be written
    /// as JSON (never a silent `null`: it is compared on resume).
    fn config_value(&self) -> Result<serde_json::Value>;

    /// Bytes of attention weights (the softmax weights its attention saves) the model records
    /// predicting one sequence of `steps` steps, for the memory checks before a long prediction;
    /// `None` for a model without attention. Saturates instead of overflowing.
    fn attention_bytes(&self, steps: usize) -> Option<u64> {
        let _ = steps;
        None
    }

    /// Projects the parameters back onto the model's constraints after an optimiser step (MTS3's
    /// `stable_transitions`); most models have none.
    ///
    /// # Errors
    /// A model whose parameters cannot be projected (e.g. a non-finite transition).
    fn constrain(&mut self) -> Result<()> {
        Ok(())
    }

    /// Variance epsilon of the training NLL (docs/math.md §17's `epsilons`; 0 for the paper).
    fn train_nll_eps(&self) -> f64 {
        0.0
    }

    /// Variance epsilon of the validation and evaluation NLL.
    fn eval_nll_eps(&self) -> f64 {
        0.0
    }
}
