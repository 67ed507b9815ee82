//! Excitation signals and slow random drifts used by the simulators.
//!
//! APRBS and multisine are the two standard excitation signals of nonlinear system
//! identification (Nelles, *Nonlinear System Identification*, 2nd ed., §19.7); the paper's
//! hydraulic excavator data was recorded with both.

use rand::Rng;
use rand_distr::StandardNormal;

/// Amplitude-modulated pseudo-random binary sequence: a level drawn uniformly in `[lo, hi]`,
/// held for a number of steps drawn uniformly in `[min_hold, max_hold]`, then a new level.
#[derive(Debug, Clone)]
pub struct Aprbs {
    lo: f64,
    hi: f64,
    min_hold: usize,
    max_hold: usize,
    level: f64,
    remaining: usize,
}

impl Aprbs {
    /// A new sequence; the first level is drawn at the first call to [`Aprbs::next`].
    ///
    /// `min_hold` is raised to 1 and `max_hold` to `min_hold` if smaller.
    pub fn new(lo: f64, hi: f64, min_hold: usize, max_hold: usize) -> Self {
        let min_hold = min_hold.max(1);
        Self {
            lo,
            hi,
            min_hold,
            max_hold: max_hold.max(min_hold),
            level: 0.0,
            remaining: 0,
        }
    }

    /// The value at the next step.
    pub fn next<R: Rng + ?Sized>(&mut self, rng: &mut R) -> f64 {
        if self.remaining == 0 {
            self.level = rng.random_range(self.lo..=self.hi);
            self.remaining = rng.random_range(self.min_hold..=self.max_hold);
        }
        self.remaining -= 1;
        self.level
    }
}

/// A multisine `amplitude · Σ_k √(2/K) sin(2π f_k t + φ_k)`, clipped to `[-clip, clip]`:
/// `K` frequencies uniform in `[f_lo, f_hi]` Hz with uniform random phases, so that its RMS is
/// about `amplitude` whatever `K`.
#[derive(Debug, Clone)]
pub struct Multisine {
    freqs: Vec<f64>,
    phases: Vec<f64>,
    weight: f64,
    clip: f64,
}

impl Multisine {
    /// Draws the `k` frequencies and phases.
    pub fn new<R: Rng + ?Sized>(
        rng: &mut R,
        k: usize,
        f_lo: f64,
        f_hi: f64,
        amplitude: f64,
        clip: f64,
    ) -> Self {
        let k = k.max(1);
        let freqs = (0..k).map(|_| rng.random_range(f_lo..=f_hi)).collect();
        let phases = (0..k)
            .map(|_| rng.random_range(0.0..std::f64::consts::TAU))
            .collect();
        Self {
            freqs,
            phases,
            weight: amplitude * (2.0 / k as f64).sqrt(),
            clip,
        }
    }

    /// The value at time `t` seconds.
    pub fn at(&self, t: f64) -> f64 {
        let s: f64 = self
            .freqs
            .iter()
            .zip(&self.phases)
            .map(|(f, p)| (std::f64::consts::TAU * f * t + p).sin())
            .sum();
        (self.weight * s).clamp(-self.clip, self.clip)
    }
}

/// Ornstein–Uhlenbeck process `dx = −(x − μ)/τ dt + σ √(2/τ) dW`, sampled exactly at step `dt`:
/// stationary law `N(μ, σ²)`, correlation time `τ`. The slow hidden conditions drift with it.
#[derive(Debug, Clone)]
pub struct OrnsteinUhlenbeck {
    mean: f64,
    decay: f64,
    noise: f64,
    /// Current value.
    pub value: f64,
}

impl OrnsteinUhlenbeck {
    /// A process started at `value` with stationary mean `mean`, stationary std `std`,
    /// correlation time `tau` seconds, sampled every `dt` seconds.
    pub fn new(value: f64, mean: f64, std: f64, tau: f64, dt: f64) -> Self {
        let decay = (-dt / tau).exp();
        Self {
            mean,
            decay,
            noise: std * (1.0 - decay * decay).sqrt(),
            value,
        }
    }

    /// Advances one step and returns the new value.
    pub fn next<R: Rng + ?Sized>(&mut self, rng: &mut R) -> f64 {
        let xi: f64 = rng.sample(StandardNormal);
        self.value = self.mean + (self.value - self.mean) * self.decay + self.noise * xi;
        self.value
    }
}

