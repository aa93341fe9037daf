//! Correlation of a sequence of values with its frame index: the three VOC variants.
//!
//! Each returns `None` when the values are constant (the coefficient is undefined there;
//! scipy returns NaN). The frame index `1..=T` is strictly increasing, so it has no ties and
//! its ranks are the index itself.

use crate::rank::ranks_and_ties;

/// Pearson correlation of `values` with `0..T` (two-pass, like `scipy.stats.pearsonr`).
pub(crate) fn pearson_with_index(values: &[f64]) -> Option<f64> {
    let n = values.len() as f64;
    let mean_v = values.iter().sum::<f64>() / n;
    let mean_t = (n - 1.0) / 2.0;
    let (mut cov, mut var_v, mut var_t) = (0.0, 0.0, 0.0);
    for (t, &v) in values.iter().enumerate() {
        let dv = v - mean_v;
        let dt = t as f64 - mean_t;
        cov += dv * dt;
        var_v += dv * dv;
        var_t += dt * dt;
    }
    if var_v == 0.0 || values.iter().all(|&v| v == values[0]) {
        return None;
    }
    Some((cov / (var_v.sqrt() * var_t.sqrt())).clamp(-1.0, 1.0))
}

/// Spearman correlation of `values` with the frame index: Pearson of their average ranks.
///
/// Without ties this equals `1 - 6 Σ d² / (T (T² - 1))`, computed in exact integer steps, so a
/// strictly increasing sequence gives exactly 1.
pub(crate) fn spearman_with_index(values: &[f64]) -> Option<f64> {
    let (ranks, tied) = ranks_and_ties(values);
    if tied {
        return pearson_with_index(&ranks);
    }
    let n = values.len() as f64;
    let sum_d2: f64 = ranks
        .iter()
        .enumerate()
        .map(|(t, &r)| (r - (t + 1) as f64).powi(2))
        .sum();
    Some(1.0 - 6.0 * sum_d2 / (n * (n * n - 1.0)))
}

/// Kendall's tau-b of `values` with the frame index (as `scipy.stats.kendalltau`, variant b).
///
/// With no ties in the index, `tau_b = (C - D) / sqrt(n0 (n0 - n1))`, `n0 = T(T-1)/2`, `n1` the
/// number of tied value pairs. Knight's algorithm: as the index is already sorted, the
/// discordant pairs `D` are the inversions of `values`, counted by a merge sort, and
/// `C = n0 - n1 - D`; O(T log T), so a million-frame trajectory takes well under a second.
pub(crate) fn kendall_with_index(values: &[f64]) -> Option<f64> {
    let n = values.len();
    let mut sorted = values.to_vec();
    let mut buffer = vec![0.0; n];
    let discordant = count_inversions(&mut sorted, &mut buffer) as f64;
    let mut tied_pairs = 0u64;
    let mut run = 1u64;
    for w in sorted.windows(2) {
        if w[0] == w[1] {
            run += 1;
        } else {
            tied_pairs += run * (run - 1) / 2;
            run = 1;
        }
    }
    tied_pairs += run * run.saturating_sub(1) / 2;
    let n0 = (n as u64 * (n as u64).saturating_sub(1) / 2) as f64;
    let denom = (n0 * (n0 - tied_pairs as f64)).sqrt();
    if denom == 0.0 {
        return None;
    }
    let c_minus_d = n0 - tied_pairs as f64 - 2.0 * discordant;
    Some((c_minus_d / denom).clamp(-1.0, 1.0))
}

/// Sorts `v` ascending (stably, by merging) and returns the number of pairs `i < j` with
/// `v[j] < v[i]` (equal values are no inversion). `buffer` is scratch of the same length.
fn count_inversions(v: &mut [f64], buffer: &mut [f64]) -> u64 {
    let n = v.len();
    if n < 2 {
        return 0;
    }
    let mid = n / 2;
    let (left_buf, right_buf) = buffer.split_at_mut(mid);
    let mut inversions = {
        let (left, right) = v.split_at_mut(mid);
        count_inversions(left, left_buf) + count_inversions(right, right_buf)
    };
    let (mut i, mut j, mut k) = (0, mid, 0);
    while i < mid && j < n {
        if v[j] < v[i] {
            // v[j] is below every value left in the left half.
            inversions += (mid - i) as u64;
            buffer[k] = v[j];
            j += 1;
        } else {
            buffer[k] = v[i];
            i += 1;
        }
        k += 1;
    }
    buffer[k..k + mid - i].copy_from_slice(&v[i..mid]);
    k += mid - i;
    buffer[k..k + n - j].copy_from_slice(&v[j..n]);
    v.copy_from_slice(&buffer[..n]);
    inversions
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The O(T²) definition, pair by pair.
    fn kendall_by_pairs(values: &[f64]) -> Option<f64> {
        let n = values.len();
        let (mut c_minus_d, mut tied) = (0i64, 0i64);
        for i in 0..n {
            for &vj in &values[i + 1..] {
                match vj.partial_cmp(&values[i]).unwrap() {
                    std::cmp::Ordering::Greater => c_minus_d += 1,
                    std::cmp::Ordering::Less => c_minus_d -= 1,
                    std::cmp::Ordering::Equal => tied += 1,
                }
            }
        }
        let n0 = (n * n.saturating_sub(1) / 2) as f64;
        let denom = (n0 * (n0 - tied as f64)).sqrt();
        (denom != 0.0).then(|| (c_minus_d as f64 / denom).clamp(-1.0, 1.0))
    }

    #[test]
    fn knight_agrees_with_the_pairwise_definition() {
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as f64 / (1u64 << 31) as f64
        };
        for n in [0usize, 1, 2, 3, 5, 8, 17, 64, 301] {
            for levels in [2.0, 5.0, 1e9] {
                // Few levels make many ties; 1e9 almost none.
                let v: Vec<f64> = (0..n).map(|_| (next() * levels).floor()).collect();
                let (fast, slow) = (kendall_with_index(&v), kendall_by_pairs(&v));
                match (fast, slow) {
                    (Some(a), Some(b)) => assert!((a - b).abs() < 1e-12, "n {n}: {a} vs {b}"),
                    (a, b) => assert_eq!(a, b, "n {n}"),
                }
            }
        }
        assert_eq!(kendall_with_index(&[1.0, 2.0, 3.0]), Some(1.0));
        assert_eq!(kendall_with_index(&[3.0, 2.0, 1.0]), Some(-1.0));
        assert_eq!(kendall_with_index(&[2.0, 2.0]), None);
    }
}
