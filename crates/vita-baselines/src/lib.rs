//! Baselines of the paper (sec. 4.2, appendix D.3; docs/METHOD.md "Baselines") on the same frozen CLIP
//! embeddings as VITA. The training-free ones:
//!
//! - [`vlm_cl`]: `V_t = cos(img_t, txt)`.
//! - [`vlm_rm`] (Rocamonde et al. 2024): with goal `g` = the task embedding and baseline `b`
//!   = the embedding of a baseline prompt ("a robot arm on a table" by default), `P` the
//!   projection onto the line spanned by `g − b`,
//!   `R_t = 1 − ½ ‖(αP + (1 − α)I)(img_t − g)‖²`, α = 0.5 ([`VlmRmConfig`]).
//!
//! Plain slices in, one value per frame out.
//!
//! The learned ones, CLIP-FT and CLIP-GRU, are in [`learned`] (feature `learned`, on by
//! default; it brings libtorch).
//!
//! ```
//! use vita_baselines::{vlm_cl, vlm_rm};
//!
//! // Two frames of 2-wide embeddings: away from the goal, then at it.
//! let (image, goal, baseline) = ([0.0, 1.0, 1.0, 0.0], [1.0, 0.0], [0.0, 1.0]);
//! assert_eq!(vlm_cl(&image, &goal), [0.0, 1.0]);
//! let reward = vlm_rm(&image, &goal, &baseline, 0.5);
//! assert!(reward[0] < reward[1] && reward[1] == 1.0);
//! ```

#[cfg(feature = "learned")]
pub mod learned;

use serde::{Deserialize, Serialize};

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| f64::from(x) * f64::from(y))
        .sum()
}

/// VLM-CL: the cosine similarity of every frame's image embedding with the task's text
/// embedding.
///
/// `image`: `[T, D]` row-major; `text`: `[D]` → `T` values in [−1, 1]. A zero vector has
/// cosine 0.
pub fn vlm_cl(image: &[f32], text: &[f32]) -> Vec<f64> {
    let tn = dot(text, text).sqrt();
    image
        .chunks_exact(text.len())
        .map(|row| {
            let denom = dot(row, row).sqrt() * tn;
            if denom == 0.0 {
                0.0
            } else {
                dot(row, text) / denom
            }
        })
        .collect()
}

/// VLM-RM's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VlmRmConfig {
    /// The baseline prompt `b` ("a robot arm on a table").
    pub baseline_prompt: String,
    /// α, the weight of the projection onto the goal−baseline direction (0.5).
    pub alpha: f64,
}

impl Default for VlmRmConfig {
    fn default() -> Self {
        VlmRmConfig {
            baseline_prompt: "a robot arm on a table".to_string(),
            alpha: 0.5,
        }
    }
}

/// VLM-RM reward of every frame: `1 − ½ ‖(αP + (1 − α)I)(img_t − g)‖²` with `P` the
/// projection onto span(`g − b`).
///
/// `image`: `[T, D]` row-major; `goal` (the task's text embedding) and `baseline` (the
/// baseline prompt's): `[D]`, all L2-normalized as the encoder gives them. If `g = b` the
/// direction is undefined and `P = 0`.
pub fn vlm_rm(image: &[f32], goal: &[f32], baseline: &[f32], alpha: f64) -> Vec<f64> {
    let dir: Vec<f64> = goal
        .iter()
        .zip(baseline)
        .map(|(&g, &b)| f64::from(g) - f64::from(b))
        .collect();
    let dir_sq: f64 = dir.iter().map(|x| x * x).sum();
    image
        .chunks_exact(goal.len())
        .map(|row| {
            let x: Vec<f64> = row
                .iter()
                .zip(goal)
                .map(|(&v, &g)| f64::from(v) - f64::from(g))
                .collect();
            // P x = (x·u) u with u = dir / |dir|.
            let along = if dir_sq > 0.0 {
                x.iter().zip(&dir).map(|(a, b)| a * b).sum::<f64>() / dir_sq
            } else {
                0.0
            };
            let norm_sq: f64 = x
                .iter()
                .zip(&dir)
                .map(|(&xi, &di)| {
                    let y = alpha * along * di + (1.0 - alpha) * xi;
                    y * y
                })
                .sum();
            1.0 - 0.5 * norm_sq
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vlm_cl_by_hand() {
        // Frames (1,0), (0,1), (2,2) against text (1,0): cosines 1, 0, 1/√2.
        let v = vlm_cl(&[1.0, 0.0, 0.0, 1.0, 2.0, 2.0], &[1.0, 0.0]);
        assert_eq!(v[0], 1.0);
        assert_eq!(v[1], 0.0);
        assert!((v[2] - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        assert_eq!(vlm_cl(&[0.0, 0.0], &[1.0, 0.0]), [0.0]);
    }

    #[test]
    fn vlm_rm_by_hand() {
        // g = (1, 0), b = (0, 1): direction (1, −1)/√2. Frame x = (0, 0): x − g = (−1, 0);
        // P(x − g) = ((−1)·1/√2)·(1, −1)/√2 = (−½, ½); with α = ½:
        // ½(−½, ½) + ½(−1, 0) = (−¾, ¼); ‖·‖² = 10/16; R = 1 − 5/16 = 11/16.
        let r = vlm_rm(&[0.0, 0.0, 1.0, 0.0], &[1.0, 0.0], &[0.0, 1.0], 0.5);
        assert!((r[0] - 11.0 / 16.0).abs() < 1e-12, "{}", r[0]);
        // The goal itself gets the maximum reward 1.
        assert_eq!(r[1], 1.0);
        // α = 0: plain distance, R = 1 − ½‖x − g‖² = 1 − ½ = ½ for x = 0.
        assert!((vlm_rm(&[0.0, 0.0], &[1.0, 0.0], &[0.0, 1.0], 0.0)[0] - 0.5).abs() < 1e-12);
        // α = 1: only the component along g − b counts: ‖(−½, ½)‖² = ½, R = ¾.
        assert!((vlm_rm(&[0.0, 0.0], &[1.0, 0.0], &[0.0, 1.0], 1.0)[0] - 0.75).abs() < 1e-12);
    }
}
