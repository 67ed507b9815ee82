//! Two-joint hydraulic arm (boom and stick, excavator-like, non-Markovian), 100 Hz.
//!
//! Rigid body: [`TwoLink`] (boom 5 kg / 0.6 m, stick 3 kg / 0.45 m: a 1:10 laboratory model).
//! Each joint is driven by a hydraulic actuator, written as its rotary equivalent with
//! displacement `D` (m³/rad): torque `D p` from the load pressure `p`, and the pressure obeys the
//! compressibility equation
//!
//! `C_h ṗ = Q − D q̇ − L p`,  `C_h = V/β`,
//!
//! with the load flow of a critically lapped four-way valve (Merritt, *Hydraulic Control
//! Systems*, §5.2), `Q = K_v(T) x √(max(0, 1 − sign(x) p / p_s))`: the flow drops as the load
//! pressure approaches the supply pressure `p_s`, so heavy loads move slower. `x ∈ [−1, 1]` is
//! the valve spool (a [`Valve`]: transport delay, hysteresis, dead zone, spool lag), `K_v` the
//! no-load full-opening flow, `L` the leakage coefficient. A relief valve limits `|p|` to
//! `relief` Pa (the end stops and the links' inertia can push the pressure past `p_s`), and the
//! joints stop inelastically at their end stops.
//! The oil stiffness `D²/C_h` and the link inertia make a lightly damped hydraulic resonance at a
//! few Hz, so the joystick-to-angle response is oscillatory as well as delayed.
//!
//! Hidden condition: the oil temperature `T` (°C), a smoothed Ornstein–Uhlenbeck drift
//! ([`crate::signals::SmoothDrift`]: mean 45 °C, std 10 °C, correlation time 30 s). It sets the viscosity ratio `ν = exp(−0.03 (T − 45))`:
//! cold oil flows less through the valve (`K_v ∝ ν^{−1/2}`) and adds friction (`b ∝ ν`).
//!
//! Excitation: each trajectory draws, with equal probability, a multisine (15 tones in
//! 0.05–1 Hz, RMS 0.6) or an APRBS (levels in `[−1, 1]`, held 0.3–2 s) for each joystick axis.
//!
//! Integration: 1 kHz semi-implicit (symplectic) Euler — valve, then pressure from the old
//! velocity, then velocity from the new pressure, then angle — stable for the hydraulic
//! resonance (`ω h ≈ 0.03 ≪ 2`).
//!
//! Observations: boom and stick angles (rad), angular velocities (rad/s) and the two load
//! pressures (bar). Actions: the two joystick axes in `[−1, 1]`.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Result, SimError, check_positive, check_range, invalid};
use crate::signals::{Aprbs, Multisine, SmoothDrift, normal};
use crate::simulator::Simulator;
use crate::spec::{Spec, channels};
use crate::trajectories::{TrajectoryMut, write_row};
use crate::two_link::TwoLink;
use crate::valve::Valve;

const NAME: &str = "hydraulic-arm";

/// Unchecked hyperparameters of [`HydraulicArm`].
#[derive(Debug, Clone, PartialEq)]
pub struct HydraulicArmParams {
    /// Output rate, Hz. Default 100.
    pub rate_hz: f64,
    /// Internal steps per output step. Default 10 (1 kHz).
    pub substeps: usize,
    /// Boom and stick; `damping` is the viscous friction at 45 °C.
    pub arm: TwoLink,
    /// Rotary displacement `D` per joint, m³/rad.
    pub displacement: [f64; 2],
    /// Hydraulic compliance `C_h = V/β` per joint, m³/Pa.
    pub compliance: [f64; 2],
    /// No-load full-opening flow `K_v` at 45 °C per joint, m³/s.
    pub max_flow: [f64; 2],
    /// Supply pressure `p_s`, Pa. Default 7 MPa.
    pub supply: f64,
    /// Leakage coefficient `L`, m³/(s·Pa).
    pub leakage: f64,
    /// Relief-valve pressure, Pa. Default 8 MPa (about 4× the pressure that holds the boom).
    pub relief: f64,
    /// Joint end stops `[lo, hi]`, rad.
    pub joint_limits: [[f64; 2]; 2],
    /// Transport delay, s. Default 0.03.
    pub delay: f64,
    /// Hysteresis (play) half-width on the joystick. Default 0.03.
    pub play: f64,
    /// Dead-zone half-width. Default 0.1.
    pub dead_zone: f64,
    /// Spool time constant, s. Default 0.04.
    pub spool_tau: f64,
    /// Mean oil temperature, °C. Default 45.
    pub temp_mean: f64,
    /// Stationary std of the oil temperature, °C. Default 10.
    pub temp_std: f64,
    /// Correlation time of the oil temperature, s. Default 30.
    pub temp_tau: f64,
}

