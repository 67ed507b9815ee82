//! Model-predictive control on the built-in tasks (`mts3_sim::tasks`): episodes run in closed
//! loop by a [`Controller`] — a planner on a trained model, the same planner on the true
//! simulator (the upper bound), doing nothing, or acting at random — scored by success rate,
//! cost and the latency of a control step (`mts3 control`, docs/planning.md).
//!
//! Every controller replans at the start of each window of `window` steps (the MTS3 model's top
//! window: its slow scale summarises a window's actions, so a window is committed whole) over
//! `horizon` steps, and commits the plan's first window; the planner is warm-started from the
//! shifted plan.

use std::time::Instant;

use mts3_plan::{
    BatchCost, Bounds, Budget, Cem, CemConfig, Mppi, MppiConfig, Predictions, Rollout,
};
use mts3_sim::{Env, Task};

use crate::error::{Error, Result};
use crate::filter::Filter;
use crate::model::Model;
use crate::rollouts::{FilterRollout, Rollouts};

/// Which planner, and its size.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerSettings {
    /// `cem` or `mppi`.
    pub kind: PlannerKind,
    /// Candidates per iteration.
    pub candidates: usize,
    /// Iterations per control step.
    pub iterations: usize,
    /// The seed of the planner's draws.
    pub seed: u64,
}

/// The two planners of `mts3-plan`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlannerKind {
    /// The cross-entropy method.
    Cem,
    /// MPPI.
    Mppi,
}

impl Default for PlannerSettings {
    fn default() -> Self {
        Self {
            kind: PlannerKind::Cem,
            candidates: 200,
            iterations: 4,
            seed: 0,
        }
    }
}

/// A planner of either kind.
#[derive(Debug)]
enum Planner {
    Cem(Cem),
    Mppi(Mppi),
}

impl Planner {
    fn new(s: &PlannerSettings, horizon: usize, bounds: Bounds) -> Result<Self> {
        let err = |e: mts3_plan::Error| Error::Usage(e.to_string());
        Ok(match s.kind {
            PlannerKind::Cem => Self::Cem(
                Cem::new(
                    CemConfig {
                        horizon,
                        candidates: s.candidates,
                        elites: (s.candidates / 10).max(1),
                        seed: s.seed,
                        ..CemConfig::default()
                    },
                    bounds,
                )
                .map_err(err)?,
            ),
            PlannerKind::Mppi => Self::Mppi(
                Mppi::new(
                    MppiConfig {
                        horizon,
                        candidates: s.candidates,
                        seed: s.seed,
                        ..MppiConfig::default()
                    },
                    bounds,
                )
                .map_err(err)?,
            ),
        })
    }

    /// One control step: the plan's actions into `out`.
    fn plan(
        &mut self,
        model: &mut dyn Rollout,
        cost: &mut dyn BatchCost,
        iterations: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let budget = Budget::iterations(iterations);
        let p = match self {
            Self::Cem(c) => c.plan_batch(model, cost, budget),
            Self::Mppi(m) => m.plan_batch(model, cost, budget),
        }
        .map_err(|e| Error::Usage(e.to_string()))?;
        out.clear();
        out.extend_from_slice(p.actions);
        Ok(())
    }

    fn shift(&mut self, n: usize) {
        match self {
            Self::Cem(c) => c.shift(n),
            Self::Mppi(m) => m.shift(n),
        }
    }
}

/// The task's cost of predicted observations, summed over each candidate's steps.
struct TaskCost<'a> {
    env: &'a Env,
    obs_dim: usize,
    act_dim: usize,
}

impl BatchCost for TaskCost<'_> {
    fn costs(
        &mut self,
        p: &Predictions<'_>,
        plans: &[f32],
        horizon: usize,
        costs: &mut [f32],
    ) -> mts3_plan::Result<()> {
        let (s, d, a) = (p.steps, self.obs_dim, self.act_dim);
        let first = s - horizon;
        for (c, total) in costs.iter_mut().enumerate() {
            *total = (0..s)
                .map(|t| {
                    let obs = &p.mean[(c * s + t) * d..(c * s + t + 1) * d];
                    let act = (t >= first).then(|| {
                        &plans[(c * horizon + t - first) * a..(c * horizon + t - first + 1) * a]
                    });
                    self.env.cost(obs, act)
                })
                .sum();
        }
        Ok(())
    }
}

/// The true simulator as a planner's model: each candidate run on a copy of the episode's
/// state (variance 0): the upper bound of planning with a model.
struct SimRollout<'a> {
    env: &'a Env,
    obs_dim: usize,
    act_dim: usize,
    mean: Vec<f32>,
    var: Vec<f32>,
}

