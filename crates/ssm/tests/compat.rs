//! Each `compat` option changes what it should and nothing else. Every option is
//! flipped on its own against the paper defaults, same seed, same data.

use mts3_nn::{Tape, Tensor};
use mts3_ssm::{Compat, ModelConfig, Mts3};
use mts3_train::SeqBatch;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const T: usize = 12;
const B: usize = 2;
const H: usize = 4;

fn config(compat: Compat) -> ModelConfig {
    ModelConfig {
        obs_dim: 2,
        act_dim: 2,
        latent: 3,
        strides: vec![H],
        encoder_hidden: 5,
        control_hidden: 5,
        abstract_hidden: 6,
        decoder_hidden: 5,
        // C and Y non-zero, so that the task and the abstract action act from the start.
        coupling_init: mts3_ssm::CouplingInit::SameAsTransition,
        compat,
        ..ModelConfig::default()
    }
}

fn batch() -> SeqBatch<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    SeqBatch {
        batch: B,
        steps: T,
        obs: Tensor::from_fn(T * B, 2, |_, _| rng.random_range(-1.0..1.0)),
        act: Tensor::from_fn(T * B, 2, |_, _| rng.random_range(-1.0..1.0)),
        observed: (0..T * B).map(|i| i % 5 != 3).collect(),
    }
}

/// Everything a forward pass produces, by name, and the parameters.
struct Run {
    outputs: Vec<(&'static str, Vec<f64>)>,
    params: Vec<(String, Vec<f64>)>,
    model: Mts3<f64>,
}

fn run(compat: Compat) -> Run {
    let model = Mts3::<f64>::new(config(compat).check().unwrap(), 3).unwrap();
    let mut tape = Tape::new();
    let tr = model.forward(&mut tape, &batch()).unwrap();
    let v = |x| tape.value(x).unwrap().as_slice().to_vec();
    let s = &tr.slow[0];
    let outputs = vec![
        ("pred_mean", v(tr.pred.0)),
        ("pred_var", v(tr.pred.1)),
        ("fast_post_cov", v(tr.post.1)),
        ("task_prior_mean", v(s.prior.0)),
        ("task_prior_cov", v(s.prior.1)),
        ("task_post_mean", v(s.post.0)),
        ("task_post_cov", v(s.post.1)),
        ("action_mean", v(s.action.0)),
        ("action_var", v(s.action.1)),
    ];
    let params = model
        .store
        .ids()
        .map(|id| {
            (
                model.store.name(id).unwrap().to_string(),
                model.store.value(id).unwrap().as_slice().to_vec(),
            )
        })
        .collect();
    Run {
        outputs,
        params,
        model,
    }
}

fn output<'a>(r: &'a Run, name: &str) -> &'a [f64] {
    &r.outputs.iter().find(|(n, _)| *n == name).unwrap().1
}

fn changed_outputs(a: &Run, b: &Run) -> Vec<&'static str> {
    a.outputs
        .iter()
        .zip(&b.outputs)
        .filter(|(x, y)| x.1 != y.1)
        .map(|(x, _)| x.0)
        .collect()
}

fn changed_params(a: &Run, b: &Run) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for (n, v) in &b.params {
        match a.params.iter().find(|(m, _)| m == n) {
            Some((_, w)) if w == v => {}
            _ => names.push(n.clone()),
        }
    }
    for (n, _) in &a.params {
        if !b.params.iter().any(|(m, _)| m == n) {
            names.push(format!("-{n}"));
        }
    }
    names
}

#[test]
fn task_posterior_changes_only_the_fast_scale() {
    let (base, flip) = (
        run(Compat::default()),
        run(Compat {
            task_posterior: true,
            ..Compat::default()
        }),
    );
    assert!(changed_params(&base, &flip).is_empty());
    assert_eq!(
        changed_outputs(&base, &flip),
        ["pred_mean", "pred_var", "fast_post_cov"]
    );
}

#[test]
fn drop_action_covariance_changes_the_task_predict_covariance() {
    let (base, flip) = (
        run(Compat::default()),
        run(Compat {
            drop_action_covariance: true,
            ..Compat::default()
        }),
    );
    assert!(changed_params(&base, &flip).is_empty());
    // The abstract actions themselves are untouched; the task prior of window 1 keeps its mean
    // and loses the fact(Y, Σα) term of its covariance.
    assert_eq!(output(&base, "action_mean"), output(&flip, "action_mean"));
    assert_eq!(output(&base, "action_var"), output(&flip, "action_var"));
    let n2 = B * 2 * 3;
    let n3 = B * 3 * 3;
    assert_eq!(
        &output(&base, "task_prior_mean")[..2 * n2],
        &output(&flip, "task_prior_mean")[..2 * n2]
    );
    assert_eq!(
        &output(&base, "task_prior_cov")[..n3],
        &output(&flip, "task_prior_cov")[..n3]
    );
    // Dropping a positive semi-definite term lowers the variances (u and l parts) of window 1.
    let (a, b) = (
        output(&base, "task_prior_cov"),
        output(&flip, "task_prior_cov"),
    );
    for row in 0..B {
        let r = n3 + row * 9;
        for i in r..r + 6 {
            assert!(a[i] > b[i], "window 1, row {row}: {} vs {}", a[i], b[i]);
        }
    }
}

