//! Statistical and reproducibility properties of the training masks (docs/math.md §13).
//!
//! Bounds are 5 standard errors of the binomial estimate, so a correct sampler fails with
//! probability below 1e-6 per assertion, while a wrong rate (e.g. 0.80 instead of 0.85 per step,
//! or window rate p_task instead of p_task / 2) is far outside them.

use mts3_data::{Curriculum, MaskSampler, TrainMaskConfig};

fn sampler(h: usize, seed: u64) -> MaskSampler {
    MaskSampler::new(TrainMaskConfig::paper(h).check().unwrap(), seed)
}

fn within(observed: f64, expected: f64, trials: usize, what: &str) {
    let se = (expected * (1.0 - expected) / trials as f64).sqrt();
    assert!(
        (observed - expected).abs() <= 5.0 * se + 1e-12,
        "{what}: {observed} vs expected {expected} (±{})",
        5.0 * se
    );
}

#[test]
fn step_rate_without_window_masking_is_0_85() {
    let mut s = sampler(10, 1);
    let (b, t) = (64, 100);
    let mut hits = 0usize;
    let batches = 20;
    for _ in 0..batches {
        let m = s.sample(b, t, 0.0).unwrap();
        assert!(m.window_observed().iter().all(|&w| w));
        hits += m.observed().iter().filter(|&&o| o).count();
    }
    let n = batches * b * t;
    within(hits as f64 / n as f64, 0.85, n, "per-step observed rate");
}

#[test]
fn window_rate_is_uniform_up_to_p_task_and_first_window_is_kept() {
    // p ~ U(0, p_task) per batch, so a window other than the first is masked with mean rate
    // p_task / 2. Batches are the independent unit here: average per-batch rates.
    let (h, t, b, p_task) = (5, 50, 32, 0.6);
    let mut s = sampler(h, 2);
    let k = t / h;
    let batches = 2000;
    let mut rates = Vec::with_capacity(batches);
    for _ in 0..batches {
        let m = s.sample(b, t, p_task).unwrap();
        let w = m.window_observed();
        assert!(
            w[..b].iter().all(|&o| o),
            "first window must never be masked"
        );
        // Every step of a masked window is masked.
        for win in 0..k {
            for i in 0..b {
                if !w[win * b + i] {
                    assert!((win * h..(win + 1) * h).all(|st| !m.is_observed(i, st)));
                }
            }
        }
        let masked = w[b..].iter().filter(|&&o| !o).count();
        rates.push(masked as f64 / ((k - 1) * b) as f64);
    }
    let mean = rates.iter().sum::<f64>() / batches as f64;
    // Var of the per-batch rate ≈ Var(p) = p_task² / 12 (plus a small binomial part).
    let se = (p_task * p_task / 12.0 / batches as f64).sqrt() * 1.2;
    assert!(
        (mean - p_task / 2.0).abs() < 5.0 * se,
        "mean window mask rate {mean}, expected {}",
        p_task / 2.0
    );
    // Uniform: the largest per-batch rate approaches p_task, none exceeds it by much.
    let max = rates.iter().cloned().fold(0.0, f64::max);
    assert!(
        max > 0.8 * p_task && max < p_task + 0.2,
        "max per-batch rate {max}"
    );
}

#[test]
fn masks_are_reproducible_from_the_seed() {
    let draw = |seed| {
        let mut s = sampler(4, seed);
        (0..5)
            .map(|e| {
                s.sample(3, 17, Curriculum::default().p_task(e * 10))
                    .unwrap()
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(draw(42), draw(42));
    assert_ne!(draw(42), draw(43));
    // sample_into produces the same stream as sample.
    let mut a = sampler(4, 9);
    let mut b = sampler(4, 9);
    let mut m = a.sample(3, 17, 0.3).unwrap();
    let first = b.sample(3, 17, 0.3).unwrap();
    assert_eq!(m, first);
    a.sample_into(&mut m, 0.5).unwrap();
    assert_eq!(m, b.sample(3, 17, 0.5).unwrap());
}

#[test]
fn last_window_may_be_partial() {
    let mut s = sampler(4, 3);
    let m = s.sample(2, 10, 1.0).unwrap();
    assert_eq!(m.n_windows(), 3);
    assert_eq!(m.window_observed().len(), 6);
}

#[test]
fn first_window_fully_observed_option() {
    let cfg = TrainMaskConfig {
        first_window_fully_observed: true,
        ..TrainMaskConfig::paper(5)
    };
    let mut s = MaskSampler::new(cfg.check().unwrap(), 4);
    let (b, t) = (16, 30);
    let mut later = 0usize;
    for _ in 0..50 {
        let m = s.sample(b, t, 0.75).unwrap();
        for i in 0..b {
            assert!((0..5).all(|st| m.is_observed(i, st)));
        }
        later += (5..t)
            .flat_map(|st| m.step(st).iter())
            .filter(|&&o| !o)
            .count();
    }
    assert!(later > 0, "later windows are still masked");
}

mod invariants {
    use mts3_data::{MaskSampler, TrainMaskConfig, eval_mask};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn training_mask_structure(
            b in 1usize..6, t in 1usize..40, h in 1usize..9, p_task in 0.0f64..=1.0,
            step in 0.0f64..=1.0, seed in any::<u64>(),
        ) {
            let cfg = TrainMaskConfig { step_observed: step, ..TrainMaskConfig::paper(h) };
            let mut s = MaskSampler::new(cfg.check().unwrap(), seed);
            let m = s.sample(b, t, p_task).unwrap();
            prop_assert_eq!(m.observed().len(), b * t);
            prop_assert_eq!(m.window_observed().len(), b * t.div_ceil(h));
            for i in 0..b {
                prop_assert!(m.window_observed()[i], "first window never masked");
                for st in 0..t {
                    if !m.window_observed()[(st / h) * b + i] {
                        prop_assert!(!m.is_observed(i, st));
                    }
                }
            }
            if step == 1.0 && p_task == 0.0 {
                prop_assert!(m.observed().iter().all(|&o| o));
            }
            // Same seed, same mask.
            let mut again = MaskSampler::new(cfg.check().unwrap(), seed);
            prop_assert_eq!(again.sample(b, t, p_task).unwrap(), m);
        }

        #[test]
        fn eval_mask_is_a_prefix(b in 1usize..5, h in 1usize..8, k in 1usize..5, extra in 0usize..20) {
            let t = k * h + extra;
            let m = eval_mask(b, t, h, k).unwrap();
            for i in 0..b {
                for st in 0..t {
                    prop_assert_eq!(m.is_observed(i, st), st < k * h);
                }
            }
        }
    }
}
