//! Point mass in the D4RL Maze2D *medium* maze, driven by a waypoint planner with a PD controller.
//!
//! Layout (`#` wall, `O` open; row 0 at the top), the `MEDIUM_MAZE` of D4RL
//! (`d4rl/pointmaze/maze_model.py`, goal marker dropped):
//!
//! ```text
//! ########
//! #OO##OO#
//! #OO#OOO#
//! ##OOO###
//! #OO#OOO#
//! #O#OO#O#
//! #OOO#OO#
//! ########
//! ```
//!
//! Coordinates follow D4RL: cell `(i, j)` (row `i`, column `j`) is the unit square centred at
//! `(x, y) = (i, j)`. The ball is a disc of radius 0.1 m and mass 1 kg; the action `a ∈ [−1, 1]²`
//! is a force `f_max · a` (default `f_max` = 10 N). The floor resists with viscous friction
//! `−c v`, and `c` is the hidden, slowly changing condition: `log c` follows a smoothed
//! Ornstein–Uhlenbeck drift ([`crate::signals::SmoothDrift`], correlation time 5 s), as if the
//! ball rolled over patches of
//! different floor. The goal the planner currently steers to is logged as a hidden condition too.
//!
//! Integration: 1 kHz (10 substeps per 100 Hz output step), semi-implicit Euler with the
//! damping taken implicitly (`v ← (v + dt f/m) / (1 + dt c/m)`, unconditionally stable and
//! never adding energy), then wall contacts: the ball is pushed out of every wall square it
//! overlaps along the contact normal, and its velocity into the wall is removed (inelastic
//! contact, restitution `restitution`).
//!
//! Planner: breadth-first search on the 4-connected open cells from the ball's cell to the goal
//! cell gives a path of cell centres; a PD law `a = clip(kp (w − p) − kd v)` steers to the next
//! waypoint `w`, with Gaussian exploration noise on the action. On reaching the goal a new
//! random goal cell is drawn.

use std::collections::VecDeque;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Result, SimError, check_positive, check_range};
use crate::signals::{SmoothDrift, normal};
use crate::simulator::Simulator;
use crate::spec::{Spec, channels};
use crate::trajectories::{TrajectoryMut, write_row};

const NAME: &str = "maze2d";

/// The D4RL `MEDIUM_MAZE` layout, row 0 first.
pub const MEDIUM_MAZE: [&str; 8] = [
    "########", "#OO##OO#", "#OO#OOO#", "##OOO###", "#OO#OOO#", "#O#OO#O#", "#OOO#OO#", "########",
];

/// Ball radius, m.
pub const BALL_RADIUS: f64 = 0.1;

/// Unchecked hyperparameters of [`Maze2d`].
#[derive(Debug, Clone, PartialEq)]
pub struct Maze2dParams {
    /// Output rate, Hz. Default 100.
    pub rate_hz: f64,
    /// Internal steps per output step. Default 10 (1 kHz).
    pub substeps: usize,
    /// Ball mass, kg. Default 1.
    pub mass: f64,
    /// Force at `|a| = 1`, N. Default 10.
    pub max_force: f64,
    /// Median viscous friction coefficient `c`, N·s/m. Default 3.
    pub friction: f64,
    /// Stationary std of `log c`. Default 0.4.
    pub friction_log_std: f64,
    /// Correlation time of `log c`, s. Default 5.
    pub friction_tau: f64,
    /// Restitution of wall contacts in `[0, 1]`. Default 0.
    pub restitution: f64,
    /// PD position gain, 1/m. Default 2.
    pub kp: f64,
    /// PD velocity gain, s/m. Default 0.6.
    pub kd: f64,
    /// Std of the Gaussian noise added to the action before clipping. Default 0.1.
    pub action_noise: f64,
}

impl Default for Maze2dParams {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            substeps: 10,
            mass: 1.0,
            max_force: 10.0,
            friction: 3.0,
            friction_log_std: 0.4,
            friction_tau: 5.0,
            restitution: 0.0,
            kp: 2.0,
            kd: 0.6,
            action_noise: 0.1,
        }
    }
}

