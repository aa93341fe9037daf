//! Which trajectories of feature stores a run takes: a split and/or some datasets, with the
//! check that keeps a run from mixing splits by accident (training on test trajectories,
//! tuning on the data a table reports).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use vita_store::ManifestEntry;

use vita_core::{Error, Result};

/// A split and/or datasets of the stores. Empty: everything (then the trajectories must
/// carry at most one split, see [`check_one_split`]).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Selection {
    /// Only trajectories of this split (a manifest entry's `split`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<String>,
    /// Only these datasets (empty: all).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub datasets: Vec<String>,
}

impl Selection {
    /// A selection of one split.
    pub fn split(name: impl Into<String>) -> Selection {
        Selection {
            split: Some(name.into()),
            datasets: Vec::new(),
        }
    }

    /// Whether it selects nothing in particular (every trajectory).
    pub fn is_empty(&self) -> bool {
        self.split.is_none() && self.datasets.is_empty()
    }

    /// Whether a trajectory of `dataset` and `split` belongs to it.
    pub fn matches(&self, dataset: &str, split: Option<&str>) -> bool {
        self.split.as_deref().is_none_or(|s| split == Some(s))
            && (self.datasets.is_empty() || self.datasets.iter().any(|d| d == dataset))
    }

    /// Whether `entry` belongs to it.
    pub fn matches_entry(&self, entry: &ManifestEntry) -> bool {
        self.matches(&entry.dataset, entry.split.as_deref())
    }
}

impl std::fmt::Display for Selection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (&self.split, self.datasets.is_empty()) {
            (None, true) => f.write_str("every trajectory"),
            (Some(s), true) => write!(f, "split {s}"),
            (None, false) => write!(f, "datasets {}", self.datasets.join(", ")),
            (Some(s), false) => write!(f, "split {s} of datasets {}", self.datasets.join(", ")),
        }
    }
}

/// How many trajectories carry each split (`None`: no split recorded).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SplitCounts(BTreeMap<Option<String>, usize>);

impl SplitCounts {
    /// Counts one trajectory of `split`.
    pub fn add(&mut self, split: Option<&str>) {
        *self.0.entry(split.map(str::to_string)).or_default() += 1;
    }

    /// Distinct splits counted.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether nothing was counted.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The one split every trajectory carries, if they carry exactly one named split.
    pub fn single(&self) -> Option<String> {
        match self.0.keys().collect::<Vec<_>>()[..] {
            [Some(s)] => Some(s.clone()),
            _ => None,
        }
    }
}

impl std::fmt::Display for SplitCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts: Vec<String> = self
            .0
            .iter()
            .map(|(s, n)| format!("{}: {n}", s.as_deref().unwrap_or("no split")))
            .collect();
        f.write_str(&parts.join(", "))
    }
}

/// Refuses trajectories of more than one split when no split was named: `setting` is the
/// flag that names one (`split`, `val_split`), `purpose` what the data is for.
pub fn check_one_split(counts: &SplitCounts, setting: &'static str, purpose: &str) -> Result<()> {
    if counts.len() > 1 {
        return Err(Error::setting(
            setting,
            "",
            format!("the trajectories {purpose} mix splits ({counts}); name the split {purpose}"),
        ));
    }
    Ok(())
}
