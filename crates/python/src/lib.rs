//! The Python package `mts3` (its native part, `mts3._mts3`): the MTS3 world model on NumPy
//! arrays. The classes and functions here are re-exported by `python/mts3/__init__.py`, typed in
//! `python/mts3/__init__.pyi`, and tested by the pytest suite in `tests/` (`.ci/run`).
//!
//! Everything goes through the library's own paths: the CLI's config parser and checks
//! (`Config`), its one training path (`mts3::run::run_training_on`, `train`), its checkpoint
//! (`Model.load`, `Model.save`), its prediction protocol (`Model.predict`, `Model.evaluate`) and
//! its streaming filter (`Filter`); an error arrives as the exception `error::to_py` chooses,
//! with the message the CLI prints.

use pyo3::prelude::*;

mod arrays;
mod config;
mod error;
mod model;
mod reproduce;
mod train;

use error::IntoPy;

/// Simulates `trajectories` trajectories of `steps` steps of a built-in simulator; returns
/// `(obs, act)`: `(trajectories, steps + 1, D)` states and `(trajectories, steps, A)` actions.
#[pyfunction]
#[pyo3(signature = (name, trajectories, steps, seed=0))]
fn simulate<'py>(
    py: Python<'py>,
    name: &str,
    trajectories: usize,
    steps: usize,
    seed: u64,
) -> PyResult<arrays::Pair<'py>> {
    if trajectories == 0 || steps < 2 {
        return Err(error::value_error(format!(
            "simulate: {trajectories} trajectories of {steps} states: need at least 1 of 2"
        )));
    }
    let preset = mts3::sim::preset(name).map_err(mts3::Error::from).py()?;
    let set = preset
        .simulator
        .simulate(trajectories, steps, seed)
        .and_then(|s| s.to_trajectory_set())
        .map_err(mts3::Error::from)
        .py()?;
    let (d, a) = (set.metadata().obs_dim(), set.metadata().act_dim());
    let len = set
        .trajectories()
        .iter()
        .map(|t| t.len())
        .min()
        .unwrap_or(0);
    let mut obs = Vec::with_capacity(trajectories * len * d);
    let mut act = Vec::with_capacity(trajectories * (len - 1) * a);
    for t in set.trajectories() {
        obs.extend_from_slice(&t.states()[..len * d]);
        act.extend_from_slice(&t.actions()[..(len - 1) * a]);
    }
    Ok((
        arrays::output(py, obs, &[trajectories, len, d])?,
        arrays::output(py, act, &[trajectories, len - 1, a])?,
    ))
}

#[pymodule]
fn _mts3(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add(
        "SIMULATORS",
        pyo3::types::PyTuple::new(m.py(), mts3::sim::SIMULATORS)?,
    )?;
    m.add_class::<config::Config>()?;
    m.add_class::<model::Model>()?;
    m.add_class::<model::Filter>()?;
    m.add_function(wrap_pyfunction!(train::train, m)?)?;
    m.add_function(wrap_pyfunction!(train::resume, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(reproduce::reproduce_plan, m)?)?;
    m.add_function(wrap_pyfunction!(reproduce::reproduce_run, m)?)?;
    m.add_function(wrap_pyfunction!(reproduce::reproduce_report, m)?)?;
    m.add_function(wrap_pyfunction!(reproduce::train_config, m)?)?;
    Ok(())
}
