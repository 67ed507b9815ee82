//! Differential-drive wheeled robot on a [`Terrain`] of mixed sinusoids, observing position and
//! sin/cos of roll, pitch and yaw (the paper's 9-dimensional mobile-robot observation).
//!
//! Dynamics (speed `v` along the ground, yaw rate `ω`, heading `ψ`, pitch `θ = atan(∇h · d)` with
//! `d = (cos ψ, sin ψ)`, positive nose-up when climbing, roll `φ = atan(∇h · n)` with
//! `n = (−sin ψ, cos ψ)` the robot's left, positive with the left side up):
//!
//! `m v̇ = (τ_l + τ_r)/r − m g sin θ − c_v v`,  `I ω̇ = (τ_r − τ_l) b / (2 r) − c_ω ω`,
//! `ẋ = v cos θ cos ψ`, `ẏ = v cos θ sin ψ`, `ψ̇ = ω`, `z = h(x, y)`.
//!
//! Since `ż = v sin θ`, the energy `½ m v² + ½ I ω² + m g z` changes only by the wheel work and
//! the losses `c_v v² + c_ω ω²` — checked in the tests. Lateral slip is neglected (the wheels hold
//! the robot sideways).
//!
//! Hidden condition: the terrain steepness `s(x, y)` under the robot, which changes as it drives.
//! A slope-unaware controller (speed P-control plus heading P-control towards random goals, with
//! torque noise) commands the wheel torques, so steep ground visibly slows the robot uphill and
//! speeds it up downhill. Every trajectory draws its own terrain.
//!
//! Rate: 100 Hz output, 1 kHz semi-implicit Euler (implicit in the damping). The paper's robot
//! logs at 500 Hz; set `rate_hz` to 500 for that.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Result, SimError, check_positive, check_range, invalid};
use crate::signals::normal;
use crate::simulator::Simulator;
use crate::spec::{Spec, channels};
use crate::terrain::Terrain;
use crate::trajectories::{TrajectoryMut, write_row};
use crate::two_link::GRAVITY;

const NAME: &str = "wheeled-terrain";

/// Unchecked hyperparameters of [`WheeledRobot`].
#[derive(Debug, Clone, PartialEq)]
pub struct WheeledRobotParams {
    /// Output rate, Hz. Default 100.
    pub rate_hz: f64,
    /// Internal steps per output step. Default 10.
    pub substeps: usize,
    /// Mass, kg. Default 20.
    pub mass: f64,
    /// Yaw inertia, kg·m². Default 1.
    pub inertia: f64,
    /// Wheel radius, m. Default 0.1.
    pub wheel_radius: f64,
    /// Track width, m. Default 0.4.
    pub track: f64,
    /// Linear (rolling) damping `c_v`, N·s/m. Default 40.
    pub lin_damping: f64,
    /// Yaw damping `c_ω`, N·m·s/rad. Default 2.
    pub yaw_damping: f64,
    /// Wheel torque limit, N·m. Default 6.
    pub torque_limit: f64,
    /// Peak slope of the terrain at steepness 1. Default 0.35.
    pub slope: f64,
    /// Steepness range. Default 0.2–1.5.
    pub steep_lo: f64,
    /// See `steep_lo`.
    pub steep_hi: f64,
    /// Length over which the steepness varies, m. Default 40.
    pub steep_scale: f64,
    /// Std of the torque noise, N·m. Default 0.3.
    pub torque_noise: f64,
}

impl Default for WheeledRobotParams {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            substeps: 10,
            mass: 20.0,
            inertia: 1.0,
            wheel_radius: 0.1,
            track: 0.4,
            lin_damping: 40.0,
            yaw_damping: 2.0,
            torque_limit: 6.0,
            slope: 0.35,
            steep_lo: 0.2,
            steep_hi: 1.5,
            steep_scale: 40.0,
            torque_noise: 0.3,
        }
    }
}

impl WheeledRobotParams {
    /// Validates the parameters.
    pub fn check(self) -> Result<WheeledRobot> {
        let p = self;
        check_positive(NAME, "rate_hz", p.rate_hz)?;
        if p.substeps == 0 {
            return Err(invalid(NAME, "substeps", "must be >= 1"));
        }
        for (name, v) in [
            ("mass", p.mass),
            ("inertia", p.inertia),
            ("wheel_radius", p.wheel_radius),
            ("track", p.track),
            ("torque_limit", p.torque_limit),
            ("steep_scale", p.steep_scale),
        ] {
            check_positive(NAME, name, v)?;
        }
        check_range(NAME, "lin_damping", p.lin_damping, 0.0, f64::MAX)?;
        check_range(NAME, "yaw_damping", p.yaw_damping, 0.0, f64::MAX)?;
        check_range(NAME, "slope", p.slope, 0.0, 1.0)?;
        check_range(NAME, "steep_lo", p.steep_lo, 0.0, p.steep_hi)?;
        check_range(NAME, "steep_hi", p.steep_hi, p.steep_lo, 3.0)?;
        check_range(NAME, "torque_noise", p.torque_noise, 0.0, f64::MAX)?;
        let spec = Spec {
            name: NAME,
            rate_hz: p.rate_hz,
            substeps: p.substeps,
            observations: channels(&[
                ("x", "m"),
                ("y", "m"),
                ("z", "m"),
                ("sin_roll", "1"),
                ("cos_roll", "1"),
                ("sin_pitch", "1"),
                ("cos_pitch", "1"),
                ("sin_yaw", "1"),
                ("cos_yaw", "1"),
            ]),
            actions: channels(&[("torque_left", "N m"), ("torque_right", "N m")]),
            conditions: channels(&[("steepness", "1")]),
            description: "differential-drive robot on mixed-sinusoid terrain with changing \
                          steepness, goal-seeking controller"
                .into(),
        };
        Ok(WheeledRobot { params: p, spec })
    }
}

