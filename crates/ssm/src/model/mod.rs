//! The N-level MTS3 model: parameters, and the forward pass recorded on a tape (docs/math.md §7–§9).
//! Its building blocks are in `parts.rs`, the batch and trace types in `batch.rs`.

mod batch;
mod parts;

use std::sync::Arc;

use mts3_nn::{
    ControlModel, CustomOp, Decoder, GaussianEncoder, LayerNorm, Linear, ParamId, ParamStore,
    RowIndex, Tape, Tensor, Var,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub use batch::{SlowTrace, Trace};
use mts3_train::SeqBatch;
pub(crate) use parts::Encodings;
pub use parts::{FastLevel, SlowLevel};

use crate::config::{CheckedModelConfig, CouplingInit};
use crate::filter::{
    ActionInputs, Divergence, FastFilter, FastFilterInputs, FastFilterOutputs, SlowFilter,
    SlowFilterInputs, SlowFilterOutputs, TaskInputs,
};
use mts3_kernels::Real;
use mts3_train::{ModelError, Result};

/// What every stage of one recorded forward pass reads.
struct Pass<'a, T: Real> {
    store: &'a ParamStore<T>,
    batch: &'a SeqBatch<T>,
    /// The observations and actions on the tape.
    obs: Var,
    act: Var,
    /// The rows the observation encoders run on (`None`: every row).
    rows: Option<RowIndex>,
    /// The initial beliefs' variances.
    init: (f64, f64),
    /// An open-loop prediction (held to the rollout bounds) rather than training.
    rollout: bool,
}

impl<T: Real> Pass<'_, T> {
    /// A prediction stops at the first belief beyond the rollout bounds, training only at a NaN
    /// or infinity (as the tape would, but saying where).
    fn divergence(&self) -> Divergence {
        match self.rollout {
            true => Divergence::within(
                mts3_train::predict::ROLLOUT_MEAN_BOUND,
                mts3_train::predict::ROLLOUT_VAR_BOUND,
            ),
            false => Divergence::default(),
        }
    }
}

/// The MTS3 model with its parameters.
#[derive(Debug)]
pub struct Mts3<T: Real> {
    config: CheckedModelConfig,
    /// Parameters, by name.
    pub store: ParamStore<T>,
    /// Level 0.
    pub fast: FastLevel,
    /// Levels 1.. (bottom to top).
    pub slow: Vec<SlowLevel>,
}

fn transition<T: Real>(
    store: &mut ParamStore<T>,
    name: &str,
    m: usize,
    blocks: [f64; 4],
) -> Result<ParamId> {
    let n = 2 * m;
    let t = Tensor::from_fn(n, n, |i, j| {
        let (bi, bj) = (i / m, j / m);
        if i % m == j % m {
            T::from_f64(blocks[bi * 2 + bj])
        } else {
            T::zero()
        }
    });
    Ok(store.add(name, t)?)
}

fn noise_param<T: Real>(
    store: &mut ParamStore<T>,
    name: &str,
    m: usize,
    q: f64,
) -> Result<ParamId> {
    // elu(θ) + 1 = q: θ = ln q for q ≤ 1, else q − 1.
    let theta = if q <= 1.0 { q.ln() } else { q - 1.0 };
    Ok(store.add(name, Tensor::from_fn(1, 2 * m, |_, _| T::from_f64(theta)))?)
}

