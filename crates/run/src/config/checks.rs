//! Checks of a [`RunConfig`] before any data is read: the data source, the model's and the
//! training's own ranges, the protocol against `seq_len`, and the sizes of what would be
//! allocated ([`RunConfig::check_sizes`]).

use std::path::Path;

use super::footprint::{Footprint, footprint};
use super::words::{model_error, train_error};
use super::{DataConfig, RunConfig, bad};
use crate::error::{Error, Result};

impl RunConfig {
    /// Checks what can be checked before the data is read.
    pub fn validate(&self, path: &Path) -> Result<()> {
        self.check_all(path, true)
    }

    /// [`validate`](Self::validate) for a run whose data the caller gives as arrays (the Python
    /// package's `mts3.train`): `[data]` may leave out its source; one that is given is checked.
    pub fn validate_given_data(&self, path: &Path) -> Result<()> {
        self.check_all(path, false)
    }

    fn check_all(&self, path: &Path, source_required: bool) -> Result<()> {
        let d = &self.data;
        match (&d.simulator, &d.path) {
            (Some(_), Some(_)) => {
                return Err(bad(path, "[data]: give `simulator` or `path`, not both"));
            }
            (None, None) if source_required && d.train_path.is_none() => {
                return Err(bad(
                    path,
                    "[data]: missing `simulator` (a built-in simulator) or `path` (your data)",
                ));
            }
            (Some(s), None) if mts3_sim::preset(s).is_err() => {
                return Err(bad(
                    path,
                    format!(
                        "[data] simulator = \"{s}\": unknown; built-in: {}",
                        mts3_sim::SIMULATORS.join(", ")
                    ),
                ));
            }
            _ => {}
        }
        if d.schunk_split.is_some() && d.path.is_none() {
            return Err(bad(
                path,
                "[data] schunk_split needs `path`, the Schunk arm folder",
            ));
        }
        if d.simulator.is_some() && (d.trajectories == 0 || d.trajectory_steps == 0) {
            return Err(bad(
                path,
                "[data] trajectories and trajectory_steps must be positive",
            ));
        }
        d.check_parts(path)?;
        if let Some(r) = d.rate_hz
            && !(r.is_finite() && r > 0.0)
        {
            return Err(bad(path, format!("[data] rate_hz = {r}: must be positive")));
        }
        check_names(d, |reason| bad(path, reason))?;
        // The model's own ranges first (with placeholder sizes where they come from the data):
        // a stride of 0 must be refused by name before `seq_len` is divided by it.
        self.model
            .check()
            .map_err(|e| bad(path, model_error(&self.model, e)))?;
        self.train
            .check()
            .map_err(|e| bad(path, train_error(&self.train, e)))?;
        self.check_sizes(path, mts3_train::bounds::available_memory())?;
        if let Some(top) = self.model.top_window()
            && d.seq_len > 0
            && d.seq_len % top != 0
        {
            return Err(bad(
                path,
                format!(
                    "[data] seq_len = {} is not a multiple of the top stride {top} of [model] strides",
                    d.seq_len
                ),
            ));
        }
        // The protocol scores the steps after the context (docs/math.md (M49)); found here, not
        // after training (Training::new checks it again against the data's own length).
        let t = &self.train;
        if d.seq_len > 0 {
            let h = self.model.window_for(d.seq_len);
            let context = t.context(h);
            if context >= d.seq_len {
                let key = if t.context_steps > 0 {
                    format!("[train] context_steps = {}", t.context_steps)
                } else {
                    format!(
                        "[train] context_windows = {}: {} windows of {h} steps",
                        t.context_windows, t.context_windows
                    )
                };
                return Err(bad(
                    path,
                    format!(
                        "{key} observe {context} steps, all of [data] seq_len = {}: nothing is \
                         left to predict (at most {} steps, or {} windows)",
                        d.seq_len,
                        d.seq_len - 1,
                        (d.seq_len - 1) / h.max(1)
                    ),
                ));
            }
            if t.mask_window > d.seq_len {
                return Err(bad(
                    path,
                    format!(
                        "[train] mask_window = {} is longer than [data] seq_len = {}",
                        t.mask_window, d.seq_len
                    ),
                ));
            }
        }
        let e = &self.eval;
        if e.bin_width == 0 {
            return Err(bad(path, "[eval] bin_width must be positive"));
        }
        if let Some(l) = e
            .coverage_levels
            .iter()
            .find(|l| !(l.is_finite() && **l > 0.0 && **l < 1.0))
        {
            return Err(bad(
                path,
                format!("[eval] coverage_levels: {l} is not in (0, 1)"),
            ));
        }
        Ok(())
    }

