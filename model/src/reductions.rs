//! Vectorised reductions over the policy's 1.28 M parameters.

/// Lanes of the reductions below: independent partial sums let the compiler use SIMD, where
/// one running sum would serialise 1.28 M additions (about 1 ms per update).
const LANES: usize = 16;

/// Values a block of [`sum_of_squares`] sums in f32 before adding it in f64.
const BLOCK: usize = LANES * 256;

/// Sum of squares, in `LANES` partial f32 sums over blocks, each block added in f64.
pub(crate) fn sum_of_squares(values: &[f32]) -> f64 {
    values
        .chunks(BLOCK)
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

/// [`sum_of_squares`] of `values` whose every value outside `rows` (rows of `width` values)
/// is 0 (each row listed once), reading only those rows. It is the same sum to the bit: each lane of a block gets
/// the rows' squares in the order it would have, a square of 0 adds exactly nothing, and a
/// block of zeros adds exactly 0.
pub(crate) fn sum_of_squares_of_rows(values: &[f32], width: usize, rows: &[u32]) -> f64 {
    if values.is_empty() {
        return sum_of_squares(values);
    }
    let mut rows = rows.to_vec();
    rows.sort_unstable();
    let len = values.len();
    // Each block's lane sums and remainder sum, in f32 as `sum_of_squares` keeps them.
    let mut blocks: Vec<f64> = Vec::new();
    let mut current: Option<(usize, [f32; LANES], f32)> = None;
    let finish = |(_, lanes, rest): (usize, [f32; LANES], f32)| {
        lanes.iter().map(|&l| l as f64).sum::<f64>() + rest as f64
    };
    for &row in &rows {
        let (mut from, end) = (row as usize * width, (row as usize + 1) * width);
        while from < end {
            let block = from / BLOCK;
            let block_end = ((block + 1) * BLOCK).min(len);
            // Where the block's whole groups of LANES end: values past it are its remainder.
            let in_lanes = block * BLOCK + (block_end - block * BLOCK) / LANES * LANES;
            let to = end.min(block_end);
            if current.is_some_and(|(b, _, _)| b != block) {
                blocks.extend(current.take().map(finish));
            }
            let (_, lanes, rest) = current.get_or_insert((block, [0.0; LANES], -0.0));
            let lanes_to = to.min(in_lanes);
            // BLOCK is a multiple of LANES, so value e goes to lane e % LANES: singly up to a
            // multiple of LANES, then in whole groups (which vectorise), then singly again.
            let mut e = from;
            while e < lanes_to && e % LANES != 0 {
                lanes[e % LANES] += values[e] * values[e];
                e += 1;
            }
            let groups_to = e + lanes_to.saturating_sub(e) / LANES * LANES;
            for group in values[e..groups_to].chunks_exact(LANES) {
                for (lane, &x) in lanes.iter_mut().zip(group) {
                    *lane += x * x;
                }
            }
            e = groups_to;
            while e < lanes_to {
                lanes[e % LANES] += values[e] * values[e];
                e += 1;
            }
            for &x in &values[e.max(in_lanes).min(to)..to] {
                *rest += x * x;
            }
            from = to;
        }
    }
    blocks.extend(current.map(finish));
    std::iter::once(0.0).chain(blocks).sum()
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
    fn the_sum_over_written_rows_is_the_whole_sum_to_the_bit() {
        // Rows of 200 in blocks of 4,096: rows that straddle blocks, the last block's remainder
        // (100 x 203 = 20,300 values), rows listed out of order, and no rows at all.
        for (width, rows) in [
            (200, vec![0, 20, 21, 40, 63]),
            (203, vec![99, 3, 41, 20, 0]),
            (203, vec![]),
            (7, vec![5]),
        ] {
            let total = 100 * width;
            let mut v = vec![0.0f32; total];
            for &r in &rows {
                for (k, x) in v[r * width..(r + 1) * width].iter_mut().enumerate() {
                    *x = ((r * 31 + k * 7) % 97) as f32 / 13.0 - 3.0;
                }
            }
            let rows: Vec<u32> = rows.iter().map(|&r| r as u32).collect();
            let whole = sum_of_squares(&v);
            let written = sum_of_squares_of_rows(&v, width, &rows);
            assert_eq!(
                written.to_bits(),
                whole.to_bits(),
                "width {width}, rows {rows:?}"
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
