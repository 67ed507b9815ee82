//! Implausible values: a cell far outside what its channel holds in the training split.
//!
//! A single `1e30` among a channel's values (a logging glitch, an int64 sentinel read as a
//! number) is finite, so no NaN check catches it, yet it makes the normalizer's standard
//! deviation huge and every prediction useless. Here a channel's scale is measured robustly on
//! the training split — the median, and the spread `1.4826 · MAD` (the standard deviation for
//! Gaussian data, unmoved by a few wild cells) — and a value is implausible when it lies more
//! than a stated number of spreads from the median.
//!
//! Channels that are nearly constant in most of training (a joint velocity that is zero while
//! the arm rests, a gripper closed in 99.9 % of the steps) have a tiny or zero MAD, although
//! their ordinary motion is far wider: the spread is therefore the larger of `1.4826 · MAD` and
//! the range between the 0.1 % and 99.9 % quantiles divided by 6.18 (the width of that range in
//! standard deviations of a Gaussian, so both agree on Gaussian data, and a few wild cells move
//! neither). Where both are zero, it falls back to `max(1, |median|)`: the rule stays a multiple
//! of something, and a rare value of a constant channel (the gripper opening once) stays
//! plausible while a `1e30` does not. (With the MAD alone, a velocity channel of the Schunk arm
//! at rest in most training steps had a spread of 1e-4, and ordinary motion in another split
//! counted as implausible.)

/// The robust centre and spread of one channel in the training split.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustScale {
    /// The median.
    pub median: f64,
    /// The larger of `1.4826 · MAD` and the 0.1–99.9 % quantile range over 6.18, or the
    /// fallback of the module docs; always positive.
    pub spread: f64,
}

/// A value more than the limit's spreads from its channel's median.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outlier {
    /// Index of the chunk (trajectory or sequence) in the order given.
    pub chunk: usize,
    /// Row (time step) within the chunk.
    pub row: usize,
    /// Channel (column of the rows).
    pub channel: usize,
    /// The value.
    pub value: f32,
    /// Its distance from the channel's median, in spreads.
    pub spreads: f64,
}

/// The [`RobustScale`] of each of the `dim` channels of the rows in `chunks` (row-major, `dim`
/// values a row). Channels without values get median 0 and spread 1.
pub fn robust_scales<'a>(
    chunks: impl IntoIterator<Item = &'a [f32]>,
    dim: usize,
) -> Vec<RobustScale> {
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); dim];
    for chunk in chunks {
        for row in chunk.chunks_exact(dim.max(1)) {
            for (c, v) in row.iter().enumerate() {
                if v.is_finite() {
                    columns[c].push(f64::from(*v));
                }
            }
        }
    }
    columns.into_iter().map(|mut x| scale_of(&mut x)).collect()
}

fn scale_of(x: &mut [f64]) -> RobustScale {
    if x.is_empty() {
        return RobustScale {
            median: 0.0,
            spread: 1.0,
        };
    }
    let median = quantile(x, 0.5);
    let mut dev: Vec<f64> = x.iter().map(|v| (v - median).abs()).collect();
    let mad = quantile(&mut dev, 0.5);
    let range = (quantile(x, 0.999) - quantile(x, 0.001)) / 6.18;
    let mut spread = (1.4826 * mad).max(range);
    if spread <= 0.0 {
        spread = median.abs().max(1.0);
    }
    RobustScale { median, spread }
}

/// The `q` quantile of `x` (nearest rank; reorders `x`).
fn quantile(x: &mut [f64], q: f64) -> f64 {
    let k = ((x.len() - 1) as f64 * q).round() as usize;
    let (_, v, _) = x.select_nth_unstable_by(k, f64::total_cmp);
    *v
}

/// The first value of `chunks` (in chunk, row, channel order) farther than `limit` spreads from
/// its channel's median, and how many such values there are in all.
pub fn find_outliers<'a>(
    chunks: impl IntoIterator<Item = &'a [f32]>,
    scales: &[RobustScale],
    limit: f64,
) -> (Option<Outlier>, usize) {
    let dim = scales.len().max(1);
    let (mut first, mut count) = (None, 0usize);
    for (chunk, values) in chunks.into_iter().enumerate() {
        for (row, cells) in values.chunks_exact(dim).enumerate() {
            for (channel, (v, s)) in cells.iter().zip(scales).enumerate() {
                let spreads = (f64::from(*v) - s.median).abs() / s.spread;
                if spreads > limit {
                    count += 1;
                    first.get_or_insert(Outlier {
                        chunk,
                        row,
                        channel,
                        value: *v,
                        spreads,
                    });
                }
            }
        }
    }
    (first, count)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_of_gaussian_like_data_is_its_standard_deviation_and_ignores_one_wild_cell() {
        // A deterministic sample with median 0 and standard deviation ≈ 1.
        let mut rows: Vec<f32> = (0..10_001)
            .map(|i| {
                let u = (i as f64 + 0.5) / 10_001.0;
                // The inverse of a logistic CDF scaled to unit variance: close enough for MAD.
                ((u / (1.0 - u)).ln() * 3f64.sqrt() / std::f64::consts::PI) as f32
            })
            .collect();
        rows[17] = 1e30;
        let s = robust_scales([rows.as_slice()], 1);
        assert!(s[0].median.abs() < 0.01, "{s:?}");
        // MAD: 0.92; the 0.1–99.9 % range of this logistic sample (tails heavier than a
        // Gaussian's) over 6.18: 1.23. Either is the scale, and the wild cell moves neither.
        assert!((0.85..1.3).contains(&s[0].spread), "{s:?}");
        let (first, count) = find_outliers([rows.as_slice()], &s, 1000.0);
        assert_eq!(count, 1);
        assert_eq!(first.unwrap().row, 17);
    }

    #[test]
    fn a_channel_at_rest_most_of_the_time_keeps_the_spread_of_its_motion() {
        // 90 % of the steps at rest (tiny jitter), 10 % in motion of amplitude 1.
        let rows: Vec<f32> = (0..10_000)
            .map(|i| {
                if i % 10 == 0 {
                    ((i as f32) * 0.37).sin()
                } else {
                    1e-5 * ((i as f32) * 1.3).sin()
                }
            })
            .collect();
        let s = robust_scales([rows.as_slice()], 1);
        assert!(s[0].spread > 0.1, "the motion sets the spread: {s:?}");
        // Motion twice as wide in another part is plausible; a 1e30 is not.
        let other = [2.0f32, -2.0, 0.5];
        assert_eq!(find_outliers([other.as_slice()], &s, 1000.0).1, 0);
        let wild = [0.0f32, 1e30];
        assert_eq!(find_outliers([wild.as_slice()], &s, 1000.0).1, 1);
    }

    #[test]
    fn a_nearly_constant_channel_keeps_a_positive_spread() {
        let mut rows = vec![0.0f32; 10_000];
        rows[3] = 1.0; // a gripper opened once
        let s = robust_scales([rows.as_slice()], 1);
        assert!(s[0].spread > 0.0);
        let (_, count) = find_outliers([rows.as_slice()], &s, 1000.0);
        assert_eq!(count, 0, "a value seen in training is plausible: {s:?}");
        let wild = [0.0f32, 5e6];
        assert_eq!(find_outliers([wild.as_slice()], &s, 1000.0).1, 1);
    }
}
