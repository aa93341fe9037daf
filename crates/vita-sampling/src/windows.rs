//! Candidate windows of a trajectory and the three samplers (sec. 3.2.2).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::{SamplerConfig, SamplerKind};

/// A window of consecutive frames `start .. start + len` (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Window {
    /// First frame.
    pub start: usize,
    /// Number of frames.
    pub len: usize,
}

/// The candidate windows of a `frames`-long trajectory: length `window_len`, starting every
/// `stride` frames while they fit. A trajectory shorter than `window_len` (or of exactly that
/// length) gives one window of its whole length; an empty one gives none.
pub fn candidate_windows(frames: usize, window_len: usize, stride: usize) -> Vec<Window> {
    if frames == 0 {
        return Vec::new();
    }
    if frames <= window_len {
        return vec![Window {
            start: 0,
            len: frames,
        }];
    }
    (0..=frames - window_len)
        .step_by(stride.max(1))
        .map(|start| Window {
            start,
            len: window_len,
        })
        .collect()
}

/// Indices of the `k` largest `scores` (all when `k >= scores.len()`), ties going to the
/// earlier index; returned in increasing index order.
pub fn top_k(scores: &[f64], k: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    // Descending score, then ascending index: a stable sort on the score alone does both.
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    order.truncate(k);
    order.sort_unstable();
    order
}

/// The dissimilarity score of every window (docs/METHOD.md "Samplers"): the row sum
/// `s(w) = Σ_v ‖x_w − x_v‖²` of the squared-distance matrix between the windows flattened
/// to vectors `x` of `len · feature_dim` values.
///
/// Computed in f64 as `N‖x_w‖² + Σ_v‖x_v‖² − 2 x_w·Σ_v x_v`, which is that row sum exactly
/// rearranged: O(N·L) instead of the matrix's O(N²·L).
///
/// `features` is the trajectory `[T, feature_dim]` row-major (here `[img_t ; txt]`, 2D
/// wide); all windows must have the same length.
pub fn dissimilarity_scores(features: &[f32], feature_dim: usize, windows: &[Window]) -> Vec<f64> {
    let Some(first) = windows.first() else {
        return Vec::new();
    };
    let len = first.len * feature_dim;
    assert!(
        windows.iter().all(|w| w.len == first.len),
        "windows of one length"
    );
    let flat = |w: &Window| &features[w.start * feature_dim..w.start * feature_dim + len];
    let mut total = vec![0f64; len];
    let mut norms = Vec::with_capacity(windows.len());
    for w in windows {
        let x = flat(w);
        norms.push(x.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>());
        for (t, &v) in total.iter_mut().zip(x) {
            *t += f64::from(v);
        }
    }
    let n = windows.len() as f64;
    let sum_norms: f64 = norms.iter().sum();
    windows
        .iter()
        .zip(&norms)
        .map(|(w, &norm)| {
            let dot: f64 = flat(w)
                .iter()
                .zip(&total)
                .map(|(&v, &t)| f64::from(v) * t)
                .sum();
            (n * norm + sum_norms - 2.0 * dot).max(0.0)
        })
        .collect()
}

/// The windows one trajectory contributes to a training epoch.
///
/// `features`: `[T, feature_dim]` row-major (only read by `dissimilarity`); `seed`: the
/// `random` sampler's seed for this trajectory and epoch (the same seed, the same windows).
pub fn select_windows(
    config: &SamplerConfig,
    features: &[f32],
    feature_dim: usize,
    seed: u64,
) -> Vec<Window> {
    let frames = features.len() / feature_dim.max(1);
    let candidates = candidate_windows(frames, config.window_len, config.stride);
    let k = config.windows_per_trajectory;
    match config.kind {
        SamplerKind::Full => candidates,
        _ if k >= candidates.len() => candidates,
        SamplerKind::Random => {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut picked = rand::seq::index::sample(&mut rng, candidates.len(), k).into_vec();
            picked.sort_unstable();
            picked.into_iter().map(|i| candidates[i]).collect()
        }
        SamplerKind::Dissimilarity => {
            let scores = dissimilarity_scores(features, feature_dim, &candidates);
            top_k(&scores, k)
                .into_iter()
                .map(|i| candidates[i])
                .collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_follow_length_and_stride() {
        assert_eq!(candidate_windows(10, 8, 1).len(), 3);
        assert_eq!(
            candidate_windows(10, 4, 3),
            [0, 3, 6].map(|start| Window { start, len: 4 })
        );
        assert_eq!(candidate_windows(5, 8, 1), [Window { start: 0, len: 5 }]);
        assert_eq!(candidate_windows(8, 8, 1), [Window { start: 0, len: 8 }]);
        assert!(candidate_windows(0, 8, 1).is_empty());
    }

    #[test]
    fn top_k_breaks_ties_to_the_earlier_window() {
        assert_eq!(top_k(&[1.0, 3.0, 3.0, 2.0, 3.0], 2), [1, 2]);
        assert_eq!(top_k(&[0.0; 4], 3), [0, 1, 2]);
        assert_eq!(top_k(&[5.0, 1.0], 9), [0, 1]);
    }

    #[test]
    fn scores_on_a_hand_example() {
        // Three 1-frame windows at 0, 1 and 3 on a line: row sums 0+1+9, 1+0+4, 9+4+0.
        let s = dissimilarity_scores(&[0.0, 1.0, 3.0], 1, &candidate_windows(3, 1, 1));
        assert_eq!(s, [10.0, 5.0, 13.0]);
    }
}
