//! Long open loops on a built-in simulator (`mts3::long_horizon`): two windows observed, a
//! hundred predicted on fresh trajectories, scored like a test split, with hold-last; the
//! typed refusals of settings that do not fit (too large, another simulator, the training seed,
//! a length the model does not take, attention that would not fit in memory); the same numbers
//! for the same seed; and the diagnostics (transition growth, calibration per bin).

use std::sync::OnceLock;
use std::time::Instant;

use mts3::long_horizon::{
    LongHorizon, LongHorizonError, VarianceBehaviour, diagnose, evaluate_long_horizon,
    long_horizon_data, spectral_radius,
};
use mts3::metrics::Report;
use mts3::network::ModelSpec;
use mts3::{DataDescription, Error, Model, RunConfig, Trainer};

const SIM: &str = "payload-arm";

/// A tiny run of `kind` on the payload arm: 12 trajectories of 240 steps, windows of 120 steps
/// (H = 30, the preset's), two epochs.
fn tiny(kind: &str) -> RunConfig {
    let mut cfg = RunConfig::from_preset_kind(SIM, None, kind).unwrap();
    cfg.data.trajectories = 12;
    cfg.data.trajectory_steps = 240;
    cfg.data.seq_len = 120;
    cfg.data.validation = mts3::data::PartSize::Fraction(0.2);
    cfg.data.test = mts3::data::PartSize::Fraction(0.2);
    match &mut cfg.model {
        ModelSpec::Mts3(m) => {
            m.latent = 4;
            m.strides = vec![30];
            (m.encoder_hidden, m.control_hidden) = (8, 8);
            (m.abstract_hidden, m.decoder_hidden) = (8, 8);
            // The public code's transition init (spectral radius 0.2): the paper's
            // `[[I, 0.2I], [−0.2I, I]]` has radius √1.04 ≈ 1.02 per step, which two epochs do
            // not bring under 1 and which overflows f32 over 3000 steps (see
            // `paper_init_overflows_with_a_typed_error`).
            m.compat.transition_init = true;
        }
        ModelSpec::Gru(g) => {
            g.window = 30;
            (g.encoder_hidden, g.latent_obs) = (8, 4);
            (g.latent_state, g.decoder_hidden) = (8, 8);
        }
        other => panic!("no tiny settings for {}", other.kind()),
    }
    (cfg.train.epochs, cfg.train.batch_size, cfg.train.threads) = (2, 8, 1);
    cfg.eval.bin_width = 30;
    cfg
}

fn train(kind: &str) -> Model {
    train_cfg(tiny(kind), kind)
}

