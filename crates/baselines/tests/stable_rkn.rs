//! `stable_transitions` for the RKN and HiP-RSSM, proven on random parameters rather than
//! observed on trained ones: whatever values an optimiser step leaves in the bases, the
//! projection the trainer applies after it (`Forecaster::constrain`) makes every basis of
//! spectral norm at most `r = STABLE_RADIUS < 1`, so every mixture `A_t = Σ αₖ A⁽ᵏ⁾` the filter
//! forms contracts: through the belief algebra's own `mixed_transition_predict` (the code the
//! filter runs), `‖μ⁻‖₂ ≤ r ‖μ⁺‖₂` and the factorized covariance `‖Σ⁻‖₂ ≤ r² ‖Σ⁺‖₂` without
//! noise or inputs (docs/math.md (M42a)).

use mts3_baselines::{HipRssm, HipRssmConfig, Rkn, RknConfig};
use mts3_belief::{BeliefMut, BeliefRef, STABLE_RADIUS, mixed_transition_predict, spectral_norm};
use mts3_train::Forecaster;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const M: usize = 3;
const K: usize = 4;

fn config(stable: bool) -> RknConfig {
    RknConfig {
        obs_dim: 2,
        act_dim: 1,
        window: 3,
        latent: M,
        bases: K,
        encoder_hidden: 4,
        control_hidden: 3,
        decoder_hidden: 4,
        stable_transitions: stable,
        ..RknConfig::default()
    }
}

/// `‖Σ‖₂` of a factorized covariance row `[σu | σl | σs]`: the largest `|λ|` of its 2 × 2 blocks
/// `[[σu_i, σs_i], [σs_i, σl_i]]`, one per latent index.
fn cov_norm(cov: &[f64]) -> f64 {
    (0..M)
        .map(|i| {
            let (a, d, b) = (cov[i], cov[M + i], cov[2 * M + i]);
            let (mid, half) = ((a + d) / 2.0, (((a - d) / 2.0).powi(2) + b * b).sqrt());
            (mid + half).abs().max((mid - half).abs())
        })
        .fold(0.0, f64::max)
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// The stable bases of a model whose bases were overwritten with `scale`-sized noise, then
/// projected as after an optimiser step.
fn projected_bases(seed: u64, scale: f64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut net = Rkn::<f32>::new(config(true).check().unwrap(), seed).unwrap();
    let id = net.parts.basis;
    for v in net.store.value_mut(id).unwrap().as_mut_slice() {
        *v = (rng.random_range(-1.0..1.0) * scale) as f32;
    }
    net.constrain().unwrap();
    let b = net.store.value(id).unwrap().as_slice().to_vec();
    b.into_iter().map(f64::from).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn every_mixture_of_stable_bases_contracts_mean_and_covariance(
        seed in any::<u64>(),
        scale in 0.01f64..20.0,
        logits in proptest::collection::vec(-8.0f64..8.0, K),
        mean in proptest::collection::vec(-10.0f64..10.0, 2 * M),
        var in proptest::collection::vec(0.01f64..10.0, 2 * M),
        corr in proptest::collection::vec(-0.99f64..0.99, M),
    ) {
        let basis = projected_bases(seed, scale);
        let n2 = 2 * M;
        for k in 0..K {
            let nk = spectral_norm(&basis[k * n2 * n2..(k + 1) * n2 * n2], n2).unwrap();
            prop_assert!(nk <= STABLE_RADIUS * (1.0 + 1e-6), "basis {k}: ‖A‖₂ = {nk}");
        }
        // α = softmax(logits), as the filter's coefficient net gives it.
        let top = logits.iter().cloned().fold(f64::MIN, f64::max);
        let e: Vec<f64> = logits.iter().map(|l| (l - top).exp()).collect();
        let alpha: Vec<f64> = e.iter().map(|v| v / e.iter().sum::<f64>()).collect();
        // A valid factorized covariance: each 2 × 2 block positive definite.
        let mut cov = var.clone();
        cov.extend((0..M).map(|i| corr[i] * (var[i] * var[M + i]).sqrt()));
        let (mut mean_out, mut cov_out) = (vec![0.0; n2], vec![0.0; 3 * M]);
        let mut scratch = vec![0.0; n2 * n2];
        mixed_transition_predict(
            BeliefRef::new(&mean, &cov, M).unwrap(),
            &alpha,
            &basis,
            K,
            &vec![0.0; n2],
            None,
            &vec![0.0; n2],
            &mut scratch,
            BeliefMut::new(&mut mean_out, &mut cov_out, M).unwrap(),
        )
        .unwrap();
        let mixed = spectral_norm(&scratch, n2).unwrap();
        prop_assert!(mixed <= STABLE_RADIUS * (1.0 + 1e-6), "‖A_t‖₂ = {mixed}");
        let r = STABLE_RADIUS * (1.0 + 1e-6);
        prop_assert!(norm(&mean_out) <= r * norm(&mean) + 1e-9,
            "‖μ⁻‖ = {} > r ‖μ⁺‖ = {}", norm(&mean_out), r * norm(&mean));
        prop_assert!(cov_norm(&cov_out) <= r * r * cov_norm(&cov) + 1e-9,
            "‖Σ⁻‖ = {} > r² ‖Σ⁺‖ = {}", cov_norm(&cov_out), r * r * cov_norm(&cov));
    }
}

#[test]
fn stable_rkn_and_hip_rssm_start_contractive_and_the_papers_do_not() {
    let n2 = 2 * M;
    let norms = |b: &[f32]| -> Vec<f64> {
        (0..K)
            .map(|k| spectral_norm(&b[k * n2 * n2..(k + 1) * n2 * n2], n2).unwrap())
            .collect()
    };
    let paper = Rkn::<f32>::new(config(false).check().unwrap(), 1).unwrap();
    let b = paper.store.value(paper.parts.basis).unwrap();
    // The paper's initial bases, [[I, 0.2I], [−0.2I, I]] ± 0.01, grow √1.04 a step.
    assert!(
        norms(b.as_slice()).iter().all(|&n| n > 1.0),
        "{:?}",
        norms(b.as_slice())
    );
    let stable = Rkn::<f32>::new(config(true).check().unwrap(), 1).unwrap();
    let b = stable.store.value(stable.parts.basis).unwrap();
    assert!(
        norms(b.as_slice())
            .iter()
            .all(|&n| n <= STABLE_RADIUS * (1.0 + 1e-6))
    );
    let r = config(true);
    let hip = HipRssm::new(
        HipRssmConfig {
            obs_dim: r.obs_dim,
            act_dim: r.act_dim,
            window: r.window,
            latent: r.latent,
            bases: r.bases,
            task_hidden: 3,
            stable_transitions: true,
            ..HipRssmConfig::default()
        }
        .check()
        .unwrap(),
        1,
    )
    .unwrap();
    let b = hip.store.value(hip.parts.basis).unwrap();
    assert!(
        norms(b.as_slice())
            .iter()
            .all(|&n| n <= STABLE_RADIUS * (1.0 + 1e-6))
    );
}
