//! `mts3.Model` and `mts3.Filter`: a trained model in the data's units (`mts3::Model`), its
//! batch prediction (the GIL released) and evaluation, and its streaming filter for control
//! loops.

use std::path::PathBuf;

use numpy::PyUntypedArrayMethods;
use pyo3::prelude::*;

use crate::arrays::{
    Pair, check_finite, check_plausible, count, f32_array, output, shape_seq, shape3, slice,
};
use crate::error::{IntoPy, value_error};

/// Worker threads of a batch prediction or an evaluation: the machine's, at most 8 (the
/// program's choice in `Model::predict`).
fn threads() -> usize {
    std::thread::available_parallelism().map_or(1, |k| k.get().min(8))
}

/// A trained model (MTS3 or a baseline), loaded from a checkpoint or returned by `mts3.train`.
#[pyclass(module = "mts3", name = "Model", frozen)]
#[derive(Debug)]
pub struct Model {
    inner: mts3::Model,
    run_dir: Option<PathBuf>,
    report: Option<String>,
}

impl Model {
    /// The model of a finished run in `dir`.
    pub fn trained(summary: mts3::RunSummary, dir: PathBuf) -> Self {
        Self {
            inner: summary.model,
            run_dir: Some(dir),
            report: Some(summary.markdown),
        }
    }
}

