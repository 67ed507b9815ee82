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
mod plan;
mod reproduce;
mod train;

use error::IntoPy;

/// Refuses a draw whose buffers would not fit (the machine's memory, or the 1 TiB hard cap):
/// the simulator's observations, hidden conditions and actions, the trajectory set's copy, and
/// the two arrays returned, counted as `mts3 train` counts a `[data] simulator`'s draw. Without
/// it, `simulate("switching-lds", 10**6, 10**7)` aborts the interpreter in the allocator, and a
/// count that overflows panics.
fn check_simulated_size(
    spec: &mts3::sim::Spec,
    trajectories: usize,
    steps: usize,
) -> mts3::Result<()> {
    use mts3::train::bounds::{check_bytes, product};
    let (d, a, c) = (spec.obs_dim(), spec.act_dim(), spec.cond_dim());
    // Per state: the simulator's observation and condition, the set's and the array's copy of
    // the observation; per step the same for the action (three copies), 4 bytes each.
    let per_step = (3 * d + c + 3 * a) * 4;
    let bytes = steps
        .checked_add(1)
        .and_then(|states| product(&[trajectories, states, per_step]));
    let (field, value) = if trajectories >= steps {
        ("trajectories", trajectories)
    } else {
        ("steps", steps)
    };
    check_bytes(
        field,
        value,
        &format!(
            "simulate: {trajectories} trajectories of {steps} steps of {d} observation and {a} \
             action channels"
        ),
        bytes,
        mts3::train::bounds::available_memory(),
    )?;
    Ok(())
}

/// Simulates `trajectories` trajectories of `steps` steps of a built-in simulator; returns
/// `(obs, act)`: `(trajectories, steps + 1, D)` states and `(trajectories, steps, A)` actions.
#[pyfunction]
#[pyo3(signature = (name, trajectories, steps, seed=None))]
fn simulate<'py>(
    py: Python<'py>,
    name: &str,
    trajectories: &Bound<'py, PyAny>,
    steps: &Bound<'py, PyAny>,
    seed: Option<&Bound<'py, PyAny>>,
) -> PyResult<arrays::Pair<'py>> {
    let trajectories = arrays::count(trajectories, "trajectories")?;
    let steps = arrays::count(steps, "steps")?;
    // `None`: seed 0 (as the stubs say).
    let seed = seed.map_or(Ok(0), |s| arrays::count_u64(s, "seed"))?;
    if trajectories == 0 || steps < 2 {
        return Err(error::value_error(format!(
            "simulate: {trajectories} trajectories of {steps} states: need at least 1 of 2"
        )));
    }
    let preset = mts3::sim::preset(name).map_err(mts3::Error::from).py()?;
    check_simulated_size(preset.simulator.spec(), trajectories, steps).py()?;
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
    m.add_class::<plan::Cem>()?;
    m.add_class::<plan::Mppi>()?;
    m.add_function(wrap_pyfunction!(train::train, m)?)?;
    m.add_function(wrap_pyfunction!(train::resume, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(reproduce::reproduce_plan, m)?)?;
    m.add_function(wrap_pyfunction!(reproduce::reproduce_run, m)?)?;
    m.add_function(wrap_pyfunction!(reproduce::reproduce_report, m)?)?;
    m.add_function(wrap_pyfunction!(reproduce::train_config, m)?)?;
    Ok(())
}