impl Rollout for SimRollout<'_> {
    fn act_dim(&self) -> usize {
        self.act_dim
    }
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn rollout(&mut self, plans: &[f32], horizon: usize) -> mts3_plan::Result<Predictions<'_>> {
        let (d, a) = (self.obs_dim, self.act_dim);
        let k = plans.len() / (horizon * a);
        self.mean.resize(k * horizon * d, 0.0);
        self.var.clear();
        self.var.resize(k * horizon * d, 0.0);
        for (c, plan) in plans.chunks_exact(horizon * a).enumerate() {
            let mut e = self.env.clone();
            for (t, act) in plan.chunks_exact(a).enumerate() {
                e.step(act);
                e.observe(&mut self.mean[(c * horizon + t) * d..(c * horizon + t + 1) * d]);
            }
        }
        Ok(Predictions {
            steps: horizon,
            mean: &self.mean,
            var: &self.var,
            diverged: None,
        })
    }
}

/// Any trained model as a planner's model through batch prediction: the context (the episode's
/// last `context` observations and actions) and each candidate's actions, one `Model::predict`
/// of `K` sequences. For the kinds without a streaming filter (the GRU, the LSTM, …).
struct BatchRollout<'a> {
    model: &'a Model,
    obs: &'a [f32],
    act: &'a [f32],
    ctx: Vec<f32>,
    acts: Vec<f32>,
    mean: Vec<f32>,
    var: Vec<f32>,
    diverged: Vec<Option<usize>>,
}

impl Rollout for BatchRollout<'_> {
    fn act_dim(&self) -> usize {
        self.model.act_dim()
    }
    fn obs_dim(&self) -> usize {
        self.model.obs_dim()
    }
    fn rollout(&mut self, plans: &[f32], horizon: usize) -> mts3_plan::Result<Predictions<'_>> {
        let (d, a) = (self.model.obs_dim(), self.model.act_dim());
        let k = plans.len() / (horizon * a);
        self.ctx.clear();
        self.acts.clear();
        for plan in plans.chunks_exact(horizon * a) {
            self.ctx.extend_from_slice(self.obs);
            self.acts.extend_from_slice(self.act);
            self.acts.extend_from_slice(plan);
        }
        let f = self
            .model
            .predict(&self.ctx, &self.acts, k)
            .map_err(|e| mts3_plan::Error::Model(e.to_string()))?;
        // The context's C observations come with the C − 1 actions between them, so the
        // forecast's row j predicts the observation after the candidate's action j.
        let rows = f.layout.steps();
        let skip = rows - horizon;
        self.mean.resize(k * horizon * d, 0.0);
        self.var.resize(k * horizon * d, 0.0);
        for cand in 0..k {
            for t in 0..horizon {
                for ch in 0..d {
                    let src = ((skip + t) * k + cand) * d + ch;
                    self.mean[(cand * horizon + t) * d + ch] = f.mean[src];
                    self.var[(cand * horizon + t) * d + ch] = f.var[src];
                }
            }
        }
        self.diverged.clear();
        self.diverged.resize(k, None);
        for dv in &f.diverged {
            if let Some(slot) = self.diverged.get_mut(dv.sequence) {
                *slot = Some(dv.step.saturating_sub(skip));
            }
        }
        Ok(Predictions {
            steps: horizon,
            mean: &self.mean,
            var: &self.var,
            diverged: Some(&self.diverged),
        })
    }
}

/// Who acts in an episode.
#[derive(Debug)]
pub enum Controller<'a> {
    /// A planner on a trained model (an MTS3 model through its filter's branched rollouts, any
    /// other kind through batch prediction of its context).
    Model {
        /// The label in the tables.
        label: String,
        /// The model.
        model: &'a Model,
    },
    /// The same planner on the true simulator.
    TrueModel,
    /// The bounds' middle at every step.
    DoNothing,
    /// Uniform in the bounds, seeded.
    Random,
}

impl Controller<'_> {
    /// The label in the tables.
    pub fn label(&self) -> String {
        match self {
            Self::Model { label, .. } => label.clone(),
            Self::TrueModel => "planner on the true simulator".into(),
            Self::DoNothing => "do nothing".into(),
            Self::Random => "random actions".into(),
        }
    }
}

/// One episode's outcome.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Episode {
    /// Whether an observation met the goal.
    pub success: bool,
    /// The first step that met it.
    pub success_step: Option<usize>,
    /// The task's cost summed over the episode's steps.
    pub cost: f64,
    /// Seconds of each control step's planning.
    pub plan_s: Vec<f64>,
    /// The observations, `(steps + 1) × D`.
    pub observations: Vec<f32>,
    /// The goal.
    pub goal: [f32; 2],
}

