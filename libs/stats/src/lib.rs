//! Order statistics, defined once for the whole project: the launcher's latency percentiles,
//! the sweep report's medians, p95 and bootstrap intervals, and the benchmarks all use these.

/// The `q`-quantile (0 ≤ q ≤ 1) of `sorted` (ascending), interpolated linearly between the
/// order statistics around position q·(n − 1): numpy's default, and what spreadsheets call
/// PERCENTILE.INC. NaN for an empty slice.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    debug_assert!((0.0..=1.0).contains(&q), "quantile {q} outside [0, 1]");
    let pos = q * (sorted.len() - 1) as f64;
    let (i, frac) = (pos.floor() as usize, pos - pos.floor());
    let next = sorted[(i + 1).min(sorted.len() - 1)];
    sorted[i] + frac * (next - sorted[i])
}

/// [`quantile`] of integer samples (durations in ns, say), sorted ascending.
pub fn quantile_u64(sorted: &[u64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (i, frac) = (pos.floor() as usize, pos - pos.floor());
    let next = sorted[(i + 1).min(sorted.len() - 1)];
    sorted[i] as f64 + frac * (next as f64 - sorted[i] as f64)
}

/// Sorts `values` (total order: NaN last) and returns their median.
pub fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    quantile(values, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_between_order_statistics() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 4.0);
        assert_eq!(quantile(&v, 0.5), 2.5);
        // numpy.percentile([1, 2, 3, 4], 95) = 3.85
        assert!((quantile(&v, 0.95) - 3.85).abs() < 1e-12);
        assert!(quantile(&[], 0.5).is_nan());
        assert_eq!(quantile_u64(&[10, 20, 30, 40], 0.5), 25.0);
        assert!(quantile_u64(&[], 0.5).is_nan());
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
    }
}
