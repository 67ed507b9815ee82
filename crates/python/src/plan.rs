//! `mts3.plan`: the cross-entropy method and MPPI (`mts3_plan`) on a filter's branched
//! rollouts, with a cost in Python. The planner's loop and the rollouts run in Rust with the
//! GIL released; the GIL is taken back once per iteration, to call the cost on all candidates
//! at once with NumPy arrays: `cost(mean, var, actions)`, `mean` and `var` `(K, S, D)` (the
//! data's units), `actions` `(K, H, A)`, returning `(K,)` costs (or `(K, S)` step costs,
//! summed).

use std::time::Duration;

use numpy::{PyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{f32_array, output, slice};
use crate::error::value_error;
use crate::model::Filter;
use mts3::plan::{BatchCost, Bounds, Budget, Plan, Predictions};

/// The rollout threads `threads` names (default: the machine's, at most 8).
pub fn threads_of(threads: Option<&Bound<'_, PyAny>>) -> PyResult<usize> {
    match threads {
        None => Ok(std::thread::available_parallelism().map_or(1, |k| k.get().min(8))),
        Some(t) => {
            let n = crate::arrays::count(t, "threads")?;
            if n == 0 {
                return Err(value_error("threads = 0: must be at least 1"));
            }
            Ok(n)
        }
    }
}

/// Per-channel bounds from two sequences of `A` numbers.
fn bounds(low: &Bound<'_, PyAny>, high: &Bound<'_, PyAny>) -> PyResult<Bounds> {
    let (lo, hi) = (f32_array(low, "low")?, f32_array(high, "high")?);
    let (l, h) = (slice(&lo, "low")?, slice(&hi, "high")?);
    if lo.shape().len() != 1 || hi.shape().len() != 1 {
        return Err(value_error(format!(
            "low, high: expected one value per action channel, got shapes {:?} and {:?}",
            lo.shape(),
            hi.shape()
        )));
    }
    Bounds::new(l, h).map_err(|e| value_error(e.to_string()))
}

/// The budget of one `plan` call.
fn budget(iterations: usize, time_budget: Option<f64>) -> PyResult<Budget> {
    if iterations == 0 {
        return Err(value_error("iterations = 0: must be at least 1"));
    }
    let time = match time_budget {
        None => None,
        Some(t) if t.is_finite() && t >= 0.0 => Some(Duration::from_secs_f64(t)),
        Some(t) => {
            return Err(value_error(format!(
                "time_budget = {t}: must be a finite number of seconds ≥ 0"
            )));
        }
    };
    Ok(Budget { iterations, time })
}

/// A Python cost over all candidates; the first exception it raises is kept to re-raise.
struct PyCost {
    cost: Py<PyAny>,
    obs_dim: usize,
    act_dim: usize,
    raised: Option<PyErr>,
}

impl BatchCost for PyCost {
    fn costs(
        &mut self,
        p: &Predictions<'_>,
        plans: &[f32],
        horizon: usize,
        costs: &mut [f32],
    ) -> mts3::plan::Result<()> {
        let (k, s, d, a) = (costs.len(), p.steps, self.obs_dim, self.act_dim);
        let called = Python::attach(|py| -> PyResult<()> {
            let mean = output(py, p.mean.to_vec(), &[k, s, d])?;
            let var = output(py, p.var.to_vec(), &[k, s, d])?;
            let acts = output(py, plans.to_vec(), &[k, horizon, a])?;
            let r = self.cost.call1(py, (mean, var, acts))?;
            let arr = f32_array(r.bind(py), "the cost's result")?;
            let v = slice(&arr, "the cost's result")?;
            let shape = arr.shape();
            match shape {
                [n] if *n == k => costs.copy_from_slice(v),
                [n, m] if *n == k && *m == s => {
                    for (c, row) in costs.iter_mut().zip(v.chunks_exact(s)) {
                        *c = row.iter().sum();
                    }
                }
                _ => {
                    return Err(value_error(format!(
                        "cost: expected ({k},) costs (or ({k}, {s}) step costs), got shape \
                         {shape:?}"
                    )));
                }
            }
            Ok(())
        });
        called.map_err(|e| {
            let msg = e.to_string();
            self.raised.get_or_insert(e);
            mts3::plan::Error::Model(format!("the cost raised: {msg}"))
        })
    }
}

/// Runs `plan` (a planner's `plan_batch`) on `filter` with the GIL released, and returns the
/// plan `(H, A)` and its info, re-raising an exception of the cost.
fn run_plan<'py>(
    py: Python<'py>,
    filter: &mut Filter,
    cost: Py<PyAny>,
    observed: Option<&Bound<'py, PyAny>>,
    threads: Option<&Bound<'py, PyAny>>,
    plan: impl FnOnce(
        &mut mts3::FilterRollout<'_>,
        &mut PyCost,
    ) -> mts3::plan::Result<(Vec<f32>, f32, usize, usize)>
    + Send,
) -> PyResult<(Bound<'py, PyArrayDyn<f32>>, Bound<'py, PyDict>)> {
    let obs = filter.observed(observed)?;
    let threads = threads_of(threads)?;
    let (obs_dim, act_dim) = (filter.inner.obs_dim(), filter.act_dim());
    let (inner, rollouts) = filter.rollouts(threads)?;
    let mut pycost = PyCost {
        cost,
        obs_dim,
        act_dim,
        raised: None,
    };
    let result = py.detach(|| {
        let mut model = mts3::FilterRollout {
            filter: inner,
            rollouts,
            observed: obs.as_deref(),
        };
        plan(&mut model, &mut pycost)
    });
    if let Some(e) = pycost.raised.take() {
        return Err(e);
    }
    let (actions, cost, iterations, diverged) = result.map_err(|e| value_error(e.to_string()))?;
    let h = actions.len() / act_dim;
    let info = PyDict::new(py);
    info.set_item("cost", cost)?;
    info.set_item("iterations", iterations)?;
    info.set_item("diverged", diverged)?;
    Ok((output(py, actions, &[h, act_dim])?, info))
}

