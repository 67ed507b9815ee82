//! Thinning long series to what a panel can show: at most four points per pixel column.

/// Of each stretch of consecutive points that fall into the same of `columns` pixel columns
/// over `[x0, x1]`, keeps the first, the lowest, the highest and the last, in their order.
/// A line through the kept points reaches the same extremes in every column and enters and
/// leaves it at the same places, so it covers the same pixels up to the stroke's joins, while a
/// 10 000-step horizon shrinks to a few thousand points (smaller SVGs, faster PNGs).
///
/// `pts` must be ordered by x (time series are). Short series come back unchanged.
pub(crate) fn decimate(pts: &[(f64, f64)], x0: f64, x1: f64, columns: u32) -> Vec<(f64, f64)> {
    if pts.len() <= 4 * columns as usize || x1 <= x0 || !(x1 - x0).is_finite() {
        return pts.to_vec();
    }
    let scale = f64::from(columns) / (x1 - x0);
    let column = |x: f64| ((x - x0) * scale).floor() as i64;
    let mut out = Vec::with_capacity(4 * columns as usize + 4);
    let mut start = 0;
    while start < pts.len() {
        let c = column(pts[start].0);
        let mut end = start + 1;
        let (mut lo, mut hi) = (start, start);
        while end < pts.len() && column(pts[end].0) == c {
            if pts[end].1 < pts[lo].1 {
                lo = end;
            }
            if pts[end].1 > pts[hi].1 {
                hi = end;
            }
            end += 1;
        }
        let mut keep = [start, lo, hi, end - 1];
        keep.sort_unstable();
        let mut last = usize::MAX;
        for i in keep {
            if i != last {
                out.push(pts[i]);
                last = i;
            }
        }
        start = end;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_series_are_unchanged() {
        let pts: Vec<(f64, f64)> = (0..40).map(|i| (i as f64, (i * i) as f64)).collect();
        assert_eq!(decimate(&pts, 0.0, 39.0, 10), pts);
    }

    #[test]
    fn every_column_keeps_its_extremes_and_ends() {
        // 10 000 noisy points into 100 columns.
        let mut state = 12345u64;
        let pts: Vec<(f64, f64)> = (0..10_000)
            .map(|i| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (i as f64 * 0.01, (state >> 11) as f64 / (1u64 << 53) as f64)
            })
            .collect();
        let (x0, x1, cols) = (0.0, 99.99, 100);
        let out = decimate(&pts, x0, x1, cols);
        assert!(out.len() <= 4 * (cols as usize + 1), "{}", out.len());
        assert_eq!(out.first(), pts.first());
        assert_eq!(out.last(), pts.last());
        assert!(out.windows(2).all(|w| w[0].0 < w[1].0), "order kept");
        // Against a dense reference: per column, the same min and max, and the first and last
        // point of the column are kept.
        let col = |x: f64| ((x - x0) * f64::from(cols) / (x1 - x0)).floor() as i64;
        for c in 0..=i64::from(cols) {
            let all: Vec<_> = pts.iter().filter(|p| col(p.0) == c).collect();
            let kept: Vec<_> = out.iter().filter(|p| col(p.0) == c).collect();
            if all.is_empty() {
                assert!(kept.is_empty());
                continue;
            }
            let min = |v: &[&(f64, f64)]| v.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
            let max = |v: &[&(f64, f64)]| v.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(min(&all), min(&kept), "column {c}");
            assert_eq!(max(&all), max(&kept), "column {c}");
            assert_eq!(all.first(), kept.first());
            assert_eq!(all.last(), kept.last());
        }
    }
}
