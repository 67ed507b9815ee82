//! The exact one-step predictions of the switching linear system given its true modes: a Kalman
//! filter with the ground-truth matrices, the best any model can do on `switching-lds` data.
//!
//! Per step `t` (the order of docs/math.md (M23)): update with `y_t`, then predict with `A_{k(t)}`
//! and `u_t`; the predicted observation `N(C m⁻_{t+1}, C P⁻_{t+1} Cᵀ + r² I)` is the forecast of
//! target `t` (`= y_{t+1}`). The prior before `y_0` is the simulator's `x_0 ~ N(0, I)`. Computed in
//! f64; buffers are allocated once per call, except the Cholesky factor (one small `d × d` per
//! step).

use crate::error::{Result, invalid};
use crate::lds::SwitchingLds;
use crate::trajectories::Trajectories;

/// Oracle one-step forecasts of one trajectory: for every target `t`, the mean and the
/// per-channel (diagonal) variance of `p(y_{t+1} | y_{0..t}, u_{0..t}, modes)`, each
/// `steps × obs_dim` row-major, and the mean Gaussian negative log-likelihood per step with the
/// full predictive covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct OracleForecast {
    /// Predictive means, `steps × obs_dim`.
    pub mean: Vec<f64>,
    /// Predictive variances (diagonal of the covariance), `steps × obs_dim`.
    pub var: Vec<f64>,
    /// `mean_t −log N(y_{t+1}; mean_t, S_t)` with the full covariance `S_t`, nats per step.
    pub nll: f64,
}

/// `out = a · b` for row-major `a` (`r × k`) and `b` (`k × c`).
fn matmul(a: &[f64], b: &[f64], r: usize, k: usize, c: usize, out: &mut [f64]) {
    for i in 0..r {
        for j in 0..c {
            out[i * c + j] = (0..k).map(|l| a[i * k + l] * b[l * c + j]).sum();
        }
    }
}

/// Transpose of a row-major `r × c` matrix.
fn transpose(a: &[f64], r: usize, c: usize) -> Vec<f64> {
    let mut t = vec![0.0; r * c];
    for i in 0..r {
        for j in 0..c {
            t[j * r + i] = a[i * c + j];
        }
    }
    t
}

/// Cholesky factor `L` (lower, row-major) of a symmetric positive definite `n × n` matrix.
fn cholesky(s: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let dot: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
            if i == j {
                let d = s[i * n + i] - dot;
                if d <= 0.0 || !d.is_finite() {
                    return None;
                }
                l[i * n + i] = d.sqrt();
            } else {
                l[i * n + j] = (s[i * n + j] - dot) / l[j * n + j];
            }
        }
    }
    Some(l)
}

/// Solves `L Lᵀ x = b` in place for one column `b`.
fn chol_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let dot: f64 = (0..i).map(|k| l[i * n + k] * b[k]).sum();
        b[i] = (b[i] - dot) / l[i * n + i];
    }
    for i in (0..n).rev() {
        let dot: f64 = (i + 1..n).map(|k| l[k * n + i] * b[k]).sum();
        b[i] = (b[i] - dot) / l[i * n + i];
    }
}

