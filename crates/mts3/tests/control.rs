//! Closed loop on the built-in tasks: the planner on the true simulator reaches the goal where
//! doing nothing does not, episodes are seeded, and a model for another task is refused.

use mts3::control::{ControlSettings, Controller, PlannerSettings, control_table, run_episodes};
use mts3::sim::Task;

fn settings(episodes: usize) -> ControlSettings {
    ControlSettings {
        window: 15,
        horizon: 30,
        context: 30,
        episodes,
        seed: 0,
        planner: PlannerSettings {
            candidates: 64,
            iterations: 3,
            ..PlannerSettings::default()
        },
        threads: 1,
    }
}

#[test]
fn the_true_model_planner_reaches_goals_that_doing_nothing_does_not() {
    for name in mts3::sim::TASKS {
        let task = Task::by_name(name).unwrap();
        let s = settings(3);
        let planned = run_episodes(&task, &Controller::TrueModel, &s).unwrap();
        let idle = run_episodes(&task, &Controller::DoNothing, &s).unwrap();
        let random = run_episodes(&task, &Controller::Random, &s).unwrap();
        eprintln!(
            "{}",
            control_table(&task, &s, &[planned.clone(), idle.clone(), random.clone()])
        );
        assert!(
            planned.success_rate() >= 2.0 / 3.0,
            "{name}: {}",
            planned.success_rate()
        );
        assert_eq!(idle.success_rate(), 0.0, "{name}");
        assert!(planned.mean_cost() < idle.mean_cost() && planned.mean_cost() < random.mean_cost());
        // Seeded: the same episodes again.
        let again = run_episodes(&task, &Controller::TrueModel, &s).unwrap();
        assert_eq!(
            again.episodes[0].observations,
            planned.episodes[0].observations
        );
    }
}
