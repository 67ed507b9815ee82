//! Switching linear dynamical system with known ground truth.
//!
//! `x_{t+1} = A_{k(t)} x_t + B u_t + w_t`, `y_t = C x_t + v_t`, `w ~ N(0, q² I)`, `v ~ N(0, r² I)`.
//!
//! The state is `state_dim / 2` damped oscillators in modal form: block `j` of mode `k` is the
//! exact discretisation over `dt` of `ẋ = [[−ζ, −ω], [ω, −ζ]] x`, i.e.
//! `e^{−ζ dt} · rot(ω dt)`, with `ω/2π` uniform in `[freq_lo, freq_hi]` Hz and `ζ` uniform in
//! `[decay_lo, decay_hi]` 1/s, so every mode is stable (spectral radius `e^{−ζ dt} < 1`).
//! The mode `k(t)` is the hidden condition: it switches to a different mode after a number of
//! steps drawn uniformly in `[switch_min, switch_max]` — the slow time scale. The dynamics are
//! discrete-time by definition, so no internal integration step is needed (`substeps = 1`).
//!
//! The matrices are drawn once from `system_seed` (not from the dataset seed), so datasets drawn
//! with different seeds share the same ground truth, available through [`SwitchingLds::transition`],
//! [`SwitchingLds::control`] and [`SwitchingLds::observation_matrix`].

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Result, SimError, check_positive, check_range, invalid};
use crate::signals::{Aprbs, normal};
use crate::simulator::{Simulator, trajectory_rng};
use crate::spec::{Channel, Spec};
use crate::trajectories::{TrajectoryMut, write_row};

const NAME: &str = "switching-lds";

/// Unchecked hyperparameters of [`SwitchingLds`]; validate with [`SwitchingLdsParams::check`].
#[derive(Debug, Clone, PartialEq)]
pub struct SwitchingLdsParams {
    /// State dimension, even (pairs of oscillator coordinates). Default 4.
    pub state_dim: usize,
    /// Observe the full state (`C = I`) instead of the first coordinate of each oscillator
    /// (`C` selects coordinates 0, 2, 4, …). Default `false`.
    pub full_observation: bool,
    /// Action dimension. Default 2.
    pub action_dim: usize,
    /// Number of modes (distinct `A_k`), at least 2. Default 3.
    pub modes: usize,
    /// Shortest stay in a mode, steps. Default 200.
    pub switch_min: usize,
    /// Longest stay in a mode, steps. Default 400.
    pub switch_max: usize,
    /// Output rate, Hz. Default 100.
    pub rate_hz: f64,
    /// Oscillator frequency range, Hz. Default 0.3–2.
    pub freq_lo: f64,
    /// See `freq_lo`.
    pub freq_hi: f64,
    /// Decay-rate range ζ, 1/s. Default 0.1–1.
    pub decay_lo: f64,
    /// See `decay_lo`.
    pub decay_hi: f64,
    /// Scale of the entries of `B` (drawn `N(0, (input_gain·dt)²)`). Default 5.
    pub input_gain: f64,
    /// Process-noise std `q`. Default 0.005.
    pub process_std: f64,
    /// Observation-noise std `r`. Default 0.01.
    pub obs_std: f64,
    /// Seed of the system matrices. Default 0.
    pub system_seed: u64,
}

impl Default for SwitchingLdsParams {
    fn default() -> Self {
        Self {
            state_dim: 4,
            full_observation: false,
            action_dim: 2,
            modes: 3,
            switch_min: 200,
            switch_max: 400,
            rate_hz: 100.0,
            freq_lo: 0.3,
            freq_hi: 2.0,
            decay_lo: 0.1,
            decay_hi: 1.0,
            input_gain: 5.0,
            process_std: 0.005,
            obs_std: 0.01,
            system_seed: 0,
        }
    }
}