impl Default for HydraulicArmParams {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            substeps: 10,
            arm: TwoLink {
                mass: [5.0, 3.0],
                length: [0.6, 0.45],
                damping: [3.0, 2.0],
            },
            displacement: [2e-5, 5e-6],
            compliance: [4e-13, 2e-13],
            max_flow: [1.6e-5, 4e-6],
            supply: 7e6,
            leakage: 2e-14,
            relief: 8e6,
            joint_limits: [[-0.6, 1.0], [-2.6, -0.5]],
            delay: 0.03,
            play: 0.03,
            dead_zone: 0.1,
            spool_tau: 0.04,
            temp_mean: 45.0,
            temp_std: 10.0,
            temp_tau: 30.0,
        }
    }
}

impl HydraulicArmParams {
    /// Validates the parameters.
    pub fn check(self) -> Result<HydraulicArm> {
        let p = self;
        check_positive(NAME, "rate_hz", p.rate_hz)?;
        if p.substeps == 0 {
            return Err(invalid(NAME, "substeps", "must be >= 1"));
        }
        for i in 0..2 {
            check_positive(NAME, "arm.mass", p.arm.mass[i])?;
            check_positive(NAME, "arm.length", p.arm.length[i])?;
            check_range(NAME, "arm.damping", p.arm.damping[i], 0.0, f64::MAX)?;
            check_positive(NAME, "displacement", p.displacement[i])?;
            check_positive(NAME, "compliance", p.compliance[i])?;
            check_positive(NAME, "max_flow", p.max_flow[i])?;
            let [lo, hi] = p.joint_limits[i];
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(invalid(
                    NAME,
                    "joint_limits",
                    format!("[{lo}, {hi}] is not a range"),
                ));
            }
        }
        check_range(NAME, "leakage", p.leakage, 0.0, f64::MAX)?;
        check_positive(NAME, "supply", p.supply)?;
        check_range(NAME, "relief", p.relief, p.supply, f64::MAX)?;
        check_range(NAME, "delay", p.delay, 0.0, 10.0)?;
        check_range(NAME, "play", p.play, 0.0, 0.5)?;
        check_range(NAME, "dead_zone", p.dead_zone, 0.0, 0.9)?;
        check_positive(NAME, "spool_tau", p.spool_tau)?;
        check_range(NAME, "temp_mean", p.temp_mean, -40.0, 120.0)?;
        check_range(NAME, "temp_std", p.temp_std, 0.0, 50.0)?;
        check_positive(NAME, "temp_tau", p.temp_tau)?;
        let h = 1.0 / (p.rate_hz * p.substeps as f64);
        // Symplectic Euler on the hydraulic resonance needs ω h < 2; demand a wide margin.
        // The smallest inertia a joint sees is at most M22 (stick); use it for both as a bound.
        let m22 = p.arm.mass_matrix(0.0, 0.0)[2];
        for i in 0..2 {
            let omega = (p.displacement[i].powi(2) / p.compliance[i] / m22).sqrt();
            if omega * h > 0.5 {
                return Err(invalid(
                    NAME,
                    "substeps",
                    format!("hydraulic resonance {omega:.0} rad/s needs a finer step than {h} s"),
                ));
            }
        }
        let spec = Spec {
            name: NAME,
            rate_hz: p.rate_hz,
            substeps: p.substeps,
            observations: channels(&[
                ("boom", "rad"),
                ("stick", "rad"),
                ("boom_rate", "rad/s"),
                ("stick_rate", "rad/s"),
                ("boom_pressure", "bar"),
                ("stick_pressure", "bar"),
            ]),
            actions: channels(&[("joystick_boom", "1"), ("joystick_stick", "1")]),
            conditions: channels(&[("oil_temperature", "degC")]),
            description: "hydraulic boom/stick arm with valve delay, hysteresis, dead zone and \
                          spool lag; multisine/APRBS joystick; drifting oil temperature"
                .into(),
        };
        Ok(HydraulicArm { params: p, spec })
    }
}

