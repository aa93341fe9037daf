//! The interquartile mean (Agarwal et al. 2021), as `scipy.stats.trim_mean(x, 0.25)`.

use crate::error::{check_finite, Error, Result};

/// The interquartile mean of `scores`: sort, drop `floor(0.25·n)` scores from each end and
/// average the rest. Exactly `scipy.stats.trim_mean(scores, 0.25)` (and rliable's
/// `aggregate_iqm`), so for n < 4 it is the plain mean.
///
/// Errors on an empty slice or a NaN/infinite score.
///
/// ```
/// let m = vita_metrics::iqm(&[1.0, 2.0, 3.0, 4.0, 100.0]).unwrap();
/// assert_eq!(m, 3.0); // drops 1.0 and 100.0
/// ```
pub fn iqm(scores: &[f64]) -> Result<f64> {
    if scores.is_empty() {
        return Err(Error::Empty {
            what: "the score list".to_string(),
        });
    }
    check_finite("scores", scores)?;
    let mut buf = scores.to_vec();
    Ok(iqm_in_place(&mut buf))
}

/// [`iqm`] on finite, non-empty scores, reordering `buf` (no allocation; the bootstrap's
/// inner loop).
pub(crate) fn iqm_in_place(buf: &mut [f64]) -> f64 {
    let n = buf.len();
    let cut = n / 4; // int(0.25 * n) in scipy
    if cut > 0 {
        // Now buf[..cut] <= buf[cut] <= buf[cut + 1..].
        buf.select_nth_unstable_by(cut, f64::total_cmp);
        // Move the `keep` smallest of buf[cut + 1..] to its front: they complete the middle.
        let upper = &mut buf[cut + 1..];
        let keep = n - 2 * cut - 1; // always < upper.len() = n - cut - 1
        upper.select_nth_unstable_by(keep, f64::total_cmp);
    }
    let kept = &buf[cut..n - cut];
    kept.iter().sum::<f64>() / kept.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_n_is_the_mean() {
        assert_eq!(iqm(&[3.0]).unwrap(), 3.0);
        assert_eq!(iqm(&[1.0, 2.0, 6.0]).unwrap(), 3.0);
    }

    #[test]
    fn matches_sorting_definition() {
        let xs = [9.0, -1.0, 4.0, 4.0, 7.0, 0.5, 2.0, 8.0, 3.0, 10.0, -5.0];
        let mut sorted = xs.to_vec();
        sorted.sort_by(f64::total_cmp);
        let cut = xs.len() / 4;
        let mid = &sorted[cut..xs.len() - cut];
        let want = mid.iter().sum::<f64>() / mid.len() as f64;
        assert!((iqm(&xs).unwrap() - want).abs() < 1e-12);
    }

    #[test]
    fn rejects_empty_and_nan() {
        assert!(iqm(&[]).is_err());
        assert!(iqm(&[1.0, f64::NAN]).is_err());
    }
}
