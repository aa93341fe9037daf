//! The tables of an evaluation as data: [`EvalReport`] and its cells and records.

use std::collections::BTreeMap;

use serde::Serialize;
use vita_artifacts::Weights;
use vita_metrics::BootstrapConfig;
use vita_ttt::{InnerConfig, Mode};

use crate::selection::Selection;
use vita_core::MethodKind;
use vita_core::Result;

/// The VOC of one dataset under one method (or mode, or sweep point).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cell {
    /// Trajectories scored.
    pub trajectories: usize,
    /// Mean Spearman VOC.
    pub voc: f64,
    /// Bootstrap interval of the mean over trajectories.
    pub ci_lower: f64,
    /// Upper end.
    pub ci_upper: f64,
    /// Mean Pearson variant.
    pub pearson: f64,
    /// Mean Kendall tau-b variant.
    pub kendall: f64,
    /// Trajectories whose values were constant (VOC 0 by convention).
    pub constant: usize,
    /// Trajectories whose values were not finite (the fast weights diverged, e.g. at a
    /// large inner lr): VOC 0 by the same convention as a constant prediction.
    pub diverged: usize,
    /// Per-trajectory Spearman VOC, by id.
    pub per_trajectory: BTreeMap<String, f64>,
}

/// A store as the report records it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StoreRecord {
    /// The `name` it was given, if any.
    pub dataset: Option<String>,
    /// sha256 of its `encoder.json`.
    pub encoder_hash: String,
    /// Its encoder's model.
    pub encoder_model: String,
    /// Its encoder's weights.
    pub encoder_weights: Weights,
    /// The folder, as given.
    pub store: String,
    /// Trajectories taken from it.
    pub trajectories: usize,
    /// The image tower's precision its features were encoded in (left out when fp32, as in
    /// the store's own `store.json`).
    #[serde(skip_serializing_if = "vita_artifacts::is_fp32")]
    pub precision: vita_artifacts::Precision,
}

/// A method as the report records it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodRecord {
    /// Its column's label.
    pub label: String,
    /// The checkpoint folder or name it was loaded from.
    pub spec: String,
    /// Which method.
    pub method: MethodKind,
    /// Its resolved config (a checkpoint's `config.json`).
    pub config: serde_json::Value,
}

/// A dataset as the report records it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetRecord {
    /// Its name.
    pub name: String,
    /// Expert (true) or scripted.
    pub expert: bool,
    /// Its trajectories.
    pub trajectories: usize,
    /// Ids and tasks of the first trajectories, whose values are in [`EvalReport::curves`].
    #[serde(skip)]
    pub plotted: Vec<(String, String)>,
    /// Every trajectory's id, in the order of [`EvalReport::values`].
    #[serde(skip)]
    pub ids: Vec<String>,
}

/// One VITA checkpoint's TTT variants at its own test-time settings: `cells[mode][row]`,
/// modes as [`ABLATION_MODES`], rows as [`EvalReport::rows`].
#[derive(Debug, Clone, PartialEq)]
pub struct Ablation {
    /// The checkpoint's label.
    pub label: String,
    /// The settings every mode ran with: the checkpoint's η, t_ep and TTT-EX window (the
    /// training window `w_tr` unless its config set another).
    pub inner: InnerConfig,
    /// VOC per mode and row.
    pub cells: Vec<Vec<Cell>>,
}

/// One TTT variant at its best inner lr × steps on the validation data.
#[derive(Debug, Clone, PartialEq)]
pub struct TunedMode {
    /// The mode.
    pub mode: Mode,
    /// The setting chosen: the highest mean validation VOC of the grid (ties: the
    /// checkpoint's own setting, then fewer steps, then the grid's order). `frozen` has no
    /// setting to tune and keeps the checkpoint's.
    pub inner: InnerConfig,
    /// The mean validation VOC at that setting.
    pub val_voc: f64,
    /// The grid on the validation rows (empty for `frozen`).
    pub grid: Vec<SweepPoint>,
    /// VOC on the tables' rows ([`EvalReport::rows`]) at that setting.
    pub cells: Vec<Cell>,
}

