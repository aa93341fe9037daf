//! Properties of the training-free baselines.

use proptest::prelude::*;
use vita_baselines::{vlm_cl, vlm_rm};

fn unit(v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
    v.into_iter().map(|x| x / n).collect()
}

proptest! {
    #[test]
    fn vlm_cl_is_a_cosine(img in prop::collection::vec(-1f32..1.0, 12), txt in prop::collection::vec(-1f32..1.0, 4)) {
        for c in vlm_cl(&img, &txt) {
            prop_assert!((-1.0 - 1e-9..=1.0 + 1e-9).contains(&c));
        }
        // Scale invariant.
        let scaled: Vec<f32> = img.iter().map(|x| x * 3.0).collect();
        for (a, b) in vlm_cl(&img, &txt).iter().zip(vlm_cl(&scaled, &txt)) {
            prop_assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn vlm_rm_is_largest_at_the_goal(x in prop::collection::vec(-1f32..1.0, 4), g in prop::collection::vec(-1f32..1.0, 4), b in prop::collection::vec(-1f32..1.0, 4), alpha in 0.0f64..1.0) {
        let (g, b) = (unit(g), unit(b));
        let at_goal = vlm_rm(&g, &g, &b, alpha)[0];
        prop_assert!((at_goal - 1.0).abs() < 1e-12);
        prop_assert!(vlm_rm(&x, &g, &b, alpha)[0] <= 1.0 + 1e-12);
    }
}
