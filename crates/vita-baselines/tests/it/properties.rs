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

    /// R = 1 − ½‖(αP + (1 − α)I)(x − g)‖² with P = u uᵀ, u = (g − b)/‖g − b‖, computed here
    /// as a matrix product: with x − g = a + o (a along u, o orthogonal to it), R is
    /// 1 − ½(‖a‖² + (1 − α)²‖o‖²). A projection onto another line, α on the wrong term or a
    /// missing ½ fails it.
    #[test]
    fn vlm_rm_is_rocamondes_formula(x in prop::collection::vec(-1f32..1.0, 8), g in prop::collection::vec(-1f32..1.0, 4), b in prop::collection::vec(-1f32..1.0, 4), alpha in 0.0f64..1.0) {
        let (g, b) = (unit(g), unit(b));
        let u: Vec<f64> = g.iter().zip(&b).map(|(g, b)| f64::from(*g) - f64::from(*b)).collect();
        let norm = u.iter().map(|v| v * v).sum::<f64>().sqrt();
        prop_assume!(norm > 1e-3);
        let u: Vec<f64> = u.iter().map(|v| v / norm).collect();
        let got = vlm_rm(&x, &g, &b, alpha);
        prop_assert_eq!(got.len(), 2);
        for (row, r) in x.chunks(4).zip(&got) {
            let d: Vec<f64> = row.iter().zip(&g).map(|(x, g)| f64::from(*x) - f64::from(*g)).collect();
            // (αP + (1 − α)I) d, P = u uᵀ, as a 4 × 4 matrix times d.
            let y: Vec<f64> = (0..4)
                .map(|i| (0..4).map(|j| {
                    let eye = if i == j { 1.0 } else { 0.0 };
                    (alpha * u[i] * u[j] + (1.0 - alpha) * eye) * d[j]
                }).sum())
                .collect();
            let want = 1.0 - 0.5 * y.iter().map(|v| v * v).sum::<f64>();
            prop_assert!((r - want).abs() < 1e-9, "{} vs {}", r, want);
            let along = d.iter().zip(&u).map(|(a, b)| a * b).sum::<f64>();
            let ortho_sq = d.iter().map(|v| v * v).sum::<f64>() - along * along;
            let split = 1.0 - 0.5 * (along * along + (1.0 - alpha).powi(2) * ortho_sq);
            prop_assert!((r - split).abs() < 1e-9);
        }
        // At the goal it is 1, and nowhere more.
        prop_assert!((vlm_rm(&g, &g, &b, alpha)[0] - 1.0).abs() < 1e-12);
        prop_assert!(got.iter().all(|r| *r <= 1.0 + 1e-12));
    }
}
