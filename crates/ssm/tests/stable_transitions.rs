//! `stable_transitions`: every transition the model holds — at initialisation and after every
//! optimiser step — has spectral radius at most 1, while without it the paper's initial `A`
//! grows (√1.04 per step); and a trained stable model's open loop over a horizon far longer than
//! its training windows stays finite.

use mts3_belief::spectral_radius;
use mts3_data::{Normalizer, SplitFractions};
use mts3_sim::preset;
use mts3_ssm::{ModelConfig, Mts3, StableProjection};
use mts3_train::{TrainConfig, predict, train};

fn data(steps: usize) -> (mts3_data::Dataset, mts3_data::Dataset, mts3_data::Dataset) {
    let p = preset("switching-lds").unwrap();
    let traj = p
        .simulator
        .simulate(12, 1200, 3)
        .unwrap()
        .to_trajectory_set()
        .unwrap();
    let split = traj
        .split_random(
            SplitFractions {
                validation: 0.2,
                test: 0.1,
            },
            1,
        )
        .unwrap();
    let tr = split.train.windows(60, 30).unwrap();
    let va = split.validation.windows(60, 60).unwrap();
    let long = split.test.windows(steps, steps).unwrap();
    let norm = Normalizer::fit(&tr).unwrap();
    (
        norm.normalize(&tr).unwrap(),
        norm.normalize(&va).unwrap(),
        norm.normalize(&long).unwrap(),
    )
}

fn model(stable: bool, obs_dim: usize, act_dim: usize) -> Mts3<f32> {
    model_with(stable, StableProjection::Rescale, obs_dim, act_dim)
}

fn model_with(
    stable: bool,
    projection: StableProjection,
    obs_dim: usize,
    act_dim: usize,
) -> Mts3<f32> {
    let cfg = ModelConfig {
        obs_dim,
        act_dim,
        latent: 4,
        strides: vec![15],
        tbptt: 15,
        encoder_hidden: 16,
        control_hidden: 16,
        abstract_hidden: 16,
        decoder_hidden: 16,
        stable_transitions: stable,
        stable_projection: projection,
        ..ModelConfig::default()
    }
    .check()
    .unwrap();
    Mts3::<f32>::new(cfg, 0).unwrap()
}

/// The radii of `fast.A` and every slow level's `X`.
fn radii(m: &Mts3<f32>) -> Vec<f64> {
    let n = 2 * m.config().latent;
    let store = &m.store;
    store
        .ids()
        .filter(|&id| {
            let name = store.name(id).unwrap();
            name == "fast.A" || name.ends_with(".X")
        })
        .map(|id| spectral_radius(store.value(id).unwrap().as_slice(), n).unwrap())
        .collect()
}

#[test]
fn every_transition_stays_within_radius_one_through_training() {
    let (tr, va, long) = data(1200);
    let (d, a) = (tr.obs_dim(), tr.act_dim());
    let paper = model(false, d, a);
    assert!(
        radii(&paper)
            .iter()
            .all(|&r| (r - 1.04f64.sqrt()).abs() < 1e-5),
        "{:?}",
        radii(&paper)
    );
    let mut stable = model(true, d, a);
    assert_eq!(radii(&stable).len(), 2);
    assert!(
        radii(&stable).iter().all(|&r| r <= 1.0 + 1e-6),
        "{:?}",
        radii(&stable)
    );
    let tc = TrainConfig {
        epochs: 3,
        batch_size: 8,
        ..TrainConfig::default()
    };
    // After every epoch (so after its optimiser steps) the bound holds.
    let mut seen = 0;
    train(&mut stable, &tr, &va, &tc, |_| seen += 1).unwrap();
    assert!(seen > 0);
    let r = radii(&stable);
    assert!(r.iter().all(|&r| r <= 1.0 + 1e-6), "{r:?}");
    // Training moved the parameters (a projection that froze them would also satisfy the bound).
    assert_ne!(
        stable
            .store
            .value(stable.store.ids().next().unwrap())
            .unwrap()
            .as_slice(),
        model(true, d, a)
            .store
            .value(stable.store.ids().next().unwrap())
            .unwrap()
            .as_slice()
    );
    // An open loop of 1170 steps after 30 observed (20× the training windows) stays finite.
    let f = predict(&stable, &long, 2, 1).unwrap();
    assert!(f.mean.iter().chain(&f.var).all(|v| v.is_finite()));
}

