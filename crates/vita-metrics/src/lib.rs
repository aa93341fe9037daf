//! Evaluation metrics of VITA (Ziakas & Russo, ICLR 2026, sec. 4.3–4.5 and appendix F):
//!
//! - [`voc`]: Value-Order Correlation of one trajectory, the Spearman rank correlation of the
//!   predicted values with the frame index (Pearson and Kendall tau-b beside it);
//!   [`dataset_voc`] averages it over a dataset.
//! - [`bin_voc`] / [`avg_bin_voc`]: does the expert set get a higher VOC than a scripted one.
//! - [`iqm`]: the interquartile mean, exactly `scipy.stats.trim_mean(x, 0.25)`.
//! - [`stratified_bootstrap`] / [`iqm_interval`]: percentile confidence intervals with
//!   resampling stratified by task, seeded and bit-reproducible ([`BootstrapConfig`]);
//!   [`iqm_difference_interval`]: the same for the difference of two methods' IQMs.
//!
//! Plain slices in, plain numbers out: no tensors, no I/O.
//!
//! ```
//! use vita_metrics::{iqm_interval, voc, BootstrapConfig};
//!
//! let v = voc("traj0", &[0.1, 0.3, 0.2, 0.8, 0.9]).unwrap();
//! assert!(v.spearman > 0.8);
//!
//! // Two tasks with three and two seeds each.
//! let scores = vec![vec![0.8, 0.9, 0.7], vec![0.4, 0.5]];
//! let ci = iqm_interval(&scores, &BootstrapConfig::default()).unwrap();
//! assert!(ci.lower <= ci.estimate && ci.estimate <= ci.upper);
//! ```

mod bootstrap;
mod correlation;
mod error;
mod iqm;
mod rank;
mod rng;
mod voc;

pub use bootstrap::{
    iqm_difference_interval, iqm_interval, iqm_interval_with_progress, mean_interval,
    percentile_interval, stratified_bootstrap, BootstrapConfig, Interval,
};
pub use error::{Error, Result};
pub use iqm::iqm;
pub use rank::average_ranks;
pub use voc::{avg_bin_voc, bin_voc, dataset_voc, voc, voc_spearman, DatasetVoc, TrajectoryVoc};
