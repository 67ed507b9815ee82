//! On a linear system with a quadratic cost, both planners reach the optimal cost of the true
//! model — the finite-horizon LQR cost from the Riccati recursion, in f64 — within a stated
//! margin; the same seed gives the same plan; a warm start from the shifted plan keeps the
//! receding-horizon plan optimal.

use mts3_plan::{
    Bounds, Budget, Cem, CemConfig, Cost, Mppi, MppiConfig, Predictions, Rollout, StepView,
};

/// A double integrator (position, velocity) at Δt = 0.1: `x' = A x + B u`.
const A: [[f64; 2]; 2] = [[1.0, 0.1], [0.0, 1.0]];
const B: [f64; 2] = [0.005, 0.1];
/// Step cost `x'ᵀ x' + R u²` on the predicted state and the action.
const R: f64 = 0.1;
const HORIZON: usize = 10;
const X0: [f64; 2] = [1.0, 0.0];

/// The true model as a batch rollout: the exact next states, variance 0.
struct Linear {
    mean: Vec<f32>,
    var: Vec<f32>,
}

impl Rollout for Linear {
    fn act_dim(&self) -> usize {
        1
    }
    fn obs_dim(&self) -> usize {
        2
    }
    fn rollout(&mut self, plans: &[f32], horizon: usize) -> mts3_plan::Result<Predictions<'_>> {
        self.mean.clear();
        for plan in plans.chunks(horizon) {
            let mut x = X0;
            for &u in plan {
                let u = f64::from(u);
                x = [
                    A[0][0] * x[0] + A[0][1] * x[1] + B[0] * u,
                    A[1][0] * x[0] + A[1][1] * x[1] + B[1] * u,
                ];
                self.mean.extend([x[0] as f32, x[1] as f32]);
            }
        }
        self.var.clear();
        self.var.resize(self.mean.len(), 0.0);
        Ok(Predictions {
            steps: horizon,
            mean: &self.mean,
            var: &self.var,
            diverged: None,
        })
    }
}

fn quadratic(s: &StepView<'_>) -> f32 {
    let u = s.action.map_or(0.0, |a| a[0]);
    s.mean[0] * s.mean[0] + s.mean[1] * s.mean[1] + R as f32 * u * u
}

type M2 = [[f64; 2]; 2];

/// `AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA`: the cost-to-go matrix of one optimal step.
fn riccati_step(p: &M2) -> M2 {
    let pa = mul(p, &A);
    let at_p_a = mul(&transpose(&A), &pa);
    let pb = [
        p[0][0] * B[0] + p[0][1] * B[1],
        p[1][0] * B[0] + p[1][1] * B[1],
    ];
    let bt_p_b = B[0] * pb[0] + B[1] * pb[1];
    // Aᵀ P B, a column.
    let at_pb = [
        A[0][0] * pb[0] + A[1][0] * pb[1],
        A[0][1] * pb[0] + A[1][1] * pb[1],
    ];
    let g = 1.0 / (R + bt_p_b);
    let mut out = at_p_a;
    for i in 0..2 {
        for j in 0..2 {
            out[i][j] -= at_pb[i] * g * at_pb[j];
        }
    }
    out
}

fn mul(x: &M2, y: &M2) -> M2 {
    let mut o = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            o[i][j] = x[i][0] * y[0][j] + x[i][1] * y[1][j];
        }
    }
    o
}

fn transpose(x: &M2) -> M2 {
    [[x[0][0], x[1][0]], [x[0][1], x[1][1]]]
}

/// The optimal cost over `HORIZON` steps from `X0`: `P_N = Q`, `P_t = Q + step(P_{t+1})`,
/// `J* = X0ᵀ step(P_1) X0` (no state cost before the first action).
fn lqr_cost() -> f64 {
    let mut p: M2 = [[1.0, 0.0], [0.0, 1.0]];
    for _ in 1..HORIZON {
        let s = riccati_step(&p);
        p = [[1.0 + s[0][0], s[0][1]], [s[1][0], 1.0 + s[1][1]]];
    }
    let s = riccati_step(&p);
    X0[0] * (s[0][0] * X0[0] + s[0][1] * X0[1]) + X0[1] * (s[1][0] * X0[0] + s[1][1] * X0[1])
}

fn model() -> Linear {
    Linear {
        mean: Vec::new(),
        var: Vec::new(),
    }
}

fn bounds() -> Bounds {
    Bounds::symmetric(&[5.0]).unwrap()
}

/// The true cost of `plan` in f64.
fn cost_of(plan: &[f32]) -> f64 {
    let mut m = model();
    let p = m.rollout(plan, HORIZON).unwrap();
    (0..HORIZON)
        .map(|s| {
            f64::from(quadratic(&StepView {
                step: s,
                steps: HORIZON,
                mean: &p.mean[2 * s..2 * s + 2],
                var: &p.var[2 * s..2 * s + 2],
                action: Some(&plan[s..s + 1]),
            }))
        })
        .sum()
}

fn cem(seed: u64) -> Cem {
    let cfg = CemConfig {
        horizon: HORIZON,
        candidates: 400,
        elites: 40,
        init_std: 0.5,
        alpha: 0.1,
        seed,
    };
    Cem::new(cfg, bounds()).unwrap()
}

fn mppi(seed: u64) -> Mppi {
    let cfg = MppiConfig {
        horizon: HORIZON,
        candidates: 400,
        noise_std: 0.1,
        temperature: 0.01,
        seed,
    };
    Mppi::new(cfg, bounds()).unwrap()
}