/// One VITA checkpoint's TTT variants, each tuned on the validation data (the paper's
/// Table 6: "the same test-time sweeps for all variants"), modes as [`ABLATION_MODES`].
#[derive(Debug, Clone, PartialEq)]
pub struct TunedAblation {
    /// The checkpoint's label.
    pub label: String,
    /// One entry per mode.
    pub modes: Vec<TunedMode>,
}

/// Which data a table's numbers come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DataRole {
    /// The tables' data ([`EvalReport::datasets`], [`EvalReport::rows`]).
    Test,
    /// The validation data ([`EvalReport::validation`]).
    Validation,
}

/// The validation data of an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationData {
    /// What selected it.
    pub selection: Selection,
    /// Its datasets.
    pub datasets: Vec<DatasetRecord>,
    /// The datasets (indices) the sweep and the tuning average over: the expert ones, or
    /// all when none is expert.
    pub rows: Vec<usize>,
}

/// One VITA checkpoint's sweep of inner lr × steps in `vita` mode (the paper's Table 4).
#[derive(Debug, Clone, PartialEq)]
pub struct SweepTable {
    /// The checkpoint's label.
    pub label: String,
    /// The data it ran on: validation when there is some, else the tables' data.
    pub data: DataRole,
    /// The points, cells per row of that data.
    pub points: Vec<SweepPoint>,
}

/// One point of the sweep: cells per row.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepPoint {
    /// Inner learning rate.
    pub inner_lr: f64,
    /// Inner steps.
    pub inner_steps: usize,
    /// VOC per row of [`EvalReport::rows`].
    pub cells: Vec<Cell>,
}

impl SweepPoint {
    /// The mean VOC over the rows.
    pub fn mean_voc(&self) -> f64 {
        self.cells.iter().map(|c| c.voc).sum::<f64>() / self.cells.len().max(1) as f64
    }
}

/// The modes of the ablation, in the order of its rows.
pub const ABLATION_MODES: [Mode; 5] = [
    Mode::Vita,
    Mode::Reset,
    Mode::Window,
    Mode::Trajectory,
    Mode::Frozen,
];

/// Everything [`evaluate`](super::evaluate) measured: the tables as data.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalReport {
    /// The bootstrap (and the seed) of every interval.
    pub bootstrap: BootstrapConfig,
    /// The stores.
    pub stores: Vec<StoreRecord>,
    /// The methods, in column order.
    pub methods: Vec<MethodRecord>,
    /// The tables' datasets, in row order.
    pub datasets: Vec<DatasetRecord>,
    /// What selected the tables' data (the test split and `--dataset` names).
    pub test: Selection,
    /// The validation data of the sweep and the tuning, if any.
    pub validation: Option<ValidationData>,
    /// The expert dataset BinVOC compares with.
    pub expert_dataset: Option<String>,
    /// The datasets (indices) of the VOC table's, the ablation's and the sweep's rows: the
    /// expert ones, or all when none is expert.
    pub rows: Vec<usize>,
    /// `voc[method][dataset]`, for every dataset.
    pub voc: Vec<Vec<Cell>>,
    /// The TTT variants of each VITA checkpoint at its own settings (empty without the
    /// ablation).
    pub ablations: Vec<Ablation>,
    /// The TTT variants of each VITA checkpoint tuned on the validation data (empty without
    /// the ablation or validation data).
    pub tuned: Vec<TunedAblation>,
    /// The sweep of each VITA checkpoint (empty without a sweep).
    pub sweeps: Vec<SweepTable>,
    /// The shortcut probes of every method, in column order (empty without them).
    pub probes: Vec<super::Probes>,
    /// `curves[method][dataset][k]`: the values of the first plotted trajectories.
    pub curves: Vec<Vec<Vec<Vec<f64>>>>,
    /// `values[method][dataset][i]`: the per-frame values of every trajectory of the VOC
    /// table, in the order of [`DatasetRecord::ids`] (`values.jsonl`).
    pub values: Vec<Vec<Vec<Vec<f64>>>>,
}

/// BinVOC of one scripted dataset against the expert reference, per method.
#[derive(Debug, Clone, PartialEq)]
pub struct BinVocRow {
    /// The scripted dataset's index.
    pub scripted: usize,
    /// Per method: `1[VOC(expert) > VOC(scripted)]`.
    pub bin_voc: Vec<f64>,
}

