//! Statistics across seeds, as rliable makes them (Agarwal et al. 2021): the interquartile mean
//! and percentile bootstrap intervals over seeds, and the mean curve over seeds with its
//! bootstrap band, on a grid common to the seeds.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Bootstrap resamples of every interval and band (rliable: 2,000 or more).
pub(super) const RESAMPLES: usize = 10_000;
/// Seed of the bootstrap's generator (ChaCha8), fixed so that a report is made the same each
/// time.
pub(super) const BOOTSTRAP_SEED: u64 = 2021;
/// Confidence of the intervals and bands: the 2.5% and 97.5% quantiles.
const LOW_Q: f64 = 0.025;
const HIGH_Q: f64 = 0.975;

/// A confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub(super) struct Interval {
    pub low: f64,
    pub high: f64,
}

/// The arithmetic mean (NaN for no values).
pub(super) fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// The interquartile mean, as scipy's `trim_mean(x, 0.25)` that rliable uses: the values
/// sorted, `floor(n / 4)` of them dropped from each end, the mean of the rest. No fraction of a
/// value is weighted: with fewer than 4 values nothing is dropped (the IQM is the mean), with
/// 5 one is dropped from each end (the mean of the middle 3), with 6 the middle 4.
pub(super) fn iqm(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let cut = sorted.len() / 4;
    mean(&sorted[cut..sorted.len() - cut])
}

/// The `q` quantile (0 <= q <= 1) of `sorted` (ascending, not empty), interpolating linearly
/// between order statistics as numpy's default: at h = (n - 1) q, v[floor h] + (h - floor h)
/// (v[floor h + 1] - v[floor h]).
pub(super) fn quantile(sorted: &[f64], q: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * q;
    let below = h.floor() as usize;
    let above = (below + 1).min(sorted.len() - 1);
    sorted[below] + (h - below as f64) * (sorted[above] - sorted[below])
}

/// `resamples` bootstrap draws of `n` indices from 0..n with replacement, from ChaCha8 seeded
/// with `seed`.
pub(super) fn resample_indices(n: usize, resamples: usize, seed: u64) -> Vec<Vec<usize>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..resamples)
        .map(|_| (0..n).map(|_| rng.random_range(0..n)).collect())
        .collect()
}

/// The 2.5% and 97.5% quantiles of `statistics` (one per resample).
fn percentile_interval(mut statistics: Vec<f64>) -> Interval {
    statistics.sort_by(f64::total_cmp);
    Interval {
        low: quantile(&statistics, LOW_Q),
        high: quantile(&statistics, HIGH_Q),
    }
}

/// The percentile bootstrap interval of `statistic` over `values`: the statistic of each
/// resample (`resamples`, as `resample_indices` draws them), and the 2.5% and 97.5% quantiles
/// of those.
pub(super) fn bootstrap_interval(
    values: &[f64],
    statistic: fn(&[f64]) -> f64,
    resamples: &[Vec<usize>],
) -> Interval {
    let mut drawn = vec![0.0; values.len()];
    let statistics = resamples
        .iter()
        .map(|indices| {
            for (d, &i) in drawn.iter_mut().zip(indices) {
                *d = values[i];
            }
            statistic(&drawn)
        })
        .collect();
    percentile_interval(statistics)
}

/// At each grid point, the mean over the seeds' `curves` (each the seed's values at the grid
/// points) and its percentile bootstrap band: the seeds resampled (`resamples`, the same draws
/// at every point), the mean of each resample, their 2.5% and 97.5% quantiles.
pub(super) fn mean_band(curves: &[Vec<f64>], resamples: &[Vec<usize>]) -> Vec<(f64, Interval)> {
    let points = curves.first().map_or(0, Vec::len);
    (0..points)
        .map(|k| {
            let at: Vec<f64> = curves.iter().map(|c| c[k]).collect();
            (mean(&at), bootstrap_interval(&at, mean, resamples))
        })
        .collect()
}

/// The curve `points` (x ascending, ties allowed) at `x`, interpolated linearly between its
/// neighbours (the later of points at the same x); None outside the curve's first and last x.
pub(super) fn interpolate(points: &[(f64, f64)], x: f64) -> Option<f64> {
    let after = points.partition_point(|p| p.0 <= x);
    if after == 0 {
        return None;
    }
    let (x0, y0) = points[after - 1];
    match points.get(after) {
        Some(&(x1, y1)) => Some(y0 + (x - x0) / (x1 - x0) * (y1 - y0)),
        None => (x == x0).then_some(y0),
    }
}