    /// Refuses sizes whose buffers would not fit in `available` bytes (the machine's memory;
    /// [`mts3_train::bounds::HARD_CAP_BYTES`] always): a simulator's draw
    /// (`trajectories × trajectory_steps` steps of observations, targets and actions in `f32`),
    /// the training windows, and training itself (the parameters with their gradients in the
    /// model, the best copy, Adam's two moments and each thread's copy; then each thread's
    /// micro-batch through the widest layers: `[train] micro_batch_rows` rows, at least one
    /// sequence; the rows sized from the cache at run time are not counted).
    /// Every count is a lower bound (checked arithmetic: an overflow is refused), so a run that
    /// fits is never refused.
    ///
    /// # Errors
    /// [`Error::Config`] naming the key as written (`[data] trajectories = 100000000`) and the
    /// bytes.
    pub fn check_sizes(&self, path: &Path, available: Option<u64>) -> Result<()> {
        use mts3_train::bounds::{check_bytes, product};
        let d = &self.data;
        let (obs_dim, act_dim) = match d.simulator.as_deref().map(mts3_sim::preset) {
            Some(Ok(p)) => (p.simulator.spec().obs_dim(), p.simulator.spec().act_dim()),
            _ => {
                let (o, a) = self.model.dims();
                (o.max(1), a.max(1))
            }
        };
        let too_large =
            |e: mts3_train::ModelError, section: &str| bad(path, format!("[{section}] {e}"));
        if d.simulator.is_some() {
            // Observations and targets (D each) and actions (A), 4 bytes each, per step; twice:
            // the simulation and its copy as trajectories (`to_trajectory_set`) are held at once.
            let per_step = (2 * obs_dim + act_dim) * 4;
            let bytes = product(&[2, d.trajectories, d.trajectory_steps, per_step]);
            let (field, value) = if d.trajectories >= d.trajectory_steps {
                ("trajectories", d.trajectories)
            } else {
                ("trajectory_steps", d.trajectory_steps)
            };
            check_bytes(
                field,
                value,
                &format!(
                    "the simulated data and its copy as trajectories ({} × {} steps of {obs_dim} observation and {act_dim} action channels)",
                    d.trajectories, d.trajectory_steps
                ),
                bytes,
                available,
            )
            .map_err(|e| too_large(e, "data"))?;
        }
        self.check_training_sizes(path, available)
    }

    /// The training part of [`check_sizes`](Self::check_sizes): the parameters in their copies
    /// and each thread's micro-batch, against `available`. A run checks it a second time once its
    /// data is loaded and normalized, against what is left then: the data's copies
    /// (its windows, their normalized copies) are known only then, and taking the last of the
    /// memory with them would leave training to abort on its first allocations.
    ///
    /// # Errors
    /// As [`check_sizes`](Self::check_sizes).
    pub fn check_training_sizes(&self, path: &Path, available: Option<u64>) -> Result<()> {
        use mts3_train::bounds::{check_bytes, product, sum};
        let d = &self.data;
        let (obs_dim, act_dim) = match d.simulator.as_deref().map(mts3_sim::preset) {
            Some(Ok(p)) => (p.simulator.spec().obs_dim(), p.simulator.spec().act_dim()),
            _ => {
                let (o, a) = self.model.dims();
                (o.max(1), a.max(1))
            }
        };
        let too_large =
            |e: mts3_train::ModelError, section: &str| bad(path, format!("[{section}] {e}"));
        let mut spec = self.model.clone();
        spec.set_dims(obs_dim, act_dim);
        let Footprint {
            params,
            width,
            key: (field, value),
        } = footprint(&spec);
        let t = &self.train;
        // Model, gradients, best copy, Adam m and v: 5 copies; each thread a value and a gradient.
        let copies = 5 + 2 * t.threads as u64;
        let param_bytes = params.and_then(|p| p.checked_mul(4 * copies));
        // One micro-batch per thread through the model's layers, in f32.
        let rows = t.micro_batch_rows.max(d.seq_len);
        let act_bytes =
            |rows: usize| width.and_then(|w| product(&[rows, 4, t.threads])?.checked_mul(w));
        // Name the key that makes the size: the rows of a micro-batch (a sequence at least)
        // where the same model would fit with rows of an ordinary micro-batch, else the
        // model's key that sizes it most.
        const ORDINARY_ROWS: usize = 2048;
        let rows_at_fault = rows > ORDINARY_ROWS
            && check_bytes(
                field,
                value,
                "",
                sum(&[param_bytes, act_bytes(ORDINARY_ROWS)]),
                available,
            )
            .is_ok();
        let (section, field, value) = match rows_at_fault {
            false => ("model", field, value),
            true if d.seq_len >= t.micro_batch_rows => ("data", "seq_len", d.seq_len),
            true => ("train", "micro_batch_rows", t.micro_batch_rows),
        };
        check_bytes(
            field,
            value,
            &format!(
                "training ({} parameters in {copies} copies, and {} threads' activations)",
                params.map_or_else(|| "more than 2^64".into(), |p| p.to_string()),
                t.threads
            ),
            sum(&[param_bytes, act_bytes(rows)]),
            available,
        )
        .map_err(|e| too_large(e, section))?;
        Ok(())
    }
}

/// Checks what can be checked before the data is read: every name non-empty, no name twice in a
/// list, no empty list. The message names the key (`[data] channels`); `bad` adds the config file.
fn check_names(data: &DataConfig, bad: impl Fn(String) -> Error) -> Result<()> {
    for (key, names) in [
        ("channels", &data.channels),
        ("action_channels", &data.action_channels),
    ] {
        let Some(names) = names else { continue };
        if names.is_empty() && key == "channels" {
            return Err(bad(format!(
                "[data] {key} = []: name every observation channel, or leave the key out"
            )));
        }
        for (k, c) in names.iter().enumerate() {
            if c.name.trim().is_empty() {
                return Err(bad(format!(
                    "[data] {key}: entry {} has an empty name",
                    k + 1
                )));
            }
            if names[..k].iter().any(|o| o.name == c.name) {
                return Err(bad(format!(
                    "[data] {key}: `{}` is named twice; channels need different names",
                    c.name
                )));
            }
        }
    }
    Ok(())
}
