//! Property tests of the samplers.

use proptest::prelude::*;
use vita_sampling::{
    candidate_windows, dissimilarity_scores, select_windows, top_k, SamplerConfig, SamplerKind,
    Window,
};

/// A trajectory `[T, F]` on a grid of eighths, so that sums and shifts are exact.
fn trajectory() -> impl Strategy<Value = (Vec<f32>, usize)> {
    (1usize..5, 1usize..40).prop_flat_map(|(f, t)| {
        (
            prop::collection::vec((-16i32..16).prop_map(|v| v as f32 / 8.0), t * f),
            Just(f),
        )
    })
}

/// The row sums of the full squared-distance matrix, pair by pair.
fn naive_scores(z: &[f32], f: usize, windows: &[Window]) -> Vec<f64> {
    let flat = |w: &Window| &z[w.start * f..(w.start + w.len) * f];
    windows
        .iter()
        .map(|a| {
            windows
                .iter()
                .map(|b| {
                    flat(a)
                        .iter()
                        .zip(flat(b))
                        .map(|(&x, &y)| (f64::from(x) - f64::from(y)).powi(2))
                        .sum::<f64>()
                })
                .sum()
        })
        .collect()
}

fn config(kind: SamplerKind, window_len: usize, stride: usize, k: usize) -> SamplerConfig {
    SamplerConfig {
        kind,
        window_len,
        stride,
        windows_per_trajectory: k,
    }
}

proptest! {
    #[test]
    fn dissimilarity_picks_the_k_largest_naive_row_sums(
        (z, f) in trajectory(), w in 1usize..10, s in 1usize..4, k in 1usize..12,
    ) {
        let windows = candidate_windows(z.len() / f, w, s);
        let naive = naive_scores(&z, f, &windows);
        let fast = dissimilarity_scores(&z, f, &windows);
        for (a, b) in naive.iter().zip(&fast) {
            prop_assert!((a - b).abs() <= 1e-9 * a.abs().max(1.0), "{} vs {}", a, b);
        }
        let want: Vec<Window> = top_k(&naive, k).into_iter().map(|i| windows[i]).collect();
        let got = select_windows(&config(SamplerKind::Dissimilarity, w, s, k), &z, f, 0);
        prop_assert_eq!(got, want);
    }

    #[test]
    fn k_at_least_the_candidates_returns_all((z, f) in trajectory(), w in 1usize..10) {
        let all = candidate_windows(z.len() / f, w, 1);
        for kind in [SamplerKind::Dissimilarity, SamplerKind::Random, SamplerKind::Full] {
            let got = select_windows(&config(kind, w, 1, all.len()), &z, f, 3);
            prop_assert_eq!(&got, &all);
        }
    }

    #[test]
    fn random_is_deterministic_per_seed((z, f) in trajectory(), seed in any::<u64>(), k in 1usize..6) {
        let c = config(SamplerKind::Random, 3, 1, k);
        let a = select_windows(&c, &z, f, seed);
        prop_assert_eq!(&a, &select_windows(&c, &z, f, seed));
        let candidates = candidate_windows(z.len() / f, 3, 1);
        prop_assert_eq!(a.len(), k.min(candidates.len()));
        prop_assert!(a.windows(2).all(|p| p[0].start < p[1].start), "distinct, in order");
    }

    #[test]
    fn dissimilarity_is_invariant_to_a_constant_shift((z, f) in trajectory(), shift in -8i32..8, k in 1usize..6) {
        let moved: Vec<f32> = z.iter().map(|&v| v + shift as f32).collect();
        let c = config(SamplerKind::Dissimilarity, 4, 1, k);
        prop_assert_eq!(select_windows(&c, &z, f, 0), select_windows(&c, &moved, f, 0));
    }
}

#[test]
fn random_seeds_differ() {
    let z: Vec<f32> = (0..100).map(|i| i as f32).collect();
    let c = config(SamplerKind::Random, 4, 1, 5);
    let picks: std::collections::HashSet<Vec<Window>> =
        (0..10).map(|s| select_windows(&c, &z, 1, s)).collect();
    assert!(picks.len() > 5, "{picks:?}");
}

#[test]
fn config_is_validated() {
    assert!(SamplerConfig::default().validate().is_ok());
    let err = SamplerConfig {
        stride: 0,
        ..Default::default()
    }
    .validate()
    .unwrap_err();
    assert!(err.contains("sampler.stride"), "{err}");
}