impl SwitchingLds {
    /// Oracle forecasts of trajectory `i` of `tr`, which must come from this system.
    ///
    /// # Errors
    /// [`crate::SimError::InvalidParameter`] if `tr` was not made by a `switching-lds` of these
    /// dimensions, `i` is out of range, or a logged mode is not one of this system's.
    pub fn oracle_forecast(&self, tr: &Trajectories, i: usize) -> Result<OracleForecast> {
        let p = self.params();
        let (n, m) = (p.state_dim, p.action_dim);
        let d = self.observation_matrix().len() / n;
        let name = "switching-lds";
        if tr.spec.name != name || tr.spec.obs_dim() != d || tr.spec.act_dim() != m {
            return Err(invalid(
                name,
                "trajectories",
                "were not made by this system",
            ));
        }
        if i >= tr.n {
            return Err(invalid(
                name,
                "trajectory",
                format!("{i} >= {} trajectories", tr.n),
            ));
        }
        let c = self.observation_matrix();
        let ct = transpose(c, d, n);
        let (q2, r2) = (p.process_std.powi(2), p.obs_std.powi(2));
        let mut mean = vec![0.0; n];
        let mut cov: Vec<f64> = (0..n * n)
            .map(|k| if k % (n + 1) == 0 { 1.0 } else { 0.0 })
            .collect();
        let (mut pct, mut s, mut tmp) = (vec![0.0; n * d], vec![0.0; d * d], vec![0.0; n * n]);
        let (mut innov, mut raw, mut v) = (vec![0.0; d], vec![0.0; d], vec![0.0; d]);
        let mut am = vec![0.0; n];
        let a_t: Vec<Vec<f64>> = (0..p.modes)
            .map(|k| transpose(self.transition(k), n, n))
            .collect();
        let mut out = OracleForecast {
            mean: Vec::new(),
            var: Vec::new(),
            nll: 0.0,
        };
        let ln2pi = (2.0 * std::f64::consts::PI).ln();
        for t in 0..=tr.steps {
            // Predictive distribution of y_t: N(C m, C P Cᵀ + r² I).
            matmul(&cov, &ct, n, n, d, &mut pct);
            matmul(c, &pct, d, n, d, &mut s);
            for k in 0..d {
                s[k * d + k] += r2;
            }
            for k in 0..d {
                let cm: f64 = (0..n).map(|j| c[k * n + j] * mean[j]).sum();
                innov[k] = tr.observation(i, t)[k] as f64 - cm;
            }
            if t > 0 {
                for k in 0..d {
                    out.mean.push(tr.observation(i, t)[k] as f64 - innov[k]);
                    out.var.push(s[k * d + k]);
                }
            }
            let l = cholesky(&s, d)
                .ok_or_else(|| invalid(name, "obs_std", "predictive covariance is singular"))?;
            raw.copy_from_slice(&innov);
            chol_solve(&l, d, &mut innov); // innov ← S⁻¹ e
            if t > 0 {
                let logdet: f64 = (0..d).map(|k| 2.0 * l[k * d + k].ln()).sum();
                let maha: f64 = raw.iter().zip(&innov).map(|(a, b)| a * b).sum();
                out.nll += 0.5 * (logdet + maha + d as f64 * ln2pi);
            }
            if t == tr.steps {
                break;
            }
            // Update: m += P Cᵀ S⁻¹ e, P −= P Cᵀ S⁻¹ C P.
            for j in 0..n {
                mean[j] += (0..d).map(|k| pct[j * d + k] * innov[k]).sum::<f64>();
            }
            for col in 0..n {
                // Column `col` of C P is row `col` of P Cᵀ (P symmetric).
                for k in 0..d {
                    v[k] = pct[col * d + k];
                }
                chol_solve(&l, d, &mut v);
                for row in 0..n {
                    cov[row * n + col] -= (0..d).map(|k| pct[row * d + k] * v[k]).sum::<f64>();
                }
            }
            // Predict with the true mode of step t.
            let mode = tr.condition(i, t)[0];
            if mode < 0.0 || mode.fract() != 0.0 || mode as usize >= p.modes {
                return Err(invalid(
                    name,
                    "trajectories",
                    format!("mode {mode} at step {t}"),
                ));
            }
            let a = self.transition(mode as usize);
            let b = self.control();
            let u = tr.action(i, t);
            for r in 0..n {
                am[r] = (0..n).map(|j| a[r * n + j] * mean[j]).sum::<f64>()
                    + (0..m).map(|j| b[r * m + j] * u[j] as f64).sum::<f64>();
            }
            mean.copy_from_slice(&am);
            matmul(a, &cov, n, n, n, &mut tmp);
            matmul(&tmp, &a_t[mode as usize], n, n, n, &mut cov);
            for k in 0..n {
                cov[k * n + k] += q2;
            }
        }
        out.nll /= tr.steps as f64;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use crate::{Simulator, SwitchingLdsParams};

    #[test]
    fn oracle_forecasts_are_calibrated_and_beat_persistence() {
        let sys = SwitchingLdsParams::default().check().unwrap();
        let tr = sys.simulate(4, 2000, 21).unwrap();
        let d = 2;
        let (mut z2, mut count, mut mse_oracle, mut mse_hold) = (0.0, 0usize, 0.0, 0.0);
        for i in 0..4 {
            let f = sys.oracle_forecast(&tr, i).unwrap();
            assert_eq!(f.mean.len(), 2000 * d);
            for t in 50..2000 {
                for k in 0..d {
                    let y = tr.observation(i, t + 1)[k] as f64;
                    let e = y - f.mean[t * d + k];
                    z2 += e * e / f.var[t * d + k];
                    count += 1;
                    mse_oracle += e * e;
                    mse_hold += (y - tr.observation(i, t)[k] as f64).powi(2);
                }
            }
            assert!(f.nll.is_finite());
        }
        // Standardised errors have unit variance (calibration); 15 600 samples, std of the
        // estimate ≈ √(2/15600) ≈ 0.011.
        let z2 = z2 / count as f64;
        assert!((z2 - 1.0).abs() < 0.06, "mean z² {z2}");
        assert!(
            mse_oracle < 0.5 * mse_hold,
            "oracle {mse_oracle} vs persistence {mse_hold}"
        );
    }

    #[test]
    fn wrong_modes_forecast_worse() {
        // Ground truth matters: a filter told the wrong modes has a higher NLL.
        let sys = SwitchingLdsParams::default().check().unwrap();
        let mut tr = sys.simulate(1, 3000, 4).unwrap();
        let right = sys.oracle_forecast(&tr, 0).unwrap().nll;
        for c in &mut tr.conditions {
            *c = (*c + 1.0) % 3.0;
        }
        let wrong = sys.oracle_forecast(&tr, 0).unwrap().nll;
        assert!(wrong > right + 0.1, "right {right} wrong {wrong}");
    }

    #[test]
    fn foreign_trajectories_are_rejected() {
        let sys = SwitchingLdsParams::default().check().unwrap();
        let maze = crate::Maze2dParams::default().check().unwrap();
        let tr = maze.simulate(1, 10, 0).unwrap();
        assert!(sys.oracle_forecast(&tr, 0).is_err());
        let own = sys.simulate(1, 10, 0).unwrap();
        assert!(sys.oracle_forecast(&own, 1).is_err());
    }
}
