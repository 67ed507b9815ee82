//! `payload-arm-reach`: the two-link arm of [`crate::PayloadArm`] from rest at random joint
//! angles to random target angles within the joint range, holding a payload it is not told
//! (0–2.5 kg, drawn per episode: the slow scale's task), within 3 s (300 steps). Actions are
//! the joint torques within the torque limits (±60, ±30 N·m), applied with the simulator's
//! torque noise.
//!
//! Cost of an observation: `|q − q*|² + 0.01 |q̇|²` (+ `1e-5 |τ|²` for a chosen action).
//! Success: both joints within 0.1 rad of the target and slower than 0.5 rad/s.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::arm::{PayloadArm, PayloadArmParams};
use crate::error::Result;
use crate::signals::normal;
use crate::simulator::Simulator;
use crate::spec::Spec;

/// The task's name.
pub const NAME: &str = "payload-arm-reach";

/// The task; see the module docs.
#[derive(Debug, Clone)]
pub struct ArmReach {
    sim: std::sync::Arc<PayloadArm>,
    /// Steps per episode.
    pub steps: usize,
}

impl ArmReach {
    /// The task on the default payload arm.
    ///
    /// # Errors
    /// The simulator's parameter errors.
    pub fn new() -> Result<Self> {
        Ok(Self {
            sim: std::sync::Arc::new(PayloadArmParams::default().check()?),
            steps: 300,
        })
    }

    /// The simulator's channels.
    pub fn spec(&self) -> &Spec {
        self.sim.spec()
    }

    /// The torque limits.
    pub fn bounds(&self) -> (Vec<f32>, Vec<f32>) {
        let l = self.sim.params().torque_limit;
        (
            vec![-l[0] as f32, -l[1] as f32],
            vec![l[0] as f32, l[1] as f32],
        )
    }

    /// An episode: start at rest, target, payload.
    pub fn reset(&self, rng: &mut ChaCha8Rng) -> ArmEnv {
        let s = self.sim.params();
        let draw = |rng: &mut ChaCha8Rng| {
            let [[a, b], [c, d]] = s.joint_range;
            [rng.random_range(a..=b), rng.random_range(c..=d)]
        };
        let q = draw(rng);
        let goal = draw(rng);
        let payload = s.payloads[rng.random_range(0..s.payloads.len())];
        ArmEnv {
            sim: std::sync::Arc::clone(&self.sim),
            q,
            qd: [0.0; 2],
            goal,
            payload,
            rng: rng.clone(),
        }
    }
}

/// One episode of [`ArmReach`].
#[derive(Debug, Clone)]
pub struct ArmEnv {
    sim: std::sync::Arc<PayloadArm>,
    q: [f64; 2],
    qd: [f64; 2],
    goal: [f64; 2],
    payload: f64,
    rng: ChaCha8Rng,
}

impl ArmEnv {
    /// `[q1, q2, q̇1, q̇2]`.
    pub fn observe(&self, out: &mut [f32]) {
        let o = [self.q[0], self.q[1], self.qd[0], self.qd[1]];
        for (d, s) in out.iter_mut().zip(o) {
            *d = s as f32;
        }
    }

    /// One step of torques `action` (clipped to the limits, plus the simulator's noise).
    pub fn step(&mut self, action: &[f32]) {
        let s = self.sim.params();
        let mut tau = [0.0; 2];
        for i in 0..2 {
            let u = f64::from(action[i]) + s.torque_noise * normal(&mut self.rng);
            tau[i] = u.clamp(-s.torque_limit[i], s.torque_limit[i]);
        }
        let h = 1.0 / (s.rate_hz * s.substeps as f64);
        for _ in 0..s.substeps {
            s.arm.rk4(&mut self.q, &mut self.qd, tau, self.payload, h);
        }
    }

    /// `|q − q*|² + 0.01 |q̇|²`, `+ 1e-5 |τ|²` for a chosen action.
    pub fn cost(&self, obs: &[f32], action: Option<&[f32]>) -> f32 {
        let e = |i: usize| obs[i] - self.goal[i] as f32;
        let effort = action.map_or(0.0, |a| 1e-5 * (a[0] * a[0] + a[1] * a[1]));
        e(0) * e(0) + e(1) * e(1) + 0.01 * (obs[2] * obs[2] + obs[3] * obs[3]) + effort
    }

    /// Both joints within 0.1 rad of the target, slower than 0.5 rad/s.
    pub fn success(&self, obs: &[f32]) -> bool {
        (0..2).all(|i| (obs[i] - self.goal[i] as f32).abs() < 0.1 && obs[2 + i].abs() < 0.5)
    }

    /// The target angles.
    pub fn goal(&self) -> [f32; 2] {
        [self.goal[0] as f32, self.goal[1] as f32]
    }

    /// The payload (hidden from the controller).
    pub fn payload(&self) -> f64 {
        self.payload
    }
}
