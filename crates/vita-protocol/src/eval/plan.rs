//! What to evaluate: the stores, the methods and the settings of [`evaluate`](super::evaluate)
//! (the flags of `vita eval`).

use std::path::{Path, PathBuf};

use tch::Device;
use vita_baselines::VlmRmConfig;
use vita_metrics::BootstrapConfig;
use vita_ttt::InnerConfig;

use crate::selection::Selection;
use vita_core::{Error, Result};

/// A store to evaluate on; with a `name`, all its trajectories form that dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct StoreSpec {
    /// The dataset name of all its trajectories (default: each one's manifest line).
    pub name: Option<String>,
    /// The store folder.
    pub dir: PathBuf,
}

/// A method to evaluate: a checkpoint folder or `vlm-cl` / `vlm-rm`, and its column's label
/// (default: the method's name, made unique).
#[derive(Debug, Clone, PartialEq)]
pub struct MethodSpec {
    /// The column's label.
    pub label: Option<String>,
    /// A checkpoint folder or a training-free method's name.
    pub spec: String,
}

/// Splits `LABEL=REST`; text without a label (or whose `=` belongs to an existing path, or
/// whose label holds a `/`) has none.
fn split_label(text: &str) -> (Option<&str>, &str) {
    if Path::new(text).exists() {
        return (None, text);
    }
    match text.split_once('=') {
        Some((label, rest)) if !label.is_empty() && !rest.is_empty() && !label.contains('/') => {
            (Some(label), rest)
        }
        _ => (None, text),
    }
}

impl StoreSpec {
    /// Parses `[NAME=]DIR`; text that names an existing path is a folder whatever its `=`.
    pub fn parse(text: &str) -> StoreSpec {
        let (name, dir) = split_label(text);
        StoreSpec {
            name: name.map(str::to_string),
            dir: PathBuf::from(dir),
        }
    }
}

impl MethodSpec {
    /// Parses `[LABEL=]DIR|NAME`; text that names an existing path is a folder whatever its
    /// `=`.
    pub fn parse(text: &str) -> MethodSpec {
        let (label, spec) = split_label(text);
        MethodSpec {
            label: label.map(str::to_string),
            spec: spec.to_string(),
        }
    }
}

/// The inner lr × steps grid of the sweep (the paper's Table 4).
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    /// Inner learning rates.
    pub inner_lrs: Vec<f64>,
    /// Inner steps.
    pub inner_steps: Vec<usize>,
}

impl Sweep {
    /// Checks every point of the grid (a VITA checkpoint's inner settings must be valid at
    /// each), before any scoring.
    pub fn validate(&self) -> Result<()> {
        if self.inner_lrs.is_empty() || self.inner_steps.is_empty() {
            return Err(Error::setting(
                "sweep",
                "",
                "needs at least one `sweep_lr` and one `sweep_steps`",
            ));
        }
        for &lr in &self.inner_lrs {
            for &steps in &self.inner_steps {
                InnerConfig {
                    lr,
                    steps,
                    ..InnerConfig::default()
                }
                .validate()
                .map_err(|e| {
                    Error::setting("sweep_lr", lr, format!("with `sweep_steps` {steps}: {e}"))
                })?;
            }
        }
        Ok(())
    }
}

impl Default for Sweep {
    fn default() -> Self {
        Sweep {
            inner_lrs: vec![5.0, 1.0, 0.1, 0.05, 0.01, 0.001],
            inner_steps: vec![1, 5, 10],
        }
    }
}

/// What to evaluate and how (the flags of `vita eval`).
#[derive(Debug, Clone)]
pub struct EvalPlan {
    /// The methods, one column each.
    pub methods: Vec<MethodSpec>,
    /// The stores; their trajectories are grouped by dataset.
    pub stores: Vec<StoreSpec>,
    /// Only these datasets, in this order (empty: all, in order of first appearance).
    pub datasets: Vec<String>,
    /// The tables' data: only trajectories of this split (the test split). Needed when the
    /// trajectories left for the tables carry more than one split.
    pub split: Option<String>,
    /// The validation data: a split and/or datasets of the stores, never in the tables. The
    /// sweep runs on it, and each TTT variant is tuned on it (its best inner lr × steps of
    /// the sweep's grid) and then reported on the tables' data. Empty: no tuned table, and
    /// the sweep runs on the tables' data (and says so).
    pub validation: Selection,
    /// The expert dataset scripted datasets are compared with (BinVOC).
    pub expert_dataset: Option<String>,
    /// Datasets to treat as scripted (default: those whose trajectories are all non-expert).
    pub scripted: Vec<String>,
    /// Datasets to treat as expert.
    pub expert: Vec<String>,
    /// The stores' encoder (VLM-RM embeds its baseline prompt with it).
    pub encoder: Option<PathBuf>,
    /// VLM-RM's prompt and α.
    pub vlm_rm: VlmRmConfig,
    /// The sweep of VITA checkpoints' inner settings, if any.
    pub sweep: Option<Sweep>,
    /// The TTT-variant ablation of VITA checkpoints.
    pub ablation: bool,
    /// The shortcut probes of every method: the rows reversed, shuffled, with another task's
    /// instruction and with the opposite one ([`Probes`](super::Probes); the opposite's
    /// embedding comes from the stores or from `encoder`).
    pub probes: bool,
    /// The grid every TTT variant is tuned on (with validation data and the ablation): by
    /// default the paper's, the sweep's.
    pub tuning_grid: Sweep,
    /// Trajectories per dataset whose values are kept for the value-curve plots.
    pub plot_trajectories: usize,
    /// The bootstrap of the intervals (its seed is the evaluation's).
    pub bootstrap: BootstrapConfig,
    /// Where the models run.
    pub device: Device,
}

impl EvalPlan {
    /// A plan with the defaults of `vita eval` (ablation on, no sweep, 3 curves per dataset,
    /// 10,000 bootstrap resamples, seed 0, CPU).
    pub fn new(methods: Vec<MethodSpec>, stores: Vec<StoreSpec>) -> EvalPlan {
        EvalPlan {
            methods,
            stores,
            datasets: Vec::new(),
            split: None,
            validation: Selection::default(),
            expert_dataset: None,
            scripted: Vec::new(),
            expert: Vec::new(),
            encoder: None,
            vlm_rm: VlmRmConfig::default(),
            sweep: None,
            ablation: true,
            probes: false,
            tuning_grid: Sweep::default(),
            plot_trajectories: 3,
            bootstrap: BootstrapConfig::default(),
            device: Device::Cpu,
        }
    }
}
