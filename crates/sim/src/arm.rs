//! Two-link torque-controlled arm whose payload mass changes between episodes (Panda-like,
//! non-stationary).
//!
//! Rigid body: [`TwoLink`] in a vertical plane (links 3 kg / 0.4 m and 2 kg / 0.35 m by default),
//! integrated with RK4 at 1 kHz under zero-order-hold torques, logged at 100 Hz.
//! Observations: joint angles and velocities. Actions: joint torques (N·m).
//!
//! Hidden condition: the payload at the tip. The trajectory is a chain of *episodes* of
//! `episode_min..=episode_max` steps; each episode grips a payload drawn uniformly from
//! `payloads` (kg). Like a Panda picking objects of unknown mass, the controller does not know
//! the payload: it is a PD law with gravity compensation of the *empty* arm,
//! `τ = g₀(q) + Kp (q* − q) − Kd q̇`, clipped to the torque limits, so a heavier payload makes the
//! arm sag and lag its reference — the effect a slow time scale has to infer. The reference
//! `q*` jumps to a random target within the joint range every 0.5–2 s and is smoothed by two cascaded
//! first-order filters (time constant 0.3 s each); small Gaussian torque noise excites the dynamics.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Result, SimError, check_positive, check_range, invalid};
use crate::signals::normal;
use crate::simulator::Simulator;
use crate::spec::{Spec, channels};
use crate::trajectories::{TrajectoryMut, write_row};
use crate::two_link::TwoLink;

const NAME: &str = "payload-arm";

/// Unchecked hyperparameters of [`PayloadArm`].
#[derive(Debug, Clone, PartialEq)]
pub struct PayloadArmParams {
    /// Output rate, Hz. Default 100.
    pub rate_hz: f64,
    /// RK4 steps per output step. Default 10.
    pub substeps: usize,
    /// Links (masses, lengths, damping).
    pub arm: TwoLink,
    /// Payload masses an episode draws from, kg. Default 0, 0.5, …, 2.5.
    pub payloads: Vec<f64>,
    /// Shortest episode, steps. Default 400.
    pub episode_min: usize,
    /// Longest episode, steps. Default 800.
    pub episode_max: usize,
    /// Joint-angle range of the reference, rad, per joint `[lo, hi]`.
    pub joint_range: [[f64; 2]; 2],
    /// PD stiffness, N·m/rad. Default 40, 15.
    pub kp: [f64; 2],
    /// PD damping, N·m·s/rad. Default 4, 1 (the loop is closed at the 100 Hz output rate,
    /// which bounds the damping gain the light forearm tolerates).
    pub kd: [f64; 2],
    /// Torque limits, N·m. Default 60, 30.
    pub torque_limit: [f64; 2],
    /// Std of the torque noise, N·m. Default 0.5.
    pub torque_noise: f64,
}

impl Default for PayloadArmParams {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            substeps: 10,
            arm: TwoLink {
                mass: [3.0, 2.0],
                length: [0.4, 0.35],
                damping: [0.5, 0.3],
            },
            payloads: vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5],
            episode_min: 400,
            episode_max: 800,
            joint_range: [[-0.5, 1.5], [-1.5, 1.5]],
            kp: [40.0, 15.0],
            kd: [4.0, 1.0],
            torque_limit: [60.0, 30.0],
            torque_noise: 0.5,
        }
    }
}

impl PayloadArmParams {
    /// Validates the parameters.
    pub fn check(self) -> Result<PayloadArm> {
        let p = self;
        check_positive(NAME, "rate_hz", p.rate_hz)?;
        if p.substeps == 0 {
            return Err(invalid(NAME, "substeps", "must be >= 1"));
        }
        for i in 0..2 {
            check_positive(NAME, "arm.mass", p.arm.mass[i])?;
            check_positive(NAME, "arm.length", p.arm.length[i])?;
            check_range(NAME, "arm.damping", p.arm.damping[i], 0.0, f64::MAX)?;
            check_range(NAME, "kp", p.kp[i], 0.0, f64::MAX)?;
            check_range(NAME, "kd", p.kd[i], 0.0, f64::MAX)?;
            check_positive(NAME, "torque_limit", p.torque_limit[i])?;
            let [lo, hi] = p.joint_range[i];
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(invalid(
                    NAME,
                    "joint_range",
                    format!("[{lo}, {hi}] is not a range"),
                ));
            }
        }
        if p.payloads.is_empty() {
            return Err(invalid(NAME, "payloads", "needs at least one mass"));
        }
        for &m in &p.payloads {
            check_range(NAME, "payloads", m, 0.0, 1e3)?;
        }
        if p.episode_min == 0 || p.episode_max < p.episode_min {
            return Err(invalid(
                NAME,
                "episode_min",
                "need 1 <= episode_min <= episode_max",
            ));
        }
        check_range(NAME, "torque_noise", p.torque_noise, 0.0, f64::MAX)?;
        let spec = Spec {
            name: NAME,
            rate_hz: p.rate_hz,
            substeps: p.substeps,
            observations: channels(&[
                ("q1", "rad"),
                ("q2", "rad"),
                ("qd1", "rad/s"),
                ("qd2", "rad/s"),
            ]),
            actions: channels(&[("tau1", "N m"), ("tau2", "N m")]),
            conditions: channels(&[("payload", "kg")]),
            description: "two-link arm in a vertical plane, PD + empty-arm gravity compensation, \
                          payload mass changing between episodes"
                .into(),
        };
        Ok(PayloadArm { params: p, spec })
    }
}

/// Checked payload-arm simulator; see the module docs.
#[derive(Debug, Clone)]
pub struct PayloadArm {
    params: PayloadArmParams,
    spec: Spec,
}