#[pymethods]
impl Model {
    /// Loads a checkpoint written by `Model.save`, `mts3.train` or `mts3 train` (a run folder
    /// stands for its `checkpoint.safetensors`).
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        let file = if path.is_dir() {
            path.join(mts3::run::CHECKPOINT_FILE)
        } else {
            path
        };
        Ok(Self {
            inner: mts3::Model::load(&file).py()?,
            run_dir: None,
            report: None,
        })
    }

    /// Writes the checkpoint (safetensors, the CLI's format) atomically.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.detach(|| self.inner.save(&path)).py()
    }

    /// Observation channels `D`.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }

    /// Action channels `A`.
    #[getter]
    fn act_dim(&self) -> usize {
        self.inner.act_dim()
    }

    /// The model's kind: "mts3", "lstm", "gru", "rkn", "hip-rssm", "ar-transformer",
    /// "multi-transformer".
    #[getter]
    fn kind(&self) -> String {
        self.inner.forecaster().kind().to_string()
    }

    /// Trainable parameters.
    #[getter]
    fn parameters(&self) -> usize {
        self.inner.parameters()
    }

    /// The top window `H` in steps (the time axis of a prediction's actions is a multiple of it).
    #[getter]
    fn window(&self) -> usize {
        self.inner.forecaster().window(self.inner.data().seq_len)
    }

    /// The training windows' length in steps.
    #[getter]
    fn seq_len(&self) -> usize {
        self.inner.data().seq_len
    }

    /// Sampling rate of the training data, Hz.
    #[getter]
    fn rate_hz(&self) -> f64 {
        self.inner.data().rate_hz
    }

    /// Names of the observation channels.
    #[getter]
    fn channels(&self) -> Vec<String> {
        self.inner
            .data()
            .obs_channels
            .iter()
            .map(|c| c.name.clone())
            .collect()
    }

    /// Names of the action channels.
    #[getter]
    fn action_channels(&self) -> Vec<String> {
        self.inner
            .data()
            .act_channels
            .iter()
            .map(|c| c.name.clone())
            .collect()
    }

    /// The run folder of a model returned by `mts3.train` (else `None`).
    #[getter]
    fn run_dir(&self) -> Option<PathBuf> {
        self.run_dir.clone()
    }

    /// The run's tables (its `eval.md`) for a model returned by `mts3.train` (else `None`).
    #[getter]
    fn report(&self) -> Option<String> {
        self.report.clone()
    }

    /// Observed steps of the protocol for sequences of `steps` steps, as in training.
    fn context_steps(&self, steps: &Bound<'_, PyAny>) -> PyResult<usize> {
        Ok(self.inner.context_steps(count(steps, "steps")?))
    }

    /// Predicts the observations after a context under planned actions; returns `(mean, var)`.
    fn predict<'py>(
        &self,
        py: Python<'py>,
        context_obs: &Bound<'py, PyAny>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Pair<'py>> {
        let (d, a) = (self.inner.obs_dim(), self.inner.act_dim());
        let c_arr = f32_array(context_obs, "context_obs")?;
        let a_arr = f32_array(actions, "actions")?;
        // One sequence may come without its batch axis, and goes back without it.
        let single = c_arr.ndim() == 2 && a_arr.ndim() == 2;
        let (n, c, _) = shape_seq(&c_arr, "context_obs", Some(d), "observation channels")?;
        let (na, t, _) = shape_seq(&a_arr, "actions", Some(a), "action channels")?;
        if na != n {
            return Err(value_error(format!(
                "actions: {na} sequences, but context_obs has {n}"
            )));
        }
        if t < c {
            return Err(value_error(format!(
                "actions: {t} steps for {c} observed steps: actions cover the context and the \
                 horizon, (batch, T_ctx + horizon, {a})"
            )));
        }
        let (cv, av) = (slice(&c_arr, "context_obs")?, slice(&a_arr, "actions")?);
        check_finite(cv, &[n, c, d], "context_obs")?;
        check_finite(av, &[n, t, a], "actions")?;
        let norm = self.inner.normalizer();
        check_plausible(cv, &norm.obs, &[n, c, d], "context_obs")?;
        check_plausible(av, &norm.act, &[n, t, a], "actions")?;
        let inner = &self.inner;
        let f = py.detach(|| inner.predict(cv, av, n)).py()?;
        let steps = f.layout.steps();
        // The forecast is time-major; the arrays are (batch, step, channel).
        let sequence_major = |buf: &[f32]| -> Vec<f32> {
            let mut out = Vec::with_capacity(buf.len());
            for j in 0..n {
                for k in 0..steps {
                    let i = f.layout.index(k, j, 0);
                    out.extend_from_slice(&buf[i..i + d]);
                }
            }
            out
        };
        let shape: Vec<usize> = if single {
            vec![steps, d]
        } else {
            vec![n, steps, d]
        };
        Ok((
            output(py, sequence_major(&f.mean), &shape)?,
            output(py, sequence_major(&f.var), &shape)?,
        ))
    }

    /// Scores the long-horizon protocol on trajectories `obs` `(N, T + 1, D)` under `act`
    /// `(N, T, A)`; returns the scores as a dict (its "table" the tables of `mts3 eval`).
    #[pyo3(signature = (obs, act, *, context_steps=None, bin_width=None))]
    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        act: &Bound<'py, PyAny>,
        context_steps: Option<&Bound<'py, PyAny>>,
        bin_width: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let context_steps = context_steps
            .map(|c| count(c, "context_steps"))
            .transpose()?;
        // `None`: the default of 50 steps (as the stubs say).
        let bin_width = bin_width.map_or(Ok(50), |b| count(b, "bin_width"))?;
        let (d, a) = (self.inner.obs_dim(), self.inner.act_dim());
        let o = f32_array(obs, "obs")?;
        let (n, l, _) = shape3(
            &o,
            "obs",
            Some(d),
            "sequences × T + 1 states × observation channels",
        )?;
        let ac = f32_array(act, "act")?;
        let (na, la, _) = shape3(&ac, "act", Some(a), "sequences × T steps × action channels")?;
        if na != n {
            return Err(value_error(format!("act: {na} sequences, but obs has {n}")));
        }
        if l < 2 || (la != l && la + 1 != l) {
            return Err(value_error(format!(
                "act: {la} steps of actions for {l} states of obs: give {} (a_t acts between \
                 o_t and o_t+1) or {l} (the last one unused)",
                l.saturating_sub(1)
            )));
        }
        if bin_width == 0 {
            return Err(value_error("bin_width: must be positive"));
        }
        let (ov, av) = (slice(&o, "obs")?, slice(&ac, "act")?);
        check_finite(ov, &[n, l, d], "obs")?;
        check_finite(av, &[n, la, a], "act")?;
        let t = l - 1;
        let (mut x, mut u, mut y) = (
            Vec::with_capacity(n * t * d),
            Vec::with_capacity(n * t * a),
            Vec::with_capacity(n * t * d),
        );
        for j in 0..n {
            let s = &ov[j * l * d..(j + 1) * l * d];
            x.extend_from_slice(&s[..t * d]);
            y.extend_from_slice(&s[d..]);
            u.extend_from_slice(&av[j * la * a..(j * la + t) * a]);
        }
        let data = self.inner.data();
        let meta = mts3::data::Metadata::new(
            data.obs_channels.clone(),
            data.act_channels.clone(),
            data.rate_hz,
            "the arrays obs, act",
        );
        let raw = mts3::data::Dataset::new(n, t, x, u, y, meta)
            .map_err(|e| crate::error::to_py(e.into()))?;
        let context = context_steps.unwrap_or_else(|| self.inner.context_steps(t));
        if context == 0 || context >= t {
            return Err(value_error(format!(
                "context_steps = {context}: must observe at least one and fewer than the {t} steps"
            )));
        }
        let eval_cfg = mts3::config::EvalConfig {
            bin_width,
            ..Default::default()
        };
        let inner = &self.inner;
        // A forecast that leaves the rollout bounds is scored up to where it did: its warning
        // goes to the `mts3` logger, as the program prints it, and the dict says it too.
        let (e, warnings) = py.detach(|| {
            mts3::warnings::collect(|| {
                mts3::eval::evaluate_model(
                    inner.forecaster(),
                    inner.normalizer(),
                    &raw,
                    context,
                    &eval_cfg,
                    threads(),
                    inner.calibration(),
                )
            })
        });
        let logger = py.import("logging")?.call_method1("getLogger", ("mts3",))?;
        for w in &warnings {
            logger.call_method1("warning", (w.as_str(),))?;
        }
        let e = e.py()?;
        let json = serde_json::to_string(&e).map_err(|e| value_error(e.to_string()))?;
        let dict = py.import("json")?.call_method1("loads", (json,))?;
        let name = mts3::network::display_name(inner.forecaster().kind()).to_string();
        dict.set_item("table", e.to_markdown(&name))?;
        dict.set_item(
            "diverged",
            e.model.diverged.as_ref().map(|d| d.sentence(e.sequences)),
        )?;
        Ok(dict)
    }

    /// A streaming filter of this MTS3 model (`Filter`).
    fn filter(&self) -> PyResult<Filter> {
        Ok(Filter {
            inner: self.inner.filter().py()?,
            obs_dim: self.inner.obs_dim(),
            act_dim: self.inner.act_dim(),
            obs_stats: self.inner.normalizer().obs.clone(),
            act_stats: self.inner.normalizer().act.clone(),
            rollouts: None,
        })
    }

    fn __repr__(&self) -> String {
        format!(
            "Model(kind={:?}, obs_dim={}, act_dim={}, window={}, parameters={})",
            self.kind(),
            self.obs_dim(),
            self.act_dim(),
            self.window(),
            self.parameters()
        )
    }
}

