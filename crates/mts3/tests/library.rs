//! The facade's high-level API as a user calls it: `Trainer`, `Model::load`, `Model::predict`
//! and the streaming `Filter`, all in the data's own units; the filter gives the batch path's
//! numbers.

use mts3::{Model, RunConfig, Trainer};

fn tiny() -> RunConfig {
    let mut cfg = RunConfig::from_preset("switching-lds", None).unwrap();
    cfg.data.trajectories = 10;
    cfg.data.trajectory_steps = 200;
    cfg.data.seq_len = 60;
    cfg.data.validation = mts3::data::PartSize::Fraction(0.2);
    cfg.data.test = mts3::data::PartSize::Fraction(0.2);
    let m = cfg.mts3_mut().unwrap();
    m.latent = 4;
    m.strides = vec![15];
    m.encoder_hidden = 8;
    m.control_hidden = 8;
    m.abstract_hidden = 8;
    m.decoder_hidden = 8;
    cfg.train.epochs = 2;
    cfg.train.batch_size = 8;
    cfg.eval.bin_width = 10;
    cfg
}

#[test]
fn train_load_predict_and_filter() {
    let dir = std::env::temp_dir().join(format!("mts3-library-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = Trainer::new(tiny())
        .out_dir(&dir)
        .no_plots()
        .train()
        .unwrap();
    assert_eq!(run.report.epochs.len(), 2);
    assert!(run.markdown.contains("| horizon steps |"));
    let model = Model::load(&dir.join("checkpoint.safetensors")).unwrap();
    let (d, a) = (model.obs_dim(), model.act_dim());
    assert_eq!((d, a), (2, 2));

    // One test sequence in the data's units: observe 20 steps, plan all 60 actions.
    let (scores, test) = run.tested().unwrap();
    let (c, t) = (20, test.seq_len());
    let obs = test.sequence_obs(0);
    let act = test.sequence_act(0);
    let f = model.predict(&obs[..c * d], act, 1).unwrap();
    let l = f.layout;
    assert_eq!(
        (l.steps(), l.sequences(), l.channels(), f.context),
        (t - c + 1, 1, d, 0)
    );
    assert!(f.var.iter().all(|v| *v > 0.0 && v.is_finite()));

    // The streaming filter on the same sequence: the same predictions.
    let mut filter = model.filter().unwrap();
    let mut pushed = 0;
    for s in 0..t {
        // Plan ahead window by window (H = 15): a window's first step needs the whole window.
        while pushed < t && pushed < s + 15 {
            filter
                .push_actions(&act[pushed * a..(pushed + 1) * a])
                .unwrap();
            pushed += 1;
        }
        let o = (s < c).then(|| &obs[s * d..(s + 1) * d]);
        let p = filter.step(o).unwrap();
        // Step s predicts o_{s+1}; the forecast's row k predicts o_{c+k} (one sequence: row-major).
        if s + 1 >= c {
            let k = s + 1 - c;
            for j in 0..d {
                let (m, v) = (f.mean[k * d + j], f.var[k * d + j]);
                assert!(
                    (p.mean[j] - m).abs() <= 1e-4 * (1.0 + m.abs()),
                    "step {s} channel {j}: mean {} vs {m}",
                    p.mean[j]
                );
                assert!(
                    (p.var[j] - v).abs() <= 1e-4 * v.abs().max(1e-3),
                    "step {s} channel {j}: var"
                );
            }
        }
    }

    // One protocol: `Model::predict` of every test sequence equals the evaluation's forecast
    // (the protocol `mts3 eval` and validation run) over the horizon, in the data's units.
    let n = test.n_sequences();
    let context = scores.context;
    let (mut ctx, mut acts) = (Vec::new(), Vec::new());
    for j in 0..n {
        ctx.extend_from_slice(&test.sequence_obs(j)[..context * d]);
        acts.extend_from_slice(test.sequence_act(j));
    }
    let all = model.predict(&ctx, &acts, n).unwrap();
    let scored = &scores.forecast;
    for k in 0..t - context {
        for j in 0..n {
            for ch in 0..d {
                // The model's row k + 1 predicts o_{context+k+1}, as the evaluation's row
                // context + k (time-major T × N × D).
                let got = all.mean[((k + 1) * n + j) * d + ch];
                let want = scored.mean[((context + k) * n + j) * d + ch];
                assert!(
                    (got - want).abs() <= 1e-5 * (1.0 + want.abs()),
                    "horizon step {k}, sequence {j}, channel {ch}: {got} vs {want}"
                );
            }
        }
    }

    rollouts_equal_batch_prediction(&model, obs, act, t);

    // Bad input: clear errors.
    assert!(model.predict(&obs[..c * d], &act[..17 * a], 1).is_err());
    assert!(filter.step(Some(&[f32::NAN, 0.0])).is_err());
    assert!(filter.step(Some(&[0.0])).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Candidate plans branched off a filter equal `Model::predict` of the same context and actions:
/// 20 steps observed (inside window 1 of H = 15, whose actions to step 29 are queued), then 4
/// candidates of 30 steps each (two windows: boundaries at steps 30 and 45 inside the rollout),
/// on 1 and 2 threads; the filter is unchanged, and a warmed-up rollout on one thread
/// allocates nothing.
fn rollouts_equal_batch_prediction(model: &Model, obs: &[f32], act: &[f32], t: usize) {
    use mts3::Rollouts;
    let (d, a, c, h, k) = (model.obs_dim(), model.act_dim(), 20, 30, 4);
    assert_eq!(t, 60);
    let mut filter = model.filter().unwrap();
    filter.push_actions(&act[..30 * a]).unwrap();
    let mut last = Vec::new();
    for s in 0..c {
        last = filter
            .step(Some(&obs[s * d..(s + 1) * d]))
            .unwrap()
            .mean
            .to_vec();
    }
    // Candidates: the sequence's own actions from step 30, shifted and scaled per candidate.
    let plans: Vec<f32> = (0..k)
        .flat_map(|j| {
            act[30 * a..60 * a]
                .iter()
                .map(move |v| v * (1.0 - 0.3 * j as f32) + 0.1 * j as f32)
        })
        .collect();
    for threads in [1, 2] {
        let mut out = Rollouts::new(&filter, threads).unwrap();
        filter.rollout(None, &plans, h, &mut out).unwrap();
        assert_eq!((out.candidates(), out.steps()), (k, 40));
        for j in 0..k {
            let mut acts = act[..30 * a].to_vec();
            acts.extend_from_slice(&plans[j * h * a..(j + 1) * h * a]);
            let want = model.predict(&obs[..c * d], &acts, 1).unwrap();
            assert_eq!(out.diverged_at(j), None);
            // Rollout step s predicts o_{c+1+s}: the forecast's row s + 1.
            for s in 0..out.steps() {
                for ch in 0..d {
                    let (m, v) = (want.mean[(s + 1) * d + ch], want.var[(s + 1) * d + ch]);
                    let (gm, gv) = (out.mean(j)[s * d + ch], out.var(j)[s * d + ch]);
                    assert!(
                        (gm - m).abs() <= 1e-4 * (1.0 + m.abs()),
                        "{threads} threads, candidate {j}, step {s}, channel {ch}: mean {gm} vs {m}"
                    );
                    assert!(
                        (gv - v).abs() <= 1e-4 * v.abs().max(1e-3),
                        "{threads} threads, candidate {j}, step {s}, channel {ch}: var {gv} vs {v}"
                    );
                }
            }
        }
    }
    // With the current observation o_20 (not stepped yet) the first rollout step takes it: the
    // rollout is then `Model::predict` of 21 observed steps, from its row 0.
    {
        let mut out = Rollouts::new(&filter, 1).unwrap();
        let current = &obs[c * d..(c + 1) * d];
        filter.rollout(Some(current), &plans, h, &mut out).unwrap();
        let mut acts = act[..30 * a].to_vec();
        acts.extend_from_slice(&plans[..h * a]);
        let want = model.predict(&obs[..(c + 1) * d], &acts, 1).unwrap();
        for s in 0..out.steps() {
            for ch in 0..d {
                let (m, got) = (want.mean[s * d + ch], out.mean(0)[s * d + ch]);
                assert!(
                    (got - m).abs() <= 1e-4 * (1.0 + m.abs()),
                    "with the current observation, step {s}, channel {ch}: {got} vs {m}"
                );
            }
        }
    }

    // Warmed up, a rollout on one thread allocates nothing.
    let mut out = Rollouts::new(&filter, 1).unwrap();
    filter.rollout(None, &plans, h, &mut out).unwrap();
    let n =
        crate::counting::allocations_during(|| filter.rollout(None, &plans, h, &mut out).unwrap());
    assert_eq!(n, 0, "allocations in a warmed-up rollout");

    // A planner on the filter: CEM over the next two windows drives channel 0 towards 0 and
    // never does worse than its first plan, the middle of the bounds.
    {
        use mts3::plan::{Bounds, Budget, Cem, CemConfig, StepView};
        let bounds = Bounds::symmetric(&vec![1.0; a]).unwrap();
        let cfg = CemConfig {
            horizon: h,
            candidates: 32,
            elites: 4,
            ..CemConfig::default()
        };
        let mut cem = Cem::new(cfg, bounds).unwrap();
        let cost = |s: &StepView<'_>| s.mean[0] * s.mean[0];
        let mut model = mts3::FilterRollout {
            filter: &filter,
            rollouts: &mut out,
            observed: None,
        };
        let zero = vec![0.0; h * a];
        let p = mts3::plan::Rollout::rollout(&mut model, &zero, h).unwrap();
        let base: f32 = (0..p.steps).map(|s| p.mean[s * d] * p.mean[s * d]).sum();
        let plan = cem.plan(&mut model, &cost, Budget::iterations(3)).unwrap();
        assert_eq!(
            (plan.actions.len(), plan.iterations, plan.diverged),
            (h * a, 3, 0)
        );
        assert!(
            plan.cost.is_finite() && plan.cost <= base * 1.0001,
            "{} vs {base}",
            plan.cost
        );
    }

    // The filter is where it was: its next step is the one it would have taken.
    assert_eq!((filter.inner().steps(), filter.inner().queued()), (c, 10));
    let mut fresh = model.filter().unwrap();
    fresh.push_actions(&act[..30 * a]).unwrap();
    for s in 0..c {
        let p = fresh.step(Some(&obs[s * d..(s + 1) * d])).unwrap();
        if s + 1 == c {
            assert_eq!(p.mean, &last[..]);
        }
    }
    let next = filter.step(None).unwrap().mean.to_vec();
    assert_eq!(fresh.step(None).unwrap().mean, &next[..]);

    assert!(
        Rollouts::new(&filter, 0)
            .unwrap_err()
            .to_string()
            .contains("threads")
    );

    // A plan that ends inside a window is refused with the horizon that would fit.
    let mut out = Rollouts::new(&filter, 1).unwrap();
    let err = filter
        .rollout(None, &plans[..k * 20 * a], 20, &mut out)
        .unwrap_err()
        .to_string();
    assert!(err.contains("plan whole windows"), "{err}");
    let mut bad = plans.clone();
    bad[7] = f32::NAN;
    let err = filter
        .rollout(None, &bad, h, &mut out)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("not finite") && err.contains("candidate 0"),
        "{err}"
    );
}