/// Checked hydraulic-arm simulator; see the module docs.
#[derive(Debug, Clone)]
pub struct HydraulicArm {
    params: HydraulicArmParams,
    spec: Spec,
}

/// Mechanical and hydraulic state of the arm.
#[derive(Debug, Clone, Copy)]
struct State {
    q: [f64; 2],
    qd: [f64; 2],
    p: [f64; 2],
}

/// Viscosity ratio of the oil at `temp` °C relative to 45 °C.
fn viscosity_ratio(temp: f64) -> f64 {
    (-0.03 * (temp - 45.0)).exp()
}

impl HydraulicArm {
    /// The checked parameters.
    pub fn params(&self) -> &HydraulicArmParams {
        &self.params
    }

    #[cfg(test)]
    /// Mechanical plus stored hydraulic energy `½ q̇ᵀMq̇ + V(q) + Σ ½ C_h p²`, J.
    fn energy(&self, s: &State) -> f64 {
        let c = &self.params.compliance;
        self.params.arm.energy(s.q, s.qd, 0.0)
            + 0.5 * (c[0] * s.p[0] * s.p[0] + c[1] * s.p[1] * s.p[1])
    }

    /// One internal step of length `h` with spool positions `x` at oil temperature `temp`.
    fn substep(&self, s: &mut State, x: [f64; 2], temp: f64, h: f64) {
        let c = &self.params;
        let nu = viscosity_ratio(temp);
        let mut arm = c.arm;
        for i in 0..2 {
            arm.damping[i] *= nu;
            let drop = (1.0 - x[i].signum() * s.p[i] / c.supply).max(0.0);
            let flow = c.max_flow[i] / nu.sqrt() * x[i] * drop.sqrt();
            let dp = (flow - c.displacement[i] * s.qd[i] - c.leakage * s.p[i]) / c.compliance[i];
            s.p[i] = (s.p[i] + h * dp).clamp(-c.relief, c.relief);
        }
        let tau = [c.displacement[0] * s.p[0], c.displacement[1] * s.p[1]];
        // A joint resting on an end stop and pushed into it stays locked (the stop takes the
        // load); otherwise its reaction would wrongly accelerate the other link.
        let mut acc = arm.acceleration(s.q, s.qd, tau, 0.0);
        let mut locked = [false; 2];
        for _ in 0..2 {
            for i in 0..2 {
                let [lo, hi] = c.joint_limits[i];
                locked[i] |= (s.q[i] <= lo && acc[i] <= 0.0 && s.qd[i] <= 0.0)
                    || (s.q[i] >= hi && acc[i] >= 0.0 && s.qd[i] >= 0.0);
            }
            acc = arm.acceleration_locked(s.q, s.qd, tau, 0.0, locked);
        }
        for i in 0..2 {
            s.qd[i] += h * acc[i];
            s.q[i] += h * s.qd[i];
            let [lo, hi] = c.joint_limits[i];
            if s.q[i] <= lo {
                s.q[i] = lo;
                s.qd[i] = s.qd[i].max(0.0);
            } else if s.q[i] >= hi {
                s.q[i] = hi;
                s.qd[i] = s.qd[i].min(0.0);
            }
        }
    }

