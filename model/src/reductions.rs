//! Vectorised reductions over the policy's 1.28 M parameters.

/// Lanes of the reductions below: independent partial sums let the compiler use SIMD, where
/// one running sum would serialise 1.28 M additions (about 1 ms per update).
const LANES: usize = 16;

/// Sum of squares, in `LANES` partial f32 sums over blocks, each block added in f64.
pub(crate) fn sum_of_squares(values: &[f32]) -> f64 {
    values
        .chunks(LANES * 256)
        .map(|block| {
            let mut lanes = [0.0f32; LANES];
            let mut chunks = block.chunks_exact(LANES);
            for chunk in &mut chunks {
                for (lane, &x) in lanes.iter_mut().zip(chunk) {
                    *lane += x * x;
                }
            }
            let rest: f32 = chunks.remainder().iter().map(|x| x * x).sum();
            lanes.iter().map(|&l| l as f64).sum::<f64>() + rest as f64
        })
        .sum()
}

/// Whether every value is finite: `x * 0` is 0 for finite `x` and NaN for infinite or NaN
/// `x`, so a sum of them is 0 exactly when all are finite, and it vectorises.
pub(crate) fn all_finite(values: &[f32]) -> bool {
    let mut lanes = [0.0f32; LANES];
    let mut chunks = values.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (lane, &x) in lanes.iter_mut().zip(chunk) {
            *lane += x * 0.0;
        }
    }
    lanes.iter().all(|l| *l == 0.0) && chunks.remainder().iter().all(|x| x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 7.0)
            .collect()
    }

    #[test]
    fn sum_of_squares_matches_the_plain_sum_for_any_length() {
        assert_eq!(sum_of_squares(&[]), 0.0);
        assert_eq!(sum_of_squares(&[3.0, 4.0]), 25.0);
        for n in [1, 15, 16, 17, 4095, 4096, 4097, 1_280_000] {
            let v = values(n);
            let plain: f64 = v.iter().map(|&x| (x as f64) * (x as f64)).sum();
            let ours = sum_of_squares(&v);
            assert!(
                (ours - plain).abs() <= 1e-6 * plain,
                "n = {n}: {ours} vs {plain}"
            );
        }
    }

    #[test]
    fn all_finite_finds_any_infinite_or_nan_value() {
        assert!(all_finite(&[]));
        for n in [1, 15, 16, 17, 100] {
            let v = values(n);
            assert!(all_finite(&v));
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                for at in [0, n / 2, n - 1] {
                    let mut w = v.clone();
                    w[at] = bad;
                    assert!(!all_finite(&w), "n = {n}, {bad} at {at}");
                }
            }
        }
    }
}
