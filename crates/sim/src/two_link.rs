//! Rigid-body dynamics of a planar two-link arm in a vertical plane with a tip payload.
//!
//! `M(q) q̈ + c(q, q̇) + g(q) = τ − D q̇` (Spong, Hutchinson & Vidyasagar, *Robot Modeling and
//! Control*, §7.4.2 (2nd ed.: §6.4)), links as uniform rods (centre of mass at mid-length, inertia
//! `m l²/12`), a point payload at the tip of link 2 folded into link 2's mass, centre of mass and
//! inertia. Angles: `q1` of link 1 from the horizontal, `q2` of link 2 relative to link 1,
//! counter-clockwise positive, gravity along −y.

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.81;

/// Geometry and masses of the two links.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoLink {
    /// Link masses, kg.
    pub mass: [f64; 2],
    /// Link lengths, m.
    pub length: [f64; 2],
    /// Viscous joint damping, N·m·s/rad.
    pub damping: [f64; 2],
}

/// Link-2 parameters with the payload folded in: mass, centre-of-mass distance, inertia.
#[derive(Debug, Clone, Copy)]
struct Lumped {
    m2: f64,
    lc2: f64,
    i2: f64,
}

impl TwoLink {
    fn lumped(&self, payload: f64) -> Lumped {
        let (m, l) = (self.mass[1], self.length[1]);
        let m2 = m + payload;
        let lc2 = (m * 0.5 * l + payload * l) / m2;
        let i2 = m * l * l / 12.0 + m * (0.5 * l - lc2).powi(2) + payload * (l - lc2).powi(2);
        Lumped { m2, lc2, i2 }
    }

