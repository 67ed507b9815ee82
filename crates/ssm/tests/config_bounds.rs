//! The model's sizes are counted before anything is allocated: the count is exactly
//! what `Mts3::new` builds, is done with checked arithmetic, and a model beyond the machine or
//! the hard cap is a typed error naming the key — not an abort, a capacity-overflow panic, or
//! the kernel's OOM killer.

use mts3_ssm::{Compat, ModelConfig, Mts3};
use mts3_train::{ModelError, TrainConfig};

fn small() -> ModelConfig {
    ModelConfig {
        obs_dim: 3,
        act_dim: 2,
        latent: 4,
        strides: vec![5],
        encoder_hidden: 7,
        control_hidden: 6,
        abstract_hidden: 9,
        decoder_hidden: 8,
        ..ModelConfig::default()
    }
}

#[test]
fn the_parameter_count_is_what_the_model_builds() {
    let variants = [
        small(),
        ModelConfig {
            strides: vec![],
            ..small()
        },
        ModelConfig {
            strides: vec![5, 15, 45],
            ..small()
        },
        ModelConfig {
            action_abstraction: false,
            ..small()
        },
        ModelConfig {
            memory: false,
            ..small()
        },
        ModelConfig {
            compat: Compat::public_code(),
            ..small()
        },
    ];
    for cfg in variants {
        let want = cfg.parameter_count().unwrap();
        let m = Mts3::<f32>::new(cfg.clone().check().unwrap(), 0).unwrap();
        let built: usize = m
            .store
            .ids()
            .map(|id| m.store.value(id).unwrap().as_slice().len())
            .sum();
        assert_eq!(want, built as u64, "{cfg:?}");
    }
}

fn too_large(cfg: ModelConfig) -> (String, String) {
    match cfg.check() {
        Err(e @ ModelError::TooLarge { .. }) => {
            let ModelError::TooLarge { field, .. } = &e else {
                unreachable!()
            };
            (field.to_string(), e.to_string())
        }
        Err(other) => panic!("expected TooLarge, got {other}"),
        Ok(_) => panic!("an absurd model passed its check"),
    }
}

#[test]
fn absurd_sizes_are_refused_before_anything_is_allocated() {
    for (cfg, key) in [
        (
            ModelConfig {
                latent: 100_000,
                ..small()
            },
            "latent",
        ),
        (
            ModelConfig {
                latent: usize::MAX,
                ..small()
            },
            "latent",
        ),
        (
            ModelConfig {
                encoder_hidden: 100_000_000,
                obs_dim: 100_000,
                ..small()
            },
            "encoder_hidden",
        ),
        (
            ModelConfig {
                decoder_hidden: usize::MAX / 2,
                ..small()
            },
            "decoder_hidden",
        ),
    ] {
        let (field, msg) = too_large(cfg);
        assert_eq!(field, key, "{msg}");
        assert!(msg.contains("would need"), "{msg}");
    }
}

#[test]
fn the_machine_s_memory_is_the_limit_where_it_is_known() {
    let cfg = small();
    let bytes = cfg.model_bytes().unwrap();
    cfg.check_memory(Some(bytes)).unwrap();
    let e = cfg.check_memory(Some(bytes - 1)).unwrap_err().to_string();
    assert!(e.contains(&format!("({bytes} bytes)")), "{e}");
    assert!(e.contains("this process has available"), "{e}");
    // Elsewhere the hard cap: 1 TiB.
    cfg.check_memory(None).unwrap();
}

#[test]
fn training_settings_are_checked_once_with_the_config_s_names() {
    TrainConfig::default().check().unwrap();
    for (cfg, key) in [
        (
            TrainConfig {
                context_windows: 0,
                ..TrainConfig::default()
            },
            "context_windows",
        ),
        (
            TrainConfig {
                time_budget_s: -1.0,
                ..TrainConfig::default()
            },
            "time_budget_s",
        ),
        (
            TrainConfig {
                time_budget_s: f64::NAN,
                ..TrainConfig::default()
            },
            "time_budget_s",
        ),
        (
            TrainConfig {
                clip_norm: 0.0,
                ..TrainConfig::default()
            },
            "clip_norm",
        ),
        (
            TrainConfig {
                curriculum_start: 0.9,
                ..TrainConfig::default()
            },
            "curriculum_start",
        ),
        // A fraction of 1 would never stop; one without a least patience would stop at once.
        (
            TrainConfig {
                patience: 20,
                patience_fraction: 1.0,
                ..TrainConfig::default()
            },
            "patience_fraction",
        ),
        (
            TrainConfig {
                patience: 20,
                patience_fraction: f64::NAN,
                ..TrainConfig::default()
            },
            "patience_fraction",
        ),
        (
            TrainConfig {
                patience_fraction: 0.5,
                ..TrainConfig::default()
            },
            "patience_fraction",
        ),
    ] {
        match cfg.check() {
            Err(ModelError::Config { field, .. }) => assert_eq!(field, key),
            other => panic!("{key}: {other:?}"),
        }
    }
}
