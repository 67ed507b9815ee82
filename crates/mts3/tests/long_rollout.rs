//! `Model::predict` over a long horizon: an unstable model's open loop stops with the
//! typed error naming the step and the level — not a filter op's "custom operation slow filter:
//! forward produced NaN or infinity", and never a forecast of absurd means — while a model with
//! `stable_transitions` predicts 10 000 steps finely; scored, the unstable rollout is a result.

use mts3::network::{ModelSpec, Network};
use mts3::ssm::ModelConfig;
use mts3::train::ModelError;
use mts3::{DataDescription, Error, Model};

const SIM: &str = "switching-lds";
const STEPS: usize = 10_005;

fn model(stable: bool, unstable_by: f32) -> Model {
    let sim = mts3::sim::by_name(SIM).unwrap();
    let ds = sim.simulate(4, 150, 1).unwrap().to_dataset().unwrap();
    let spec = ModelSpec::Mts3(ModelConfig {
        obs_dim: ds.obs_dim(),
        act_dim: ds.act_dim(),
        latent: 4,
        strides: vec![15],
        encoder_hidden: 16,
        control_hidden: 16,
        abstract_hidden: 16,
        decoder_hidden: 16,
        stable_transitions: stable,
        ..ModelConfig::default()
    });
    let Network::Mts3(mut net) = spec.build(0).unwrap() else {
        unreachable!("an MTS3 spec builds MTS3")
    };
    // The slow transition an optimiser step might leave: radius 1.02 · k.
    let x = net.slow[0].x;
    for v in net.store.value_mut(x).unwrap().as_mut_slice() {
        *v *= unstable_by;
    }
    net.limit_transitions().unwrap();
    let normalizer = mts3::data::Normalizer::fit(&ds).unwrap();
    let source = format!("simulator {SIM}: 4 trajectories × 150 steps, seed 1");
    Model::new(
        Network::Mts3(net),
        normalizer,
        DataDescription::of(source, &ds, &ds),
        None,
    )
}

fn plan(m: &Model) -> (Vec<f32>, Vec<f32>) {
    let (d, a) = (m.obs_dim(), m.act_dim());
    let context = (0..30 * d).map(|i| (i as f32 * 0.1).sin()).collect();
    let actions = (0..STEPS * a).map(|i| (i as f32 * 0.01).cos()).collect();
    (context, actions)
}

#[test]
fn an_unstable_model_names_the_step_and_level_where_it_diverged() {
    let m = model(false, 8.0);
    let (context, actions) = plan(&m);
    match m.predict(&context, &actions, 1) {
        Err(Error::Model(e @ ModelError::RolloutDiverged { .. })) => {
            let msg = e.to_string();
            assert!(msg.contains("in slow level 1 (H = 15)"), "{msg}");
            assert!(msg.contains(&format!("of {STEPS}")), "{msg}");
            assert!(e.is_overflow());
        }
        Err(e) => panic!("not the typed divergence: {e}"),
        Ok(f) => panic!(
            "an unstable open loop returned a forecast, largest mean {:e}",
            f.mean.iter().fold(0.0f32, |a, v| a.max(v.abs()))
        ),
    }
}

#[test]
fn a_stable_model_predicts_ten_thousand_steps_within_bounds() {
    let m = model(true, 8.0);
    let (context, actions) = plan(&m);
    let f = m.predict(&context, &actions, 1).unwrap();
    assert_eq!(f.layout.steps(), STEPS - 30 + 1);
    assert!(f.mean.iter().chain(&f.var).all(|v| v.is_finite()));
}

/// The unstable model's rollout scored as a result: `evaluate_model` (what `mts3 eval`, a run's
/// test scoring, `compare` and Python's `evaluate` run) returns the scores of the steps before
/// the first divergence, marks the bins after it ✗, and keeps each sequence's forecast up to
/// where it left the bounds.
#[test]
fn an_unstable_models_evaluation_scores_the_steps_before_it_diverged() {
    let m = model(false, 8.0);
    let sim = mts3::sim::by_name(SIM).unwrap();
    let raw = sim.simulate(3, 600, 2).unwrap().to_dataset().unwrap();
    let eval = mts3::config::EvalConfig {
        bin_width: 50,
        ..Default::default()
    };
    let (e, warnings) = mts3::warnings::collect(|| {
        mts3::eval::evaluate_model(m.forecaster(), m.normalizer(), &raw, 30, &eval, 2, None)
    });
    let e = e.expect("a diverging forecast is a result");
    let d = e
        .model
        .diverged
        .as_ref()
        .expect("the report says it diverged");
    let (steps, n) = (raw.seq_len(), raw.n_sequences());
    assert!(
        d.first.step > 30 && d.first.step <= d.first.left_at,
        "{d:?}"
    );
    assert!(d.first.left_at < steps, "{d:?}");
    assert!(d.first.level.contains("level"), "{d:?}");
    assert!((1..=n).contains(&d.sequences), "{d:?}");
    assert_eq!(d.horizon_step, d.first.step - 30 + 1);
    // Scored: every sequence at every step before the first divergence, nothing after.
    assert_eq!(e.model.pooled.steps, (d.first.step - 30) * n);
    assert_eq!(e.hold_last.pooled.steps, e.model.pooled.steps);
    for b in &e.model.bins {
        assert_eq!(
            b.scores.is_none(),
            b.bin.last >= d.horizon_step,
            "{:?}",
            b.bin
        );
    }
    assert!(
        e.model.per_step[d.horizon_step - 1..]
            .iter()
            .all(Option::is_none)
    );
    // Each diverged sequence's forecast is finite up to its own step, NaN from there on.
    let dim = raw.obs_dim();
    let f = &e.forecast;
    assert_eq!(f.diverged.len(), d.sequences);
    for dv in &f.diverged {
        for t in 0..steps {
            let row = &f.mean[f.layout.index(t, dv.sequence, 0)..][..dim];
            assert_eq!(
                row.iter().all(|v| v.is_finite()),
                t < dv.step,
                "t = {t}, {dv:?}"
            );
        }
    }
    let md = e.to_markdown("unstable MTS3");
    assert!(
        md.contains("| ✗ |") && md.contains("✗: the open-loop prediction left the bounds"),
        "{md}"
    );
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(
        warnings[0].contains("remedies: set `stable_transitions = true`"),
        "{warnings:?}"
    );
}
