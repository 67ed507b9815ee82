//! CEM's elite refit and MPPI's weights against straightforward f64 references, ties and
//! diverged (`+∞`) candidates included.

use mts3_plan::{elite_update, mppi_weights};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn the_elite_refit_is_the_mean_and_std_of_the_lowest_costs() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for case in 0..50 {
        let (k, width, elites) = (rng.random_range(2..40), rng.random_range(1..7), 0);
        let elites = elites + rng.random_range(1..=k);
        let plans: Vec<f32> = (0..k * width)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        // Costs from a few levels, so that ties occur, and some candidates diverged.
        let costs: Vec<f32> = (0..k)
            .map(|_| match rng.random_range(0..6) {
                0 => f32::INFINITY,
                l => l as f32 * 0.5,
            })
            .collect();
        let (mut mean, mut std, mut order) = (vec![0.0; width], vec![0.0; width], Vec::new());
        let got = elite_update(
            &plans, &costs, width, elites, &mut order, &mut mean, &mut std,
        );

        // The reference: sort (cost, index) pairs, drop the diverged, take the first elites.
        let mut pairs: Vec<(f64, usize)> = costs
            .iter()
            .enumerate()
            .filter(|(_, c)| c.is_finite())
            .map(|(i, &c)| (f64::from(c), i))
            .collect();
        pairs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        if pairs.is_empty() {
            assert_eq!(got, None, "case {case}");
            continue;
        }
        let chosen: Vec<usize> = pairs.iter().take(elites).map(|p| p.1).collect();
        assert_eq!(got, Some(chosen[0]), "case {case}: the best");
        for j in 0..width {
            let vals: Vec<f64> = chosen
                .iter()
                .map(|&i| f64::from(plans[i * width + j]))
                .collect();
            let mu = vals.iter().sum::<f64>() / vals.len() as f64;
            let var = vals.iter().map(|v| (v - mu).powi(2)).sum::<f64>() / vals.len() as f64;
            assert!(
                (f64::from(mean[j]) - mu).abs() <= 1e-5,
                "case {case} mean {j}"
            );
            assert!(
                (f64::from(std[j]) - var.sqrt()).abs() <= 1e-4,
                "case {case} std {j}"
            );
        }
    }
}

#[test]
fn mppi_weights_are_the_normalised_exponentials_of_the_costs() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for case in 0..50 {
        let k = rng.random_range(1..60);
        let lambda: f32 = rng.random_range(0.01..10.0);
        let costs: Vec<f32> = (0..k)
            .map(|_| {
                if rng.random_range(0..8) == 0 {
                    f32::INFINITY
                } else {
                    rng.random_range(0.0..100.0)
                }
            })
            .collect();
        let mut w = vec![0.0; k];
        let ok = mppi_weights(&costs, lambda, &mut w);
        let finite: Vec<f64> = costs
            .iter()
            .filter(|c| c.is_finite())
            .map(|&c| f64::from(c))
            .collect();
        if finite.is_empty() {
            assert!(!ok && w.iter().all(|&v| v == 0.0), "case {case}");
            continue;
        }
        assert!(ok);
        // The reference in f64, straight from the definition (shifted by the minimum only to
        // stay in range; the shift cancels).
        let min = finite.iter().copied().fold(f64::INFINITY, f64::min);
        let e: Vec<f64> = costs
            .iter()
            .map(|&c| {
                if c.is_finite() {
                    (-(f64::from(c) - min) / f64::from(lambda)).exp()
                } else {
                    0.0
                }
            })
            .collect();
        let z: f64 = e.iter().sum();
        for (i, (&got, want)) in w.iter().zip(&e).enumerate() {
            assert!(
                (f64::from(got) - want / z).abs() <= 1e-6,
                "case {case} weight {i}"
            );
        }
        assert!((w.iter().map(|&v| f64::from(v)).sum::<f64>() - 1.0).abs() <= 1e-5);
    }
}
