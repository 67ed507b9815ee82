//! Terrain made of mixed sinusoids whose steepness changes along the way.
//!
//! `h(x, y) = s(x, y) · Σ_k a_k sin(w_k · (x, y) + φ_k)` with `K` = [`TERRAIN_WAVES`] plane waves
//! of wavelength 3–15 m in random directions, amplitudes `a_k = slope / (√K |w_k|)` (every wave
//! has the same peak slope), and a steepness field
//! `s(x, y) = s_lo + (s_hi − s_lo) · ½ (1 + sin(2π x / L + ψ_x) sin(2π y / L + ψ_y))`
//! varying over `L` = 40 m: rolling hills turn into steep ground and back as the robot drives.

use rand::Rng;

/// Number of plane waves in a terrain.
pub const TERRAIN_WAVES: usize = 6;

/// One random terrain; see the module docs. Evaluation allocates nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct Terrain {
    amp: [f64; TERRAIN_WAVES],
    wave: [[f64; 2]; TERRAIN_WAVES],
    phase: [f64; TERRAIN_WAVES],
    steep_lo: f64,
    steep_hi: f64,
    scale: f64,
    steep_phase: [f64; 2],
}

impl Terrain {
    /// Draws a terrain with peak slope `slope` per unit steepness and steepness in
    /// `[steep_lo, steep_hi]` varying over `scale` metres.
    pub fn random<R: Rng + ?Sized>(
        rng: &mut R,
        slope: f64,
        steep_lo: f64,
        steep_hi: f64,
        scale: f64,
    ) -> Self {
        let mut amp = [0.0; TERRAIN_WAVES];
        let mut wave = [[0.0; 2]; TERRAIN_WAVES];
        let mut phase = [0.0; TERRAIN_WAVES];
        for k in 0..TERRAIN_WAVES {
            let lambda = rng.random_range(3.0..15.0);
            let dir: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let w = std::f64::consts::TAU / lambda;
            wave[k] = [w * dir.cos(), w * dir.sin()];
            amp[k] = slope / ((TERRAIN_WAVES as f64).sqrt() * w);
            phase[k] = rng.random_range(0.0..std::f64::consts::TAU);
        }
        let steep_phase = [
            rng.random_range(0.0..std::f64::consts::TAU),
            rng.random_range(0.0..std::f64::consts::TAU),
        ];
        Self {
            amp,
            wave,
            phase,
            steep_lo,
            steep_hi,
            scale,
            steep_phase,
        }
    }

    /// Steepness `s(x, y)` and its gradient.
    pub fn steepness(&self, p: [f64; 2]) -> (f64, [f64; 2]) {
        let k = std::f64::consts::TAU / self.scale;
        let (sx, cx) = (k * p[0] + self.steep_phase[0]).sin_cos();
        let (sy, cy) = (k * p[1] + self.steep_phase[1]).sin_cos();
        let r = 0.5 * (self.steep_hi - self.steep_lo);
        (
            self.steep_lo + r * (1.0 + sx * sy),
            [r * k * cx * sy, r * k * sx * cy],
        )
    }

    /// Height `h(x, y)` and its gradient `∇h`.
    pub fn height(&self, p: [f64; 2]) -> (f64, [f64; 2]) {
        let (mut base, mut grad) = (0.0, [0.0; 2]);
        for k in 0..TERRAIN_WAVES {
            let (s, c) =
                (self.wave[k][0] * p[0] + self.wave[k][1] * p[1] + self.phase[k]).sin_cos();
            base += self.amp[k] * s;
            grad[0] += self.amp[k] * self.wave[k][0] * c;
            grad[1] += self.amp[k] * self.wave[k][1] * c;
        }
        let (st, gs) = self.steepness(p);
        (
            st * base,
            [gs[0] * base + st * grad[0], gs[1] * base + st * grad[1]],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulator::trajectory_rng;

    #[test]
    fn gradient_matches_central_differences() {
        let mut rng = trajectory_rng(3, 0);
        let t = Terrain::random(&mut rng, 0.4, 0.2, 1.5, 40.0);
        let eps = 1e-6;
        for i in 0..50 {
            let p = [i as f64 * 0.73 - 10.0, 5.0 - i as f64 * 0.41];
            let (_, g) = t.height(p);
            let dx =
                (t.height([p[0] + eps, p[1]]).0 - t.height([p[0] - eps, p[1]]).0) / (2.0 * eps);
            let dy =
                (t.height([p[0], p[1] + eps]).0 - t.height([p[0], p[1] - eps]).0) / (2.0 * eps);
            assert!(
                (g[0] - dx).abs() < 1e-7 && (g[1] - dy).abs() < 1e-7,
                "{g:?} vs {dx} {dy}"
            );
        }
    }

    #[test]
    fn steepness_stays_in_its_range() {
        let mut rng = trajectory_rng(4, 0);
        let t = Terrain::random(&mut rng, 0.4, 0.2, 1.5, 40.0);
        for i in 0..1000 {
            let (s, _) = t.steepness([i as f64 * 0.37, i as f64 * -0.11]);
            assert!((0.2 - 1e-12..=1.5 + 1e-12).contains(&s));
        }
    }
}