impl Maze2dParams {
    /// Validates the parameters.
    pub fn check(self) -> Result<Maze2d> {
        let p = self;
        check_positive(NAME, "rate_hz", p.rate_hz)?;
        if p.substeps == 0 {
            return Err(crate::error::invalid(NAME, "substeps", "must be >= 1"));
        }
        check_positive(NAME, "mass", p.mass)?;
        check_positive(NAME, "max_force", p.max_force)?;
        check_positive(NAME, "friction", p.friction)?;
        check_range(NAME, "friction_log_std", p.friction_log_std, 0.0, 3.0)?;
        check_positive(NAME, "friction_tau", p.friction_tau)?;
        check_range(NAME, "restitution", p.restitution, 0.0, 1.0)?;
        check_range(NAME, "kp", p.kp, 0.0, f64::MAX)?;
        check_range(NAME, "kd", p.kd, 0.0, f64::MAX)?;
        check_range(NAME, "action_noise", p.action_noise, 0.0, f64::MAX)?;
        // Tunnelling guard: at the terminal speed of the lowest plausible friction a substep must
        // move the ball less than its radius.
        let c_min = p.friction * (-4.0 * p.friction_log_std).exp();
        let v_max = 2.0f64.sqrt() * p.max_force / c_min;
        let h = 1.0 / (p.rate_hz * p.substeps as f64);
        if v_max * h > 0.5 * BALL_RADIUS {
            return Err(crate::error::invalid(
                NAME,
                "substeps",
                format!(
                    "step {h} s moves up to {:.3} m per substep; raise substeps",
                    v_max * h
                ),
            ));
        }
        let spec = Spec {
            name: NAME,
            rate_hz: p.rate_hz,
            substeps: p.substeps,
            observations: channels(&[("x", "m"), ("y", "m"), ("vx", "m/s"), ("vy", "m/s")]),
            actions: channels(&[("ax", "1"), ("ay", "1")]),
            conditions: channels(&[("friction", "N s/m"), ("goal_x", "m"), ("goal_y", "m")]),
            description: "point mass in the D4RL Maze2D medium maze, waypoint planner + PD \
                          controller, drifting floor friction"
                .into(),
        };
        let maze = Maze::new(&MEDIUM_MAZE)?;
        let next_hop = maze.next_hops();
        Ok(Maze2d {
            params: p,
            spec,
            maze,
            next_hop,
        })
    }
}

/// A grid maze of unit cells.
#[derive(Debug, Clone, PartialEq)]
pub struct Maze {
    rows: usize,
    cols: usize,
    wall: Vec<bool>,
}

impl Maze {
    /// Rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Whether cell `c` lies inside the grid.
    pub fn contains(&self, c: (isize, isize)) -> bool {
        c.0 >= 0 && c.1 >= 0 && (c.0 as usize) < self.rows && (c.1 as usize) < self.cols
    }

    /// The row-major index of cell `c` (inside the grid).
    pub fn index(&self, c: (isize, isize)) -> usize {
        c.0 as usize * self.cols + c.1 as usize
    }