impl EvalReport {
    /// The index of the BinVOC reference, when there is one and a scripted dataset.
    pub fn reference(&self) -> Option<usize> {
        let name = self.expert_dataset.as_ref()?;
        let scripted = self.datasets.iter().any(|d| !d.expert);
        scripted.then(|| self.datasets.iter().position(|d| &d.name == name))?
    }

    /// Checks that the tables' shapes fit the methods, datasets and rows (a report built by
    /// hand may not): what the writers index.
    pub fn check_shapes(&self) -> Result<()> {
        let (methods, datasets, rows) = (self.methods.len(), self.datasets.len(), self.rows.len());
        let bad = |what: &str| {
            Err(vita_core::Error::invalid(
                "evaluation report",
                format!(
                    "{what} do not fit its {methods} methods, {datasets} datasets and {rows} rows"
                ),
            ))
        };
        if self.rows.iter().any(|&r| r >= datasets) {
            return bad("the rows");
        }
        if self.voc.len() != methods || self.voc.iter().any(|m| m.len() != datasets) {
            return bad("the VOC cells");
        }
        let plotted = |m: &Vec<Vec<Vec<f64>>>| {
            m.len() == datasets
                && m.iter()
                    .zip(&self.datasets)
                    .all(|(k, d)| k.len() == d.plotted.len())
        };
        if self.curves.len() != methods || !self.curves.iter().all(plotted) {
            return bad("the curves");
        }
        let every = |m: &Vec<Vec<Vec<f64>>>| {
            m.len() == datasets
                && m.iter()
                    .zip(&self.datasets)
                    .all(|(v, d)| v.len() == d.ids.len())
        };
        if self.values.len() != methods || !self.values.iter().all(every) {
            return bad("the values");
        }
        if self.ablations.iter().any(|a| {
            a.cells.len() != ABLATION_MODES.len() || a.cells.iter().any(|c| c.len() != rows)
        }) {
            return bad("the ablation cells");
        }
        let val_rows = self.validation.as_ref().map_or(0, |v| v.rows.len());
        if let Some(v) = &self.validation {
            if v.rows.iter().any(|&r| r >= v.datasets.len()) {
                return bad("the validation rows");
            }
        }
        let width = |data: DataRole| match data {
            DataRole::Test => rows,
            DataRole::Validation => val_rows,
        };
        if self.sweeps.iter().any(|s| {
            (s.data == DataRole::Validation && self.validation.is_none())
                || s.points.iter().any(|p| p.cells.len() != width(s.data))
        }) {
            return bad("the sweep cells");
        }
        if self.tuned.iter().any(|t| {
            t.modes.len() != ABLATION_MODES.len()
                || t.modes.iter().any(|m| {
                    m.cells.len() != rows || m.grid.iter().any(|p| p.cells.len() != val_rows)
                })
        }) {
            return bad("the tuned ablation cells");
        }
        if !(self.probes.is_empty() || self.probes.len() == methods)
            || self.probes.iter().any(|p| p.rows.len() != rows)
        {
            return bad("the probes");
        }
        Ok(())
    }

    /// The scripted datasets' indices.
    pub fn scripted(&self) -> Vec<usize> {
        (0..self.datasets.len())
            .filter(|&i| !self.datasets[i].expert)
            .collect()
    }

    /// The BinVOC table: one row per scripted dataset and the Avg BinVOC per method (empty
    /// without an expert reference).
    pub fn bin_voc(&self) -> Result<(Vec<BinVocRow>, Vec<f64>)> {
        let Some(ri) = self.reference() else {
            return Ok((Vec::new(), Vec::new()));
        };
        let scripted = self.scripted();
        let rows = scripted
            .iter()
            .map(|&si| BinVocRow {
                scripted: si,
                bin_voc: self
                    .voc
                    .iter()
                    .map(|m| vita_metrics::bin_voc(m[ri].voc, m[si].voc))
                    .collect(),
            })
            .collect();
        let averages = self
            .voc
            .iter()
            .map(|m| {
                vita_metrics::avg_bin_voc(
                    m[ri].voc,
                    &scripted.iter().map(|&si| m[si].voc).collect::<Vec<_>>(),
                )
            })
            .collect::<std::result::Result<_, _>>()?;
        Ok((rows, averages))
    }