impl<T: Real> Mts3<T> {
    /// Builds the model with freshly initialised parameters drawn from `seed`.
    ///
    /// # Errors
    /// [`ModelError::OutOfMemory`] when the system refuses the parameters' memory (asked for at
    /// once, before any layer is built, so that it is an error and not an abort).
    pub fn new(config: CheckedModelConfig, seed: u64) -> Result<Self> {
        let bytes = config
            .parameter_count()
            .and_then(|n| n.checked_mul(2 * std::mem::size_of::<T>() as u64));
        mts3_train::bounds::probe_allocation(bytes.unwrap_or(u64::MAX), "the model's parameters")?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut store = ParamStore::new();
        let (d, a, m) = (config.obs_dim, config.act_dim, config.latent);
        let blocks = config.transition_blocks();
        let coupling = match config.coupling_init {
            CouplingInit::SameAsTransition => blocks,
            CouplingInit::Zero => [0.0; 4],
        };
        let s = &mut store;
        // Observations of `u` (m), or of the whole state without memory (2m).
        let ow = config.obs_width();
        let encoder = GaussianEncoder::new(
            s,
            "fast.obs_encoder",
            (d, config.encoder_hidden, ow),
            &mut rng,
        )?;
        let control = ControlModel {
            hidden: Linear::new(
                s,
                "fast.control.hidden",
                a,
                config.control_hidden,
                true,
                &mut rng,
            )?,
            norm: if config.compat.control_layer_norm {
                Some(LayerNorm::new(
                    s,
                    "fast.control.norm",
                    config.control_hidden,
                    1e-5,
                )?)
            } else {
                None
            },
            out: Linear::new(
                s,
                "fast.control.out",
                config.control_hidden,
                2 * m,
                true,
                &mut rng,
            )?,
        };
        let dh = config.decoder_hidden;
        let decoder = Decoder {
            mean_hidden: Linear::new(s, "fast.decoder.mean_hidden", 2 * m, dh, true, &mut rng)?,
            mean_out: Linear::new(s, "fast.decoder.mean_out", dh, d, true, &mut rng)?,
            var_hidden: Linear::new(s, "fast.decoder.var_hidden", 3 * m, dh, true, &mut rng)?,
            var_out: Linear::new(s, "fast.decoder.var_out", dh, d, true, &mut rng)?,
        };
        let fast_a = transition(s, "fast.A", m, blocks)?;
        let fast_c = if config.strides.is_empty() {
            None
        } else {
            Some(transition(s, "fast.C", m, coupling)?)
        };
        let fast_noise = noise_param(s, "fast.noise", m, config.noise_init)?;
        let mut slow = Vec::new();
        for (i, &stride) in config.strides.iter().enumerate() {
            let name = format!("level{}", i + 1);
            let ah = config.abstract_hidden;
            let obs_encoder =
                GaussianEncoder::new(s, &format!("{name}.obs_encoder"), (d + 1, ah, ow), &mut rng)?;
            let act_encoder = if config.action_abstraction {
                Some(GaussianEncoder::new(
                    s,
                    &format!("{name}.act_encoder"),
                    (a + 1, ah, 2 * m),
                    &mut rng,
                )?)
            } else {
                None
            };
            let x = transition(s, &format!("{name}.X"), m, blocks)?;
            let y = if config.action_abstraction {
                Some(transition(s, &format!("{name}.Y"), m, coupling)?)
            } else {
                None
            };
            let c = if i + 1 < config.strides.len() {
                Some(transition(s, &format!("{name}.C"), m, coupling)?)
            } else {
                None
            };
            let noise = noise_param(s, &format!("{name}.noise"), m, config.noise_init)?;
            slow.push(SlowLevel {
                stride,
                obs_encoder,
                act_encoder,
                x,
                y,
                c,
                noise,
            });
        }
        let mut model = Self {
            config,
            store,
            fast: FastLevel {
                encoder,
                control,
                a: fast_a,
                c: fast_c,
                noise: fast_noise,
                decoder,
            },
            slow,
        };
        model.limit_transitions()?;
        Ok(model)
    }