    /// Parses rows of `#` (wall) and anything else (open).
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] for no rows, empty or ragged rows, or no open cell.
    pub fn new(layout: &[&str]) -> Result<Self> {
        let cols = layout.first().map_or(0, |r| r.len());
        if cols == 0 {
            return Err(crate::error::invalid(
                NAME,
                "layout",
                "needs at least one non-empty row",
            ));
        }
        if let Some(i) = layout.iter().position(|r| r.len() != cols) {
            return Err(crate::error::invalid(
                NAME,
                "layout",
                format!("row {i} has {} cells, row 0 has {cols}", layout[i].len()),
            ));
        }
        let wall: Vec<bool> = layout
            .iter()
            .flat_map(|r| r.bytes().map(|b| b == b'#'))
            .collect();
        if wall.iter().all(|&w| w) {
            return Err(crate::error::invalid(NAME, "layout", "has no open cell"));
        }
        Ok(Self {
            rows: layout.len(),
            cols,
            wall,
        })
    }

    /// Whether cell `(i, j)` is a wall; outside the grid counts as wall.
    pub fn is_wall(&self, i: isize, j: isize) -> bool {
        if i < 0 || j < 0 || i as usize >= self.rows || j as usize >= self.cols {
            return true;
        }
        self.wall[i as usize * self.cols + j as usize]
    }

    /// Open cells in row-major order.
    pub fn open_cells(&self) -> Vec<(usize, usize)> {
        (0..self.rows)
            .flat_map(|i| (0..self.cols).map(move |j| (i, j)))
            .filter(|&(i, j)| !self.is_wall(i as isize, j as isize))
            .collect()
    }

    /// The cell whose square contains point `(x, y)`.
    pub fn cell_of(&self, p: [f64; 2]) -> (isize, isize) {
        (p[0].round() as isize, p[1].round() as isize)
    }

    /// Signed clearance: the smallest distance from `p` to any wall square (0 inside a wall).
    pub fn clearance(&self, p: [f64; 2]) -> f64 {
        let mut best = f64::INFINITY;
        for i in 0..self.rows as isize {
            for j in 0..self.cols as isize {
                if self.is_wall(i, j) {
                    best = best.min(dist_to_square(p, i, j).0);
                }
            }
        }
        best
    }

    /// Shortest 4-connected path of cells from `from` to `to` (both included), if any.
    pub fn path(&self, from: (isize, isize), to: (isize, isize)) -> Option<Vec<(isize, isize)>> {
        if self.is_wall(from.0, from.1) || self.is_wall(to.0, to.1) {
            return None;
        }
        let idx = |c: (isize, isize)| c.0 as usize * self.cols + c.1 as usize;
        let mut prev = vec![usize::MAX; self.rows * self.cols];
        let mut queue = VecDeque::from([from]);
        prev[idx(from)] = idx(from);
        while let Some(c) = queue.pop_front() {
            if c == to {
                let mut path = vec![c];
                let mut k = idx(c);
                while k != idx(from) {
                    k = prev[k];
                    path.push(((k / self.cols) as isize, (k % self.cols) as isize));
                }
                path.reverse();
                return Some(path);
            }
            for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let n = (c.0 + di, c.1 + dj);
                if !self.is_wall(n.0, n.1) && prev[idx(n)] == usize::MAX {
                    prev[idx(n)] = idx(c);
                    queue.push_back(n);
                }
            }
        }
        None
    }

    /// For every (cell, goal) pair of open cells, the next cell on a shortest path (the goal
    /// itself when the cell is the goal): a `rows·cols × rows·cols` table, computed once so the
    /// planner allocates nothing per step. Unreachable pairs map to the goal.
    pub fn next_hops(&self) -> Vec<(isize, isize)> {
        let n = self.rows * self.cols;
        let cell = |k: usize| ((k / self.cols) as isize, (k % self.cols) as isize);
        let mut table = vec![(0, 0); n * n];
        for from in 0..n {
            for to in 0..n {
                let hop = self
                    .path(cell(from), cell(to))
                    .and_then(|p| p.get(1).copied())
                    .unwrap_or(cell(to));
                table[from * n + to] = hop;
            }
        }
        table
    }

    /// Pushes a disc of `radius` at `p` out of every wall square it overlaps and removes the
    /// velocity component into the wall (scaled by `1 + restitution`).
    fn resolve_contacts(&self, p: &mut [f64; 2], v: &mut [f64; 2], radius: f64, restitution: f64) {
        // Two passes: leaving one square in a concave corner can enter its neighbour.
        for _ in 0..2 {
            let (ci, cj) = self.cell_of(*p);
            for i in ci - 1..=ci + 1 {
                for j in cj - 1..=cj + 1 {
                    if !self.is_wall(i, j) {
                        continue;
                    }
                    let (dist, q) = dist_to_square(*p, i, j);
                    if dist >= radius {
                        continue;
                    }
                    let n = if dist > 1e-12 {
                        [(p[0] - q[0]) / dist, (p[1] - q[1]) / dist]
                    } else {
                        // Centre inside the square: leave along the nearest face.
                        let (dx, dy) = (p[0] - i as f64, p[1] - j as f64);
                        if dx.abs() > dy.abs() {
                            [dx.signum(), 0.0]
                        } else {
                            [0.0, dy.signum()]
                        }
                    };
                    let q = if dist > 1e-12 {
                        q
                    } else {
                        [i as f64 + 0.5 * n[0], j as f64 + 0.5 * n[1]]
                    };
                    *p = [q[0] + radius * n[0], q[1] + radius * n[1]];
                    let vn = v[0] * n[0] + v[1] * n[1];
                    if vn < 0.0 {
                        v[0] -= (1.0 + restitution) * vn * n[0];
                        v[1] -= (1.0 + restitution) * vn * n[1];
                    }
                }
            }
        }
    }
}

