//! The batched libtorch scores equal the slice ones (feature `tch`).
#![cfg(feature = "tch")]

use tch::Tensor;
use vita_sampling::{candidate_windows, dissimilarity_scores, dissimilarity_scores_tensor};

#[test]
fn tensor_scores_equal_slice_scores() {
    for (t, f, w) in [(120, 16, 8), (30, 3, 5), (5, 4, 8)] {
        let z: Vec<f32> = (0..t * f)
            .map(|i| ((i * 7919) % 101) as f32 / 37.0 - 1.3)
            .collect();
        let windows = candidate_windows(t, w, 1);
        let slice = dissimilarity_scores(&z, f, &windows);
        let tensor = dissimilarity_scores_tensor(
            &Tensor::from_slice(&z).view([t as i64, f as i64]),
            &windows,
        )
        .unwrap();
        assert_eq!(slice.len(), tensor.len());
        for (a, b) in slice.iter().zip(&tensor) {
            assert!((a - b).abs() <= 1e-9 * a.abs().max(1.0), "{a} vs {b}");
        }
    }
}