impl SwitchingLdsParams {
    /// The `switching-lds-rare` preset: the default system (same oscillators, modes and noise,
    /// the same ground truth from `system_seed` 0) with modes that stay 600–1000 steps instead
    /// of 200–400.
    ///
    /// Why: the slow time scale of MTS3 infers the current mode from the observed context and
    /// carries it over the unobserved horizon. That is only a fair test when a sequence (150–300
    /// steps) usually lies inside one mode, so that the mode seen in the context is the mode of
    /// the horizon; with switches every 200–400 steps about half of all 150-step windows hold
    /// a switch, which no model can foresee. With 600–1000 steps about a fifth do.
    /// `crates/ssm/tests/two_levels.rs` measures the two-level model against the one-level
    /// model on this preset.
    pub fn rare_switches() -> Self {
        Self {
            switch_min: 600,
            switch_max: 1000,
            ..Self::default()
        }
    }
}

impl SwitchingLdsParams {
    /// Validates the parameters and draws the ground-truth matrices.
    pub fn check(self) -> Result<SwitchingLds> {
        let p = self;
        if p.state_dim < 2 || p.state_dim % 2 != 0 {
            return Err(invalid(
                NAME,
                "state_dim",
                format!("{} must be even and >= 2", p.state_dim),
            ));
        }
        if p.action_dim == 0 {
            return Err(invalid(NAME, "action_dim", "must be >= 1"));
        }
        if p.modes < 2 {
            return Err(invalid(
                NAME,
                "modes",
                format!("{} must be >= 2 to switch", p.modes),
            ));
        }
        if p.switch_min == 0 || p.switch_max < p.switch_min {
            return Err(invalid(
                NAME,
                "switch_min",
                format!(
                    "need 1 <= switch_min ({}) <= switch_max ({})",
                    p.switch_min, p.switch_max
                ),
            ));
        }
        check_positive(NAME, "rate_hz", p.rate_hz)?;
        check_positive(NAME, "freq_lo", p.freq_lo)?;
        check_range(NAME, "freq_hi", p.freq_hi, p.freq_lo, p.rate_hz / 4.0)?;
        check_positive(NAME, "decay_lo", p.decay_lo)?;
        check_range(NAME, "decay_hi", p.decay_hi, p.decay_lo, f64::MAX)?;
        check_range(NAME, "input_gain", p.input_gain, 0.0, f64::MAX)?;
        check_range(NAME, "process_std", p.process_std, 0.0, f64::MAX)?;
        check_range(NAME, "obs_std", p.obs_std, 0.0, f64::MAX)?;

        let n = p.state_dim;
        let dt = 1.0 / p.rate_hz;
        let mut rng = trajectory_rng(p.system_seed, 0);
        let mut a = vec![0.0; p.modes * n * n];
        for k in 0..p.modes {
            let ak = &mut a[k * n * n..(k + 1) * n * n];
            for j in 0..n / 2 {
                let omega = std::f64::consts::TAU * rng.random_range(p.freq_lo..=p.freq_hi);
                let zeta = rng.random_range(p.decay_lo..=p.decay_hi);
                let (s, c) = (omega * dt).sin_cos();
                let g = (-zeta * dt).exp();
                let (r0, r1) = (2 * j, 2 * j + 1);
                ak[r0 * n + r0] = g * c;
                ak[r0 * n + r1] = -g * s;
                ak[r1 * n + r0] = g * s;
                ak[r1 * n + r1] = g * c;
            }
        }
        let b = (0..n * p.action_dim)
            .map(|_| p.input_gain * dt * normal(&mut rng))
            .collect();
        let obs_dim = if p.full_observation { n } else { n / 2 };
        let mut c = vec![0.0; obs_dim * n];
        for i in 0..obs_dim {
            let col = if p.full_observation { i } else { 2 * i };
            c[i * n + col] = 1.0;
        }
        let observations = (0..obs_dim)
            .map(|i| Channel::new(format!("y{i}"), "1"))
            .collect();
        let actions = (0..p.action_dim)
            .map(|i| Channel::new(format!("u{i}"), "1"))
            .collect();
        let spec = Spec {
            name: NAME,
            rate_hz: p.rate_hz,
            substeps: 1,
            observations,
            actions,
            conditions: vec![Channel::new("mode", "1")],
            description: format!(
                "switching linear system: {} damped oscillators, {} modes switching every {}-{} steps",
                n / 2,
                p.modes,
                p.switch_min,
                p.switch_max
            ),
        };
        Ok(SwitchingLds {
            params: p,
            spec,
            a,
            b,
            c,
            obs_dim,
        })
    }
}