/// `n` (at least 2) evenly spaced x from the latest first x of `curves` to the earliest last
/// x, where every curve has a value; None if the curves do not overlap.
pub(super) fn common_grid(curves: &[&[(f64, f64)]], n: usize) -> Option<Vec<f64>> {
    let mut start = f64::MIN;
    let mut end = f64::MAX;
    for curve in curves {
        start = start.max(curve.first()?.0);
        end = end.min(curve.last()?.0);
    }
    if curves.is_empty() || start > end {
        return None;
    }
    let mut grid: Vec<f64> = (0..n)
        .map(|k| (start + (end - start) * k as f64 / (n - 1) as f64).min(end))
        .collect();
    // Exactly the shortest curve's end, where rounding might have stepped past it.
    *grid.last_mut().expect("n >= 2") = end;
    Some(grid)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn iqm_drops_a_whole_quarter_from_each_end_as_scipy_trim_mean() {
        // n = 4: floor(4/4) = 1 dropped each end: mean of 2, 3.
        assert!(close(iqm(&[4.0, 1.0, 3.0, 2.0]), 2.5));
        // n = 5: floor(5/4) = 1: mean of 2, 3, 4 = 3 (the 100 is dropped).
        assert!(close(iqm(&[100.0, 2.0, 3.0, 4.0, -50.0]), 3.0));
        // n = 3: floor(3/4) = 0, nothing dropped: the mean (1 + 2 + 9) / 3 = 4, not the
        // median 2.
        assert!(close(iqm(&[9.0, 1.0, 2.0]), 4.0));
        // n = 6: floor(6/4) = 1 (not the 1.5 rounded up): (1 + 2 + 3 + 10) / 4 = 4.
        assert!(close(iqm(&[100.0, 0.0, 1.0, 2.0, 3.0, 10.0]), 4.0));
        // n = 7: floor(7/4) = 1: (1 + 2 + 3 + 4 + 10) / 5 = 4; dropping 2 would give 3.
        assert!(close(iqm(&[20.0, 0.0, 10.0, 1.0, 4.0, 2.0, 3.0]), 4.0));
        // n = 8: floor(8/4) = 2: mean of 3, 4, 5, 6 = 4.5, though 0 and 1000 are far out.
        assert!(close(
            iqm(&[0.0, 1000.0, 3.0, 4.0, 5.0, 6.0, 2.0, 7.0]),
            4.5
        ));
        assert!(close(iqm(&[0.4]), 0.4));
    }

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        let v = [0.0, 10.0, 20.0, 40.0];
        // h = 3 q: 0.025 -> 0.075 -> 0.75; 0.975 -> 2.925 -> 20 + 0.925 * 20 = 38.5.
        assert!(close(quantile(&v, 0.025), 0.75));
        assert!(close(quantile(&v, 0.975), 38.5));
        assert!(close(quantile(&v, 0.5), 15.0));
        assert!(close(quantile(&v, 1.0), 40.0));
        assert!(close(quantile(&[3.0], 0.975), 3.0));
    }

    #[test]
    fn the_bootstrap_interval_is_the_quantiles_of_the_resampled_statistic() {
        // Values 0 and 10; the four resamples give means 0, 5, 5, 10: quantiles at h = 0.075
        // (0.375) and h = 2.925 (5 + 0.925 * 5 = 9.625).
        let resamples = [vec![0, 0], vec![0, 1], vec![1, 0], vec![1, 1]];
        let i = bootstrap_interval(&[0.0, 10.0], mean, &resamples);
        assert!(close(i.low, 0.375) && close(i.high, 9.625), "{i:?}");
        // The IQM of 2 values is their mean, the same interval.
        assert_eq!(bootstrap_interval(&[0.0, 10.0], iqm, &resamples), i);
        // With many draws each resample is all 0s or all 10s a quarter of the time: the 2.5%
        // and 97.5% quantiles are 0 and 10.
        let drawn = resample_indices(2, RESAMPLES, BOOTSTRAP_SEED);
        assert_eq!(drawn.len(), RESAMPLES);
        let i = bootstrap_interval(&[0.0, 10.0], mean, &drawn);
        assert_eq!((i.low, i.high), (0.0, 10.0));
        let both_zero = drawn.iter().filter(|d| d == &&vec![0, 0]).count() as f64;
        assert!((both_zero / RESAMPLES as f64 - 0.25).abs() < 0.02);
        // Seeded: the same draws every time; one seed: no spread.
        assert_eq!(drawn, resample_indices(2, RESAMPLES, BOOTSTRAP_SEED));
        let one = bootstrap_interval(&[0.3], mean, &resample_indices(1, 100, 0));
        assert_eq!((one.low, one.high), (0.3, 0.3));
    }

    #[test]
    fn the_band_is_the_bootstrap_of_the_mean_at_each_point() {
        // Two seeds at three points; resamples {0,0}, {0,1}, {1,0}, {1,1}.
        let resamples = [vec![0, 0], vec![0, 1], vec![1, 0], vec![1, 1]];
        let band = mean_band(&[vec![0.0, 1.0, 2.0], vec![10.0, 1.0, 6.0]], &resamples);
        assert_eq!(band.len(), 3);
        assert!(close(band[0].0, 5.0));
        assert!(close(band[0].1.low, 0.375) && close(band[0].1.high, 9.625));
        assert_eq!(
            band[1],
            (
                1.0,
                Interval {
                    low: 1.0,
                    high: 1.0
                }
            )
        );
        // Means 2, 4, 4, 6: 2 + 0.075 * 2 = 2.15 and 4 + 0.925 * 2 = 5.85.
        assert!(close(band[2].0, 4.0));
        assert!(close(band[2].1.low, 2.15) && close(band[2].1.high, 5.85));
    }

    #[test]
    fn curves_are_interpolated_onto_a_grid_where_all_have_values() {
        let a = [(0.0, 0.0), (2.0, 4.0), (2.0, 6.0), (4.0, 10.0)];
        assert_eq!(interpolate(&a, 1.0), Some(2.0));
        assert_eq!(interpolate(&a, 2.0), Some(6.0), "the later of two points");
        assert_eq!(interpolate(&a, 3.0), Some(8.0));
        assert_eq!(interpolate(&a, 4.0), Some(10.0));
        assert_eq!(interpolate(&a, 4.5), None);
        assert_eq!(interpolate(&a, -0.1), None);
        // b starts at 1 and ends at 3: the grid runs from 1 to 3.
        let b = [(1.0, 0.0), (3.0, 1.0)];
        assert_eq!(
            common_grid(&[&a, &b], 5),
            Some(vec![1.0, 1.5, 2.0, 2.5, 3.0])
        );
        let c = [(5.0, 0.0), (6.0, 1.0)];
        assert_eq!(common_grid(&[&b, &c], 5), None);
        assert_eq!(common_grid(&[&a, &[]], 5), None);
    }
}