/// A controller's episodes.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ControlReport {
    /// The controller's label.
    pub label: String,
    /// The episodes.
    pub episodes: Vec<Episode>,
}

impl ControlReport {
    /// Episodes that succeeded, as a fraction.
    pub fn success_rate(&self) -> f64 {
        let n = self.episodes.len().max(1) as f64;
        self.episodes.iter().filter(|e| e.success).count() as f64 / n
    }

    /// The mean episode cost.
    pub fn mean_cost(&self) -> f64 {
        let n = self.episodes.len().max(1) as f64;
        self.episodes.iter().map(|e| e.cost).sum::<f64>() / n
    }

    /// Quantile `q` of the control-step latency over every episode, in seconds (0 without
    /// planning).
    pub fn latency(&self, q: f64) -> f64 {
        let mut all: Vec<f64> = self
            .episodes
            .iter()
            .flat_map(|e| e.plan_s.clone())
            .collect();
        if all.is_empty() {
            return 0.0;
        }
        all.sort_by(f64::total_cmp);
        all[((all.len() as f64 * q) as usize).min(all.len() - 1)]
    }
}

/// The closed-loop settings.
#[derive(Debug, Clone)]
pub struct ControlSettings {
    /// Steps per window: the planners replan at every window start and commit a window.
    pub window: usize,
    /// Planned steps (a multiple of `window`).
    pub horizon: usize,
    /// Observed steps a batch-predicting model is given as context (at most what the episode
    /// has seen).
    pub context: usize,
    /// Episodes per controller.
    pub episodes: usize,
    /// The episodes' seed.
    pub seed: u64,
    /// The planner.
    pub planner: PlannerSettings,
    /// Rollout threads of an MTS3 model.
    pub threads: usize,
}

/// Runs `settings.episodes` episodes of `task` with `controller`.
///
/// # Errors
/// [`Error::Usage`] for a model whose channels do not fit the task, a horizon that is no
/// multiple of the window; the model's errors.
pub fn run_episodes(
    task: &Task,
    controller: &Controller<'_>,
    settings: &ControlSettings,
) -> Result<ControlReport> {
    let spec = task.spec();
    let (d, a) = (spec.obs_dim(), spec.act_dim());
    if let Controller::Model { model, label } = controller
        && (model.obs_dim() != d || model.act_dim() != a)
    {
        return Err(Error::Usage(format!(
            "{label}: a model of {} observation and {} action channels cannot control {} ({d} \
             and {a})",
            model.obs_dim(),
            model.act_dim(),
            task.name()
        )));
    }
    let (w, h) = (settings.window, settings.horizon);
    if w == 0 || h == 0 || h % w != 0 {
        return Err(Error::Usage(format!(
            "control: the horizon ({h} steps) must be a positive multiple of the window ({w})"
        )));
    }
    let (low, high) = task.bounds();
    let bounds = Bounds::new(&low, &high).map_err(|e| Error::Usage(e.to_string()))?;
    let mut episodes = Vec::with_capacity(settings.episodes);
    for ep in 0..settings.episodes {
        episodes.push(episode(task, controller, settings, &bounds, ep)?);
    }
    Ok(ControlReport {
        label: controller.label(),
        episodes,
    })
}

