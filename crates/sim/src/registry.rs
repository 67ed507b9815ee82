//! The built-in simulators by name, with the dataset sizes `cargo xtask data` generates: one
//! table, of which [`SIMULATORS`] lists the names.
//!
//! This is the registry of what can be simulated, not the table of experiment settings: those
//! (window, sequence length, latent size, …; docs/math.md §16) are `mts3_train::presets::TABLE`, one
//! row per dataset, with a row of the same name for each simulator here.

use crate::error::{Result, SimError};
use crate::{
    HydraulicArmParams, Maze2dParams, PayloadArmParams, Simulator, SwitchingLdsParams,
    WheeledRobotParams,
};

/// A simulator with default parameters and the default size of its generated dataset.
#[derive(Debug)]
pub struct SimulatorPreset {
    /// The simulator.
    pub simulator: Box<dyn Simulator>,
    /// Number of trajectories.
    pub trajectories: usize,
    /// Steps per trajectory (the sequence length `T` of the dataset).
    pub steps: usize,
}

/// A row of [`TABLE`]: a name, how to build the simulator with its default parameters, and the
/// default size of its dataset.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SimulatorEntry {
    /// Name, as accepted by [`preset`] and [`by_name`].
    pub name: &'static str,
    /// Whether it is a simulator of its own (listed in [`SIMULATORS`]) rather than a variant of
    /// one under another name.
    pub listed: bool,
    /// Number of trajectories.
    pub trajectories: usize,
    /// Steps per trajectory.
    pub steps: usize,
    build: fn() -> Result<Box<dyn Simulator>>,
}

const fn entry(
    name: &'static str,
    listed: bool,
    trajectories: usize,
    steps: usize,
    build: fn() -> Result<Box<dyn Simulator>>,
) -> SimulatorEntry {
    SimulatorEntry {
        name,
        listed,
        trajectories,
        steps,
        build,
    }
}

/// Every built-in simulator, in the order of the docs.
///
/// Sizes follow docs/math.md §16 where the paper gives them (Maze2D: sequences of 450 steps;
/// hydraulics: 150-step context and 1200-step horizon), otherwise 10 s of data per trajectory.
///
/// `"switching-lds-rare"` is the switching linear system with rarer mode switches
/// ([`SwitchingLdsParams::rare_switches`]), 40 trajectories of 1200 steps: the setting in which
/// `mts3-ssm` compares two levels with one. It is a variant of `switching-lds`, not a simulator
/// of its own (its spec is named `switching-lds`), so it is not in [`SIMULATORS`].
pub(crate) const TABLE: &[SimulatorEntry] = &[
    entry("switching-lds", true, 100, 1000, || {
        Ok(Box::new(SwitchingLdsParams::default().check()?))
    }),
    entry("maze2d", true, 200, 450, || {
        Ok(Box::new(Maze2dParams::default().check()?))
    }),
    entry("wheeled-terrain", true, 100, 1000, || {
        Ok(Box::new(WheeledRobotParams::default().check()?))
    }),
    entry("hydraulic-arm", true, 60, 1350, || {
        Ok(Box::new(HydraulicArmParams::default().check()?))
    }),
    entry("payload-arm", true, 100, 1000, || {
        Ok(Box::new(PayloadArmParams::default().check()?))
    }),
    entry("switching-lds-rare", false, 40, 1200, || {
        Ok(Box::new(SwitchingLdsParams::rare_switches().check()?))
    }),
];

const LISTED: usize = {
    let mut n = 0;
    let mut i = 0;
    while i < TABLE.len() {
        if TABLE[i].listed {
            n += 1;
        }
        i += 1;
    }
    n
};

/// Names of the built-in simulators, in the order of the docs (the listed rows of the table).
pub const SIMULATORS: [&str; LISTED] = {
    let mut names = [""; LISTED];
    let (mut i, mut k) = (0, 0);
    while i < TABLE.len() {
        if TABLE[i].listed {
            names[k] = TABLE[i].name;
            k += 1;
        }
        i += 1;
    }
    names
};

/// The built-in simulator called `name` (a row of the registry's table) with its default
/// parameters and dataset size.
///
/// # Errors
/// [`SimError::UnknownSimulator`] listing the valid names.
pub fn preset(name: &str) -> Result<SimulatorPreset> {
    let Some(e) = TABLE.iter().find(|e| e.name == name) else {
        return Err(SimError::UnknownSimulator {
            name: name.to_owned(),
            available: SIMULATORS.to_vec(),
        });
    };
    Ok(SimulatorPreset {
        simulator: (e.build)()?,
        trajectories: e.trajectories,
        steps: e.steps,
    })
}

/// The built-in simulator called `name` with its default parameters.
///
/// # Errors
/// [`SimError::UnknownSimulator`] listing the valid names.
pub fn by_name(name: &str) -> Result<Box<dyn Simulator>> {
    preset(name).map(|p| p.simulator)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_listed_ones_are_their_specs_names() {
        for (i, e) in TABLE.iter().enumerate() {
            assert!(TABLE[..i].iter().all(|o| o.name != e.name), "{}", e.name);
            let sim = (e.build)().unwrap();
            if e.listed {
                assert_eq!(sim.spec().name, e.name);
            }
        }
        assert_eq!(SIMULATORS.len(), 5);
    }
}