/// A rollout's `(mean, var, diverged)`.
type Rollout<'py> = (
    Bound<'py, numpy::PyArrayDyn<f32>>,
    Bound<'py, numpy::PyArrayDyn<f32>>,
    Bound<'py, numpy::PyArray1<i64>>,
);

/// The model online, one step at a time: queue planned actions with `push_actions`, then call
/// `step` with each new observation (or `None` when it is missing).
#[pyclass(module = "mts3", name = "Filter")]
#[derive(Debug)]
pub struct Filter {
    pub(crate) inner: mts3::Filter,
    obs_dim: usize,
    act_dim: usize,
    /// The training data's statistics, which bound a plausible observation and action.
    obs_stats: mts3::data::ChannelStats,
    act_stats: mts3::data::ChannelStats,
    /// The buffers of `rollout` and the planners, made at the first call (and again when the
    /// thread count changes).
    pub(crate) rollouts: Option<mts3::Rollouts>,
}

#[pymethods]
impl Filter {
    /// Queues planned actions, `(n, A)` or `(A,)`, applied at the next steps. All or nothing.
    fn push_actions(&mut self, actions: &Bound<'_, PyAny>) -> PyResult<()> {
        let arr = f32_array(actions, "actions")?;
        let a = self.act_dim;
        let shape = arr.shape().to_vec();
        let ok = match shape.as_slice() {
            [k] => *k == a,
            [_, k] => *k == a,
            _ => false,
        };
        if !ok {
            return Err(value_error(format!(
                "actions: expected shape (n, {a}) or ({a},), got {shape:?}"
            )));
        }
        let v = slice(&arr, "actions")?;
        check_finite(v, &shape, "actions")?;
        check_plausible(v, &self.act_stats, &shape, "actions")?;
        self.inner.push_actions(v).py()
    }

