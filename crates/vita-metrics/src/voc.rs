//! Value-Order Correlation (VOC), sec. 4.3 of the paper, and BinVOC, sec. 4.4.

use serde::Serialize;

use crate::correlation::{kendall_with_index, pearson_with_index, spearman_with_index};
use crate::error::{check_finite, Error, Result};

/// The VOC of one trajectory in its three variants.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrajectoryVoc {
    /// Number of frames `T`.
    pub frames: usize,
    /// Spearman rank correlation of the values with the frame index: *the* VOC.
    pub spearman: f64,
    /// Pearson correlation with the frame index.
    pub pearson: f64,
    /// Kendall's tau-b with the frame index.
    pub kendall: f64,
    /// The values were all equal: every coefficient is undefined and reported as 0.
    pub constant: bool,
}

/// The mean VOC over a dataset's trajectories.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DatasetVoc {
    /// Number of trajectories averaged.
    pub trajectories: usize,
    /// Mean Spearman VOC: the dataset's VOC.
    pub spearman: f64,
    /// Mean Pearson variant.
    pub pearson: f64,
    /// Mean Kendall tau-b variant.
    pub kendall: f64,
    /// How many trajectories had constant values (and so VOC 0).
    pub constant: usize,
}

fn check_trajectory(id: &str, values: &[f64]) -> Result<()> {
    if values.len() < 2 {
        return Err(Error::TooShort {
            trajectory: id.to_string(),
            len: values.len(),
        });
    }
    check_finite(id, values)
}

/// The VOC of one trajectory: Spearman (with Pearson and Kendall tau-b beside it) of the
/// predicted values against the frame index. Ties get average ranks; a constant prediction has
/// every coefficient 0 by convention and `constant` set.
///
/// `id` names the trajectory in errors: fewer than 2 frames, or a NaN/infinite value.
///
/// ```
/// let v = vita_metrics::voc("traj0", &[0.1, 0.2, 0.15, 0.9]).unwrap();
/// assert!((v.spearman - 0.8).abs() < 1e-12);
/// ```
pub fn voc(id: &str, values: &[f64]) -> Result<TrajectoryVoc> {
    check_trajectory(id, values)?;
    let spearman = spearman_with_index(values);
    let constant = spearman.is_none();
    Ok(TrajectoryVoc {
        frames: values.len(),
        spearman: spearman.unwrap_or(0.0),
        pearson: pearson_with_index(values).unwrap_or(0.0),
        kendall: kendall_with_index(values).unwrap_or(0.0),
        constant,
    })
}

/// The Spearman VOC alone (0 for constant values): [`voc`] without the other variants.
pub fn voc_spearman(id: &str, values: &[f64]) -> Result<f64> {
    check_trajectory(id, values)?;
    Ok(spearman_with_index(values).unwrap_or(0.0))
}

/// A dataset's VOC: the mean of its trajectories' VOCs, each variant averaged separately.
///
/// `dataset` names the dataset in the error for an empty slice.
pub fn dataset_voc(dataset: &str, trajectories: &[TrajectoryVoc]) -> Result<DatasetVoc> {
    if trajectories.is_empty() {
        return Err(Error::Empty {
            what: format!("dataset '{dataset}'"),
        });
    }
    let n = trajectories.len() as f64;
    let mean = |f: fn(&TrajectoryVoc) -> f64| trajectories.iter().map(f).sum::<f64>() / n;
    Ok(DatasetVoc {
        trajectories: trajectories.len(),
        spearman: mean(|v| v.spearman),
        pearson: mean(|v| v.pearson),
        kendall: mean(|v| v.kendall),
        constant: trajectories.iter().filter(|v| v.constant).count(),
    })
}

/// BinVOC (sec. 4.4): `1[VOC_expert > VOC_scripted]` for one scripted dataset, as 1.0 or 0.0.
/// Both arguments are dataset VOCs (means over trajectories).
pub fn bin_voc(expert_voc: f64, scripted_voc: f64) -> f64 {
    if expert_voc > scripted_voc {
        1.0
    } else {
        0.0
    }
}

/// Avg BinVOC: the mean [`bin_voc`] of the expert test set against each scripted dataset.
pub fn avg_bin_voc(expert_voc: f64, scripted_vocs: &[f64]) -> Result<f64> {
    if scripted_vocs.is_empty() {
        return Err(Error::Empty {
            what: "the list of scripted datasets".to_string(),
        });
    }
    let hits: f64 = scripted_vocs.iter().map(|&s| bin_voc(expert_voc, s)).sum();
    Ok(hits / scripted_vocs.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strictly_increasing_is_one() {
        let v = voc("t", &[0.0, 0.1, 0.5, 0.7]).unwrap();
        assert_eq!((v.spearman, v.kendall, v.constant), (1.0, 1.0, false));
        assert!((v.pearson - 0.976_830_831_455_704_4).abs() < 1e-12); // scipy.stats.pearsonr
    }

    #[test]
    fn constant_is_zero_and_flagged() {
        let v = voc("t", &[0.3; 5]).unwrap();
        assert_eq!(
            v,
            TrajectoryVoc {
                frames: 5,
                spearman: 0.0,
                pearson: 0.0,
                kendall: 0.0,
                constant: true
            }
        );
    }

    #[test]
    fn errors_name_the_trajectory() {
        assert_eq!(
            voc("ep7", &[0.5]).unwrap_err().to_string(),
            "trajectory 'ep7' has 1 frame(s); VOC needs at least 2"
        );
        let err = voc("ep8", &[0.5, f64::NAN, 0.2]).unwrap_err();
        assert!(
            matches!(err, Error::NonFinite { frame_idx: 1, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("'ep8'"));
    }

    #[test]
    fn dataset_mean_and_binvoc() {
        let a = voc("a", &[1.0, 2.0, 3.0]).unwrap();
        let b = voc("b", &[3.0, 2.0, 1.0]).unwrap();
        let c = voc("c", &[1.0, 1.0, 1.0]).unwrap();
        let d = dataset_voc("d", &[a, b, c]).unwrap();
        assert_eq!((d.trajectories, d.spearman, d.constant), (3, 0.0, 1));
        assert!(dataset_voc("empty", &[]).is_err());
        assert_eq!(bin_voc(0.5, 0.5), 0.0);
        assert_eq!(avg_bin_voc(0.5, &[0.1, 0.6, 0.2, 0.4]).unwrap(), 0.75);
    }
}
