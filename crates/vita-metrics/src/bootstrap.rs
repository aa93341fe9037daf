//! Stratified bootstrap percentile confidence intervals (Agarwal et al. 2021, as rliable's
//! `StratifiedBootstrap`; appendix F of the paper: 10,000 resamples, stratified by task).

use serde::{Deserialize, Serialize};

use crate::error::{check_finite, Error, Result};
use crate::iqm::iqm_in_place;
use crate::rng::Rng;

/// How to bootstrap.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BootstrapConfig {
    /// Number of bootstrap resamples (the paper's 10,000; rliable's own default is 50,000).
    pub reps: usize,
    /// Coverage of the two-sided percentile interval, in (0, 1).
    pub confidence: f64,
    /// Seed of the resampling; the same seed gives a bit-identical interval.
    pub seed: u64,
}

impl Default for BootstrapConfig {
    fn default() -> Self {
        BootstrapConfig {
            reps: 10_000,
            confidence: 0.95,
            seed: 0,
        }
    }
}

impl BootstrapConfig {
    /// Rejects zero resamples and a confidence outside (0, 1).
    pub fn validate(&self) -> Result<()> {
        if self.reps == 0 {
            return Err(Error::InvalidConfig {
                field: "reps",
                reason: "must be at least 1".to_string(),
            });
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(Error::InvalidConfig {
                field: "confidence",
                reason: format!("{} is not in (0, 1), e.g. 0.95", self.confidence),
            });
        }
        Ok(())
    }
}

/// A point estimate with its bootstrap confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Interval {
    /// The statistic on the data itself.
    pub estimate: f64,
    /// Lower end of the percentile interval.
    pub lower: f64,
    /// Upper end of the percentile interval.
    pub upper: f64,
}

/// The percentile bootstrap interval of `statistic` under stratified resampling.
///
/// `strata[s]` holds the runs of stratum (task) `s`; strata may have different run counts.
/// Each resample draws, within every stratum independently, as many runs as it has, with
/// replacement; `statistic` is applied to the pooled resample (all strata concatenated, in
/// stratum order), like rliable's `aggregate_iqm` on the flattened `runs × tasks` matrix. The
/// interval is the `(1 ± confidence)/2` percentiles of the resampled statistics, with numpy's
/// default linear interpolation. `statistic` may reorder its buffer.
///
/// Errors on no strata, an empty stratum (named by index), non-finite scores or a bad config.
pub fn stratified_bootstrap<F>(
    strata: &[Vec<f64>],
    mut statistic: F,
    config: &BootstrapConfig,
) -> Result<Interval>
where
    F: FnMut(&mut [f64]) -> f64,
{
    check_inputs(strata, config)?;
    let mut pooled: Vec<f64> = strata.iter().flatten().copied().collect();
    let estimate = statistic(&mut pooled);

    let mut rng = Rng::new(config.seed);
    let mut stats = Vec::with_capacity(config.reps);
    for _ in 0..config.reps {
        let mut at = 0;
        for runs in strata {
            for slot in &mut pooled[at..at + runs.len()] {
                *slot = runs[rng.below(runs.len())];
            }
            at += runs.len();
        }
        stats.push(statistic(&mut pooled));
    }
    let (lower, upper) = percentile_interval(&mut stats, config.confidence);
    Ok(Interval {
        estimate,
        lower,
        upper,
    })
}

/// The mean of all runs with its stratified bootstrap interval: [`stratified_bootstrap`]
/// with the mean as the statistic (the same draws, bit for bit), compiled here rather than in
/// the caller (the VOC tables' intervals are 10,000 resamples per cell).
pub fn mean_interval(strata: &[Vec<f64>], config: &BootstrapConfig) -> Result<Interval> {
    stratified_bootstrap(strata, mean_of, config)
}