    /// Advances one step with `obs` (`(D,)`, or `None` when missing) and the next queued
    /// action; returns `(mean, var)` of the next observation.
    #[pyo3(signature = (obs=None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        obs: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Pair<'py>> {
        let d = self.obs_dim;
        let arr = obs.map(|o| f32_array(o, "obs")).transpose()?;
        let values = match &arr {
            Some(a) => {
                if a.shape() != [d] {
                    return Err(value_error(format!(
                        "obs: expected shape ({d},), got {:?}",
                        a.shape()
                    )));
                }
                let v = slice(a, "obs")?;
                check_finite(v, &[d], "obs")?;
                check_plausible(v, &self.obs_stats, &[d], "obs")?;
                Some(v)
            }
            None => None,
        };
        let p = self.inner.step(values).py()?;
        Ok((
            output(py, p.mean.to_vec(), &[d])?,
            output(py, p.var.to_vec(), &[d])?,
        ))
    }

    /// Rolls out candidate plans `(K, H, A)` from the filter's belief (the queued actions, then
    /// each candidate's; the first step with the current observation `observed`, `(D,)`, where
    /// given), the GIL released; the filter is unchanged. Returns `(mean, var, diverged)`: means
    /// and variances `(K, S, D)` of the `S` predicted steps, and per candidate the first step
    /// that diverged (`-1`: none). A plan must end at a window boundary.
    #[pyo3(signature = (plans, *, observed=None, threads=None))]
    fn rollout<'py>(
        &mut self,
        py: Python<'py>,
        plans: &Bound<'py, PyAny>,
        observed: Option<&Bound<'py, PyAny>>,
        threads: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Rollout<'py>> {
        let arr = f32_array(plans, "plans")?;
        let shape = arr.shape().to_vec();
        let [k, h, a] = shape[..] else {
            return Err(value_error(format!(
                "plans: expected shape (K, H, {}), got {shape:?}",
                self.act_dim
            )));
        };
        if a != self.act_dim || k == 0 || h == 0 {
            return Err(value_error(format!(
                "plans: expected shape (K, H, {}) with K, H ≥ 1, got {shape:?}",
                self.act_dim
            )));
        }
        let v = slice(&arr, "plans")?;
        check_finite(v, &shape, "plans")?;
        let obs = self.observed(observed)?;
        let threads = crate::plan::threads_of(threads)?;
        let (inner, out) = self.rollouts(threads)?;
        py.detach(|| inner.rollout(obs.as_deref(), v, h, out))
            .py()?;
        let (s, d) = (out.steps(), out.means().len() / (k * out.steps()));
        let diverged: Vec<i64> = (0..k)
            .map(|j| out.diverged_at(j).map_or(-1, |t| t as i64))
            .collect();
        Ok((
            output(py, out.means().to_vec(), &[k, s, d])?,
            output(py, out.vars().to_vec(), &[k, s, d])?,
            numpy::PyArray1::from_vec(py, diverged),
        ))
    }

    /// Starts a new sequence: initial beliefs, empty action queue.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Actions queued and not yet applied.
    #[getter]
    fn queued(&self) -> usize {
        self.inner.inner().queued()
    }

    /// Steps taken since the start or the last `reset`.
    #[getter]
    fn steps(&self) -> usize {
        self.inner.inner().steps()
    }

    /// The top level's window `H` in steps (1 for a one-level model): a plan ends at a
    /// multiple of it.
    #[getter]
    fn window(&self) -> usize {
        self.inner.inner().top_window()
    }
}

impl Filter {
    /// The current observation of a rollout, checked as `step`'s is.
    pub(crate) fn observed(&self, obs: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Vec<f32>>> {
        let Some(o) = obs else {
            return Ok(None);
        };
        let d = self.obs_dim;
        let a = f32_array(o, "observed")?;
        if a.shape() != [d] {
            return Err(value_error(format!(
                "observed: expected shape ({d},), got {:?}",
                a.shape()
            )));
        }
        let v = slice(&a, "observed")?;
        check_finite(v, &[d], "observed")?;
        check_plausible(v, &self.obs_stats, &[d], "observed")?;
        Ok(Some(v.to_vec()))
    }

    /// The filter and its rollout buffers for `threads` workers.
    pub(crate) fn rollouts(
        &mut self,
        threads: usize,
    ) -> PyResult<(&mts3::Filter, &mut mts3::Rollouts)> {
        if self
            .rollouts
            .as_ref()
            .is_none_or(|r| r.threads() != threads)
        {
            self.rollouts = Some(mts3::Rollouts::new(&self.inner, threads).py()?);
        }
        let out = self.rollouts.as_mut().expect("made above");
        Ok((&self.inner, out))
    }

    /// Action channels.
    pub(crate) fn act_dim(&self) -> usize {
        self.act_dim
    }
}
