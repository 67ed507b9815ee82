//! The LSTM and GRU baselines (paper §5, baselines (a) "RNNs"; appendix E): a deterministic
//! recurrent network with the encoder and decoder every recurrent model of the paper shares,
//! predicting a Gaussian over the next observation.
//!
//! Per step `t`, for each sequence:
//!
//! ```text
//! w_t = W₂ ReLU(W₁ [o_t·f_t, f_t] + b₁) + b₂          observation encoder (120, ReLU; latent obs)
//! s_t = cell(s_{t−1}, [w_t, f_t, a_t])                 LSTM or GRU, s_{−1} = 0 (latent state)
//! u_t = ReLU(V₁ h_t + c₁)                              observation decoder (120, ReLU)
//! μ_t = V_μ u_t + c_μ,  σ²_t = softplus(V_σ u_t + c_σ) + 10⁻⁴     prediction of o_{t+1}
//! ```
//!
//! with `f_t ∈ {0, 1}` the observation flag: a masked observation enters as zeros together with
//! its flag, so row `t` depends on no observation whose flag is clear, nor on any of a later
//! step, as `mts3_train::Forecaster`'s contract asks. The long-horizon protocol's open-loop
//! prediction is exactly this with the flags clear, so the model needs no rollout of its own:
//! over the horizon the cell runs on the logged actions alone. `h_t` is the cell's output (the
//! LSTM's hidden state, not its memory cell; the GRU's state).
//!
//! The authors' public code (`agent/worldModels/RNN.py` of ALRhub/MTS3) builds its RNN baseline
//! differently: an action encoder and a second encoder before the cell, `5·lod` hidden units,
//! and no flag input (masked observations enter as zeros only). We follow the paper's appendix
//! E (its tables' latent state is `3·lod`) and give the cell the flag, so that it can tell a
//! masked step from an observation of zeros.
//!
//! The encoder and decoder run as one product each over all `T·B` rows, outside the
//! recurrence; the recurrence is one fused tape op (`mts3_nn::layers::GruSeqOp` for the GRU,
//! [`LstmSeqOp`] for the LSTM). The whole sequence is back-propagated: the paper mentions no
//! truncation for its RNN baselines.

mod config;
mod lstm_seq;

pub use config::{Cell, CheckedRecurrentConfig, RecurrentConfig};
pub use lstm_seq::LstmSeqOp;

use std::sync::Arc;

use mts3_kernels::Real;
use mts3_nn::{CustomOp, GruCell, Linear, LstmCell, ParamStore, Tape, Tensor, Var};
use mts3_train::{Forecaster, ModelError, Result, SeqBatch};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The observation encoder (appendix E: one fully connected layer with ReLU, then a linear
/// output): `[o·f, f]` (`D + 1`) → `encoder_hidden` → `latent_obs`.
#[derive(Debug, Clone, Copy)]
pub struct ObservationEncoder {
    /// Fully connected layer, followed by ReLU.
    pub hidden: Linear,
    /// Linear output, the latent observation.
    pub out: Linear,
}

/// The observation decoder (appendix E: one fully connected layer with ReLU, then linear
/// outputs): `latent_state` → `decoder_hidden` → mean and variance (`softplus + 10⁻⁴`) of `D`.
#[derive(Debug, Clone, Copy)]
pub struct ObservationDecoder {
    /// Fully connected layer, followed by ReLU.
    pub hidden: Linear,
    /// Mean head.
    pub mean: Linear,
    /// Variance head (before the softplus).
    pub var: Linear,
}

/// The recurrent cell's parameters, in PyTorch's layout (`weight_ih`, `weight_hh`, `bias_ih`,
/// `bias_hh`).
#[derive(Debug, Clone)]
pub enum RecurrentCell<T: Real> {
    /// LSTM, run by [`LstmSeqOp`].
    Lstm(LstmCell<T>),
    /// GRU, run by `mts3_nn::layers::GruSeqOp`.
    Gru(GruCell<T>),
}

/// The LSTM or GRU baseline with its parameters, named `"{kind}.encoder.hidden.weight"`, …,
/// `"{kind}.cell.weight_ih"`, …, `"{kind}.decoder.var.bias"` (`kind` = `lstm` / `gru`).
///
/// Generic over the scalar so that gradient checks run in `f64`; the program and the trainer
/// use `RecurrentForecaster<f32>`, the [`Forecaster`].
pub struct RecurrentForecaster<T: Real> {
    config: CheckedRecurrentConfig,
    /// Parameters, by name.
    pub store: ParamStore<T>,
    /// Observation encoder.
    pub encoder: ObservationEncoder,
    /// Recurrent cell.
    pub cell: RecurrentCell<T>,
    /// Observation decoder.
    pub decoder: ObservationDecoder,
    lstm_op: Arc<dyn CustomOp<T>>,
}

impl<T: Real> std::fmt::Debug for RecurrentForecaster<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecurrentForecaster")
            .field("config", &self.config)
            .field("parameters", &self.store.num_scalars())
            .finish()
    }
}

