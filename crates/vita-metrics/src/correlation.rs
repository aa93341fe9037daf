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
/// number of tied value pairs. O(T²) pairs, which is microseconds for trajectory lengths.
pub(crate) fn kendall_with_index(values: &[f64]) -> Option<f64> {
    let n = values.len();
    let mut concordant_minus_discordant: i64 = 0;
    let mut tied_pairs: i64 = 0;
    for i in 0..n {
        let vi = values[i];
        for &vj in &values[i + 1..] {
            if vj > vi {
                concordant_minus_discordant += 1;
            } else if vj < vi {
                concordant_minus_discordant -= 1;
            } else {
                tied_pairs += 1;
            }
        }
    }
    let n0 = (n * n.saturating_sub(1) / 2) as f64;
    let denom = (n0 * (n0 - tied_pairs as f64)).sqrt();
    if denom == 0.0 {
        return None;
    }
    Some((concordant_minus_discordant as f64 / denom).clamp(-1.0, 1.0))
}