/// Sets the parameter `name` (a `2m × 2m` transition) to `diag(values)`.
fn set_diagonal(m: &mut Mts3<f32>, name: &str, values: &[f32]) {
    let id = m.store.id(name).unwrap();
    let t = m.store.value_mut(id).unwrap().as_mut_slice();
    let n = values.len();
    t.fill(0.0);
    for (i, &v) in values.iter().enumerate() {
        t[i * n + i] = v;
    }
}

fn value(m: &Mts3<f32>, name: &str) -> Vec<f32> {
    let id = m.store.id(name).unwrap();
    m.store.value(id).unwrap().as_slice().to_vec()
}

/// One mode outside the circle, seven inside: the rescale shrinks all eight by `r / 1.2`, the
/// clip moves only the one (docs/math.md (M42b)); both hold the bound, on the fast `A` and the
/// slow `X` alike.
#[test]
fn the_clip_moves_only_the_mode_outside_the_bound() {
    let r = mts3_ssm::stable::STABLE_RADIUS as f32;
    let modes = [1.2f32, 0.5, 0.5, 0.5, 0.9, 0.9, 0.9, 0.9];
    for (projection, inside) in [
        (StableProjection::Rescale, 0.5 * r / 1.2),
        (StableProjection::ClipEigenvalues, 0.5),
    ] {
        let mut m = model_with(true, projection, 2, 1);
        for name in ["fast.A", "level1.X"] {
            set_diagonal(&mut m, name, &modes);
        }
        m.limit_transitions().unwrap();
        for name in ["fast.A", "level1.X"] {
            let t = value(&m, name);
            assert!((t[0] - r).abs() < 1e-5, "{projection:?} {name}: {}", t[0]);
            assert!(
                (t[9] - inside).abs() < 1e-5,
                "{projection:?} {name}: {}",
                t[9]
            );
        }
        assert!(radii(&m).iter().all(|&x| x <= f64::from(r) * (1.0 + 1e-6)));
    }
}

#[test]
fn the_clip_holds_the_bound_through_training_and_is_written_only_when_chosen() {
    let (tr, va, long) = data(1200);
    let (d, a) = (tr.obs_dim(), tr.act_dim());
    let mut m = model_with(true, StableProjection::ClipEigenvalues, d, a);
    let tc = TrainConfig {
        epochs: 3,
        batch_size: 8,
        ..TrainConfig::default()
    };
    train(&mut m, &tr, &va, &tc, |_| {}).unwrap();
    let r = radii(&m);
    assert!(r.iter().all(|&r| r <= 1.0 + 1e-6), "{r:?}");
    let f = predict(&m, &long, 2, 1).unwrap();
    assert!(f.mean.iter().chain(&f.var).all(|v| v.is_finite()));

    let text = toml::to_string(&**m.config()).unwrap();
    assert!(
        text.contains("stable_projection = \"clip_eigenvalues\""),
        "{text}"
    );
    let back: ModelConfig = toml::from_str(&text).unwrap();
    assert_eq!(back.stable_projection, StableProjection::ClipEigenvalues);
    let rescale = model(true, d, a);
    assert!(
        !toml::to_string(&**rescale.config())
            .unwrap()
            .contains("stable_projection")
    );
    // Without stable transitions a projection would do nothing: refused, naming the key.
    let e = ModelConfig {
        stable_transitions: false,
        stable_projection: StableProjection::ClipEigenvalues,
        ..(**m.config()).clone()
    }
    .check()
    .unwrap_err()
    .to_string();
    assert!(e.contains("stable_projection"), "{e}");
}