/// A smooth slow drift: an [`OrnsteinUhlenbeck`] process passed through a first-order low-pass
/// of time constant `τ_f = τ/5`, so the path has no white-noise roughness at the fast time scale
/// (oil warms, floors change: continuously). The OU's std is raised by `√((τ + τ_f)/τ)`, which
/// keeps the stationary std of the output at `std`.
#[derive(Debug, Clone)]
pub struct SmoothDrift {
    ou: OrnsteinUhlenbeck,
    gain: f64,
    /// Current value.
    pub value: f64,
}

impl SmoothDrift {
    /// A drift started at `value` (both stages), stationary mean `mean` and std `std`,
    /// correlation time `tau` s, sampled every `dt` s.
    pub fn new(value: f64, mean: f64, std: f64, tau: f64, dt: f64) -> Self {
        let tau_f = tau / 5.0;
        let ou = OrnsteinUhlenbeck::new(value, mean, std * ((tau + tau_f) / tau).sqrt(), tau, dt);
        Self {
            ou,
            gain: 1.0 - (-dt / tau_f).exp(),
            value,
        }
    }

    /// Advances one step and returns the new value.
    pub fn next<R: Rng + ?Sized>(&mut self, rng: &mut R) -> f64 {
        let x = self.ou.next(rng);
        self.value += self.gain * (x - self.value);
        self.value
    }
}

/// A standard normal draw.
pub(crate) fn normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    rng.sample(StandardNormal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulator::trajectory_rng;

    #[test]
    fn aprbs_holds_levels_within_bounds() {
        let mut rng = trajectory_rng(1, 0);
        let mut s = Aprbs::new(-0.5, 0.8, 5, 9);
        let xs: Vec<f64> = (0..2000).map(|_| s.next(&mut rng)).collect();
        assert!(xs.iter().all(|x| (-0.5..=0.8).contains(x)));
        // Run lengths between level changes lie in [5, 9] (a repeated level would merge two runs,
        // which has probability zero for continuous levels).
        let mut run = 1;
        let mut runs = Vec::new();
        for w in xs.windows(2) {
            if w[0] == w[1] {
                run += 1;
            } else {
                runs.push(run);
                run = 1;
            }
        }
        assert!(runs.len() > 100);
        assert!(runs.iter().all(|r| (5..=9).contains(r)), "{runs:?}");
    }

    #[test]
    fn multisine_rms_and_clip() {
        let mut rng = trajectory_rng(2, 0);
        let m = Multisine::new(&mut rng, 20, 0.1, 2.0, 0.3, 1.0);
        let n = 100_000;
        let rms = ((0..n).map(|i| m.at(i as f64 * 0.01).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!((rms - 0.3).abs() < 0.06, "rms {rms}");
        let c = Multisine::new(&mut rng, 5, 0.1, 2.0, 5.0, 1.0);
        assert!((0..1000).all(|i| c.at(i as f64 * 0.01).abs() <= 1.0));
    }

    #[test]
    fn smooth_drift_keeps_its_std_and_is_smoother_than_ou() {
        let mut rng = trajectory_rng(4, 0);
        let (tau, dt) = (1.0, 0.01);
        let mut p = SmoothDrift::new(0.0, 0.0, 0.5, tau, dt);
        let xs: Vec<f64> = (0..400_000).map(|_| p.next(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        assert!(
            mean.abs() < 0.05 && (sd - 0.5).abs() < 0.05,
            "mean {mean} sd {sd}"
        );
        // One-step increments are far smaller than an OU's of the same std: OU gives
        // E[Δ²] = 2σ²(1 − e^{−dt/τ}) ≈ 0.005.
        let msd = xs.windows(2).map(|w| (w[1] - w[0]).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(
            msd < 0.1 * 2.0 * 0.25 * (1.0 - (-dt / tau).exp()),
            "msd {msd}"
        );
    }

    #[test]
    fn ou_has_its_stationary_moments() {
        let mut rng = trajectory_rng(3, 0);
        let mut p = OrnsteinUhlenbeck::new(2.0, 2.0, 0.5, 0.05, 0.01);
        let xs: Vec<f64> = (0..200_000).map(|_| p.next(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!((mean - 2.0).abs() < 0.02, "mean {mean}");
        assert!((var.sqrt() - 0.5).abs() < 0.02, "std {}", var.sqrt());
    }
}