/// Checked wheeled-robot simulator; see the module docs.
#[derive(Debug, Clone)]
pub struct WheeledRobot {
    params: WheeledRobotParams,
    spec: Spec,
}

/// Planar pose and velocities.
#[derive(Debug, Clone, Copy)]
struct State {
    p: [f64; 2],
    yaw: f64,
    v: f64,
    omega: f64,
}

/// Pitch and roll of a robot heading `yaw` on ground of gradient `g`.
fn attitude(g: [f64; 2], yaw: f64) -> (f64, f64) {
    let (s, c) = yaw.sin_cos();
    ((g[0] * c + g[1] * s).atan(), (-g[0] * s + g[1] * c).atan())
}

impl WheeledRobot {
    /// The checked parameters.
    pub fn params(&self) -> &WheeledRobotParams {
        &self.params
    }

    fn draw_terrain(&self, rng: &mut ChaCha8Rng) -> Terrain {
        let p = &self.params;
        Terrain::random(rng, p.slope, p.steep_lo, p.steep_hi, p.steep_scale)
    }

    #[cfg(test)]
    fn energy(&self, s: &State, terrain: &Terrain) -> f64 {
        let p = &self.params;
        0.5 * p.mass * s.v * s.v
            + 0.5 * p.inertia * s.omega * s.omega
            + p.mass * GRAVITY * terrain.height(s.p).0
    }

    /// One internal step of length `h` under wheel torques `[left, right]`.
    fn substep(&self, s: &mut State, tau: [f64; 2], terrain: &Terrain, h: f64) {
        let c = &self.params;
        let (_, g) = terrain.height(s.p);
        let (pitch, _) = attitude(g, s.yaw);
        let force = (tau[0] + tau[1]) / c.wheel_radius;
        let moment = (tau[1] - tau[0]) * c.track / (2.0 * c.wheel_radius);
        s.v = (s.v + h * (force / c.mass - GRAVITY * pitch.sin()))
            / (1.0 + h * c.lin_damping / c.mass);
        s.omega = (s.omega + h * moment / c.inertia) / (1.0 + h * c.yaw_damping / c.inertia);
        let ground = s.v * pitch.cos();
        s.p[0] += h * ground * s.yaw.cos();
        s.p[1] += h * ground * s.yaw.sin();
        s.yaw += h * s.omega;
    }
}

impl Simulator for WheeledRobot {
    fn spec(&self) -> &Spec {
        &self.spec
    }