    /// Mass matrix `M(q)` as `[M11, M12, M22]`.
    pub fn mass_matrix(&self, q2: f64, payload: f64) -> [f64; 3] {
        let Lumped { m2, lc2, i2 } = self.lumped(payload);
        let (m1, l1) = (self.mass[0], self.length[0]);
        let (lc1, i1) = (0.5 * l1, m1 * l1 * l1 / 12.0);
        let c = q2.cos();
        let m11 = m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c) + i1 + i2;
        let m12 = m2 * (lc2 * lc2 + l1 * lc2 * c) + i2;
        let m22 = m2 * lc2 * lc2 + i2;
        [m11, m12, m22]
    }

    /// Coriolis/centrifugal plus gravity torques `c(q, q̇) + g(q)`.
    pub fn bias(&self, q: [f64; 2], qd: [f64; 2], payload: f64) -> [f64; 2] {
        let Lumped { m2, lc2, .. } = self.lumped(payload);
        let (m1, l1) = (self.mass[0], self.length[0]);
        let h = m2 * l1 * lc2 * q[1].sin();
        let c1 = -h * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]);
        let c2 = h * qd[0] * qd[0];
        let g12 = m2 * lc2 * GRAVITY * (q[0] + q[1]).cos();
        let g1 = (m1 * 0.5 * l1 + m2 * l1) * GRAVITY * q[0].cos() + g12;
        [c1 + g1, c2 + g12]
    }

    /// Gravity torques `g(q)` alone.
    pub fn gravity(&self, q: [f64; 2], payload: f64) -> [f64; 2] {
        self.bias(q, [0.0, 0.0], payload)
    }

    /// Joint accelerations `q̈ = M⁻¹ (τ − D q̇ − c − g)`.
    pub fn acceleration(&self, q: [f64; 2], qd: [f64; 2], tau: [f64; 2], payload: f64) -> [f64; 2] {
        let [a, b, d] = self.mass_matrix(q[1], payload);
        let bias = self.bias(q, qd, payload);
        let r0 = tau[0] - self.damping[0] * qd[0] - bias[0];
        let r1 = tau[1] - self.damping[1] * qd[1] - bias[1];
        let det = a * d - b * b;
        [(d * r0 - b * r1) / det, (a * r1 - b * r0) / det]
    }

    /// Joint accelerations with some joints held by their end stops: a locked joint has
    /// `q̈ = 0`, its stop supplies whatever constraint torque that takes, and the free joint
    /// moves under its own row of the equations of motion, `M_ii q̈_i = r_i`.
    pub fn acceleration_locked(
        &self,
        q: [f64; 2],
        qd: [f64; 2],
        tau: [f64; 2],
        payload: f64,
        locked: [bool; 2],
    ) -> [f64; 2] {
        match locked {
            [false, false] => self.acceleration(q, qd, tau, payload),
            [true, true] => [0.0, 0.0],
            _ => {
                let [a, _, d] = self.mass_matrix(q[1], payload);
                let bias = self.bias(q, qd, payload);
                let i = if locked[0] { 1 } else { 0 };
                let mut acc = [0.0; 2];
                acc[i] = (tau[i] - self.damping[i] * qd[i] - bias[i]) / if i == 0 { a } else { d };
                acc
            }
        }
    }

    /// Kinetic plus potential energy (potential zero with both links horizontal at the base height).
    pub fn energy(&self, q: [f64; 2], qd: [f64; 2], payload: f64) -> f64 {
        let [a, b, d] = self.mass_matrix(q[1], payload);
        let kinetic = 0.5 * (a * qd[0] * qd[0] + 2.0 * b * qd[0] * qd[1] + d * qd[1] * qd[1]);
        let Lumped { m2, lc2, .. } = self.lumped(payload);
        let (m1, l1) = (self.mass[0], self.length[0]);
        let potential =
            GRAVITY * ((m1 * 0.5 * l1 + m2 * l1) * q[0].sin() + m2 * lc2 * (q[0] + q[1]).sin());
        kinetic + potential
    }

    /// Cartesian tip position.
    pub fn tip(&self, q: [f64; 2]) -> [f64; 2] {
        let [l1, l2] = self.length;
        [
            l1 * q[0].cos() + l2 * (q[0] + q[1]).cos(),
            l1 * q[0].sin() + l2 * (q[0] + q[1]).sin(),
        ]
    }

    /// One classical Runge–Kutta 4 step of length `h` under constant torque `tau`.
    pub fn rk4(&self, q: &mut [f64; 2], qd: &mut [f64; 2], tau: [f64; 2], payload: f64, h: f64) {
        let f = |q: [f64; 2], qd: [f64; 2]| (qd, self.acceleration(q, qd, tau, payload));
        let add = |x: [f64; 2], k: [f64; 2], s: f64| [x[0] + s * k[0], x[1] + s * k[1]];
        let (k1q, k1v) = f(*q, *qd);
        let (k2q, k2v) = f(add(*q, k1q, 0.5 * h), add(*qd, k1v, 0.5 * h));
        let (k3q, k3v) = f(add(*q, k2q, 0.5 * h), add(*qd, k2v, 0.5 * h));
        let (k4q, k4v) = f(add(*q, k3q, h), add(*qd, k3v, h));
        for i in 0..2 {
            q[i] += h / 6.0 * (k1q[i] + 2.0 * k2q[i] + 2.0 * k3q[i] + k4q[i]);
            qd[i] += h / 6.0 * (k1v[i] + 2.0 * k2v[i] + 2.0 * k3v[i] + k4v[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm(damping: f64) -> TwoLink {
        TwoLink {
            mass: [3.0, 2.0],
            length: [0.4, 0.35],
            damping: [damping; 2],
        }
    }

    /// Lagrangian mechanics check: the energy is conserved without damping, so the Coriolis
    /// and gravity terms are consistent with the mass matrix and potential.
    #[test]
    fn energy_is_conserved_without_damping() {
        let a = arm(0.0);
        let (mut q, mut qd) = ([0.3, 1.2], [2.0, -3.0]);
        let e0 = a.energy(q, qd, 1.5);
        for _ in 0..10_000 {
            a.rk4(&mut q, &mut qd, [0.0, 0.0], 1.5, 1e-3);
        }
        let e1 = a.energy(q, qd, 1.5);
        assert!((e1 - e0).abs() < 1e-6 * e0.abs().max(1.0), "{e0} -> {e1}");
    }

    #[test]
    fn energy_decays_with_damping_and_no_torque() {
        let a = arm(1.0);
        let (mut q, mut qd) = ([0.3, 1.2], [2.0, -3.0]);
        let e0 = a.energy(q, qd, 0.7);
        let mut e = e0;
        for _ in 0..30_000 {
            a.rk4(&mut q, &mut qd, [0.0, 0.0], 0.7, 1e-3);
            let e1 = a.energy(q, qd, 0.7);
            assert!(e1 <= e + 1e-9, "{e} -> {e1}");
            e = e1;
        }
        // Settles at the minimum of the potential, hanging down (q1 = −π/2, q2 = 0).
        let e_min = a.energy([-std::f64::consts::FRAC_PI_2, 0.0], [0.0, 0.0], 0.7);
        assert!(e - e_min < 1e-3 * (e0 - e_min), "{e} vs minimum {e_min}");
    }

    /// Gravity is the gradient of the potential (central differences, f64).
    #[test]
    fn gravity_is_the_potential_gradient() {
        let a = arm(0.0);
        for &(q1, q2, p) in &[(0.1, 0.2, 0.0), (-1.0, 2.0, 1.0), (2.5, -0.7, 3.0)] {
            let g = a.gravity([q1, q2], p);
            let eps = 1e-6;
            let v = |x: f64, y: f64| a.energy([x, y], [0.0, 0.0], p);
            let d1 = (v(q1 + eps, q2) - v(q1 - eps, q2)) / (2.0 * eps);
            let d2 = (v(q1, q2 + eps) - v(q1, q2 - eps)) / (2.0 * eps);
            assert!(
                (g[0] - d1).abs() < 1e-6 && (g[1] - d2).abs() < 1e-6,
                "{g:?} vs {d1} {d2}"
            );
        }
    }

    /// Dense reference: `M = Σ_i m_i J_iᵀ J_i + I_i J_ωᵀ J_ω` from the centre-of-mass Jacobians
    /// of the links and the payload.
    fn mass_matrix_from_jacobians(a: &TwoLink, q: [f64; 2], payload: f64) -> [f64; 3] {
        let ([m1, m2], [l1, l2]) = (a.mass, a.length);
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        // Jacobian columns (d/dq1, d/dq2) of a point at distance r along link 2.
        let j2 = |r: f64| [[-l1 * s1 - r * s12, -r * s12], [l1 * c1 + r * c12, r * c12]];
        let mut m = [[0.0; 2]; 2];
        let mut add = |mass: f64, j: [[f64; 2]; 2]| {
            for r in 0..2 {
                for c in 0..2 {
                    m[r][c] += mass * (j[0][r] * j[0][c] + j[1][r] * j[1][c]);
                }
            }
        };
        add(m1, [[-0.5 * l1 * s1, 0.0], [0.5 * l1 * c1, 0.0]]);
        add(m2, j2(0.5 * l2));
        add(payload, j2(l2));
        // Rotational inertia: link 1 turns with q1, link 2 with q1 + q2.
        let (i1, i2) = (m1 * l1 * l1 / 12.0, m2 * l2 * l2 / 12.0);
        [m[0][0] + i1 + i2, m[0][1] + i2, m[1][1] + i2]
    }

    proptest::proptest! {
        #[test]
        fn mass_matrix_matches_the_jacobian_reference(
            q1 in -3.2f64..3.2, q2 in -3.2f64..3.2, payload in 0.0f64..5.0,
        ) {
            let a = arm(0.0);
            let got = a.mass_matrix(q2, payload);
            let want = mass_matrix_from_jacobians(&a, [q1, q2], payload);
            for k in 0..3 {
                proptest::prop_assert!((got[k] - want[k]).abs() < 1e-12, "{got:?} vs {want:?}");
            }
        }

        /// Coriolis/centrifugal torques equal `Σ_jk Γ_ijk q̇_j q̇_k` with the Christoffel symbols
        /// `Γ_ijk = ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i)` from central differences of `M`.
        #[test]
        fn coriolis_matches_christoffel_symbols(
            q1 in -3.2f64..3.2, q2 in -3.2f64..3.2, v1 in -5.0f64..5.0, v2 in -5.0f64..5.0,
            payload in 0.0f64..5.0,
        ) {
            let a = arm(0.0);
            let full = |q2: f64| {
                let [m11, m12, m22] = a.mass_matrix(q2, payload);
                [[m11, m12], [m12, m22]]
            };
            let eps = 1e-6;
            // M depends on q2 only: ∂M/∂q1 = 0.
            let (mp, mm) = (full(q2 + eps), full(q2 - eps));
            let dm = |i: usize, j: usize, k: usize| {
                if k == 1 { (mp[i][j] - mm[i][j]) / (2.0 * eps) } else { 0.0 }
            };
            let v = [v1, v2];
            let c = a.bias([q1, q2], v, payload);
            let g = a.gravity([q1, q2], payload);
            for i in 0..2 {
                let mut want = 0.0;
                for j in 0..2 {
                    for k in 0..2 {
                        want += 0.5 * (dm(i, j, k) + dm(i, k, j) - dm(j, k, i)) * v[j] * v[k];
                    }
                }
                let got = c[i] - g[i];
                proptest::prop_assert!((got - want).abs() < 1e-6 * (1.0 + want.abs()), "{got} vs {want}");
            }
        }
    }

    #[test]
    fn mass_matrix_is_positive_definite() {
        let a = arm(0.0);
        for i in 0..100 {
            let [m11, m12, m22] = a.mass_matrix(i as f64 * 0.1, 2.0);
            assert!(m11 > 0.0 && m11 * m22 - m12 * m12 > 0.0);
        }
    }
}
