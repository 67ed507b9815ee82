//! Filters a simulated constant-velocity system with the factorized belief algebra and checks it
//! against a dense Kalman filter.
//!
//! Three independent axes, position observed with noise, velocity hidden: latent `u` = position,
//! `l` = velocity, `A = [[I, Δt I], [0, I]]`. Such an `A` has diagonal blocks, so the factorized
//! propagation is exact here and the factorized filter must equal the dense Kalman filter on the
//! full 6 × 6 covariance. 40 % of the observations are missing at random, and one stretch of
//! 200 steps is missing entirely (the filter then predicts open loop).
//!
//! Run: `cargo run --release -p mts3-belief --example filter`

use std::time::Instant;

use faer::Mat;
use faer::linalg::solvers::DenseSolveCore;
use mts3_belief::{Belief, FactorizedTransition, observation_update, task_conditional_predict};

const M: usize = 3;
const STEPS: usize = 2000;
const DT: f64 = 0.01;
const OBS_STD: f64 = 0.05;
const ACCEL_STD: f64 = 2.0;

/// SplitMix64 and Box–Muller: a seeded source for the simulation.
struct Rng(u64);
impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.unit().max(1e-300), self.unit());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

type AnyResult<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> AnyResult<()> {
    let sim = simulate(&mut Rng(2023));
    let (fact_means, per_step) = factorized_filter(&sim)?;
    let cmp = dense_kalman(&sim, &fact_means);
    println!(
        "constant-velocity system, {M} axes, {STEPS} steps, 40 % + 200 consecutive steps missing"
    );
    println!(
        "  position RMSE on observed steps: raw observations {:.4}, filter {:.4}",
        cmp.rmse_obs, cmp.rmse_filter
    );
    println!(
        "  position RMSE of the filter's open-loop prediction over the 200-step gap: {:.4}",
        cmp.rmse_gap
    );
    println!(
        "  largest |factorized − dense Kalman| mean difference:    {:.2e}",
        cmp.max_gap
    );
    println!(
        "  factorized filter: {:.0} ns per step (update + predict, f32)",
        per_step * 1e9
    );
    if cmp.max_gap > 1e-3 {
        return Err(format!(
            "factorized filter departs from the dense Kalman filter by {}",
            cmp.max_gap
        )
        .into());
    }
    Ok(())
}

/// The simulated system: true states, which steps are observed, and the noisy positions.
struct Simulation {
    truth: Vec<[f64; 2 * M]>,
    observed: Vec<bool>,
    obs: Vec<[f64; M]>,
}

/// Simulates: velocity is a random walk, position integrates it; 40 % of the steps and the
/// stretch 1000..1200 unobserved.
fn simulate(rng: &mut Rng) -> Simulation {
    let mut truth = vec![[0.0f64; 2 * M]; STEPS];
    let mut state = [0.0f64; 2 * M];
    for z in truth.iter_mut() {
        for i in 0..M {
            state[M + i] += ACCEL_STD * DT * rng.normal();
            state[i] += DT * state[M + i];
        }
        *z = state;
    }
    let observed: Vec<bool> = (0..STEPS)
        .map(|t| !(1000..1200).contains(&t) && rng.unit() > 0.4)
        .collect();
    let obs: Vec<[f64; M]> = truth
        .iter()
        .map(|z| std::array::from_fn(|i| z[i] + OBS_STD * rng.normal()))
        .collect();
    Simulation {
        truth,
        observed,
        obs,
    }
}

/// Process noise `[u | l]`: (almost) none on the position, the random walk's on the velocity.
fn process_noise() -> Vec<f32> {
    let q_vel = (ACCEL_STD * DT).powi(2);
    (0..2 * M)
        .map(|i| if i < M { 1e-12 } else { q_vel as f32 })
        .collect()
}