    /// With `stable_transitions`, projects the fast `A` and every slow level's `X` in place (by
    /// the config's [`StableProjection`](crate::StableProjection)) so that each is stable by
    /// construction ([`crate::stable::limit_transition`]); without it, does nothing.
    /// [`Mts3::new`] calls it on the initial parameters and training after every optimiser
    /// step (see [`ModelConfig::stable_transitions`](crate::ModelConfig::stable_transitions)).
    ///
    /// # Errors
    /// [`ModelError::Belief`] for a transition with a non-finite entry.
    pub fn limit_transitions(&mut self) -> Result<()> {
        if !self.config.stable_transitions {
            return Ok(());
        }
        let (m, memory, projection) = (
            self.config.latent,
            self.config.memory,
            self.config.stable_projection,
        );
        let ids: Vec<ParamId> = std::iter::once(self.fast.a)
            .chain(self.slow.iter().map(|l| l.x))
            .collect();
        for id in ids {
            let t = self.store.value_mut(id)?;
            crate::stable::limit_transition(t.as_mut_slice(), m, memory, projection)?;
        }
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &CheckedModelConfig {
        &self.config
    }

    /// Records the forward pass of `batch` on `tape` (docs/math.md §7–§9) and returns its variables.
    pub fn forward(&self, tape: &mut Tape<T>, batch: &SeqBatch<T>) -> Result<Trace> {
        self.trace_with(&self.store, tape, batch)
    }

    /// [`Self::forward`] with the parameter values of `store`, a clone of this model's store
    /// (one per worker thread in training).
    pub fn trace_with(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
    ) -> Result<Trace> {
        self.record(store, tape, batch, false, Encodings::Every, 0)
    }

    /// [`Self::trace_with`] for an open-loop prediction (docs/math.md §15): the same forward pass, with
    /// every level's beliefs checked as they are made — each slow level's task priors, the fast
    /// priors, the decoded predictions — against
    /// [`ROLLOUT_MEAN_BOUND`](mts3_train::predict::ROLLOUT_MEAN_BOUND) and
    /// [`ROLLOUT_VAR_BOUND`](mts3_train::predict::ROLLOUT_VAR_BOUND) (and for a NaN or infinity, at
    /// which the filter ops stop).
    ///
    /// # Errors
    /// [`ModelError::RolloutDiverged`] naming the first step out of range, its sequence and level:
    /// levels are recorded top first, so a slow level that diverges is named even where the
    /// faster levels it drives would diverge earlier; those of `trace_with`.
    pub fn trace_prediction_with(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
    ) -> Result<Trace> {
        self.record(store, tape, batch, true, Encodings::Every, 0)
    }

    /// The forward pass training and prediction record ([`Forecaster`](mts3_train::Forecaster)):
    /// [`trace_with`](Self::trace_with) (`rollout = false`) or
    /// [`trace_prediction_with`](Self::trace_prediction_with) (`true`) with the observation encoders run on the
    /// observed steps only. Every prediction, belief and gradient is that of the full pass (the
    /// updates skip unobserved steps' encodings) up to the rounding of products over fewer rows
    /// (`tests/sparse_encoders.rs` bounds it). The trace's `enc` and `beta` are zero at
    /// unobserved steps.
    ///
    /// With `decode_from > 0` the decoders run on steps `decode_from..` only, for a caller that
    /// reads no earlier prediction (the protocol's scoring, `mts3::Model::predict`): `pred` is
    /// zero, mean and variance, at the steps before (its later rows as without it, to the same
    /// rounding).
    ///
    /// # Errors
    /// As [`trace_with`](Self::trace_with) and
    /// [`trace_prediction_with`](Self::trace_prediction_with).
    pub fn forecast_with(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
        rollout: bool,
        decode_from: usize,
    ) -> Result<Trace> {
        self.record(
            store,
            tape,
            batch,
            rollout,
            Encodings::Observed,
            decode_from,
        )
    }

    fn record(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
        rollout: bool,
        encodings: Encodings,
        decode_from: usize,
    ) -> Result<Trace> {
        self.config.check_steps(batch.steps)?;
        batch.check_dims(self.config.obs_dim, self.config.act_dim)?;
        if store.len() != self.store.len() {
            return Err(ModelError::Weights(format!(
                "parameter store with {} entries for a model of {}",
                store.len(),
                self.store.len()
            )));
        }
        let pass = Pass {
            store,
            batch,
            obs: tape.input(&batch.obs)?,
            act: tape.input(&batch.act)?,
            // The observed rows, where the encoders run (none or all: the dense pass).
            rows: match encodings {
                Encodings::Every => None,
                Encodings::Observed => {
                    let rows = RowIndex::from_mask(&batch.observed)?;
                    (!rows.is_all() && !rows.is_empty()).then_some(rows)
                }
            },
            init: self.config.initial_belief(),
            rollout,
        };
        // Slow levels, top first: each conditions on the one above.
        let mut slow: Vec<Option<SlowTrace>> = vec![None; self.slow.len()];
        for i in (0..self.slow.len()).rev() {
            let upper = slow.get(i + 1).copied().flatten();
            slow[i] = Some(self.record_slow_level(tape, &pass, i, upper)?);
        }
        let slow: Vec<SlowTrace> = slow.into_iter().flatten().collect();
        let (enc, control, prior, post) = self.record_fast_level(tape, &pass, slow.first())?;
        let pred = self.decode(tape, &pass, prior, decode_from)?;
        Ok(Trace {
            enc,
            control,
            prior,
            post,
            pred,
            slow,
        })
    }

    /// Slow level `i` (1-based `i + 1`): its encoders of `[o, τ]` and `[a, τ]` and its filter op,
    /// conditioned on the level above (`upper`, absent at the top).
    fn record_slow_level(
        &self,
        tape: &mut Tape<T>,
        pass: &Pass<'_, T>,
        i: usize,
        upper: Option<SlowTrace>,
    ) -> Result<SlowTrace> {
        let (cfg, store) = (&self.config, pass.store);
        let (b, steps, m) = (pass.batch.batch, pass.batch.steps, cfg.latent);
        let level = &self.slow[i];
        let h = level.stride;
        let tau = Tensor::from_fn(steps * b, 1, |row, _| {
            T::from_f64(((row / b) % h) as f64 / h as f64)
        });
        let tau = tape.input(&tau)?;
        let obs_tau = tape.concat(&[pass.obs, tau])?;
        let (beta, nu) =
            level
                .obs_encoder
                .forward_rows(tape, store, obs_tau, pass.rows.as_ref())?;
        let action = match (&level.act_encoder, level.y) {
            (Some(enc), Some(y)) => {
                let act_tau = tape.concat(&[pass.act, tau])?;
                let (alpha, rho) = enc.forward(tape, store, act_tau)?;
                Some(ActionInputs {
                    alpha,
                    rho,
                    y: tape.param(store, y)?,
                })
            }
            _ => None,
        };
        let x = tape.param(store, level.x)?;
        let theta = tape.param(store, level.noise)?;
        let s_noise = tape.elu1(theta)?;
        let (upper, upper_window) = if let (Some(c), Some(up)) = (level.c, upper) {
            let task = if cfg.compat.task_posterior {
                up.post
            } else {
                up.prior
            };
            let upper = TaskInputs {
                mean: task.0,
                cov: task.1,
                c: tape.param(store, c)?,
            };
            (Some(upper), Some(self.slow[i + 1].stride))
        } else {
            (None, None)
        };
        let inputs = SlowFilterInputs {
            beta,
            nu,
            x,
            s: s_noise,
            action,
            upper,
        };
        let divergence = pass.divergence();
        let op: Arc<dyn CustomOp<T>> = Arc::new(SlowFilter {
            batch: b,
            steps,
            m,
            window: h,
            upper_window,
            observed: pass.batch.observed.clone(),
            init: pass.init,
            drop_action_covariance: cfg.compat.drop_action_covariance,
            action_abstraction: action.is_some(),
            memory: cfg.memory,
            divergence: divergence.clone(),
        });
        let outs = match tape.custom(&op, &inputs.to_vec()) {
            Ok(o) => SlowFilterOutputs::from(o),
            Err(e) => {
                return Err(match (pass.rollout, divergence.get()) {
                    (true, Some((k, row, value))) => ModelError::RolloutDiverged {
                        level: format!("slow level {} (H = {h})", i + 1),
                        step: k * h,
                        steps,
                        sequence: row,
                        value: format!("task {value}"),
                    },
                    _ => e.into(),
                });
            }
        };
        Ok(SlowTrace {
            beta: (beta, nu),
            alpha: action.map(|a| (a.alpha, a.rho)),
            prior: outs.prior,
            post: outs.post,
            action: outs.action,
        })
    }

    /// The fast level: its encoder, the control model and the fast filter op, conditioned on
    /// the first slow level's task belief (absent in a one-level model). Returns the encodings,
    /// the control, the priors and the posteriors.
    #[allow(clippy::type_complexity)]
    fn record_fast_level(
        &self,
        tape: &mut Tape<T>,
        pass: &Pass<'_, T>,
        level1: Option<&SlowTrace>,
    ) -> Result<((Var, Var), Var, (Var, Var), (Var, Var))> {
        let (cfg, store, obs, act) = (&self.config, pass.store, pass.obs, pass.act);
        let (b, steps, m) = (pass.batch.batch, pass.batch.steps, cfg.latent);
        let (rows, init, rollout, batch) = (&pass.rows, pass.init, pass.rollout, pass.batch);
        let f = &self.fast;
        let (w, r) = f.encoder.forward_rows(tape, store, obs, rows.as_ref())?;
        let control = f.control.forward(tape, store, act)?;
        let a = tape.param(store, f.a)?;
        let theta = tape.param(store, f.noise)?;
        let q = tape.elu1(theta)?;
        let (task, window) = match (level1, f.c) {
            (Some(level1), Some(c)) => {
                let task = if cfg.compat.task_posterior {
                    level1.post
                } else {
                    level1.prior
                };
                let task = TaskInputs {
                    mean: task.0,
                    cov: task.1,
                    c: tape.param(store, c)?,
                };
                (Some(task), self.slow[0].stride)
            }
            _ => (None, steps),
        };
        let inputs = FastFilterInputs {
            w,
            r,
            control,
            a,
            q,
            task,
        };
        let truncate = match (cfg.truncate_gradients, self.slow.first()) {
            (false, _) => 0,
            (true, Some(level1)) => level1.stride,
            (true, None) => cfg.tbptt,
        };
        let divergence = pass.divergence();
        let op: Arc<dyn CustomOp<T>> = Arc::new(FastFilter {
            batch: b,
            steps,
            m,
            window,
            truncate,
            observed: batch.observed.clone(),
            init,
            has_task: inputs.task.is_some(),
            memory: cfg.memory,
            divergence: divergence.clone(),
        });
        let FastFilterOutputs { prior, post } = match tape.custom(&op, &inputs.to_vec()) {
            Ok(o) => FastFilterOutputs::from(o),
            Err(e) => {
                return Err(match (rollout, divergence.get()) {
                    (true, Some((t, row, value))) => ModelError::RolloutDiverged {
                        level: "the fast level".into(),
                        step: t,
                        steps,
                        sequence: row,
                        value: format!("latent {value}"),
                    },
                    _ => e.into(),
                });
            }
        };
        Ok(((w, r), control, prior, post))
    }

    /// The decoder on the priors of the steps whose prediction is read (from `decode_from`; the
    /// other rows zero), checked against the rollout bounds in a prediction.
    fn decode(
        &self,
        tape: &mut Tape<T>,
        pass: &Pass<'_, T>,
        prior: (Var, Var),
        decode_from: usize,
    ) -> Result<(Var, Var)> {
        let (store, rollout) = (pass.store, pass.rollout);
        let (b, steps) = (pass.batch.batch, pass.batch.steps);
        let f = &self.fast;
        let dec = &f.decoder;
        // The priors of the steps whose prediction is read: time-major, so one block of rows
        // (the last step at least).
        let (read, decoded) = match decode_from.min(steps.saturating_sub(1)) {
            0 => ((prior.0, prior.1), None),
            k => {
                let (start, len) = (k * b, (steps - k) * b);
                let rows: Vec<bool> = (0..steps * b).map(|row| row >= start).collect();
                let read = (
                    tape.slice_rows(prior.0, start, len)?,
                    tape.slice_rows(prior.1, start, len)?,
                );
                (read, Some(RowIndex::from_mask(&rows)?))
            }
        };
        let (mut pred_mean, mut pred_var) = dec.forward(tape, store, read)?;
        if let Some(rows) = &decoded {
            pred_mean = tape.scatter_rows(pred_mean, rows)?;
            pred_var = tape.scatter_rows(pred_var, rows)?;
        }
        if rollout {
            mts3_train::predict::check_rollout(
                tape,
                (pred_mean, pred_var),
                b,
                steps,
                "the fast level's decoder",
            )?;
        }
        Ok((pred_mean, pred_var))
    }

    /// Records the Gaussian NLL of the predictions against `targets` (`T·B × D`, the next
    /// observations) with variance epsilon `eps`.
    pub fn nll(
        &self,
        tape: &mut Tape<T>,
        trace: &Trace,
        targets: &Tensor<T>,
        eps: f64,
    ) -> Result<Var> {
        mts3_train::loss::gaussian_nll_loss(tape, trace.pred.0, trace.pred.1, targets, eps)
    }
}