    fn rollout(&self, index: usize, rng: &mut ChaCha8Rng, out: TrajectoryMut<'_>) -> Result<()> {
        let c = &self.params;
        let dt = 1.0 / c.rate_hz;
        let h = dt / c.substeps as f64;
        let terrain = self.draw_terrain(rng);
        let mut s = State {
            p: [0.0, 0.0],
            yaw: rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            v: 0.0,
            omega: 0.0,
        };
        let draw_goal = |rng: &mut ChaCha8Rng, from: [f64; 2]| {
            let r = rng.random_range(5.0..15.0);
            let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            (
                [from[0] + r * a.cos(), from[1] + r * a.sin()],
                rng.random_range(0.5..1.5),
            )
        };
        let (mut goal, mut cruise) = draw_goal(rng, s.p);
        for t in 0..=out.steps {
            let (z, g) = terrain.height(s.p);
            let (pitch, roll) = attitude(g, s.yaw);
            let obs = [
                s.p[0],
                s.p[1],
                z,
                roll.sin(),
                roll.cos(),
                pitch.sin(),
                pitch.cos(),
                s.yaw.sin(),
                s.yaw.cos(),
            ];
            if !write_row(&mut out.observations[t * 9..(t + 1) * 9], &obs) {
                return Err(SimError::NonFinite {
                    simulator: NAME,
                    trajectory: index,
                    step: t,
                });
            }
            out.conditions[t] = terrain.steepness(s.p).0 as f32;
            if t == out.steps {
                break;
            }
            let (dx, dy) = (goal[0] - s.p[0], goal[1] - s.p[1]);
            if dx.hypot(dy) < 1.0 {
                (goal, cruise) = draw_goal(rng, s.p);
            }
            let heading = dy.atan2(dx);
            let err = (heading - s.yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            let v_ref = cruise * err.cos().max(0.0);
            // Slope-unaware: the feed-forward covers rolling damping only, so hills show up as
            // speed errors the P-term corrects slowly.
            let force = c.mass * 2.0 * (v_ref - s.v) + c.lin_damping * v_ref;
            let moment = c.inertia * (8.0 * err - 4.0 * s.omega) + c.yaw_damping * s.omega;
            let sum = force * c.wheel_radius;
            let diff = moment * 2.0 * c.wheel_radius / c.track;
            let mut tau = [0.5 * (sum - diff), 0.5 * (sum + diff)];
            for x in &mut tau {
                *x = (*x + c.torque_noise * normal(rng)).clamp(-c.torque_limit, c.torque_limit);
            }
            write_row(&mut out.actions[t * 2..(t + 1) * 2], &tau);
            for _ in 0..c.substeps {
                self.substep(&mut s, tau, &terrain, h);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulator::trajectory_rng;

    #[test]
    fn energy_decays_without_torque_on_hilly_ground() {
        let sim = WheeledRobotParams::default().check().unwrap();
        for seed in 0..5 {
            let terrain = sim.draw_terrain(&mut trajectory_rng(seed, 0));
            let mut s = State {
                p: [1.0, -2.0],
                yaw: 0.3,
                v: 2.0,
                omega: 0.5,
            };
            let e0 = sim.energy(&s, &terrain);
            let mut block_start = e0;
            for _ in 0..100 {
                for _ in 0..100 {
                    sim.substep(&mut s, [0.0, 0.0], &terrain, 1e-3);
                }
                let e = sim.energy(&s, &terrain);
                // Losses c_v v² dominate the O(h²) integration error: the energy of every 0.1 s
                // block is below the previous block's (up to a tiny tolerance once at rest).
                assert!(e <= block_start + 1e-6, "seed {seed}: {e} > {block_start}");
                block_start = e;
            }
            assert!(block_start < e0);
        }
    }

    #[test]
    fn long_runs_are_finite_and_the_robot_travels() {
        let sim = WheeledRobotParams::default().check().unwrap();
        let tr = sim.simulate(3, 6000, 12).unwrap();
        for i in 0..3 {
            let mut far = 0.0f32;
            for t in 0..=6000 {
                let o = tr.observation(i, t);
                assert!(o.iter().all(|v| v.is_finite()));
                for k in [3, 5, 7] {
                    assert!((o[k] * o[k] + o[k + 1] * o[k + 1] - 1.0).abs() < 1e-5);
                }
                far = far.max(o[0].hypot(o[1]));
            }
            assert!(far > 5.0, "trajectory {i} stays within {far} m");
        }
    }

    #[test]
    fn climbing_is_slower_than_descending() {
        let sim = WheeledRobotParams::default().check().unwrap();
        let tr = sim.simulate(4, 6000, 1).unwrap();
        // Speed vs pitch over all trajectories: uphill steps (pitch > 0.1) are slower on
        // average than downhill ones (pitch < −0.1) for a slope-unaware controller.
        let (mut up, mut nu, mut down, mut nd) = (0.0, 0, 0.0, 0);
        for i in 0..4 {
            for t in 0..6000 {
                let (a, b) = (tr.observation(i, t), tr.observation(i, t + 1));
                let speed = ((b[0] - a[0]) as f64).hypot((b[1] - a[1]) as f64) * 100.0;
                let pitch = (a[5] as f64).atan2(a[6] as f64);
                if pitch > 0.1 {
                    up += speed;
                    nu += 1;
                } else if pitch < -0.1 {
                    down += speed;
                    nd += 1;
                }
            }
        }
        assert!(nu > 100 && nd > 100, "{nu} {nd}");
        assert!(
            up / (nu as f64) < down / (nd as f64),
            "up {} down {}",
            up / nu as f64,
            down / nd as f64
        );
    }

    #[test]
    fn steepness_changes_along_the_way_but_slowly() {
        let sim = WheeledRobotParams::default().check().unwrap();
        let tr = sim.simulate(3, 6000, 3).unwrap();
        for i in 0..3 {
            let s: Vec<f32> = (0..=6000).map(|t| tr.condition(i, t)[0]).collect();
            let (lo, hi) = s
                .iter()
                .fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)));
            assert!(hi - lo > 0.05, "steepness barely changes: {lo}..{hi}");
            let max_step = s
                .windows(2)
                .map(|w| (w[1] - w[0]).abs())
                .fold(0.0, f32::max);
            assert!(max_step < 2e-3, "steepness jumps by {max_step} in one step");
        }
    }
}
