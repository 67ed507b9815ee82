//! With one basis the RKN baseline of `mts3-baselines` is MTS3's one-level model: a check that
//! the two crates, which share no code but the building blocks and the belief algebra, agree.

use mts3_baselines::{Rkn, RknConfig};
use mts3_kernels::Real;
use mts3_nn::{ParamStore, Tape, Tensor};
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::SeqBatch;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn tiny_rkn() -> RknConfig {
    RknConfig {
        obs_dim: 2,
        act_dim: 1,
        window: 3,
        latent: 2,
        bases: 3,
        encoder_hidden: 4,
        control_hidden: 3,
        decoder_hidden: 4,
        initial_variance: 2.0,
        ..RknConfig::default()
    }
}

fn random_batch<T: Real>(
    steps: usize,
    b: usize,
    p_obs: f64,
    seed: u64,
) -> (SeqBatch<T>, Tensor<T>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draw = |n: usize| {
        Tensor::from_fn(steps * b, n, |_, _| {
            T::from_f64(rng.random_range(-1.0..1.0))
        })
    };
    let (obs, act, targets) = (draw(2), draw(1), draw(2));
    let observed = (0..steps * b).map(|_| rng.random_bool(p_obs)).collect();
    (
        SeqBatch {
            batch: b,
            steps,
            obs,
            act,
            observed,
        },
        targets,
    )
}

fn perturb(store: &mut ParamStore<f64>, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ids: Vec<_> = store.ids().collect();
    for id in ids {
        for v in store.value_mut(id).unwrap().as_mut_slice() {
            *v += rng.random_range(-0.2..0.2);
        }
    }
}

/// With one basis (`α ≡ 1`) the RKN is MTS3's one-level model (the action-conditional RKN of
/// `mts3_ssm`): with the same encoder, control model, `A`, `Q` and decoder, the predictions agree
/// to rounding in f64, on random parameters and missing observations.
#[test]
fn one_basis_rkn_is_the_one_level_mts3() {
    let cfg = RknConfig {
        bases: 1,
        ..tiny_rkn()
    };
    let mut rkn = Rkn::<f64>::new(cfg.clone().check().unwrap(), 11).unwrap();
    perturb(&mut rkn.store, 12);
    let mts3_cfg = ModelConfig {
        obs_dim: cfg.obs_dim,
        act_dim: cfg.act_dim,
        latent: cfg.latent,
        strides: vec![],
        encoder_hidden: cfg.encoder_hidden,
        control_hidden: cfg.control_hidden,
        decoder_hidden: cfg.decoder_hidden,
        initial_variance: cfg.initial_variance,
        truncate_gradients: false,
        ..ModelConfig::default()
    };
    let mut mts3 = Mts3::<f64>::new(mts3_cfg.check().unwrap(), 13).unwrap();
    let ids: Vec<_> = mts3.store.ids().collect();
    for id in ids {
        let name = mts3.store.name(id).unwrap().to_string();
        let ours = match name.as_str() {
            "fast.A" => "rkn.basis".to_string(),
            n => n.replacen("fast.", "rkn.", 1),
        };
        let src = rkn.store.value(rkn.store.id(&ours).unwrap()).unwrap();
        let dst = mts3.store.value_mut(id).unwrap();
        assert_eq!(src.as_slice().len(), dst.as_slice().len(), "{name}");
        dst.as_mut_slice().copy_from_slice(src.as_slice());
    }
    let (batch, _) = random_batch::<f64>(8, 3, 0.6, 14);
    let mut tape = Tape::new();
    let ours = rkn.trace_with(&rkn.store, &mut tape, &batch).unwrap().pred;
    let (om, ov) = (
        tape.value(ours.0).unwrap().as_slice().to_vec(),
        tape.value(ours.1).unwrap().as_slice().to_vec(),
    );
    let mut tape = Tape::new();
    let theirs = mts3.forward(&mut tape, &batch).unwrap().pred;
    let (tm, tv) = (
        tape.value(theirs.0).unwrap().as_slice(),
        tape.value(theirs.1).unwrap().as_slice(),
    );
    for (a, b) in om.iter().zip(tm).chain(ov.iter().zip(tv)) {
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} vs {b}");
    }
}