#[test]
fn transition_init_changes_only_the_transitions() {
    // C and Y start in the transitions' block form here (`SameAsTransition`), so they follow.
    let (base, flip) = (
        run(Compat::default()),
        run(Compat {
            transition_init: true,
            ..Compat::default()
        }),
    );
    assert_eq!(
        changed_params(&base, &flip),
        ["fast.A", "fast.C", "level1.X", "level1.Y"]
    );
    let id = flip.model.store.id("fast.A").unwrap();
    let a = flip.model.store.value(id).unwrap().as_slice().to_vec();
    // [[0, 0.2I], [−0.2I, 0]]: no identity on the diagonal.
    assert!((0..6).all(|i| a[i * 6 + i] == 0.0));
    assert!((a[3] - 0.2).abs() < 1e-15 && (a[3 * 6] + 0.2).abs() < 1e-15);
}

#[test]
fn initial_cov_ul_changes_only_the_initial_beliefs() {
    let (base, flip) = (
        run(Compat::default()),
        run(Compat {
            initial_cov_ul_one: true,
            ..Compat::default()
        }),
    );
    assert!(changed_params(&base, &flip).is_empty());
    // The first task prior differs exactly in its σs part.
    let (a, b) = (
        output(&base, "task_prior_cov"),
        output(&flip, "task_prior_cov"),
    );
    for row in 0..B {
        let r = row * 9;
        assert_eq!(a[r..r + 6], b[r..r + 6]);
        assert!(a[r + 6..r + 9].iter().all(|&v| v == 0.0));
        assert!(b[r + 6..r + 9].iter().all(|&v| v == 1.0));
    }
    assert!(changed_outputs(&base, &flip).contains(&"pred_mean"));
}

#[test]
fn control_layer_norm_adds_only_its_parameters() {
    let (base, flip) = (
        run(Compat::default()),
        run(Compat {
            control_layer_norm: true,
            ..Compat::default()
        }),
    );
    let changed = changed_params(&base, &flip);
    assert!(changed.contains(&"fast.control.norm.weight".to_string()));
    assert!(changed.contains(&"fast.control.norm.bias".to_string()));
    // The norm is registered after the control's hidden layer, so the random draws of later
    // layers shift; the slow scale (its own encoders) is unaffected only in structure.
    assert!(changed_outputs(&base, &flip).contains(&"pred_mean"));
}

#[test]
fn epsilons_change_only_the_nll() {
    let base = Compat::default();
    let flip = Compat {
        epsilons: true,
        ..base
    };
    assert_eq!((base.train_nll_eps(), base.eval_nll_eps()), (0.0, 0.0));
    assert_eq!((flip.train_nll_eps(), flip.eval_nll_eps()), (1e-12, 1e-8));
    let (a, b) = (run(base), run(flip));
    assert!(changed_outputs(&a, &b).is_empty());
    assert!(changed_params(&a, &b).is_empty());
}

/// docs/math.md §17, option 5 (a fixed per-step drop rate of 0.15, the curriculum on window masks
/// only) is what docs/math.md (M45) prescribes for the paper, so it has no flag (a flag for it
/// could change nothing, and the old one was read by nothing). The paper's mask settings are that
/// rate, and config files and checkpoints written with the old `fixed_obs_mask_rate` key still
/// load, to the same settings as without it; other unknown keys are still refused.
#[test]
fn the_retired_fixed_obs_mask_rate_key_still_loads_and_the_paper_masks_are_option_5() {
    let paper = mts3_data::TrainMaskConfig::paper(H);
    assert_eq!(paper.step_observed, 0.85);

    let with_key: Compat = toml::from_str("fixed_obs_mask_rate = true\nepsilons = true\n").unwrap();
    let without: Compat = toml::from_str("epsilons = true\n").unwrap();
    assert_eq!(with_key, without);
    assert!(with_key.epsilons && !with_key.task_posterior);
    let json: Compat = serde_json::from_str(r#"{"fixed_obs_mask_rate": false}"#).unwrap();
    assert_eq!(json, Compat::default());
    // A whole saved model config (as in a checkpoint) with the key.
    let mut saved = serde_json::to_value(config(Compat::public_code())).unwrap();
    saved["compat"]["fixed_obs_mask_rate"] = serde_json::Value::Bool(true);
    let back: ModelConfig = serde_json::from_value(saved).unwrap();
    assert_eq!(back, config(Compat::public_code()));
    // Written files no longer carry it; a misspelt key is still an error.
    assert!(
        !toml::to_string(&Compat::public_code())
            .unwrap()
            .contains("fixed_obs")
    );
    let e = toml::from_str::<Compat>("fixed_obs_mask_rates = true\n").unwrap_err();
    assert!(e.to_string().contains("fixed_obs_mask_rates"), "{e}");
    let e = toml::from_str::<Compat>("fixed_obs_mask_rate = 0.15\n").unwrap_err();
    assert!(e.to_string().contains("bool"), "{e}");
}