fn train_cfg(cfg: RunConfig, name: &str) -> Model {
    let dir = std::env::temp_dir().join(format!("mts3-long-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = Trainer::new(cfg).out_dir(&dir).no_plots().train().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    run.model
}

/// The trained MTS3 and GRU, trained once (in parallel) for every test.
fn models() -> &'static (Model, Model) {
    static MODELS: OnceLock<(Model, Model)> = OnceLock::new();
    MODELS.get_or_init(|| {
        std::thread::scope(|s| {
            let gru = s.spawn(|| train("gru"));
            let mts3 = train("mts3");
            (mts3, gru.join().unwrap())
        })
    })
}

/// The default setting (2 + 100 windows), on fewer sequences to keep the test short.
fn setting() -> LongHorizon {
    LongHorizon {
        sequences: 4,
        ..LongHorizon::default()
    }
}

fn assert_scored(r: &Report, with_variance: bool) {
    assert_eq!(r.bins.len(), 10);
    for (i, b) in r.bins.iter().enumerate() {
        assert_eq!((b.bin.first, b.bin.last), (300 * i + 1, 300 * (i + 1)));
        let s = b.scores.as_ref().expect("every bin is scored");
        assert_eq!(s.steps, 300 * 4);
        assert!(
            s.rmse.is_finite() && s.rmse > 0.0,
            "bin {i}: rmse {}",
            s.rmse
        );
        if with_variance {
            assert!(s.nll.unwrap().is_finite());
            assert!(s.crps.unwrap().is_finite());
            assert!(
                s.coverage
                    .as_ref()
                    .unwrap()
                    .iter()
                    .all(|c| (0.0..=1.0).contains(c))
            );
        }
    }
}

#[test]
fn mts3_and_gru_predict_a_hundred_windows_against_hold_last() {
    let (mts3, gru) = models();
    let mut holds = Vec::new();
    for model in [mts3, gru] {
        let start = Instant::now();
        let ev = evaluate_long_horizon(model, SIM, &setting()).unwrap();
        eprintln!(
            "{}: long open loop of 4 × 3060 steps in {:.2} s",
            model.forecaster().kind(),
            start.elapsed().as_secs_f64()
        );
        assert_eq!((ev.sequences, ev.context, ev.horizon), (4, 60, 3000));
        assert_eq!(ev.forecast.layout.steps(), 3060);
        assert_eq!(ev.model.origin, 60);
        assert_scored(&ev.model, true);
        assert_scored(&ev.hold_last, false);
        assert!(ev.forecast.var.iter().all(|v| v.is_finite() && *v > 0.0));
        assert!(ev.to_markdown("long").contains("hold the last observation"));
        holds.push(serde_json::to_value(&ev.hold_last).unwrap());
    }
    // Both models are scored on the same fresh trajectories and context.
    assert_eq!(holds[0], holds[1]);
    // The default setting, 32 sequences of 3060 steps, once: its time for the record.
    let start = Instant::now();
    let ev = evaluate_long_horizon(mts3, SIM, &LongHorizon::default()).unwrap();
    eprintln!(
        "mts3: default long open loop (32 × 3060 steps) in {:.2} s",
        start.elapsed().as_secs_f64()
    );
    assert_eq!((ev.sequences, ev.horizon), (32, 3000));
}

#[test]
fn paper_init_overflows_with_a_typed_error() {
    let mut cfg = tiny("mts3");
    cfg.mts3_mut().unwrap().compat.transition_init = false;
    cfg.mts3_mut().unwrap().stable_transitions = false;
    let model = train_cfg(cfg, "paper-init");
    let fast = &mts3::long_horizon::transition_growth(&model, 3000).unwrap()[0];
    assert_eq!(fast.name, "fast.A");
    assert!(fast.spectral_radius > 1.0, "{fast:?}");
    match evaluate_long_horizon(&model, SIM, &setting()) {
        // Radius ≈ 1.02 per step grows the state ~10²⁵ over 3000 steps: f32 overflows.
        Err(Error::LongHorizon(
            e @ LongHorizonError::Diverged {
                kind: "mts3",
                horizon: 3000,
                ..
            },
        )) => {
            assert!(e.to_string().contains("fast.A has spectral radius"), "{e}");
        }
        // Should training ever bring it under 1 in two epochs, the evaluation is finite.
        Ok(ev) => assert!(fast.spectral_radius < 1.001 && ev.model.pooled.rmse.is_finite()),
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn same_seed_same_numbers_another_seed_other_data() {
    let (mts3, _) = models();
    let s = LongHorizon {
        sequences: 2,
        horizon_windows: 10,
        bins: 5,
        ..setting()
    };
    let a = evaluate_long_horizon(mts3, SIM, &s).unwrap();
    let b = evaluate_long_horizon(
        mts3,
        SIM,
        &LongHorizon {
            threads: 2,
            ..s.clone()
        },
    )
    .unwrap();
    assert_eq!(a.forecast.mean, b.forecast.mean);
    assert_eq!(a.forecast.var, b.forecast.var);
    assert_eq!(
        serde_json::to_value(&a).unwrap(),
        serde_json::to_value(&b).unwrap()
    );
    assert_eq!((a.horizon, a.model.bins.len()), (300, 5));
    let other = long_horizon_data(
        mts3,
        SIM,
        &LongHorizon {
            seed: 7,
            ..s.clone()
        },
    )
    .unwrap();
    let same = long_horizon_data(mts3, SIM, &s).unwrap();
    assert_eq!((same.n_sequences(), same.seq_len()), (2, 360));
    assert_ne!(other.sequence_obs(0), same.sequence_obs(0));
}

fn long_error(e: Error) -> LongHorizonError {
    match e {
        Error::LongHorizon(e) => e,
        other => panic!("not a long-horizon error: {other}"),
    }
}

#[test]
fn absurd_or_foreign_settings_are_refused_before_drawing() {
    let (mts3, _) = models();
    let refuse = |s: LongHorizon, sim: &str| {
        let e = long_error(evaluate_long_horizon(mts3, sim, &s).unwrap_err());
        eprintln!("{e}");
        e
    };
    let e = refuse(
        LongHorizon {
            sequences: 1_000_000,
            ..setting()
        },
        SIM,
    );
    assert!(
        matches!(
            e,
            LongHorizonError::TooLarge {
                steps: 3060,
                sequences: 1_000_000,
                ..
            }
        ),
        "{e}"
    );
    let e = refuse(
        LongHorizon {
            horizon_windows: usize::MAX,
            ..setting()
        },
        SIM,
    );
    assert!(
        matches!(e, LongHorizonError::TooLarge { values: None, .. }),
        "{e}"
    );
    for zero in [
        LongHorizon {
            sequences: 0,
            ..setting()
        },
        LongHorizon {
            context_windows: 0,
            ..setting()
        },
        LongHorizon {
            horizon_windows: 0,
            ..setting()
        },
        LongHorizon {
            bins: 0,
            ..setting()
        },
    ] {
        assert!(matches!(refuse(zero, SIM), LongHorizonError::Setting(_)));
    }
    // Another simulator's channels; the training data's own seed.
    let e = refuse(setting(), "maze2d");
    assert!(e.to_string().contains("other channels"), "{e}");
    let train_seed = tiny("mts3").data.seed;
    let e = refuse(
        LongHorizon {
            seed: train_seed,
            ..setting()
        },
        SIM,
    );
    assert!(
        e.to_string().contains("seed of the model's training data"),
        "{e}"
    );
    // An unknown simulator is the simulator registry's error.
    assert!(matches!(
        evaluate_long_horizon(mts3, "no-such-sim", &setting()),
        Err(Error::Sim(_))
    ));
}

/// An untrained model of `spec` on the payload arm's channels (the checks need no training).
fn untrained(mut spec: ModelSpec) -> Model {
    let sim = mts3::sim::by_name(SIM).unwrap();
    let ds = sim.simulate(4, 120, 1).unwrap().to_dataset().unwrap();
    spec.set_dims(ds.obs_dim(), ds.act_dim());
    let net = spec.build(0).unwrap();
    let normalizer = mts3::data::Normalizer::fit(&ds).unwrap();
    let source = format!("simulator {SIM}: 4 trajectories × 120 steps, seed 1");
    Model::new(net, normalizer, DataDescription::of(source, &ds, &ds), None)
}

#[test]
fn lengths_a_model_cannot_take_are_typed_errors() {
    // A Transformer's attention is quadratic in the length: 1502 windows (45 060 steps) would
    // need about 15 GiB of attention weights even at 2 heads and one layer.
    let mut cfg = RunConfig::from_preset_kind(SIM, None, "ar-transformer").unwrap();
    if let ModelSpec::ArTransformer(t) = &mut cfg.model {
        (t.window, t.embed, t.layers, t.heads, t.ff_hidden) = (30, 8, 1, 2, 16);
    }
    let ar = untrained(cfg.model);
    let s = LongHorizon {
        horizon_windows: 1500,
        ..setting()
    };
    let e = long_error(s.check(&ar, SIM).unwrap_err());
    assert!(
        matches!(
            &e,
            LongHorizonError::ModelLimit { kind: "ar-transformer", steps: 45060, reason }
                if reason.contains("attention")
        ),
        "{e}"
    );
    // The default setting fits it.
    let shape = setting().check(&ar, SIM).unwrap();
    assert_eq!(
        (shape.window, shape.context, shape.horizon, shape.bin_width),
        (30, 60, 3000, 300)
    );

    // A three-level MTS3 takes whole top windows (90 steps) only: 2 + 101 windows of 30 do not.
    let mut cfg = tiny("mts3");
    cfg.mts3_mut().unwrap().strides = vec![30, 90];
    let three = untrained(cfg.model);
    assert!(setting().check(&three, SIM).is_ok());
    let e = long_error(
        LongHorizon {
            horizon_windows: 101,
            ..setting()
        }
        .check(&three, SIM)
        .unwrap_err(),
    );
    assert!(
        matches!(&e, LongHorizonError::ModelLimit { kind: "mts3", steps: 3090, reason }
            if reason.contains("top stride 90")),
        "{e}"
    );
}

#[test]
fn diagnostics_name_the_transitions_and_the_calibration_per_bin() {
    let (mts3, gru) = models();
    let ev = evaluate_long_horizon(mts3, SIM, &setting()).unwrap();
    let d = diagnose(mts3, &ev).unwrap();
    assert_eq!(d.kind, "mts3");
    assert_eq!(d.horizon, 3000);
    let names: Vec<&str> = d.transitions.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, ["fast.A", "level1.X"]);
    for (t, every) in d.transitions.iter().zip([1, 30]) {
        assert_eq!((t.size, t.steps_per_application), (8, every));
        assert_eq!(t.applications_over_horizon, 3000 / every);
        assert!(t.spectral_radius.is_finite() && t.spectral_radius > 0.0);
        // ρ ≤ ‖M‖₂ ≤ √n ‖M‖∞.
        assert!(t.spectral_radius <= t.largest_singular_value * (1.0 + 1e-9));
        assert!(t.largest_singular_value <= t.max_row_sum * (8f64).sqrt() * (1.0 + 1e-9));
        assert!(t.log10_growth_over_horizon.is_finite());
    }
    assert_eq!(d.calibration.len(), 10);
    for b in &d.calibration {
        assert!(b.mean_variance > 0.0 && b.variance_over_mse.is_finite());
        assert!(b.mse_over_hold_last.is_finite() && b.mse_over_hold_last > 0.0);
    }
    let json = serde_json::to_string(&d).unwrap();
    assert!(json.contains("\"spectral_radius\"") && json.contains("\"variance_over_mse\""));
    eprintln!("{}", serde_json::to_string_pretty(&d).unwrap());

    // A baseline: no transition matrices, the same calibration table.
    let ev = evaluate_long_horizon(gru, SIM, &setting()).unwrap();
    let d = diagnose(gru, &ev).unwrap();
    assert!(d.transitions.is_empty());
    assert_eq!(d.calibration.len(), 10);
    assert!(matches!(
        d.variance,
        VarianceBehaviour::Calibrated | VarianceBehaviour::Collapses | VarianceBehaviour::Explodes
    ));
}

#[test]
fn spectral_radius_of_known_matrices() {
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.max(1.0);
    // A rotation by 30° scaled by 0.9: complex eigenvalues of modulus 0.9.
    let (c, s) = (
        0.9 * 30f64.to_radians().cos(),
        0.9 * 30f64.to_radians().sin(),
    );
    assert!(close(spectral_radius(&[c, -s, s, c], 2), 0.9));
    // MTS3's initial blocks [[1, 0.2], [−0.2, 1]]: |1 ± 0.2i| = √1.04.
    assert!(close(
        spectral_radius(&[1.0, 0.2, -0.2, 1.0], 2),
        1.04f64.sqrt()
    ));
    // Triangular: the diagonal's largest modulus.
    assert!(close(
        spectral_radius(&[1.1, 5.0, 0.0, 0.0, -0.5, 3.0, 0.0, 0.0, 0.2], 3),
        1.1
    ));
    assert_eq!(spectral_radius(&[0.0, 1.0, 0.0, 0.0], 2), 0.0);
    assert!(spectral_radius(&[f64::NAN, 0.0, 0.0, 0.0], 2).is_nan());
}

#[test]
fn cli_eval_long_horizon_prints_tables_and_diagnostics() {
    let (mts3, _) = models();
    assert_eq!(mts3::long_horizon::simulator_of(mts3).as_deref(), Some(SIM));
    let dir = std::env::temp_dir().join(format!("mts3-long-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let ckpt = dir.join("checkpoint.safetensors");
    mts3.save(&ckpt).unwrap();
    let json = dir.join("long.json");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mts3"))
        .args(["eval", "--long-horizon", "--windows", "10", "--checkpoint"])
        .arg(&ckpt)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("32 sequences, observe 60 steps, predict 300"),
        "{stdout}"
    );
    assert!(stdout.contains("hold the last observation") && stdout.contains("spectral_radius"));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["evaluation"]["horizon"], 300);
    assert_eq!(v["diagnostics"]["transitions"][0]["name"], "fast.A");
    // --windows needs --long-horizon; --long-horizon takes no --data.
    for args in [
        &["--windows", "10"][..],
        &["--long-horizon", "--data", "x.npz"],
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_mts3"))
            .args(["eval", "--checkpoint"])
            .arg(&ckpt)
            .args(args)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