/// The factorized filter (f32, the hot-path precision): every step's posterior mean, and the
/// time per step in seconds.
fn factorized_filter(sim: &Simulation) -> AnyResult<(Vec<Vec<f32>>, f64)> {
    let mut a = vec![0.0f32; 4 * M * M];
    for i in 0..M {
        a[i * 2 * M + i] = 1.0;
        a[i * 2 * M + M + i] = DT as f32;
        a[(M + i) * 2 * M + M + i] = 1.0;
    }
    let a = FactorizedTransition::new(&a, M)?;
    let no_task = FactorizedTransition::<f32>::block_scaled(M, [0.0; 4])?;
    let task = Belief::<f32>::isotropic(1, M, 0.0, 1.0, 0.0)?;
    let noise = process_noise();
    let control = vec![0.0f32; 2 * M];
    let obs_var = vec![(OBS_STD * OBS_STD) as f32; M];
    let mut prior = Belief::<f32>::isotropic(1, M, 0.0, 10.0, 0.0)?;
    let mut post = Belief::zeros(prior.shape());
    let mut fact_means = Vec::with_capacity(STEPS);
    let start = Instant::now();
    for t in 0..STEPS {
        let w: [f32; M] = std::array::from_fn(|i| sim.obs[t][i] as f32);
        observation_update(
            prior.view(),
            &w,
            &obs_var,
            Some(&[sim.observed[t]]),
            post.view_mut(),
        )?;
        fact_means.push(post.mean().to_vec());
        task_conditional_predict(
            post.view(),
            &control,
            task.view(),
            &noise,
            &a,
            &no_task,
            prior.view_mut(),
        )?;
    }
    let per_step = start.elapsed().as_secs_f64() / STEPS as f64;
    post.view().validate()?;
    Ok((fact_means, per_step))
}

/// The factorized filter against the dense one, and both against the truth.
struct Comparison {
    max_gap: f64,
    rmse_filter: f64,
    rmse_obs: f64,
    rmse_gap: f64,
}

/// Runs the dense Kalman filter on the full 2M × 2M covariance (f64) and compares its means
/// with the factorized filter's `fact_means`.
fn dense_kalman(sim: &Simulation, fact_means: &[Vec<f32>]) -> Comparison {
    let (truth, observed, obs) = (&sim.truth, &sim.observed, &sim.obs);
    let noise = process_noise();
    let n = 2 * M;
    let a_d = Mat::<f64>::from_fn(n, n, |i, j| {
        if i == j {
            1.0
        } else if j == i + M && i < M {
            DT
        } else {
            0.0
        }
    });
    let q_d = Mat::<f64>::from_fn(n, n, |i, j| if i == j { f64::from(noise[i]) } else { 0.0 });
    let h = Mat::<f64>::from_fn(M, n, |i, j| if i == j { 1.0 } else { 0.0 });
    let r = Mat::<f64>::from_fn(M, M, |i, j| if i == j { OBS_STD * OBS_STD } else { 0.0 });
    let mut mu = Mat::<f64>::zeros(n, 1);
    let mut sigma = Mat::<f64>::from_fn(n, n, |i, j| if i == j { 10.0 } else { 0.0 });
    let mut max_gap = 0.0f64;
    // Squared position errors: filter on observed steps, raw observations, filter in the gap.
    let (mut se_filter, mut se_obs, mut n_obs) = (0.0, 0.0, 0usize);
    let (mut se_gap, mut n_gap) = (0.0, 0usize);
    for t in 0..STEPS {
        if observed[t] {
            let y = Mat::<f64>::from_fn(M, 1, |i, _| obs[t][i]);
            let s = &h * &sigma * h.transpose() + &r;
            let k = &sigma * h.transpose() * s.as_ref().partial_piv_lu().inverse();
            mu = &mu + &k * (&y - &h * &mu);
            sigma = &sigma - &k * &h * &sigma;
        }
        for i in 0..n {
            max_gap = max_gap.max((mu[(i, 0)] - f64::from(fact_means[t][i])).abs());
        }
        for i in 0..M {
            let err = (f64::from(fact_means[t][i]) - truth[t][i]).powi(2);
            if observed[t] {
                se_filter += err;
                se_obs += (obs[t][i] - truth[t][i]).powi(2);
                n_obs += 1;
            } else if (1000..1200).contains(&t) {
                se_gap += err;
                n_gap += 1;
            }
        }
        mu = &a_d * &mu;
        sigma = &a_d * &sigma * a_d.transpose() + &q_d;
    }
    Comparison {
        max_gap,
        rmse_filter: (se_filter / n_obs as f64).sqrt(),
        rmse_obs: (se_obs / n_obs as f64).sqrt(),
        rmse_gap: (se_gap / n_gap as f64).sqrt(),
    }
}
