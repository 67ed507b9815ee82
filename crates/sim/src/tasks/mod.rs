//! Closed-loop tasks on built-in simulators: a simulator stepped one action at a time
//! ([`Env`]: `reset`, `step(action)`, the observation), a goal, its cost and its success test —
//! what model-predictive control with a learned model is measured on (`mts3 control`).
//!
//! - `maze2d-goal` ([`maze_goal`]): the Maze2D point mass from a random open cell to a goal cell
//!   2–4 cells away along the maze, under the floor friction's hidden drift, in 8 s.
//! - `payload-arm-reach` ([`arm_reach`]): the two-link arm to target joint angles with an
//!   unknown payload (0–2.5 kg, drawn per episode): what MTS3's slow scale is for; 3 s.
//!
//! An episode is seeded: `Task::reset(seed, episode)` gives the same start, goal and hidden
//! condition on every machine. The cost and the success test use the goal and an observation
//! only, so that a planner can score predicted observations with them.

pub mod arm_reach;
pub mod maze_goal;

use crate::error::{Result, SimError};
use crate::spec::Spec;

/// The built-in tasks, by the name `mts3 control --task` takes.
pub const TASKS: [&str; 2] = [maze_goal::NAME, arm_reach::NAME];

/// A task: a simulator, a goal distribution, a cost and a success test.
#[derive(Debug, Clone)]
pub enum Task {
    /// [`maze_goal`].
    MazeGoal(maze_goal::MazeGoal),
    /// [`arm_reach`].
    ArmReach(arm_reach::ArmReach),
}

/// One episode's simulator state and goal.
#[derive(Debug, Clone)]
pub enum Env {
    /// [`maze_goal::MazeEnv`].
    Maze(maze_goal::MazeEnv),
    /// [`arm_reach::ArmEnv`].
    Arm(arm_reach::ArmEnv),
}

impl Task {
    /// The task `name` (one of [`TASKS`]) with its default settings.
    ///
    /// # Errors
    /// [`SimError::UnknownTask`] naming the tasks there are.
    pub fn by_name(name: &str) -> Result<Self> {
        match name {
            maze_goal::NAME => Ok(Self::MazeGoal(maze_goal::MazeGoal::new()?)),
            arm_reach::NAME => Ok(Self::ArmReach(arm_reach::ArmReach::new()?)),
            _ => Err(SimError::UnknownTask {
                name: name.to_string(),
                available: TASKS.to_vec(),
            }),
        }
    }

    /// Its name.
    pub fn name(&self) -> &'static str {
        match self {
            Self::MazeGoal(_) => maze_goal::NAME,
            Self::ArmReach(_) => arm_reach::NAME,
        }
    }

    /// The simulator its data come from (a model for it is trained on that simulator).
    pub fn simulator(&self) -> &'static str {
        match self {
            Self::MazeGoal(_) => "maze2d",
            Self::ArmReach(_) => "payload-arm",
        }
    }

    /// The simulator's channels and rate.
    pub fn spec(&self) -> &Spec {
        match self {
            Self::MazeGoal(t) => t.spec(),
            Self::ArmReach(t) => t.spec(),
        }
    }

    /// Steps per episode.
    pub fn steps(&self) -> usize {
        match self {
            Self::MazeGoal(t) => t.steps,
            Self::ArmReach(t) => t.steps,
        }
    }

    /// Per-channel action bounds `(low, high)`.
    pub fn bounds(&self) -> (Vec<f32>, Vec<f32>) {
        match self {
            Self::MazeGoal(_) => (vec![-1.0; 2], vec![1.0; 2]),
            Self::ArmReach(t) => t.bounds(),
        }
    }

    /// Episode `episode` of the stream `seed`: its start, goal and hidden condition.
    pub fn reset(&self, seed: u64, episode: usize) -> Env {
        let mut rng = crate::simulator::trajectory_rng(seed, episode);
        match self {
            Self::MazeGoal(t) => Env::Maze(t.reset(&mut rng)),
            Self::ArmReach(t) => Env::Arm(t.reset(&mut rng)),
        }
    }
}

impl Env {
    /// The current observation (the simulator's channels).
    pub fn observe(&self, out: &mut [f32]) {
        match self {
            Self::Maze(e) => e.observe(out),
            Self::Arm(e) => e.observe(out),
        }
    }

    /// Applies `action` (clipped into the task's bounds) for one step.
    pub fn step(&mut self, action: &[f32]) {
        match self {
            Self::Maze(e) => e.step(action),
            Self::Arm(e) => e.step(action),
        }
    }

    /// The cost of observation `obs` reached under `action` (`None`: an action the planner did
    /// not choose): what the planners minimise and the episode's cost sums.
    pub fn cost(&self, obs: &[f32], action: Option<&[f32]>) -> f32 {
        match self {
            Self::Maze(e) => e.cost(obs),
            Self::Arm(e) => e.cost(obs, action),
        }
    }

    /// Whether `obs` meets the goal.
    pub fn success(&self, obs: &[f32]) -> bool {
        match self {
            Self::Maze(e) => e.success(obs),
            Self::Arm(e) => e.success(obs),
        }
    }

    /// The goal in observation coordinates (position, or joint angles).
    pub fn goal(&self) -> [f32; 2] {
        match self {
            Self::Maze(e) => e.goal(),
            Self::Arm(e) => e.goal(),
        }
    }
}