    /// The VOC table as text cells: a header (`dataset`, then the labels) and one row of
    /// 4-decimal VOCs per row dataset (what `vita eval` prints).
    pub fn voc_summary(&self) -> (Vec<String>, Vec<Vec<String>>) {
        let mut header = vec!["dataset".to_string()];
        header.extend(self.methods.iter().map(|m| m.label.clone()));
        let rows = self
            .rows
            .iter()
            .map(|&di| {
                let mut row = vec![self.datasets[di].name.clone()];
                row.extend(self.voc.iter().map(|m| format!("{:.4}", m[di].voc)));
                row
            })
            .collect();
        (header, rows)
    }

    /// The time-order probes as text cells, `None` without probes: a header (`dataset`, then
    /// the probed methods' labels) and per row dataset each method's VOC `forward / reversed /
    /// shuffled` to 2 decimals (what `vita demo` prints under the VOC table, and the
    /// markdown of `probes_order.md`).
    pub fn order_probes_summary(&self) -> Option<(Vec<String>, Vec<Vec<String>>)> {
        let table = super::rows::order_probes_table(self)?;
        let rows = table.markdown();
        Some((table.md_header, rows))
    }

    /// What `vita eval` prints under the VOC table: which datasets count as expert (and
    /// why), the BinVOC table in one line per method or why it was not made, and each VITA
    /// checkpoint's TTT-mode ablation as mean VOC over the table's datasets.
    pub fn summary_notes(&self) -> Result<Vec<String>> {
        let mut notes = Vec::new();
        let role = |d: &DatasetRecord| if d.expert { "expert" } else { "non-expert" };
        let roles: Vec<String> = self
            .datasets
            .iter()
            .map(|d| format!("{} {} ({})", d.name, role(d), d.trajectories))
            .collect();
        notes.push(format!(
            "datasets: {} (as the stores mark them: `vita encode` marks BridgeData folders named scripted* non-expert, `expert` / `scripted` override; so do `expert` NAME / `scripted` NAME here)",
            roles.join(", ")
        ));
        let scripted = self.scripted();
        match (&self.expert_dataset, self.reference(), scripted.is_empty()) {
            (_, _, true) => notes.push("BinVOC: not made: no dataset is non-expert (mark one with `scripted` NAME)".to_string()),
            (None, _, false) => notes.push("BinVOC: not made: give `expert_dataset` NAME, the expert data the non-expert datasets are compared with".to_string()),
            (Some(name), None, false) => notes.push(format!("BinVOC: not made: `expert_dataset` {name} is not among the datasets")),
            (Some(name), Some(_), false) => {
                let (_, averages) = self.bin_voc()?;
                let cells: Vec<String> = self
                    .methods
                    .iter()
                    .zip(&averages)
                    .map(|(m, a)| format!("{} {a:.4}", m.label))
                    .collect();
                notes.push(format!(
                    "Avg BinVOC against {name} over {} non-expert datasets: {}",
                    scripted.len(),
                    cells.join(", ")
                ));
            }
        }
        for a in &self.ablations {
            let cells: Vec<String> = ABLATION_MODES
                .iter()
                .zip(&a.cells)
                .map(|(mode, row)| {
                    let mean = row.iter().map(|c| c.voc).sum::<f64>() / row.len().max(1) as f64;
                    format!("{mode} {mean:.4}")
                })
                .collect();
            notes.push(format!(
                "TTT ablation of {} (mean VOC over the table's datasets): {}",
                a.label,
                cells.join(", ")
            ));
        }
        Ok(notes)
    }

    /// One line per cell of the VOC table where trajectories diverged (non-finite values,
    /// counted as VOC 0): "vita on synth_test_id: 3 of 40 trajectories diverged".
    pub fn diverged_notes(&self) -> Vec<String> {
        let mut notes = Vec::new();
        for (m, cells) in self.methods.iter().zip(&self.voc) {
            for (d, c) in self.datasets.iter().zip(cells) {
                if c.diverged > 0 {
                    notes.push(format!(
                        "{} on {}: {} of {} trajectories diverged (values not finite; counted as VOC 0)",
                        m.label, d.name, c.diverged, c.trajectories
                    ));
                }
            }
        }
        notes
    }
}