impl<T: Real> RecurrentForecaster<T> {
    /// Builds the model with parameters drawn from `seed` (PyTorch's default initialisations:
    /// U(±1/√fan_in) for the linear layers, U(±1/√latent_state) for the cell). Names and shapes
    /// depend on the config only, so a model rebuilt with another seed takes saved values by
    /// name.
    ///
    /// # Errors
    /// [`ModelError::Nn`] if a layer refuses its sizes (a checked config has none such).
    pub fn new(config: CheckedRecurrentConfig, seed: u64) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut store = ParamStore::new();
        let s = &mut store;
        let k = config.cell.kind();
        let (d, a) = (config.obs_dim, config.act_dim);
        let (m, h) = (config.latent_obs, config.latent_state);
        let (eh, dh) = (config.encoder_hidden, config.decoder_hidden);
        let encoder = ObservationEncoder {
            hidden: Linear::new(s, &format!("{k}.encoder.hidden"), d + 1, eh, true, &mut rng)?,
            out: Linear::new(s, &format!("{k}.encoder.out"), eh, m, true, &mut rng)?,
        };
        // The cell's input: the latent observation, the flag, the action.
        let cell_in = m + 1 + a;
        let name = format!("{k}.cell");
        let cell = match config.cell {
            Cell::Lstm => RecurrentCell::Lstm(LstmCell::new(s, &name, cell_in, h, &mut rng)?),
            Cell::Gru => RecurrentCell::Gru(GruCell::new(s, &name, cell_in, h, &mut rng)?),
        };
        let decoder = ObservationDecoder {
            hidden: Linear::new(s, &format!("{k}.decoder.hidden"), h, dh, true, &mut rng)?,
            mean: Linear::new(s, &format!("{k}.decoder.mean"), dh, d, true, &mut rng)?,
            var: Linear::new(s, &format!("{k}.decoder.var"), dh, d, true, &mut rng)?,
        };
        Ok(Self {
            config,
            store,
            encoder,
            cell,
            decoder,
            lstm_op: Arc::new(LstmSeqOp::default()),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &CheckedRecurrentConfig {
        &self.config
    }

    /// Records the forecast of `batch` on `tape` with the parameter values of `store` (this
    /// model's store or a clone of it): `(mean, var)`, each `T·B × D` time-major, row `(t, b)`
    /// the Gaussian prediction of `o_{t+1}` (see the module's equations).
    ///
    /// # Errors
    /// Shape errors for a batch that does not fit the model ([`SeqBatch::check_dims`]);
    /// [`ModelError::Weights`] for a store of another model; [`ModelError::Nn`] when a layer
    /// overflows.
    pub fn forward_with(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
    ) -> Result<(Var, Var)> {
        let cfg = &self.config;
        let (d, a, h) = (cfg.obs_dim, cfg.act_dim, cfg.latent_state);
        batch.check_dims(d, a)?;
        crate::window::check_steps(batch.steps)?;
        if store.len() != self.store.len() {
            return Err(ModelError::Weights(format!(
                "parameter store with {} entries for a model of {}",
                store.len(),
                self.store.len()
            )));
        }
        let (b, tb) = (batch.batch, batch.batch * batch.steps);
        // The encoder sees [o·f, f], the cell additionally [f, a]: built here once for all rows
        // (data, not parameters), so that a masked observation never reaches the tape.
        let (zero, one) = (T::from_f64(0.0), T::from_f64(1.0));
        let mut enc_in = Vec::with_capacity(tb * (d + 1));
        let mut side = Vec::with_capacity(tb * (a + 1));
        for (r, &f) in batch.observed.iter().enumerate() {
            if f {
                enc_in.extend_from_slice(batch.obs.row(r));
            } else {
                enc_in.resize(enc_in.len() + d, zero);
            }
            let flag = if f { one } else { zero };
            enc_in.push(flag);
            side.push(flag);
            side.extend_from_slice(batch.act.row(r));
        }
        let enc_in = tape.leaf_from_slice(tb, d + 1, &enc_in, false)?;
        let side = tape.leaf_from_slice(tb, a + 1, &side, false)?;
        let e = &self.encoder;
        let z = e.hidden.forward_relu(tape, store, enc_in)?;
        let w = e.out.forward(tape, store, z)?;
        let x = tape.concat(&[w, side])?;
        let zeros = Tensor::zeros(b, h);
        let states = match &self.cell {
            RecurrentCell::Gru(cell) => {
                let h0 = tape.input(&zeros)?;
                cell.forward_fused(tape, store, x, h0)?
            }
            RecurrentCell::Lstm(cell) => {
                let h0 = tape.input(&zeros)?;
                let c0 = tape.input(&zeros)?;
                let wi = tape.param(store, cell.weight_ih)?;
                let wh = tape.param(store, cell.weight_hh)?;
                let bi = tape.param(store, cell.bias_ih)?;
                let bh = tape.param(store, cell.bias_hh)?;
                tape.custom(&self.lstm_op, &[x, h0, c0, wi, wh, bi, bh])?
                    .get(0)
            }
        };
        let dec = &self.decoder;
        let u = dec.hidden.forward_relu(tape, store, states)?;
        let mean = dec.mean.forward(tape, store, u)?;
        let v = dec.var.forward(tape, store, u)?;
        let var = tape.softplus(v, mts3_nn::VAR_FLOOR)?;
        Ok((mean, var))
    }
}

impl Forecaster for RecurrentForecaster<f32> {
    fn kind(&self) -> &'static str {
        self.config.cell.kind()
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

    /// The config's window, capped at `steps`.
    fn window(&self, steps: usize) -> usize {
        self.config.window().for_steps(steps)
    }

    /// Any positive length: the recurrence has no stride.
    fn check_steps(&self, steps: usize) -> Result<()> {
        crate::window::check_steps(steps)
    }

    fn forward_with(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
    ) -> Result<(Var, Var)> {
        RecurrentForecaster::forward_with(self, store, tape, batch)
    }

    fn config_value(&self) -> Result<serde_json::Value> {
        serde_json::to_value(self.config.as_config()).map_err(ModelError::config_json)
    }
}