fn episode(
    task: &Task,
    controller: &Controller<'_>,
    s: &ControlSettings,
    bounds: &Bounds,
    ep: usize,
) -> Result<Episode> {
    use rand::{Rng, SeedableRng};
    let spec = task.spec();
    let (d, a) = (spec.obs_dim(), spec.act_dim());
    let mut env = task.reset(s.seed, ep);
    let mut planner = Planner::new(&s.planner, s.horizon, bounds.clone())?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s.seed ^ ((ep as u64) << 20));
    // An MTS3 model runs its filter along the episode.
    let mut filter: Option<(Filter, Rollouts)> = match controller {
        Controller::Model { model, .. } if model.mts3().is_some() => {
            let f = model.filter()?;
            let r = Rollouts::new(&f, s.threads)?;
            Some((f, r))
        }
        _ => None,
    };
    let mut obs = vec![0.0f32; d];
    let mut history_obs: Vec<f32> = Vec::new();
    let mut history_act: Vec<f32> = Vec::new();
    let mut plan = Vec::new();
    let (mut cost, mut success_step, mut plan_s) = (0.0f64, None, Vec::new());
    let mut observations = Vec::with_capacity((task.steps() + 1) * d);
    env.observe(&mut obs);
    observations.extend_from_slice(&obs);
    for t in 0..task.steps() {
        if t % s.window == 0 {
            let start = Instant::now();
            match controller {
                Controller::DoNothing => {
                    plan.clear();
                    for _ in 0..s.window {
                        plan.extend(bounds.middle());
                    }
                }
                Controller::Random => {
                    plan.clear();
                    for _ in 0..s.window {
                        for (l, h) in bounds.low().iter().zip(bounds.high()) {
                            plan.push(rng.random_range(*l..=*h));
                        }
                    }
                }
                Controller::TrueModel => {
                    let mut m = SimRollout {
                        env: &env,
                        obs_dim: d,
                        act_dim: a,
                        mean: Vec::new(),
                        var: Vec::new(),
                    };
                    let mut c = TaskCost {
                        env: &env,
                        obs_dim: d,
                        act_dim: a,
                    };
                    planner.plan(&mut m, &mut c, s.planner.iterations, &mut plan)?;
                }
                Controller::Model { model, .. } => {
                    let mut c = TaskCost {
                        env: &env,
                        obs_dim: d,
                        act_dim: a,
                    };
                    if let Some((f, r)) = filter.as_mut() {
                        let mut m = FilterRollout {
                            filter: &*f,
                            rollouts: r,
                            observed: Some(&obs),
                        };
                        planner.plan(&mut m, &mut c, s.planner.iterations, &mut plan)?;
                    } else {
                        // The last `context` observations, the actions between them.
                        let n = history_obs.len() / d + 1;
                        let keep = n.min(s.context.max(1));
                        let mut ctx = history_obs[(n - keep) * d..].to_vec();
                        ctx.extend_from_slice(&obs);
                        let acts = &history_act[(n - keep) * a..];
                        let mut m = BatchRollout {
                            model,
                            obs: &ctx,
                            act: acts,
                            ctx: Vec::new(),
                            acts: Vec::new(),
                            mean: Vec::new(),
                            var: Vec::new(),
                            diverged: Vec::new(),
                        };
                        planner.plan(&mut m, &mut c, s.planner.iterations, &mut plan)?;
                    }
                }
            }
            if !matches!(controller, Controller::DoNothing | Controller::Random) {
                plan_s.push(start.elapsed().as_secs_f64());
                plan.truncate(s.window * a);
                planner.shift(s.window);
            }
            if let Some((f, _)) = filter.as_mut() {
                f.push_actions(&plan[..s.window * a])?;
            }
        }
        let act = &plan[(t % s.window) * a..(t % s.window + 1) * a];
        if let Some((f, _)) = filter.as_mut() {
            f.step(Some(&obs))?;
        }
        history_obs.extend_from_slice(&obs);
        history_act.extend_from_slice(act);
        env.step(act);
        env.observe(&mut obs);
        observations.extend_from_slice(&obs);
        cost += f64::from(env.cost(&obs, Some(act)));
        if success_step.is_none() && env.success(&obs) {
            success_step = Some(t + 1);
        }
    }
    Ok(Episode {
        success: success_step.is_some(),
        success_step,
        cost,
        plan_s,
        observations,
        goal: env.goal(),
    })
}

/// The comparison as a markdown table: success rate, mean cost and control-step latency per
/// controller.
pub fn control_table(task: &Task, settings: &ControlSettings, reports: &[ControlReport]) -> String {
    let p = &settings.planner;
    let mut md = format!(
        "## {}: model-predictive control, {} episodes\n\n{} with {} candidates × {} \
         iterations over {} steps, replanned every {} steps (a window), {} rollout thread(s), \
         episodes seeded {}\n\n| controller | success | mean cost | control step p50 | p99 |\n\
         |---|---:|---:|---:|---:|\n",
        task.name(),
        settings.episodes,
        match p.kind {
            PlannerKind::Cem => "CEM",
            PlannerKind::Mppi => "MPPI",
        },
        p.candidates,
        p.iterations,
        settings.horizon,
        settings.window,
        settings.threads,
        settings.seed
    );
    for r in reports {
        let ms = |q: f64| {
            if r.episodes.iter().all(|e| e.plan_s.is_empty()) {
                "–".to_string()
            } else {
                format!("{:.1} ms", 1e3 * r.latency(q))
            }
        };
        md.push_str(&format!(
            "| {} | {:.0} % | {:.1} | {} | {} |\n",
            r.label,
            100.0 * r.success_rate(),
            r.mean_cost(),
            ms(0.5),
            ms(0.99)
        ));
    }
    md
}