fn mean_of(x: &mut [f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// The IQM of all runs with its stratified bootstrap interval, the paper's protocol for
/// offline-RL scores (appendix F).
///
/// The same resamples as [`stratified_bootstrap`] with [`crate::iqm`] as the statistic (same
/// seed, same draws), computed without sorting each resample: the pooled runs are sorted once,
/// a resample is a count per sorted run, and its IQM is a weighted sum over the middle counts.
/// The two agree to rounding (the sums run in another order).
pub fn iqm_interval(strata: &[Vec<f64>], config: &BootstrapConfig) -> Result<Interval> {
    iqm_interval_with_progress(strata, config, &mut |_| {})
}

/// [`iqm_interval`], calling `on_resamples(k)` after every `k` resamples done (in steps of
/// about 1 % of them): the cost is resamples × runs, minutes for a million runs.
pub fn iqm_interval_with_progress(
    strata: &[Vec<f64>],
    config: &BootstrapConfig,
    on_resamples: &mut dyn FnMut(usize),
) -> Result<Interval> {
    check_inputs(strata, config)?;
    let mut sorted: Vec<f64> = strata.iter().flatten().copied().collect();
    let n = sorted.len();
    let estimate = iqm_in_place(&mut sorted.clone());
    // rank_of[j]: where pooled run j lands in sorted order.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| sorted[a].total_cmp(&sorted[b]));
    let mut rank_of = vec![0usize; n];
    for (rank, &j) in order.iter().enumerate() {
        rank_of[j] = rank;
    }
    sorted.sort_by(f64::total_cmp);

    let cut = n / 4; // as in `iqm`: the middle positions cut..n-cut are kept
    let kept = (n - 2 * cut) as f64;
    let mut rng = Rng::new(config.seed);
    let mut counts = vec![0u32; n];
    let mut stats = Vec::with_capacity(config.reps);
    let every = (config.reps / 100).max(1);
    for rep in 0..config.reps {
        if rep > 0 && rep % every == 0 {
            on_resamples(every);
        }
        counts.fill(0);
        let mut offset = 0;
        for runs in strata {
            for _ in 0..runs.len() {
                counts[rank_of[offset + rng.below(runs.len())]] += 1;
            }
            offset += runs.len();
        }
        // Walk the resample in sorted order; `before` = how many resampled runs precede.
        let (mut before, mut sum) = (0usize, 0.0);
        for (&c, &value) in counts.iter().zip(&sorted) {
            let lo = before.max(cut);
            let hi = (before + c as usize).min(n - cut);
            if hi > lo {
                sum += (hi - lo) as f64 * value;
            }
            before += c as usize;
        }
        stats.push(sum / kept);
    }
    on_resamples(config.reps - (config.reps - 1) / every * every);
    let (lower, upper) = percentile_interval(&mut stats, config.confidence);
    Ok(Interval {
        estimate,
        lower,
        upper,
    })
}

/// The difference of two methods' IQMs, `iqm(a) − iqm(b)`, with its percentile bootstrap
/// interval: "does method A beat method B, and by how much?".
///
/// `a[s]` and `b[s]` are the two methods' runs of the same stratum (task) `s`; their run
/// counts may differ. Each resample draws both methods' runs independently, within every
/// stratum, as [`stratified_bootstrap`] draws one method's (the runs of two methods are not
/// paired: their seeds train different models), and takes the difference of the two
/// resampled IQMs. An interval above 0 says A's IQM is higher at that confidence.
///
/// Errors on strata counts that differ, an empty stratum, non-finite scores or a bad config.
pub fn iqm_difference_interval(
    a: &[Vec<f64>],
    b: &[Vec<f64>],
    config: &BootstrapConfig,
) -> Result<Interval> {
    check_inputs(a, config)?;
    check_inputs(b, config)?;
    if a.len() != b.len() {
        return Err(Error::InvalidConfig {
            field: "strata",
            reason: format!(
                "the two methods have {} and {} strata (tasks); a difference needs the same tasks",
                a.len(),
                b.len()
            ),
        });
    }
    let mut pa: Vec<f64> = a.iter().flatten().copied().collect();
    let mut pb: Vec<f64> = b.iter().flatten().copied().collect();
    let estimate = iqm_in_place(&mut pa.clone()) - iqm_in_place(&mut pb.clone());
    let mut rng = Rng::new(config.seed);
    let mut stats = Vec::with_capacity(config.reps);
    for _ in 0..config.reps {
        for (strata, pooled) in [(a, &mut pa), (b, &mut pb)] {
            let mut at = 0;
            for runs in strata {
                for slot in &mut pooled[at..at + runs.len()] {
                    *slot = runs[rng.below(runs.len())];
                }
                at += runs.len();
            }
        }
        stats.push(iqm_in_place(&mut pa) - iqm_in_place(&mut pb));
    }
    let (lower, upper) = percentile_interval(&mut stats, config.confidence);
    Ok(Interval {
        estimate,
        lower,
        upper,
    })
}

/// Validates a bootstrap's config and strata; errors name the stratum.
fn check_inputs(strata: &[Vec<f64>], config: &BootstrapConfig) -> Result<()> {
    config.validate()?;
    if strata.is_empty() {
        return Err(Error::Empty {
            what: "the list of strata (tasks)".to_string(),
        });
    }
    for (s, runs) in strata.iter().enumerate() {
        if runs.is_empty() {
            return Err(Error::Empty {
                what: format!("stratum {s}"),
            });
        }
        check_finite(&format!("stratum {s}"), runs)?;
    }
    Ok(())
}

/// The two-sided percentile interval of bootstrap statistics `stats` (reordered in place) at
/// coverage `confidence`: the `100·(1−c)/2` and `100·(1+c)/2` percentiles, interpolated
/// linearly like `numpy.percentile`'s default method. `stats` must be non-empty and finite.
pub fn percentile_interval(stats: &mut [f64], confidence: f64) -> (f64, f64) {
    stats.sort_unstable_by(f64::total_cmp);
    let tail = (1.0 - confidence) / 2.0;
    (
        percentile_sorted(stats, tail),
        percentile_sorted(stats, 1.0 - tail),
    )
}

/// numpy's "linear" quantile of sorted data at `q` in [0, 1], including its two-sided lerp.
fn percentile_sorted(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let t = pos - lo as f64;
    let (a, b) = (sorted[lo], sorted[hi]);
    let diff = b - a;
    if t >= 0.5 {
        b - diff * (1.0 - t)
    } else {
        a + diff * t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_match_numpy() {
        // np.percentile(np.arange(11.0), [2.5, 97.5]) -> [0.25, 9.75]; ours differs only by
        // the rounding of (1 - 0.95) / 2.
        let mut xs: Vec<f64> = (0..11).rev().map(f64::from).collect();
        let (lo, hi) = percentile_interval(&mut xs, 0.95);
        assert!(
            (lo - 0.25).abs() < 1e-14 && (hi - 9.75).abs() < 1e-14,
            "{lo} {hi}"
        );
        // np.percentile([1, 2, 4, 8], [10, 90]) -> [1.3, 6.8]
        let (lo, hi) = percentile_interval(&mut [8.0, 1.0, 4.0, 2.0], 0.8);
        assert!(
            (lo - 1.3).abs() < 1e-14 && (hi - 6.8).abs() < 1e-14,
            "{lo} {hi}"
        );
    }

    #[test]
    fn config_is_checked() {
        let bad = BootstrapConfig {
            confidence: 1.0,
            ..Default::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("confidence"));
        let bad = BootstrapConfig {
            reps: 0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("reps"));
    }

    #[test]
    fn iqm_differences_say_which_method_is_higher_and_by_how_much() {
        let config = BootstrapConfig {
            reps: 2000,
            ..Default::default()
        };
        let b = vec![
            vec![0.0, 0.2, 0.1],
            vec![0.4, 0.5],
            vec![0.0, 0.0, 0.3, 0.1],
        ];
        // A method against itself: 0, with an interval around it.
        let same = iqm_difference_interval(&b, &b, &config).unwrap();
        assert_eq!(same.estimate, 0.0);
        assert!(same.lower < 0.0 && same.upper > 0.0, "{same:?}");
        // Every run of A above every run of B by at least 0.5: the whole interval above 0.
        let a: Vec<Vec<f64>> = b
            .iter()
            .map(|r| r.iter().map(|x| x + 0.6).collect())
            .collect();
        let up = iqm_difference_interval(&a, &b, &config).unwrap();
        let want = crate::iqm(&a.concat()).unwrap() - crate::iqm(&b.concat()).unwrap();
        assert!((up.estimate - want).abs() < 1e-12 && (want - 0.6).abs() < 1e-12);
        assert!(up.lower > 0.0 && up.lower <= up.estimate && up.estimate <= up.upper);
        // Swapped, the interval is mirrored (the same draws, the other sign).
        let down = iqm_difference_interval(&b, &a, &config).unwrap();
        assert!(down.upper < 0.0 && (down.estimate + up.estimate).abs() < 1e-12);
        // Constant runs: no spread.
        let ones = vec![vec![1.0; 3]; 2];
        let zeros = vec![vec![0.0; 2]; 2];
        let exact = iqm_difference_interval(&ones, &zeros, &config).unwrap();
        assert_eq!((exact.lower, exact.estimate, exact.upper), (1.0, 1.0, 1.0));
        // Deterministic for a seed.
        assert_eq!(iqm_difference_interval(&a, &b, &config).unwrap(), up);
        let err = iqm_difference_interval(&ones, &b, &config).unwrap_err();
        assert!(err.to_string().contains("2 and 3 strata"), "{err}");
    }

    #[test]
    fn counting_iqm_equals_generic_bootstrap() {
        let strata = vec![
            vec![0.3, 0.9, 0.1, 0.5],
            vec![2.0],
            vec![-1.0, 4.0, 4.0, 0.25, 7.5, 1.0, 3.0],
        ];
        for seed in 0..5 {
            let config = BootstrapConfig {
                reps: 3_000,
                seed,
                ..Default::default()
            };
            let fast = iqm_interval(&strata, &config).unwrap();
            let generic = stratified_bootstrap(&strata, iqm_in_place, &config).unwrap();
            assert_eq!(fast.estimate, generic.estimate);
            assert!(
                (fast.lower - generic.lower).abs() < 1e-12,
                "{fast:?} {generic:?}"
            );
            assert!(
                (fast.upper - generic.upper).abs() < 1e-12,
                "{fast:?} {generic:?}"
            );
        }
    }

    #[test]
    fn mean_interval_is_the_generic_bootstrap_of_the_mean() {
        let strata = vec![vec![0.3, 0.9, 0.1, 0.5], vec![-1.0, 4.0, 0.25]];
        let config = BootstrapConfig {
            reps: 2_000,
            seed: 3,
            ..Default::default()
        };
        let generic =
            stratified_bootstrap(&strata, |x| x.iter().sum::<f64>() / x.len() as f64, &config)
                .unwrap();
        assert_eq!(mean_interval(&strata, &config).unwrap(), generic);
        assert_eq!(generic.estimate, (1.8 + 3.25) / 7.0);
    }

    #[test]
    fn empty_stratum_is_named() {
        let err = iqm_interval(&[vec![1.0], vec![]], &BootstrapConfig::default()).unwrap_err();
        assert_eq!(err.to_string(), "stratum 1 is empty");
    }
}
