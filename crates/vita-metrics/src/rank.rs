//! Ranks with average ties, as `scipy.stats.rankdata(method="average")`.

/// The 1-based ranks of `values`; tied values share the mean of the ranks they span.
///
/// `values` must not contain NaN (callers check); the order of equal values is irrelevant.
pub fn average_ranks(values: &[f64]) -> Vec<f64> {
    ranks_and_ties(values).0
}

/// A `u64` whose unsigned order is the numeric order of the finite `x`; -0.0 and 0.0 map to
/// the same key, so they tie as in scipy.
fn order_key(x: f64) -> u64 {
    let bits = (x + 0.0).to_bits(); // -0.0 + 0.0 == +0.0
    if bits >> 63 == 1 {
        !bits
    } else {
        bits | (1 << 63)
    }
}

/// [`average_ranks`], and whether any two values tied.
pub(crate) fn ranks_and_ties(values: &[f64]) -> (Vec<f64>, bool) {
    let n = values.len();
    let mut tied = false;
    // Sorting (key, position) pairs of plain integers beats sorting positions through a
    // comparator that looks the values up: this is the hot loop of dataset VOC.
    let mut order: Vec<(u64, u32)> = values
        .iter()
        .enumerate()
        .map(|(i, &v)| (order_key(v), i as u32))
        .collect();
    order.sort_unstable();
    let mut ranks = vec![0.0; n];
    let mut start = 0;
    while start < n {
        let mut end = start + 1;
        while end < n && order[end].0 == order[start].0 {
            end += 1;
        }
        tied |= end - start > 1;
        // Positions start..end hold equal values: ranks start+1 ..= end, mean (start+1+end)/2.
        let rank = (start + 1 + end) as f64 / 2.0;
        for &(_, i) in &order[start..end] {
            ranks[i as usize] = rank;
        }
        start = end;
    }
    (ranks, tied)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ties_share_the_average_rank() {
        assert_eq!(
            average_ranks(&[10.0, 20.0, 10.0, 30.0, 20.0, 20.0]),
            vec![1.5, 4.0, 1.5, 6.0, 4.0, 4.0]
        );
    }

    #[test]
    fn signed_zeros_tie() {
        assert_eq!(average_ranks(&[0.0, -0.0, 1.0]), vec![1.5, 1.5, 3.0]);
    }

    #[test]
    fn order_key_preserves_order() {
        let xs = [-1e300, -2.5, -1e-300, -0.0, 0.0, 1e-300, 3.0, 1e300];
        for w in xs.windows(2) {
            assert!(order_key(w[0]) <= order_key(w[1]), "{w:?}");
        }
        assert_eq!(order_key(-0.0), order_key(0.0));
    }

    #[test]
    fn empty_and_single() {
        assert!(average_ranks(&[]).is_empty());
        assert_eq!(average_ranks(&[5.0]), vec![1.0]);
    }
}
