//! Deterministic, seeded physics simulators producing multi-time-scale trajectory data for MTS3.
//!
//! Every simulator logs observations at a documented rate, integrates internally at a finer
//! step with a stable scheme, is driven by its own controller or excitation signal, and has a
//! *hidden, slowly changing condition* (a mode, a friction, a payload, …) so that a slower time
//! scale matters — the setting of Shaj et al., "Multi Time Scale World Models", NeurIPS 2023.
//! The hidden condition is logged as ground truth next to the observations.
//!
//! | name ([`SIMULATORS`]) | type | rate / internal | hidden condition |
//! |---|---|---|---|
//! | `switching-lds` | [`SwitchingLds`] | 100 Hz, exact | mode of `A_k` (switches every 200–400 steps) |
//! | `maze2d` | [`Maze2d`] | 100 Hz / 1 kHz | floor friction (and the planner's goal) |
//! | `wheeled-terrain` | [`WheeledRobot`] | 100 Hz / 1 kHz | terrain steepness under the robot |
//! | `hydraulic-arm` | [`HydraulicArm`] | 100 Hz / 1 kHz | oil temperature |
//! | `payload-arm` | [`PayloadArm`] | 100 Hz / 1 kHz | payload mass (changes between episodes) |
//!
//! Each is configured by a `*Params` struct with documented defaults, validated once by
//! `check()`; [`preset`] / [`by_name`] give the defaults by name. [`Simulator::simulate`] returns
//! plain [`Trajectories`] (batch-major `f32` buffers), which convert into the `mts3-data` types
//! with [`Trajectories::to_dataset`] and [`Trajectories::to_trajectory_set`]. Physics, controllers
//! and tests of each simulator: the module docs of its type and `docs/datasets.md`.
//!
//! Same seed, same numbers: trajectory `i` of a dataset is drawn from its own ChaCha8 stream
//! of the seed ([`trajectory_rng`]), independent of how many trajectories are drawn.
//!
//! ```
//! use mts3_sim::{Simulator, SwitchingLdsParams};
//!
//! let sim = SwitchingLdsParams::default().check()?;
//! let tr = sim.simulate(2, 500, 42)?;
//! assert_eq!(tr.observations.len(), 2 * 501 * sim.spec().obs_dim());
//! assert_eq!(tr.observations, sim.simulate(2, 500, 42)?.observations);
//! # Ok::<(), mts3_sim::SimError>(())
//! ```

mod arm;
mod dataset;
mod error;
mod hydraulic;
mod lds;
mod maze2d;
mod oracle;
mod registry;
pub mod signals;
mod simulator;
mod spec;
pub mod tasks;
mod terrain;
mod trajectories;
mod two_link;
mod valve;
mod wheeled;

pub use arm::{PayloadArm, PayloadArmParams};
pub use error::{Result, SimError};
pub use hydraulic::{HydraulicArm, HydraulicArmParams};
pub use lds::{SwitchingLds, SwitchingLdsParams};
pub use maze2d::{BALL_RADIUS, MEDIUM_MAZE, Maze, Maze2d, Maze2dParams};
pub use oracle::OracleForecast;
pub use registry::{SIMULATORS, SimulatorPreset, by_name, preset};
pub use simulator::{Simulator, trajectory_rng};
pub use spec::{Channel, Spec};
pub use tasks::{Env, TASKS, Task};
pub use terrain::{TERRAIN_WAVES, Terrain};
pub use trajectories::{Trajectories, TrajectoryMut};
pub use two_link::{GRAVITY, TwoLink};
pub use valve::Valve;
pub use wheeled::{WheeledRobot, WheeledRobotParams};