fn owned(p: Plan<'_>) -> (Vec<f32>, f32, usize, usize) {
    (p.actions.to_vec(), p.cost, p.iterations, p.diverged)
}

/// The cross-entropy method over action plans within `[low, high]` per channel; `plan` keeps
/// its mean between calls, and `shift(n)` warm-starts the next control step.
#[pyclass(module = "mts3.plan", name = "CEM")]
#[derive(Debug)]
pub struct Cem {
    inner: mts3::plan::Cem,
}

#[pymethods]
impl Cem {
    #[new]
    #[pyo3(signature = (low, high, *, horizon=30, candidates=500, elites=50, init_std=0.5, alpha=0.1, seed=0))]
    fn new(
        low: &Bound<'_, PyAny>,
        high: &Bound<'_, PyAny>,
        horizon: usize,
        candidates: usize,
        elites: usize,
        init_std: f32,
        alpha: f32,
        seed: u64,
    ) -> PyResult<Self> {
        let cfg = mts3::plan::CemConfig {
            horizon,
            candidates,
            elites,
            init_std,
            alpha,
            seed,
        };
        let inner = mts3::plan::Cem::new(cfg, bounds(low, high)?)
            .map_err(|e| value_error(e.to_string()))?;
        Ok(Self { inner })
    }

    /// Plans one control step on `filter`'s belief under `cost`; returns `(plan, info)`: the
    /// best candidate `(H, A)` and `{"cost", "iterations", "diverged"}`.
    #[pyo3(signature = (filter, cost, *, observed=None, iterations=10, time_budget=None, threads=None))]
    fn plan<'py>(
        &mut self,
        py: Python<'py>,
        mut filter: PyRefMut<'py, Filter>,
        cost: Py<PyAny>,
        observed: Option<&Bound<'py, PyAny>>,
        iterations: usize,
        time_budget: Option<f64>,
        threads: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<(Bound<'py, PyArrayDyn<f32>>, Bound<'py, PyDict>)> {
        let b = budget(iterations, time_budget)?;
        let inner = &mut self.inner;
        run_plan(py, &mut filter, cost, observed, threads, |m, c| {
            inner.plan_batch(m, c, b).map(owned)
        })
    }

    /// Shifts the plan's mean by the `n` actions just committed.
    fn shift(&mut self, n: usize) {
        self.inner.shift(n);
    }

    /// The plan's mean `(H, A)`, where the next call starts.
    #[getter]
    fn mean<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let m = self.inner.mean();
        output(
            py,
            m.to_vec(),
            &[m.len() / self.inner.act_dim(), self.inner.act_dim()],
        )
    }
}

/// MPPI over action plans within `[low, high]` per channel; `plan` keeps its nominal plan
/// between calls, and `shift(n)` warm-starts the next control step.
#[pyclass(module = "mts3.plan", name = "MPPI")]
#[derive(Debug)]
pub struct Mppi {
    inner: mts3::plan::Mppi,
}

#[pymethods]
impl Mppi {
    #[new]
    #[pyo3(signature = (low, high, *, horizon=30, candidates=500, noise_std=0.3, temperature=1.0, seed=0))]
    fn new(
        low: &Bound<'_, PyAny>,
        high: &Bound<'_, PyAny>,
        horizon: usize,
        candidates: usize,
        noise_std: f32,
        temperature: f32,
        seed: u64,
    ) -> PyResult<Self> {
        let cfg = mts3::plan::MppiConfig {
            horizon,
            candidates,
            noise_std,
            temperature,
            seed,
        };
        let inner = mts3::plan::Mppi::new(cfg, bounds(low, high)?)
            .map_err(|e| value_error(e.to_string()))?;
        Ok(Self { inner })
    }

    /// Plans one control step on `filter`'s belief under `cost`; returns `(plan, info)`: the
    /// nominal plan `(H, A)` and `{"cost", "iterations", "diverged"}`.
    #[pyo3(signature = (filter, cost, *, observed=None, iterations=10, time_budget=None, threads=None))]
    fn plan<'py>(
        &mut self,
        py: Python<'py>,
        mut filter: PyRefMut<'py, Filter>,
        cost: Py<PyAny>,
        observed: Option<&Bound<'py, PyAny>>,
        iterations: usize,
        time_budget: Option<f64>,
        threads: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<(Bound<'py, PyArrayDyn<f32>>, Bound<'py, PyDict>)> {
        let b = budget(iterations, time_budget)?;
        let inner = &mut self.inner;
        run_plan(py, &mut filter, cost, observed, threads, |m, c| {
            inner.plan_batch(m, c, b).map(owned)
        })
    }

    /// Shifts the nominal plan by the `n` actions just committed.
    fn shift(&mut self, n: usize) {
        self.inner.shift(n);
    }

    /// The nominal plan `(H, A)`, where the next call starts.
    #[getter]
    fn nominal<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let m = self.inner.nominal();
        output(
            py,
            m.to_vec(),
            &[m.len() / self.inner.act_dim(), self.inner.act_dim()],
        )
    }
}
