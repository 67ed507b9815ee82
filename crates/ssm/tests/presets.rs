//! Every preset loads, and the presets of the built-in simulators train a few
//! steps on their simulator's data with finite, falling losses.

use mts3_data::Normalizer;
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::{PRESETS, TrainStep, preset};

#[test]
fn every_preset_loads_and_checks() {
    for name in PRESETS {
        let p = preset(name).unwrap();
        assert_eq!(p.seq_len % p.window, 0, "{name}");
        ModelConfig::from_preset(&p, 3, 2).check().unwrap();
        ModelConfig::one_level_from_preset(&p, 3, 2)
            .check()
            .unwrap();
        let rule = p.window as f64 / p.rate_hz;
        assert!((0.1..=0.5).contains(&rule), "{name}: H·Δt = {rule} s");
    }
    assert!(
        preset("nope")
            .unwrap_err()
            .to_string()
            .contains("unknown preset")
    );
}

#[test]
fn simulator_presets_train_a_few_steps() {
    for sim in mts3_sim::SIMULATORS {
        let p = preset(sim).unwrap();
        let data = mts3_sim::preset(sim)
            .unwrap()
            .simulator
            .simulate(3, p.seq_len, 5)
            .unwrap()
            .to_dataset()
            .unwrap();
        let data = Normalizer::fit(&data).unwrap().normalize(&data).unwrap();
        for cfg in [
            ModelConfig::from_preset(&p, data.obs_dim(), data.act_dim()),
            ModelConfig::one_level_from_preset(&p, data.obs_dim(), data.act_dim()),
        ] {
            let mut model = Mts3::<f32>::new(cfg.check().unwrap(), 1).unwrap();
            let tc = mts3_train::TrainConfig {
                batch_size: 3,
                ..p.train_config()
            };
            let mut step = TrainStep::new(&model, &tc).unwrap();
            let losses: Vec<f64> = (0..4)
                .map(|_| step.run(&mut model, &data, &[0, 1, 2], 0.1).unwrap())
                .collect();
            assert!(losses.iter().all(|l| l.is_finite()), "{sim}: {losses:?}");
            assert!(
                losses[3] < losses[0],
                "{sim}: loss does not fall: {losses:?}"
            );
        }
    }
}
