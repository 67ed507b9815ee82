//! `maze2d-goal`: the Maze2D point mass ([`crate::Maze2d`], its dynamics and drifting floor
//! friction) from a random spot of a random open cell to the centre of a goal cell 2–4 cells
//! away along the maze, within 8 s (800 steps).
//!
//! Cost of an observation: the distance to the goal along the maze — the straight distance to
//! the next cell of the shortest path plus that cell's path length to the goal (1 per cell),
//! or the straight distance inside the goal cell — plus `0.05 |v|`. Success: within 0.25 m of
//! the goal's centre (the data's own "reached").

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::Result;
use crate::maze2d::{Maze, Maze2d, Maze2dParams};
use crate::signals::{SmoothDrift, normal};
use crate::simulator::Simulator;
use crate::spec::Spec;

/// The task's name.
pub const NAME: &str = "maze2d-goal";

/// Success radius around the goal's centre, m.
pub const GOAL_RADIUS: f32 = 0.25;

/// The task; see the module docs.
#[derive(Debug, Clone)]
pub struct MazeGoal {
    sim: std::sync::Arc<Maze2d>,
    /// Cells along the shortest path, per (cell, goal) pair (`u16::MAX`: unreachable).
    hops: std::sync::Arc<Vec<u16>>,
    /// Steps per episode.
    pub steps: usize,
}

impl MazeGoal {
    /// The task on the default Maze2D.
    ///
    /// # Errors
    /// The simulator's parameter errors.
    pub fn new() -> Result<Self> {
        let sim = Maze2dParams::default().check()?;
        let maze = sim.maze();
        let n = maze.rows() * maze.cols();
        let mut hops = vec![u16::MAX; n * n];
        for (i, j) in maze.open_cells() {
            for (k, l) in maze.open_cells() {
                let from = (i as isize, j as isize);
                if let Some(p) = maze.path(from, (k as isize, l as isize)) {
                    hops[maze.index(from) * n + k * maze.cols() + l] = (p.len() - 1) as u16;
                }
            }
        }
        Ok(Self {
            sim: std::sync::Arc::new(sim),
            hops: std::sync::Arc::new(hops),
            steps: 800,
        })
    }

    /// The simulator's channels.
    pub fn spec(&self) -> &Spec {
        self.sim.spec()
    }

    /// An episode: start, goal (2–4 cells away), friction.
    pub fn reset(&self, rng: &mut ChaCha8Rng) -> MazeEnv {
        let maze = self.sim.maze();
        let cells = maze.open_cells();
        let n = maze.rows() * maze.cols();
        let (start, goal) = loop {
            let a = cells[rng.random_range(0..cells.len())];
            let b = cells[rng.random_range(0..cells.len())];
            let d = self.hops[(a.0 * maze.cols() + a.1) * n + b.0 * maze.cols() + b.1];
            if (2..=4).contains(&d) {
                break (a, b);
            }
        };
        let s = self.sim.params();
        let p = [
            start.0 as f64 + rng.random_range(-0.3..0.3),
            start.1 as f64 + rng.random_range(-0.3..0.3),
        ];
        let dt = 1.0 / s.rate_hz;
        let friction = SmoothDrift::new(
            s.friction.ln() + s.friction_log_std * normal(rng),
            s.friction.ln(),
            s.friction_log_std,
            s.friction_tau,
            dt,
        );
        MazeEnv {
            task: self.clone(),
            p,
            v: [0.0; 2],
            goal: (goal.0 as isize, goal.1 as isize),
            friction,
            rng: rng.clone(),
        }
    }
}

/// One episode of [`MazeGoal`].
#[derive(Debug, Clone)]
pub struct MazeEnv {
    task: MazeGoal,
    p: [f64; 2],
    v: [f64; 2],
    goal: (isize, isize),
    friction: SmoothDrift,
    rng: ChaCha8Rng,
}

impl MazeEnv {
    fn maze(&self) -> &Maze {
        self.task.sim.maze()
    }

    /// `[x, y, vx, vy]`.
    pub fn observe(&self, out: &mut [f32]) {
        let o = [self.p[0], self.p[1], self.v[0], self.v[1]];
        for (d, s) in out.iter_mut().zip(o) {
            *d = s as f32;
        }
    }

    /// One step of force `action` (clipped into `[−1, 1]²`); the friction drifts on.
    pub fn step(&mut self, action: &[f32]) {
        let a = [
            f64::from(action[0]).clamp(-1.0, 1.0),
            f64::from(action[1]).clamp(-1.0, 1.0),
        ];
        let c = self.friction.value.exp();
        let sim = std::sync::Arc::clone(&self.task.sim);
        sim.step(&mut self.p, &mut self.v, a, c);
        self.friction.next(&mut self.rng);
    }

    /// The distance to the goal along the maze, plus `0.05 |v|` (see the module docs).
    pub fn cost(&self, obs: &[f32]) -> f32 {
        let p = [f64::from(obs[0]), f64::from(obs[1])];
        let speed = f64::from(obs[2]).hypot(f64::from(obs[3]));
        let maze = self.maze();
        let here = maze.cell_of(p);
        let g = self.goal;
        let straight = |c: (isize, isize)| (p[0] - c.0 as f64).hypot(p[1] - c.1 as f64);
        let along = if here == g || !maze.contains(here) || maze.is_wall(here.0, here.1) {
            straight(g)
        } else {
            // The neighbour of `here` with the shortest path to the goal.
            let n = maze.rows() * maze.cols();
            let to_goal =
                |c: (isize, isize)| f64::from(self.task.hops[maze.index(c) * n + maze.index(g)]);
            let hop = [(1, 0), (-1, 0), (0, 1), (0, -1)]
                .into_iter()
                .map(|(di, dj)| (here.0 + di, here.1 + dj))
                .filter(|&c| maze.contains(c) && !maze.is_wall(c.0, c.1))
                .min_by(|&a, &b| to_goal(a).total_cmp(&to_goal(b)))
                .unwrap_or(g);
            straight(hop) + to_goal(hop)
        };
        (along + 0.05 * speed) as f32
    }

    /// Within [`GOAL_RADIUS`] of the goal's centre.
    pub fn success(&self, obs: &[f32]) -> bool {
        let g = self.goal();
        (obs[0] - g[0]).hypot(obs[1] - g[1]) < GOAL_RADIUS
    }

    /// The goal cell's centre.
    pub fn goal(&self) -> [f32; 2] {
        [self.goal.0 as f32, self.goal.1 as f32]
    }
}