impl PayloadArm {
    /// The checked parameters.
    pub fn params(&self) -> &PayloadArmParams {
        &self.params
    }
}

impl Simulator for PayloadArm {
    fn spec(&self) -> &Spec {
        &self.spec
    }

    fn rollout(&self, index: usize, rng: &mut ChaCha8Rng, out: TrajectoryMut<'_>) -> Result<()> {
        let s = &self.params;
        let dt = 1.0 / s.rate_hz;
        let h = dt / s.substeps as f64;
        let draw_target = |rng: &mut ChaCha8Rng| {
            let [[a, b], [c, d]] = s.joint_range;
            [rng.random_range(a..=b), rng.random_range(c..=d)]
        };
        let mut q = draw_target(rng);
        let mut qd = [0.0, 0.0];
        let mut reference = q;
        let mut smoothed = q;
        let mut target = draw_target(rng);
        let mut hold = rng.random_range(50..=200usize);
        let filter = 1.0 - (-dt / 0.3f64).exp();
        let draw_payload = |rng: &mut ChaCha8Rng| s.payloads[rng.random_range(0..s.payloads.len())];
        let mut payload = draw_payload(rng);
        let mut episode = rng.random_range(s.episode_min..=s.episode_max);
        for t in 0..=out.steps {
            if !write_row(
                &mut out.observations[t * 4..(t + 1) * 4],
                &[q[0], q[1], qd[0], qd[1]],
            ) {
                return Err(SimError::NonFinite {
                    simulator: NAME,
                    trajectory: index,
                    step: t,
                });
            }
            out.conditions[t] = payload as f32;
            if t == out.steps {
                break;
            }
            hold -= 1;
            if hold == 0 {
                target = draw_target(rng);
                hold = rng.random_range(50..=200);
            }
            for i in 0..2 {
                smoothed[i] += filter * (target[i] - smoothed[i]);
                reference[i] += filter * (smoothed[i] - reference[i]);
            }
            let g0 = s.arm.gravity(q, 0.0);
            let mut tau = [0.0; 2];
            for i in 0..2 {
                let u = g0[i] + s.kp[i] * (reference[i] - q[i]) - s.kd[i] * qd[i]
                    + s.torque_noise * normal(rng);
                tau[i] = u.clamp(-s.torque_limit[i], s.torque_limit[i]);
            }
            write_row(&mut out.actions[t * 2..(t + 1) * 2], &tau);
            for _ in 0..s.substeps {
                s.arm.rk4(&mut q, &mut qd, tau, payload, h);
            }
            episode -= 1;
            if episode == 0 {
                payload = draw_payload(rng);
                episode = rng.random_range(s.episode_min..=s.episode_max);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_runs_stay_finite_and_track_the_reference_range() {
        let sim = PayloadArmParams::default().check().unwrap();
        let tr = sim.simulate(3, 5000, 4).unwrap();
        for i in 0..3 {
            for t in 0..=5000 {
                let o = tr.observation(i, t);
                assert!(o.iter().all(|v| v.is_finite()));
                // PD tracking keeps the joints near their reference range.
                assert!(o[0] > -1.5 && o[0] < 2.5, "q1 {}", o[0]);
                assert!(o[1].abs() < 3.0, "q2 {}", o[1]);
            }
            for t in 0..5000 {
                let a = tr.action(i, t);
                assert!(a[0].abs() <= 60.0 && a[1].abs() <= 30.0);
            }
        }
    }

    #[test]
    fn payload_changes_between_episodes_only() {
        let sim = PayloadArmParams::default().check().unwrap();
        let tr = sim.simulate(2, 4000, 8).unwrap();
        for i in 0..2 {
            let m: Vec<f32> = (0..=4000).map(|t| tr.condition(i, t)[0]).collect();
            let mut last = 0;
            let mut switches = 0;
            for t in 1..m.len() {
                if m[t] != m[t - 1] {
                    assert!(t - last >= 400, "episode of {} steps", t - last);
                    last = t;
                    switches += 1;
                }
            }
            assert!(switches >= 2, "only {switches} payload changes");
            assert!(m.iter().all(|x| [0.0, 0.5, 1.0, 1.5, 2.0, 2.5].contains(x)));
        }
    }

    /// The payload is visible in the data: with the controller compensating only the empty arm,
    /// the static sag of a held pose grows with the payload.
    #[test]
    fn heavier_payload_sags_more() {
        let p = PayloadArmParams::default();
        let sag = |payload: f64| {
            let (mut q, mut qd) = ([0.5, 0.5], [0.0, 0.0]);
            for _ in 0..5000 {
                let g0 = p.arm.gravity(q, 0.0);
                let tau = [
                    g0[0] + p.kp[0] * (0.5 - q[0]) - p.kd[0] * qd[0],
                    g0[1] + p.kp[1] * (0.5 - q[1]) - p.kd[1] * qd[1],
                ];
                p.arm.rk4(&mut q, &mut qd, tau, payload, 1e-3);
            }
            0.5 - q[0]
        };
        let (a, b, c) = (sag(0.0), sag(1.0), sag(2.5));
        assert!(a.abs() < 1e-6 && b > 0.01 && c > b, "{a} {b} {c}");
    }

    #[test]
    fn bad_parameters_are_rejected() {
        let p = PayloadArmParams {
            payloads: vec![],
            ..Default::default()
        };
        assert!(matches!(
            p.check(),
            Err(SimError::InvalidParameter {
                name: "payloads",
                ..
            })
        ));
        let p = PayloadArmParams {
            joint_range: [[1.0, 0.0], [0.0, 1.0]],
            ..Default::default()
        };
        assert!(p.check().is_err());
    }
}