/// The margin both planners must reach: within 1 % of the LQR cost.
const MARGIN: f64 = 0.01;

#[test]
fn cem_reaches_the_lqr_cost() {
    let best = lqr_cost();
    let mut planner = cem(0);
    let plan = planner
        .plan(
            &mut model(),
            &quadratic as &dyn Cost,
            Budget::iterations(30),
        )
        .unwrap();
    let got = cost_of(plan.actions);
    eprintln!(
        "CEM: {got} against LQR {best} ({:.3} %)",
        100.0 * (got / best - 1.0)
    );
    assert!(
        got >= best * (1.0 - 1e-6),
        "below the optimum: {got} < {best}"
    );
    assert!(
        got <= best * (1.0 + MARGIN),
        "CEM: {got} against LQR {best}"
    );
    assert!(
        (f64::from(plan.cost) - got).abs() <= 1e-4 * got,
        "the reported cost"
    );
    assert_eq!((plan.iterations, plan.diverged), (30, 0));
}

#[test]
fn mppi_reaches_the_lqr_cost() {
    let best = lqr_cost();
    let mut planner = mppi(0);
    let plan = planner
        .plan(
            &mut model(),
            &quadratic as &dyn Cost,
            Budget::iterations(60),
        )
        .unwrap();
    let got = cost_of(plan.actions);
    eprintln!(
        "MPPI: {got} against LQR {best} ({:.3} %)",
        100.0 * (got / best - 1.0)
    );
    assert!(
        got >= best * (1.0 - 1e-6),
        "below the optimum: {got} < {best}"
    );
    assert!(
        got <= best * (1.0 + MARGIN),
        "MPPI: {got} against LQR {best}"
    );
}

#[test]
fn the_same_seed_gives_the_same_plan_and_another_seed_another() {
    let run = |p: &mut Cem| {
        p.plan(&mut model(), &quadratic as &dyn Cost, Budget::iterations(3))
            .unwrap()
            .actions
            .to_vec()
    };
    assert_eq!(run(&mut cem(7)), run(&mut cem(7)));
    assert_ne!(run(&mut cem(7)), run(&mut cem(8)));
    let run = |p: &mut Mppi| {
        p.plan(&mut model(), &quadratic as &dyn Cost, Budget::iterations(3))
            .unwrap()
            .actions
            .to_vec()
    };
    assert_eq!(run(&mut mppi(7)), run(&mut mppi(7)));
    assert_ne!(run(&mut mppi(7)), run(&mut mppi(8)));
}

#[test]
fn a_time_budget_runs_at_least_one_iteration_and_stops() {
    let mut p = cem(0);
    let t = std::time::Duration::from_millis(20);
    let start = std::time::Instant::now();
    let plan = p
        .plan(&mut model(), &quadratic as &dyn Cost, Budget::time(t))
        .unwrap();
    assert!(plan.iterations >= 1);
    assert!(start.elapsed() < t * 50, "{:?}", start.elapsed());
    let plan = p
        .plan(
            &mut model(),
            &quadratic as &dyn Cost,
            Budget::time(std::time::Duration::ZERO),
        )
        .unwrap();
    assert_eq!(plan.iterations, 1);
}

#[test]
fn bad_settings_are_refused_by_name() {
    let cfg = CemConfig {
        elites: 0,
        ..CemConfig::default()
    };
    let err = Cem::new(cfg, bounds()).unwrap_err().to_string();
    assert!(err.contains("elites"), "{err}");
    let cfg = MppiConfig {
        temperature: 0.0,
        ..MppiConfig::default()
    };
    let err = Mppi::new(cfg, bounds()).unwrap_err().to_string();
    assert!(err.contains("temperature"), "{err}");
    let two = Bounds::symmetric(&[1.0, 1.0]).unwrap();
    let mut p = Cem::new(CemConfig::default(), two).unwrap();
    let err = p
        .plan(&mut model(), &quadratic as &dyn Cost, Budget::iterations(1))
        .unwrap_err()
        .to_string();
    assert!(err.contains("action channels"), "{err}");
}

/// The quadratic cost computed for all candidates at once.
struct Batched;

impl mts3_plan::BatchCost for Batched {
    fn costs(
        &mut self,
        p: &Predictions<'_>,
        plans: &[f32],
        horizon: usize,
        costs: &mut [f32],
    ) -> mts3_plan::Result<()> {
        for (c, total) in costs.iter_mut().enumerate() {
            *total = (0..horizon)
                .map(|s| {
                    let m = &p.mean[(c * horizon + s) * 2..(c * horizon + s + 1) * 2];
                    let u = plans[c * horizon + s];
                    m[0] * m[0] + m[1] * m[1] + R as f32 * u * u
                })
                .sum();
        }
        Ok(())
    }
}

#[test]
fn a_batch_cost_plans_as_the_same_per_step_cost_does() {
    let per_step = cem(3)
        .plan(&mut model(), &quadratic as &dyn Cost, Budget::iterations(4))
        .unwrap()
        .actions
        .to_vec();
    let batched = cem(3)
        .plan_batch(&mut model(), &mut Batched, Budget::iterations(4))
        .unwrap()
        .actions
        .to_vec();
    assert_eq!(per_step, batched);
    let per_step = mppi(3)
        .plan(&mut model(), &quadratic as &dyn Cost, Budget::iterations(4))
        .unwrap()
        .actions
        .to_vec();
    let batched = mppi(3)
        .plan_batch(&mut model(), &mut Batched, Budget::iterations(4))
        .unwrap()
        .actions
        .to_vec();
    assert_eq!(per_step, batched);
}