/// Distance from `p` to the unit square of cell `(i, j)`, and the closest point of the square.
fn dist_to_square(p: [f64; 2], i: isize, j: isize) -> (f64, [f64; 2]) {
    let q = [
        p[0].clamp(i as f64 - 0.5, i as f64 + 0.5),
        p[1].clamp(j as f64 - 0.5, j as f64 + 0.5),
    ];
    (((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt(), q)
}

/// Checked Maze2D simulator; see the module docs.
#[derive(Debug, Clone)]
pub struct Maze2d {
    params: Maze2dParams,
    spec: Spec,
    maze: Maze,
    /// [`Maze::next_hops`] of `maze`.
    next_hop: Vec<(isize, isize)>,
}

impl Maze2d {
    /// The checked parameters.
    pub fn params(&self) -> &Maze2dParams {
        &self.params
    }

    /// The maze.
    pub fn maze(&self) -> &Maze {
        &self.maze
    }

    /// One output step: `substeps` integrator steps under constant normalised action `a`.
    pub(crate) fn step(&self, p: &mut [f64; 2], v: &mut [f64; 2], a: [f64; 2], friction: f64) {
        let s = &self.params;
        let h = 1.0 / (s.rate_hz * s.substeps as f64);
        let damp = 1.0 / (1.0 + h * friction / s.mass);
        for _ in 0..s.substeps {
            for k in 0..2 {
                v[k] = (v[k] + h * s.max_force * a[k] / s.mass) * damp;
                p[k] += h * v[k];
            }
            self.maze.resolve_contacts(p, v, BALL_RADIUS, s.restitution);
        }
    }
}

impl Simulator for Maze2d {
    fn spec(&self) -> &Spec {
        &self.spec
    }

    fn rollout(&self, index: usize, rng: &mut ChaCha8Rng, out: TrajectoryMut<'_>) -> Result<()> {
        let s = &self.params;
        let cells = self.maze.open_cells();
        let pick = |rng: &mut ChaCha8Rng| {
            let (i, j) = cells[rng.random_range(0..cells.len())];
            (i as isize, j as isize)
        };
        let start = pick(rng);
        let mut p = [
            start.0 as f64 + rng.random_range(-0.3..0.3),
            start.1 as f64 + rng.random_range(-0.3..0.3),
        ];
        let mut v = [0.0, 0.0];
        let mut goal = pick(rng);
        let dt = 1.0 / s.rate_hz;
        let mut log_c = SmoothDrift::new(
            s.friction.ln() + s.friction_log_std * normal(rng),
            s.friction.ln(),
            s.friction_log_std,
            s.friction_tau,
            dt,
        );
        for t in 0..=out.steps {
            let friction = log_c.value.exp();
            let obs = [p[0], p[1], v[0], v[1]];
            if !write_row(&mut out.observations[t * 4..(t + 1) * 4], &obs) {
                return Err(SimError::NonFinite {
                    simulator: NAME,
                    trajectory: index,
                    step: t,
                });
            }
            write_row(
                &mut out.conditions[t * 3..(t + 1) * 3],
                &[friction, goal.0 as f64, goal.1 as f64],
            );
            if t == out.steps {
                break;
            }
            let here = self.maze.cell_of(p);
            let near_goal = (p[0] - goal.0 as f64).hypot(p[1] - goal.1 as f64) < 0.25;
            if near_goal {
                while goal == here {
                    goal = pick(rng);
                }
            }
            // Aim at the cell after the current one on the shortest path (or at the goal itself
            // once inside its cell); the ball is always in an open cell, so a path exists.
            let idx = |c: (isize, isize)| c.0 as usize * self.maze.cols + c.1 as usize;
            let n = self.maze.rows * self.maze.cols;
            let w = self.next_hop[idx(here) * n + idx(goal)];
            let mut a = [0.0; 2];
            for k in 0..2 {
                let target = if k == 0 { w.0 } else { w.1 } as f64;
                let u = s.kp * (target - p[k]) - s.kd * v[k] + s.action_noise * normal(rng);
                a[k] = u.clamp(-1.0, 1.0);
            }
            write_row(&mut out.actions[t * 2..(t + 1) * 2], &a);
            self.step(&mut p, &mut v, a, friction);
            log_c.next(rng);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_d4rl_medium() {
        let m = Maze::new(&MEDIUM_MAZE).unwrap();
        assert_eq!(m.open_cells().len(), 26);
        assert!(m.is_wall(0, 0) && !m.is_wall(1, 1) && m.is_wall(3, 0) && !m.is_wall(6, 6));
        // Every open cell reaches every other (the maze is connected).
        let cells = m.open_cells();
        for &a in &cells {
            let a = (a.0 as isize, a.1 as isize);
            let p = m.path(a, (6, 6)).expect("connected");
            assert_eq!(*p.first().unwrap(), a);
            for w in p.windows(2) {
                assert_eq!((w[0].0 - w[1].0).abs() + (w[0].1 - w[1].1).abs(), 1);
                assert!(!m.is_wall(w[1].0, w[1].1));
            }
        }
    }

    #[test]
    fn next_hop_table_follows_shortest_paths() {
        let m = Maze::new(&MEDIUM_MAZE).unwrap();
        let table = m.next_hops();
        let n = 64;
        for &(a0, a1) in &m.open_cells() {
            for &(b0, b1) in &m.open_cells() {
                let (a, b) = ((a0 as isize, a1 as isize), (b0 as isize, b1 as isize));
                // Following the table from a reaches b in exactly the BFS path length.
                let steps = m.path(a, b).unwrap().len() - 1;
                let mut c = a;
                for _ in 0..steps {
                    c = table[(c.0 * 8 + c.1) as usize * n + (b.0 * 8 + b.1) as usize];
                }
                assert_eq!(c, b);
            }
        }
    }

    #[test]
    fn ball_never_penetrates_walls_over_a_long_run() {
        let sim = Maze2dParams::default().check().unwrap();
        let tr = sim.simulate(4, 3000, 5).unwrap();
        let mut visited = std::collections::HashSet::new();
        for i in 0..4 {
            for t in 0..=3000 {
                let o = tr.observation(i, t);
                let p = [o[0] as f64, o[1] as f64];
                let c = sim.maze().clearance(p);
                assert!(
                    c >= BALL_RADIUS - 1e-5,
                    "traj {i} t {t}: clearance {c} at {p:?}"
                );
                assert!(o.iter().all(|v| v.is_finite()));
                visited.insert(sim.maze().cell_of(p));
            }
        }
        // The planner actually travels through the maze.
        assert!(visited.len() > 15, "visited {} cells", visited.len());
    }

    #[test]
    fn planner_reaches_goals() {
        let sim = Maze2dParams::default().check().unwrap();
        let tr = sim.simulate(1, 6000, 9).unwrap();
        let goals: std::collections::HashSet<(i64, i64)> = (0..=6000)
            .map(|t| {
                let c = tr.condition(0, t);
                (c[1] as i64, c[2] as i64)
            })
            .collect();
        // One minute of driving reaches several goals (each reached goal draws a new one).
        assert!(goals.len() >= 5, "only {} goals", goals.len());
    }

    #[test]
    fn kinetic_energy_never_grows_without_force() {
        let sim = Maze2dParams {
            restitution: 0.5,
            ..Default::default()
        }
        .check()
        .unwrap();
        let mut p = [1.0, 1.0];
        let mut v = [3.0, 2.5];
        let mut e = 0.5 * (v[0] * v[0] + v[1] * v[1]);
        let e0 = e;
        for _ in 0..500 {
            sim.step(&mut p, &mut v, [0.0, 0.0], 3.0);
            let e1 = 0.5 * (v[0] * v[0] + v[1] * v[1]);
            assert!(e1 <= e + 1e-12);
            assert!(sim.maze().clearance(p) >= BALL_RADIUS - 1e-9);
            e = e1;
        }
        assert!(e < 1e-3 * e0);
    }

    /// The hidden friction shapes the motion: from rest under a constant force `f` the speed
    /// follows `v(t) = (f/c)(1 − e^{−c t/m})`, different for every friction `c`.
    #[test]
    fn speed_under_constant_force_follows_the_friction() {
        let sim = Maze2dParams::default().check().unwrap();
        let mut speeds = Vec::new();
        for c in [1.5, 3.0, 6.0] {
            // In the open cell (6, 1), pushing along +y for 0.3 s (about 0.1 m, no contact).
            let (mut p, mut v) = ([6.0, 1.0], [0.0, 0.0]);
            for _ in 0..30 {
                sim.step(&mut p, &mut v, [0.0, 0.3], c);
            }
            let want = 3.0 / c * (1.0 - (-c * 0.3f64).exp());
            assert!(
                (v[1] - want).abs() < 0.01 * want,
                "c {c}: {} vs {want}",
                v[1]
            );
            assert_eq!(v[0], 0.0);
            speeds.push(v[1]);
        }
        assert!(speeds[0] > speeds[1] && speeds[1] > speeds[2]);
    }

    #[test]
    fn friction_drifts_slowly_and_stays_positive() {
        let sim = Maze2dParams::default().check().unwrap();
        let tr = sim.simulate(3, 4000, 1).unwrap();
        let two_var = 2.0 * 0.4f32.powi(2);
        let msd = |c: &[f32], lag: usize| {
            let d: Vec<f32> = c
                .windows(lag + 1)
                .map(|w| (w[lag] / w[0]).ln().powi(2))
                .collect();
            d.iter().sum::<f32>() / d.len() as f32
        };
        let (mut short, mut long) = (0.0, 0.0);
        for i in 0..3 {
            let c: Vec<f32> = (0..=4000).map(|t| tr.condition(i, t)[0]).collect();
            assert!(c.iter().all(|&x| x > 0.0));
            short += msd(&c, 30) / 3.0;
            long += msd(&c, 1000) / 3.0;
        }
        // Over one 0.3 s window (the paper's H·Δt) log-friction barely moves; over 10 s it
        // moves by a good part of its stationary spread (E[Δ²] → 2σ² at long lags).
        assert!(
            short < 0.05 * two_var,
            "short-lag msd {short} vs 2σ² {two_var}"
        );
        assert!(
            long > 0.2 * two_var,
            "friction does not drift: long-lag msd {long}"
        );
    }

    #[test]
    fn bad_layouts_are_typed_errors() {
        for bad in [&[][..], &["###", "##"][..], &["###", "###"][..], &[""][..]] {
            assert!(matches!(
                Maze::new(bad),
                Err(SimError::InvalidParameter { name: "layout", .. })
            ));
        }
    }

    #[test]
    fn too_coarse_integration_is_rejected() {
        let p = Maze2dParams {
            substeps: 1,
            friction: 0.5,
            ..Default::default()
        };
        assert!(matches!(
            p.check(),
            Err(SimError::InvalidParameter {
                name: "substeps",
                ..
            })
        ));
    }
}