    /// Pressures that hold the arm still against gravity at angles `q`.
    fn holding_pressure(&self, q: [f64; 2]) -> [f64; 2] {
        let g = self.params.arm.gravity(q, 0.0);
        [
            g[0] / self.params.displacement[0],
            g[1] / self.params.displacement[1],
        ]
    }
}

/// A joystick excitation signal of one trajectory.
#[derive(Debug)]
enum Joystick {
    Multisine(Multisine),
    Aprbs(Aprbs),
}

impl Simulator for HydraulicArm {
    fn spec(&self) -> &Spec {
        &self.spec
    }

    fn rollout(&self, index: usize, rng: &mut ChaCha8Rng, out: TrajectoryMut<'_>) -> Result<()> {
        let c = &self.params;
        let dt = 1.0 / c.rate_hz;
        let h = dt / c.substeps as f64;
        let delay = (c.delay / h).round() as usize;
        let mut valves = [0, 1].map(|_| Valve::new(delay, c.play, c.dead_zone, c.spool_tau, h));
        let mut q = [0.0; 2];
        for i in 0..2 {
            let [lo, hi] = c.joint_limits[i];
            q[i] = rng.random_range(lo + 0.2 * (hi - lo)..=hi - 0.2 * (hi - lo));
        }
        let mut s = State {
            q,
            qd: [0.0; 2],
            p: self.holding_pressure(q),
        };
        let use_multisine = rng.random_bool(0.5);
        let mut sticks = [0, 1].map(|_| {
            if use_multisine {
                Joystick::Multisine(Multisine::new(rng, 15, 0.05, 1.0, 0.6, 1.0))
            } else {
                Joystick::Aprbs(Aprbs::new(-1.0, 1.0, 30, 200))
            }
        });
        let mut temp = SmoothDrift::new(
            c.temp_mean + c.temp_std * normal(rng),
            c.temp_mean,
            c.temp_std,
            c.temp_tau,
            dt,
        );
        const BAR: f64 = 1e-5;
        for t in 0..=out.steps {
            let obs = [s.q[0], s.q[1], s.qd[0], s.qd[1], s.p[0] * BAR, s.p[1] * BAR];
            if !write_row(&mut out.observations[t * 6..(t + 1) * 6], &obs) {
                return Err(SimError::NonFinite {
                    simulator: NAME,
                    trajectory: index,
                    step: t,
                });
            }
            out.conditions[t] = temp.value as f32;
            if t == out.steps {
                break;
            }
            let mut u = [0.0; 2];
            for (ui, stick) in u.iter_mut().zip(&mut sticks) {
                *ui = match stick {
                    Joystick::Multisine(m) => m.at(t as f64 * dt),
                    Joystick::Aprbs(a) => a.next(rng),
                };
            }
            write_row(&mut out.actions[t * 2..(t + 1) * 2], &u);
            for _ in 0..c.substeps {
                let x = [valves[0].step(u[0]), valves[1].step(u[1])];
                self.substep(&mut s, x, temp.value, h);
            }
            temp.next(rng);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_runs_stay_finite_and_within_limits() {
        let sim = HydraulicArmParams::default().check().unwrap();
        let tr = sim.simulate(4, 5000, 2).unwrap();
        let lim = sim.params().joint_limits;
        let mut moved = 0.0f32;
        for i in 0..4 {
            for t in 0..=5000 {
                let o = tr.observation(i, t);
                assert!(o.iter().all(|v| v.is_finite()));
                for j in 0..2 {
                    assert!(o[j] as f64 >= lim[j][0] - 1e-6 && o[j] as f64 <= lim[j][1] + 1e-6);
                    assert!(o[4 + j].abs() <= 80.0 + 1e-3, "pressure {} bar", o[4 + j]);
                }
                moved = moved.max((o[0] - tr.observation(i, 0)[0]).abs());
            }
        }
        assert!(moved > 0.3, "the boom barely moves: {moved}");
    }

    #[test]
    fn energy_decays_with_the_valve_closed() {
        let sim = HydraulicArmParams::default().check().unwrap();
        let q = [0.2, -1.5];
        let mut p = sim.holding_pressure(q);
        p[0] *= 1.3;
        p[1] *= 0.6;
        let mut s = State {
            q,
            qd: [0.4, -0.6],
            p,
        };
        let e0 = sim.energy(&s);
        let mut block_start = e0;
        for block in 0..50 {
            let mut max_in_block = f64::MIN;
            for _ in 0..100 {
                sim.substep(&mut s, [0.0, 0.0], 45.0, 1e-3);
                max_in_block = max_in_block.max(sim.energy(&s));
            }
            // Symplectic Euler keeps the energy error bounded; with friction and leakage the
            // energy of every 0.1 s block stays below its start and the whole run decays.
            let e = sim.energy(&s);
            assert!(
                max_in_block <= block_start + 1e-3 * (e0 - block_start).abs().max(1e-3),
                "block {block}: {max_in_block} > {block_start}"
            );
            assert!(
                e <= block_start + 1e-9,
                "block {block}: {e} > {block_start}"
            );
            block_start = e;
        }
        assert!(s.qd[0].abs() < 1e-2 && s.qd[1].abs() < 1e-2, "{:?}", s.qd);
    }

    #[test]
    fn joystick_reaches_the_arm_only_after_the_transport_delay() {
        let sim = HydraulicArmParams::default().check().unwrap();
        let c = sim.params();
        let q = [0.2, -1.5];
        let mut s = State {
            q,
            qd: [0.0; 2],
            p: sim.holding_pressure(q),
        };
        let mut v = Valve::new(30, c.play, c.dead_zone, c.spool_tau, 1e-3);
        let mut idle = s;
        for k in 0..30 {
            let x = v.step(1.0);
            sim.substep(&mut s, [x, 0.0], 45.0, 1e-3);
            sim.substep(&mut idle, [0.0, 0.0], 45.0, 1e-3);
            // Before the delay has passed the arm moves exactly as with the joystick released.
            assert_eq!((s.q, s.qd, s.p), (idle.q, idle.qd, idle.p), "step {k}");
        }
        for _ in 0..100 {
            let x = v.step(1.0);
            sim.substep(&mut s, [x, 0.0], 45.0, 1e-3);
        }
        assert!(s.qd[0] > 0.05, "boom does not rise: {}", s.qd[0]);
    }

    #[test]
    fn valve_flow_vanishes_at_the_supply_pressure() {
        let sim = HydraulicArmParams::default().check().unwrap();
        let c = sim.params();
        // Arm locked on its upper stops, valve fully open upwards: the pressure rises towards
        // p_s and stops there (no flow without pressure drop), below the relief pressure.
        let q = [c.joint_limits[0][1], c.joint_limits[1][1]];
        let mut s = State {
            q,
            qd: [0.0; 2],
            p: sim.holding_pressure(q),
        };
        for _ in 0..2000 {
            sim.substep(&mut s, [1.0, 1.0], 45.0, 1e-3);
        }
        for i in 0..2 {
            assert!(
                s.p[i] <= c.supply * (1.0 + 1e-9),
                "joint {i}: {} Pa",
                s.p[i]
            );
            assert!(s.p[i] > 0.95 * c.supply, "joint {i}: {} Pa", s.p[i]);
        }
    }

    #[test]
    fn cold_oil_moves_the_arm_slower() {
        let sim = HydraulicArmParams::default().check().unwrap();
        let speed = |temp: f64| {
            let q = [0.0, -1.5];
            let mut s = State {
                q,
                qd: [0.0; 2],
                p: sim.holding_pressure(q),
            };
            for _ in 0..500 {
                sim.substep(&mut s, [0.5, 0.0], temp, 1e-3);
            }
            s.q[0]
        };
        assert!(speed(20.0) < 0.9 * speed(60.0));
    }
}
