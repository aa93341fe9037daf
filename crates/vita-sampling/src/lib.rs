//! Training-window samplers of VITA (paper sec. 3.2.2, appendices D, F.1 and G; docs/METHOD.md "Samplers").
//!
//! Meta-training adapts on windows of `w_tr` consecutive frames. [`candidate_windows`] lists
//! them (stride `s`); [`select_windows`] keeps `k` per trajectory:
//! - `dissimilarity` (default): the `k` windows with the largest row sums of the squared
//!   distance matrix between the flattened windows ([`dissimilarity_scores`], [`top_k`]; ties
//!   go to the earlier window);
//! - `random`: `k` uniformly without replacement, seeded;
//! - `full`: all of them.
//!
//! Plain slices in, plain windows out; with the `tch` feature,
//! `dissimilarity_scores_tensor` computes the scores from a tensor in one batched operation.
//!
//! ```
//! use vita_sampling::{select_windows, SamplerConfig};
//!
//! // A 20-frame trajectory of 4-wide features.
//! let features: Vec<f32> = (0..20 * 4).map(|i| (i as f32).sin()).collect();
//! let windows = select_windows(&SamplerConfig::default(), &features, 4, 0);
//! assert_eq!(windows.len(), 8);
//! assert!(windows.iter().all(|w| w.len == 8 && w.start + 8 <= 20));
//! ```

mod config;
#[cfg(feature = "tch")]
mod tensor;
mod windows;

pub use config::{SamplerConfig, SamplerKind};
#[cfg(feature = "tch")]
pub use tensor::dissimilarity_scores_tensor;
pub use windows::{candidate_windows, dissimilarity_scores, select_windows, top_k, Window};
