//! Properties every built-in simulator shares: seeded determinism, shapes, finiteness, a
//! documented rate and a hidden condition that actually changes, and conversion to a dataset.

use mts3_sim::{SIMULATORS, SimError, by_name, preset};

const N: usize = 3;
const STEPS: usize = 1500;

#[test]
fn same_seed_same_numbers_other_seed_other_numbers() {
    for name in SIMULATORS {
        let sim = by_name(name).unwrap();
        let a = sim.simulate(N, STEPS, 17).unwrap();
        let b = sim.simulate(N, STEPS, 17).unwrap();
        assert_eq!(a, b, "{name} is not deterministic");
        let c = sim.simulate(N, STEPS, 18).unwrap();
        assert_ne!(a.observations, c.observations, "{name} ignores its seed");
        // Trajectory i has its own stream: drawing fewer trajectories does not change it.
        let d = sim.simulate(1, STEPS, 17).unwrap();
        assert_eq!(
            d.observations_of(0),
            a.observations_of(0),
            "{name}: streams overlap"
        );
        // Trajectories differ from each other.
        assert_ne!(
            a.observations_of(0),
            a.observations_of(1),
            "{name}: identical trajectories"
        );
    }
}

#[test]
fn shapes_finiteness_and_slow_hidden_condition() {
    for name in SIMULATORS {
        let sim = by_name(name).unwrap();
        let spec = sim.spec();
        assert_eq!(spec.name, name);
        assert!(spec.rate_hz > 0.0 && spec.substeps >= 1);
        assert!(spec.obs_dim() > 0 && spec.act_dim() > 0 && spec.cond_dim() > 0);
        let tr = sim.simulate(N, STEPS, 5).unwrap();
        assert_eq!(tr.observations.len(), N * (STEPS + 1) * spec.obs_dim());
        assert_eq!(tr.actions.len(), N * STEPS * spec.act_dim());
        assert_eq!(tr.conditions.len(), N * (STEPS + 1) * spec.cond_dim());
        for buf in [&tr.observations, &tr.actions, &tr.conditions] {
            assert!(
                buf.iter().all(|v| v.is_finite()),
                "{name}: non-finite output"
            );
        }
        // The hidden condition changes somewhere in the batch (within a trajectory or across
        // trajectories), and it is not white noise: successive steps are close.
        let c0: Vec<f32> = (0..N)
            .flat_map(|i| (0..=STEPS).map(move |t| (i, t)))
            .map(|(i, t)| tr.condition(i, t)[0])
            .collect();
        let (lo, hi) = c0
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        assert!(hi > lo, "{name}: hidden condition is constant");
        let changes = (0..N)
            .flat_map(|i| (1..=STEPS).map(move |t| (i, t)))
            .filter(|&(i, t)| tr.condition(i, t)[0] != tr.condition(i, t - 1)[0])
            .count();
        let mean_jump = (0..N)
            .flat_map(|i| (1..=STEPS).map(move |t| (i, t)))
            .map(|(i, t)| (tr.condition(i, t)[0] - tr.condition(i, t - 1)[0]).abs())
            .sum::<f32>()
            / (N * STEPS) as f32;
        assert!(
            mean_jump < 0.02 * (hi - lo) || changes < N * STEPS / 100,
            "{name}: condition changes fast (mean jump {mean_jump}, {changes} changes)"
        );
    }
}

#[test]
fn every_simulator_converts_into_a_dataset() {
    for name in SIMULATORS {
        let sim = by_name(name).unwrap();
        let ds = sim.simulate(2, 100, 1).unwrap().to_dataset().unwrap();
        assert_eq!((ds.n_sequences(), ds.seq_len()), (2, 100));
        assert_eq!(ds.obs_dim(), sim.spec().obs_dim());
        assert_eq!(ds.rate_hz(), sim.spec().rate_hz);
        assert!(ds.provenance().contains(name));
    }
}

#[test]
fn presets_and_unknown_names() {
    for name in SIMULATORS {
        let p = preset(name).unwrap();
        assert!(p.trajectories > 0 && p.steps > 0);
    }
    match by_name("cartpole") {
        Err(SimError::UnknownSimulator { name, available }) => {
            assert_eq!(name, "cartpole");
            assert_eq!(available.len(), SIMULATORS.len());
        }
        other => panic!("expected UnknownSimulator, got {other:?}"),
    }
}

#[test]
fn non_finite_or_out_of_range_parameters_are_typed_errors() {
    use mts3_sim::{
        HydraulicArmParams, Maze2dParams, PayloadArmParams, SwitchingLdsParams, WheeledRobotParams,
    };
    let is_invalid = |r: Result<(), SimError>, field: &str| match r {
        Err(SimError::InvalidParameter { name, .. }) => assert_eq!(name, field),
        other => panic!("expected InvalidParameter({field}), got {other:?}"),
    };
    let nan = f64::NAN;
    is_invalid(
        SwitchingLdsParams {
            process_std: nan,
            ..Default::default()
        }
        .check()
        .map(drop),
        "process_std",
    );
    is_invalid(
        Maze2dParams {
            mass: nan,
            ..Default::default()
        }
        .check()
        .map(drop),
        "mass",
    );
    is_invalid(
        Maze2dParams {
            restitution: 1.5,
            ..Default::default()
        }
        .check()
        .map(drop),
        "restitution",
    );
    is_invalid(
        WheeledRobotParams {
            slope: nan,
            ..Default::default()
        }
        .check()
        .map(drop),
        "slope",
    );
    is_invalid(
        WheeledRobotParams {
            substeps: 0,
            ..Default::default()
        }
        .check()
        .map(drop),
        "substeps",
    );
    is_invalid(
        HydraulicArmParams {
            relief: -1.0,
            ..Default::default()
        }
        .check()
        .map(drop),
        "relief",
    );
    is_invalid(
        HydraulicArmParams {
            dead_zone: 1.0,
            ..Default::default()
        }
        .check()
        .map(drop),
        "dead_zone",
    );
    // A step too coarse for the hydraulic resonance is refused rather than diverging.
    is_invalid(
        HydraulicArmParams {
            substeps: 1,
            rate_hz: 20.0,
            ..Default::default()
        }
        .check()
        .map(drop),
        "substeps",
    );
    is_invalid(
        PayloadArmParams {
            torque_noise: nan,
            ..Default::default()
        }
        .check()
        .map(drop),
        "torque_noise",
    );
    for name in SIMULATORS {
        let sim = by_name(name).unwrap();
        assert!(matches!(
            sim.simulate(0, 10, 0),
            Err(SimError::EmptyRequest { .. })
        ));
        assert!(matches!(
            sim.simulate(2, 0, 0),
            Err(SimError::EmptyRequest { .. })
        ));
    }
}
