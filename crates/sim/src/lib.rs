//! Deterministic, seeded physics simulators producing multi-time-scale trajectory data for MTS3.
//!
//! Every simulator logs observations at a documented rate, integrates internally at a finer
//! step with a stable scheme, is driven by its own controller or excitation signal, and has a
//! *hidden, slowly changing condition* (a mode, a friction, a payload, …) so that a slower time
//! scale matters — the setting of Shaj et al., "Multi Time Scale World Models", NeurIPS 2023.
//! The hidden condition is logged as ground truth next to the observations.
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
mod registry;
pub mod signals;
mod simulator;
mod spec;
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
pub use registry::{Preset, SIMULATORS, by_name, preset};
pub use simulator::{Simulator, trajectory_rng};
pub use spec::{Channel, Spec};
pub use terrain::{TERRAIN_WAVES, Terrain};
pub use trajectories::{Trajectories, TrajectoryMut};
pub use two_link::{GRAVITY, TwoLink};
pub use valve::Valve;
pub use wheeled::{WheeledRobot, WheeledRobotParams};
