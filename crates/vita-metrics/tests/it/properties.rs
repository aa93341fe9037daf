//! Property tests of the metrics: invariances, bounds and determinism.

use proptest::prelude::*;
use vita_metrics::{iqm, iqm_interval, voc, BootstrapConfig};

/// Values on a grid of integers so that the transforms below stay exact and tie-preserving.
fn grid_values() -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec((-100i32..=100).prop_map(f64::from), 2..60)
}

fn strata() -> impl Strategy<Value = Vec<Vec<f64>>> {
    prop::collection::vec(prop::collection::vec(-10.0f64..10.0, 1..8), 1..6)
}

proptest! {
    #[test]
    fn voc_is_invariant_under_increasing_transforms(v in grid_values()) {
        let base = voc("t", &v).unwrap();
        for f in [|x: f64| x * x * x + 5.0 * x, |x: f64| (x / 50.0).exp(), |x: f64| 3.0 * x - 7.0] {
            let w: Vec<f64> = v.iter().map(|&x| f(x)).collect();
            let moved = voc("t", &w).unwrap();
            prop_assert!((moved.spearman - base.spearman).abs() < 1e-12);
            prop_assert!((moved.kendall - base.kendall).abs() < 1e-12);
            prop_assert_eq!(moved.constant, base.constant);
        }
    }

    #[test]
    fn voc_flips_sign_when_time_is_reversed(v in grid_values()) {
        let fwd = voc("t", &v).unwrap();
        let rev: Vec<f64> = v.iter().rev().copied().collect();
        let bwd = voc("t", &rev).unwrap();
        prop_assert!((fwd.spearman + bwd.spearman).abs() < 1e-12);
        prop_assert!((fwd.pearson + bwd.pearson).abs() < 1e-12);
        prop_assert!((fwd.kendall + bwd.kendall).abs() < 1e-12);
    }

    #[test]
    fn voc_lies_in_unit_interval(v in prop::collection::vec(-1e6f64..1e6, 2..100)) {
        let r = voc("t", &v).unwrap();
        for x in [r.spearman, r.pearson, r.kendall] {
            prop_assert!((-1.0..=1.0).contains(&x), "{}", x);
        }
    }

    #[test]
    fn voc_is_one_for_strictly_increasing(mut v in prop::collection::vec(-1e3f64..1e3, 2..100)) {
        v.sort_by(f64::total_cmp);
        v.dedup();
        prop_assume!(v.len() >= 2);
        let r = voc("t", &v).unwrap();
        prop_assert_eq!(r.spearman, 1.0);
        prop_assert_eq!(r.kendall, 1.0);
    }

    #[test]
    fn iqm_lies_between_min_and_max(v in prop::collection::vec(-1e3f64..1e3, 1..100)) {
        let m = iqm(&v).unwrap();
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        prop_assert!(lo - 1e-9 <= m && m <= hi + 1e-9);
    }

    #[test]
    fn iqm_is_the_mean_below_four(v in prop::collection::vec(-1e3f64..1e3, 1..4)) {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        prop_assert!((iqm(&v).unwrap() - mean).abs() < 1e-9);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// What a percentile interval guarantees (it need not contain the point estimate):
    /// it is ordered, lies within the data's range (every resample's IQM does), the estimate
    /// is the pooled data's IQM, the same resamples give nested intervals as the coverage
    /// grows, and it moves with the data: shifted by c it shifts by c, scaled by k > 0 it
    /// scales by k (the resample indices depend on the seed and the strata's sizes only).
    #[test]
    fn interval_is_a_percentile_interval_of_the_resampled_iqms(s in strata(), seed in any::<u64>()) {
        let at = |confidence: f64, data: &[Vec<f64>]| {
            let config = BootstrapConfig { reps: 2_000, seed, confidence };
            iqm_interval(data, &config).unwrap()
        };
        let ci = at(0.95, &s);
        let pooled: Vec<f64> = s.iter().flatten().copied().collect();
        prop_assert_eq!(ci.estimate, iqm(&pooled).unwrap());
        let lo = pooled.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = pooled.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let slack = 1e-12 * hi.abs().max(lo.abs()).max(1.0);
        prop_assert!(lo - slack <= ci.lower && ci.lower <= ci.upper && ci.upper <= hi + slack, "{:?}", ci);
        let (narrow, wide) = (at(0.5, &s), at(0.99, &s));
        prop_assert!(wide.lower <= ci.lower && ci.lower <= narrow.lower, "{:?} {:?} {:?}", wide, ci, narrow);
        prop_assert!(narrow.upper <= ci.upper && ci.upper <= wide.upper, "{:?} {:?} {:?}", narrow, ci, wide);
        let shifted: Vec<Vec<f64>> = s.iter().map(|r| r.iter().map(|x| x + 3.0).collect()).collect();
        let moved = at(0.95, &shifted);
        prop_assert!((moved.lower - (ci.lower + 3.0)).abs() < 1e-9 && (moved.upper - (ci.upper + 3.0)).abs() < 1e-9);
        let scaled: Vec<Vec<f64>> = s.iter().map(|r| r.iter().map(|x| x * 2.0).collect()).collect();
        let grown = at(0.95, &scaled);
        prop_assert!((grown.lower - 2.0 * ci.lower).abs() < 1e-9 && (grown.upper - 2.0 * ci.upper).abs() < 1e-9);
    }

    #[test]
    fn interval_is_deterministic_per_seed(s in strata(), seed in any::<u64>()) {
        let config = BootstrapConfig { reps: 500, seed, ..Default::default() };
        let a = iqm_interval(&s, &config).unwrap();
        let b = iqm_interval(&s, &config).unwrap();
        prop_assert_eq!(a.lower.to_bits(), b.lower.to_bits());
        prop_assert_eq!(a.upper.to_bits(), b.upper.to_bits());
    }
}

/// Scores of `tasks` tasks × `runs` runs from a fixed skewed distribution (deterministic).
fn scores(tasks: usize, runs: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut uniform = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..tasks)
        .map(|t| {
            (0..runs)
                .map(|_| t as f64 * 0.1 + uniform().powi(2))
                .collect()
        })
        .collect()
}

#[test]
fn interval_narrows_as_runs_grow() {
    for seed in 0..6 {
        let widths: Vec<f64> = [4, 32, 256]
            .iter()
            .map(|&runs| {
                let config = BootstrapConfig {
                    reps: 2_000,
                    seed,
                    ..Default::default()
                };
                let ci = iqm_interval(&scores(5, runs, seed), &config).unwrap();
                ci.upper - ci.lower
            })
            .collect();
        assert!(
            widths[0] > widths[1] && widths[1] > widths[2],
            "seed {seed}: {widths:?}"
        );
    }
}

#[test]
fn different_seeds_give_different_resamples() {
    let s = scores(4, 10, 3);
    let a = iqm_interval(
        &s,
        &BootstrapConfig {
            seed: 1,
            ..Default::default()
        },
    )
    .unwrap();
    let b = iqm_interval(
        &s,
        &BootstrapConfig {
            seed: 2,
            ..Default::default()
        },
    )
    .unwrap();
    assert_ne!((a.lower, a.upper), (b.lower, b.upper));
}
