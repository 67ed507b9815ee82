//! Proportional valve with transport delay, hysteresis, dead zone and spool lag.
//!
//! The joystick command passes, in order, through
//! 1. a **transport delay** of `delay` internal steps (pilot line and electronics),
//! 2. **hysteresis** as a play (backlash) operator of half-width `play`: the output follows the
//!    input only once it has moved more than `play` away (Krasnosel'skii–Pokrovskii play),
//! 3. a **dead zone** of half-width `dead_zone`, rescaled so `±1` still maps to `±1`
//!    (overlapped spool lands),
//! 4. a first-order **spool lag** of time constant `tau` s, discretised exactly.
//!
//! Each stage makes the arm's response depend on the command history, which is what makes the
//! hydraulic data non-Markovian in the observed joint states.

/// State of one valve. The delay line is allocated once, at construction.
#[derive(Debug, Clone)]
pub struct Valve {
    line: Vec<f64>,
    head: usize,
    play: f64,
    play_out: f64,
    dead_zone: f64,
    lag: f64,
    /// Spool position in `[−1, 1]` (fraction of full opening).
    pub spool: f64,
}

impl Valve {
    /// A valve at rest with `delay` steps of delay (0 = none), hysteresis half-width `play`,
    /// dead-zone half-width `dead_zone` (< 1), spool time constant `tau` s, step `h` s.
    pub fn new(delay: usize, play: f64, dead_zone: f64, tau: f64, h: f64) -> Self {
        Self {
            line: vec![0.0; delay],
            head: 0,
            play,
            play_out: 0.0,
            dead_zone,
            lag: 1.0 - (-h / tau).exp(),
            spool: 0.0,
        }
    }

    /// Play operator: moves the output only when the input leaves the band `out ± play`.
    pub fn hysteresis(&mut self, u: f64) -> f64 {
        self.play_out = self.play_out.clamp(u - self.play, u + self.play);
        self.play_out
    }

    /// Dead zone with rescaling: `0` inside `±dead_zone`, linear to `±1` outside.
    pub fn dead_zone(&self, u: f64) -> f64 {
        let a = u.abs();
        if a <= self.dead_zone {
            0.0
        } else {
            u.signum() * (a - self.dead_zone) / (1.0 - self.dead_zone)
        }
    }

    /// Advances one internal step with joystick command `u` and returns the spool position.
    pub fn step(&mut self, u: f64) -> f64 {
        let delayed = if self.line.is_empty() {
            u
        } else {
            let out = self.line[self.head];
            self.line[self.head] = u;
            self.head = (self.head + 1) % self.line.len();
            out
        };
        let played = self.hysteresis(delayed.clamp(-1.0, 1.0));
        let shaped = self.dead_zone(played);
        self.spool += self.lag * (shaped - self.spool);
        self.spool
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transport_delay_holds_the_spool_for_exactly_delay_steps() {
        let mut v = Valve::new(40, 0.0, 0.0, 0.05, 1e-3);
        for k in 0..40 {
            assert_eq!(v.step(1.0), 0.0, "moved at step {k}");
        }
        assert!(v.step(1.0) > 0.0);
    }

    #[test]
    fn commands_inside_the_dead_zone_never_open_the_valve() {
        let mut v = Valve::new(0, 0.0, 0.1, 0.05, 1e-3);
        for k in 0..2000 {
            assert_eq!(v.step(0.099 * (k as f64 * 0.01).sin()), 0.0);
        }
        assert!((v.dead_zone(1.0) - 1.0).abs() < 1e-15 && (v.dead_zone(-0.55) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn hysteresis_loop_has_the_play_width() {
        let mut v = Valve::new(0, 0.05, 0.0, 0.05, 1e-3);
        // Ramp up to 1, then down: on the way down the output lags by 2 · play.
        let up: Vec<f64> = (0..=100).map(|k| v.hysteresis(k as f64 / 100.0)).collect();
        let down: Vec<f64> = (0..=100)
            .rev()
            .map(|k| v.hysteresis(k as f64 / 100.0))
            .collect();
        assert!((up[50] - 0.45).abs() < 1e-12);
        assert!((down[50] - 0.55).abs() < 1e-12);
    }

    #[test]
    fn spool_lag_is_first_order() {
        let mut v = Valve::new(0, 0.0, 0.0, 0.05, 1e-3);
        let mut s = 0.0;
        for _ in 0..50 {
            s = v.step(1.0);
        }
        // After one time constant: 1 − e^{−1}.
        assert!((s - (1.0 - (-1.0f64).exp())).abs() < 1e-9, "{s}");
    }
}
