//! The built-in simulators by name, with the dataset sizes `cargo xtask data` generates.

use crate::error::{Result, SimError};
use crate::{
    HydraulicArmParams, Maze2dParams, PayloadArmParams, Simulator, SwitchingLdsParams,
    WheeledRobotParams,
};

/// Names of the built-in simulators, in the order of the docs.
pub const SIMULATORS: [&str; 5] = [
    "switching-lds",
    "maze2d",
    "wheeled-terrain",
    "hydraulic-arm",
    "payload-arm",
];

/// A simulator with default parameters and the default size of its generated dataset.
#[derive(Debug)]
pub struct Preset {
    /// The simulator.
    pub simulator: Box<dyn Simulator>,
    /// Number of trajectories.
    pub trajectories: usize,
    /// Steps per trajectory (the sequence length `T` of the dataset).
    pub steps: usize,
}

/// The built-in simulator called `name` with its default parameters and dataset size.
///
/// Sizes follow SPEC §8 where the paper gives them (Maze2D: sequences of 450 steps; hydraulics:
/// 150-step context and 1200-step horizon), otherwise 10 s of data per trajectory.
///
/// Besides the names of [`SIMULATORS`], `"switching-lds-rare"` gives the switching linear system
/// with rarer mode switches ([`SwitchingLdsParams::rare_switches`]), 40 trajectories of 1200
/// steps: the setting in which `mts3-ssm` compares two levels with one.
///
/// # Errors
/// [`SimError::UnknownSimulator`] listing the valid names.
pub fn preset(name: &str) -> Result<Preset> {
    let (simulator, trajectories, steps): (Box<dyn Simulator>, usize, usize) = match name {
        "switching-lds" => (Box::new(SwitchingLdsParams::default().check()?), 100, 1000),
        // A variant of `switching-lds`, not a simulator of its own (its spec is named
        // `switching-lds`), so it is not in SIMULATORS: see SwitchingLdsParams::rare_switches.
        "switching-lds-rare" => (
            Box::new(SwitchingLdsParams::rare_switches().check()?),
            40,
            1200,
        ),
        "maze2d" => (Box::new(Maze2dParams::default().check()?), 200, 450),
        "wheeled-terrain" => (Box::new(WheeledRobotParams::default().check()?), 100, 1000),
        "hydraulic-arm" => (Box::new(HydraulicArmParams::default().check()?), 60, 1350),
        "payload-arm" => (Box::new(PayloadArmParams::default().check()?), 100, 1000),
        _ => {
            return Err(SimError::UnknownSimulator {
                name: name.to_owned(),
                available: SIMULATORS.to_vec(),
            });
        }
    };
    Ok(Preset {
        simulator,
        trajectories,
        steps,
    })
}

/// The built-in simulator called `name` with its default parameters.
///
/// # Errors
/// [`SimError::UnknownSimulator`] listing the valid names.
pub fn by_name(name: &str) -> Result<Box<dyn Simulator>> {
    preset(name).map(|p| p.simulator)
}