/// Checked switching linear system; see the module docs.
#[derive(Debug, Clone)]
pub struct SwitchingLds {
    params: SwitchingLdsParams,
    spec: Spec,
    /// `modes × n × n`, row-major.
    a: Vec<f64>,
    /// `n × action_dim`.
    b: Vec<f64>,
    /// `obs_dim × n`.
    c: Vec<f64>,
    obs_dim: usize,
}

impl SwitchingLds {
    /// The checked parameters.
    pub fn params(&self) -> &SwitchingLdsParams {
        &self.params
    }

    /// Transition matrix `A_k` of mode `k`, `state_dim × state_dim` row-major.
    ///
    /// # Panics
    /// If `k >= modes`.
    pub fn transition(&self, k: usize) -> &[f64] {
        let n = self.params.state_dim;
        &self.a[k * n * n..(k + 1) * n * n]
    }

    /// Control matrix `B`, `state_dim × action_dim` row-major.
    pub fn control(&self) -> &[f64] {
        &self.b
    }

    /// Observation matrix `C`, `obs_dim × state_dim` row-major.
    pub fn observation_matrix(&self) -> &[f64] {
        &self.c
    }
}

impl Simulator for SwitchingLds {
    fn spec(&self) -> &Spec {
        &self.spec
    }

    fn rollout(&self, index: usize, rng: &mut ChaCha8Rng, out: TrajectoryMut<'_>) -> Result<()> {
        let p = &self.params;
        let (n, m, d) = (p.state_dim, p.action_dim, self.obs_dim);
        let mut x: Vec<f64> = (0..n).map(|_| normal(rng)).collect();
        let mut next = vec![0.0; n];
        let mut y = vec![0.0; d];
        let mut u = vec![0.0; m];
        let mut inputs: Vec<Aprbs> = (0..m).map(|_| Aprbs::new(-1.0, 1.0, 10, 50)).collect();
        let mut mode = rng.random_range(0..p.modes);
        let mut stay = rng.random_range(p.switch_min..=p.switch_max);
        for t in 0..=out.steps {
            for i in 0..d {
                let cx: f64 = (0..n).map(|j| self.c[i * n + j] * x[j]).sum();
                y[i] = cx + p.obs_std * normal(rng);
            }
            let finite = write_row(&mut out.observations[t * d..(t + 1) * d], &y);
            if !finite {
                return Err(SimError::NonFinite {
                    simulator: NAME,
                    trajectory: index,
                    step: t,
                });
            }
            out.conditions[t] = mode as f32;
            if t == out.steps {
                break;
            }
            for (ui, signal) in u.iter_mut().zip(&mut inputs) {
                *ui = signal.next(rng);
            }
            write_row(&mut out.actions[t * m..(t + 1) * m], &u);
            let a = self.transition(mode);
            for i in 0..n {
                let ax: f64 = (0..n).map(|j| a[i * n + j] * x[j]).sum();
                let bu: f64 = (0..m).map(|j| self.b[i * m + j] * u[j]).sum();
                next[i] = ax + bu + p.process_std * normal(rng);
            }
            std::mem::swap(&mut x, &mut next);
            // The mode of step t+1 is decided after the transition of step t: `A_{k(t)}` acts on
            // `x_t`, and condition t records k(t).
            stay -= 1;
            if stay == 0 {
                let other = rng.random_range(0..p.modes - 1);
                mode = if other >= mode { other + 1 } else { other };
                stay = rng.random_range(p.switch_min..=p.switch_max);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> SwitchingLds {
        SwitchingLdsParams {
            process_std: 0.0,
            obs_std: 0.0,
            full_observation: true,
            ..Default::default()
        }
        .check()
        .unwrap()
    }

    #[test]
    fn noiseless_rollout_follows_the_ground_truth_recurrence() {
        let sys = quiet();
        let tr = sys.simulate(2, 1000, 7).unwrap();
        let n = 4;
        for i in 0..2 {
            let mut x: Vec<f64> = tr.observation(i, 0).iter().map(|&v| v as f64).collect();
            for t in 0..1000 {
                let k = tr.condition(i, t)[0] as usize;
                let a = sys.transition(k);
                let u = tr.action(i, t);
                let b = sys.control();
                let nx: Vec<f64> = (0..n)
                    .map(|r| {
                        (0..n).map(|c| a[r * n + c] * x[c]).sum::<f64>()
                            + (0..2).map(|c| b[r * 2 + c] * u[c] as f64).sum::<f64>()
                    })
                    .collect();
                for (r, v) in nx.iter().enumerate() {
                    let logged = tr.observation(i, t + 1)[r] as f64;
                    assert!(
                        (logged - v).abs() < 1e-5 * (1.0 + v.abs()),
                        "t {t} r {r}: {logged} vs {v}"
                    );
                }
                // Re-seed from the logged f32 value so rounding does not accumulate.
                x = tr.observation(i, t + 1).iter().map(|&v| v as f64).collect();
            }
        }
    }

    #[test]
    fn modes_switch_within_the_configured_bounds() {
        let sys = SwitchingLdsParams::default().check().unwrap();
        let tr = sys.simulate(3, 3000, 11).unwrap();
        for i in 0..3 {
            let modes: Vec<f32> = (0..=3000).map(|t| tr.condition(i, t)[0]).collect();
            let mut changes = Vec::new();
            for t in 1..modes.len() {
                if modes[t] != modes[t - 1] {
                    changes.push(t);
                }
            }
            assert!(changes.len() >= 3000 / 400 - 1, "{changes:?}");
            for w in changes.windows(2) {
                assert!((200..=400).contains(&(w[1] - w[0])), "stay {}", w[1] - w[0]);
            }
            assert!(
                modes
                    .iter()
                    .all(|&k| k >= 0.0 && (k as usize) < 3 && k.fract() == 0.0)
            );
        }
    }

    #[test]
    fn every_mode_is_stable_and_energy_decays_without_input() {
        let sys = quiet();
        for k in 0..3 {
            let a = sys.transition(k);
            // Each 2×2 block is g·rot: its norm g < 1 bounds the state norm's decay per step.
            let mut x = vec![1.0, -0.5, 0.3, 2.0];
            let mut prev = x.iter().map(|v: &f64| v * v).sum::<f64>();
            for _ in 0..500 {
                x = (0..4)
                    .map(|r| (0..4).map(|c| a[r * 4 + c] * x[c]).sum())
                    .collect();
                let e = x.iter().map(|v| v * v).sum::<f64>();
                assert!(e < prev);
                prev = e;
            }
        }
    }

    /// Dense reference: each `A_k` is `exp(F_k dt)` of the continuous-time modal matrix, by a
    /// long Taylor series (f64). `F_k` is recovered per block from `A_k` itself via
    /// `ζ = −ln(g)/dt`, `ω = atan2(s, c)/dt`; the test checks the block structure and that
    /// exponentiating gives `A_k` back, and the frequency and decay ranges.
    #[test]
    fn transitions_are_exact_discretisations_of_damped_oscillators() {
        let sys = quiet();
        let dt = 0.01;
        let n = 4;
        for k in 0..3 {
            let a = sys.transition(k);
            let mut f = vec![0.0; n * n];
            for j in 0..n / 2 {
                let (r0, r1) = (2 * j, 2 * j + 1);
                let (c, s) = (a[r0 * n + r0], a[r1 * n + r0]);
                assert!((a[r1 * n + r1] - c).abs() < 1e-15 && (a[r0 * n + r1] + s).abs() < 1e-15);
                let g = c.hypot(s);
                let (zeta, omega) = (-g.ln() / dt, s.atan2(c) / dt);
                let hz = omega / std::f64::consts::TAU;
                assert!(
                    (0.3..=2.0).contains(&hz) && (0.1..=1.0).contains(&zeta),
                    "{hz} Hz, {zeta}"
                );
                f[r0 * n + r0] = -zeta;
                f[r0 * n + r1] = -omega;
                f[r1 * n + r0] = omega;
                f[r1 * n + r1] = -zeta;
            }
            // exp(F dt) = Σ (F dt)^m / m!
            let mut term: Vec<f64> = (0..n * n)
                .map(|i| if i % (n + 1) == 0 { 1.0 } else { 0.0 })
                .collect();
            let mut sum = term.clone();
            for m in 1..30 {
                let prev = term.clone();
                for r in 0..n {
                    for c in 0..n {
                        term[r * n + c] = (0..n)
                            .map(|l| prev[r * n + l] * f[l * n + c] * dt)
                            .sum::<f64>()
                            / m as f64;
                    }
                }
                for (s, t) in sum.iter_mut().zip(&term) {
                    *s += t;
                }
            }
            for (x, y) in sum.iter().zip(a) {
                assert!((x - y).abs() < 1e-14, "{x} vs {y}");
            }
        }
    }

    #[test]
    fn partial_observation_picks_first_oscillator_coordinates() {
        let sys = SwitchingLdsParams {
            obs_std: 0.0,
            ..Default::default()
        }
        .check()
        .unwrap();
        assert_eq!(sys.spec().obs_dim(), 2);
        assert_eq!(
            sys.observation_matrix(),
            &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        );
    }

    #[test]
    fn rare_switches_preset_keeps_the_default_system_and_stays_600_to_1000_steps() {
        let sys = SwitchingLdsParams::rare_switches().check().unwrap();
        let default = SwitchingLdsParams::default().check().unwrap();
        for k in 0..3 {
            assert_eq!(sys.transition(k), default.transition(k));
        }
        assert_eq!(sys.control(), default.control());
        let tr = sys.simulate(3, 4000, 2).unwrap();
        let mut stays = 0;
        for i in 0..3 {
            let changes: Vec<usize> = (1..=4000)
                .filter(|&t| tr.condition(i, t)[0] != tr.condition(i, t - 1)[0])
                .collect();
            assert!(changes.len() >= 4000 / 1000 - 1, "{changes:?}");
            for w in changes.windows(2) {
                assert!(
                    (600..=1000).contains(&(w[1] - w[0])),
                    "stay {}",
                    w[1] - w[0]
                );
                stays += 1;
            }
        }
        assert!(stays >= 3);
    }

    #[test]
    fn bad_parameters_are_rejected() {
        let bad = [
            SwitchingLdsParams {
                state_dim: 3,
                ..Default::default()
            },
            SwitchingLdsParams {
                modes: 1,
                ..Default::default()
            },
            SwitchingLdsParams {
                switch_min: 50,
                switch_max: 10,
                ..Default::default()
            },
            SwitchingLdsParams {
                obs_std: f64::NAN,
                ..Default::default()
            },
            SwitchingLdsParams {
                freq_hi: 60.0,
                ..Default::default()
            },
        ];
        for p in bad {
            assert!(matches!(p.check(), Err(SimError::InvalidParameter { .. })));
        }
        let sys = quiet();
        assert!(matches!(
            sys.simulate(0, 10, 0),
            Err(SimError::EmptyRequest { .. })
        ));
        assert!(matches!(
            sys.simulate(1, 0, 0),
            Err(SimError::EmptyRequest { .. })
        ));
    }
}
