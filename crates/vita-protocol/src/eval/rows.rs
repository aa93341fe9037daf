//! The report's tables as typed rows. Each table is a list of one row type; the row's
//! `Serialize` is its entry in the JSON document's `results`, and its long-CSV lines and the
//! table's markdown rows are derived from the same rows here, so the three forms cannot
//! disagree. [`super::report`] writes them.

use std::fmt::Display;

use serde::{Serialize, Serializer};
use serde_json::{json, Value};

use vita_ttt::{InnerConfig, Mode};

use super::{Cell, DataRole, EvalReport, InstructionSwap, ProbeCells, ABLATION_MODES};
use vita_core::{Error, Result};

/// A row type of a report table.
pub(super) trait Row: Serialize + Sized {
    /// The long CSV's header line.
    const COLUMNS: &'static str;
    /// The row's lines of the long CSV: one, or one per dataset of a row that holds several.
    fn csv(&self) -> Vec<Vec<String>>;
    /// The markdown rows of the table's `rows`.
    fn markdown(rows: &[Self]) -> Vec<Vec<String>>;
    /// The JSON `results` of `rows`: their array, unless a table nests them.
    fn results(rows: &[Self]) -> serde_json::Result<Value> {
        serde_json::to_value(rows)
    }
}

/// One table: its typed rows, and what the three forms say around them.
pub(super) struct Table<R> {
    pub stem: &'static str,
    pub title: String,
    pub md_header: Vec<String>,
    pub rows: Vec<R>,
    /// Which data its numbers come from (the document's `table_data`).
    pub data: &'static str,
}

impl<R: Row> Table<R> {
    /// The long CSV, its header first.
    pub fn csv(&self) -> Vec<Vec<String>> {
        let mut lines = vec![R::COLUMNS.split(',').map(String::from).collect()];
        lines.extend(self.rows.iter().flat_map(Row::csv));
        lines
    }

    /// The markdown rows.
    pub fn markdown(&self) -> Vec<Vec<String>> {
        R::markdown(&self.rows)
    }

    /// The JSON `results`.
    pub fn results(&self) -> Result<Value> {
        R::results(&self.rows).map_err(|source| Error::Json {
            path: format!("{}.json", self.stem).into(),
            source,
        })
    }
}

fn fixed4(x: f64) -> String {
    format!("{x:.4}")
}

/// A VOC with its interval and how many trajectories got VOC 0 by convention.
fn md_cell(c: &Cell) -> String {
    format!(
        "{} [{}, {}]{}",
        fixed4(c.voc),
        fixed4(c.ci_lower),
        fixed4(c.ci_upper),
        convention_note(c)
    )
}

/// How many trajectories got VOC 0 by convention: constant values, or diverged ones.
fn convention_note(c: &Cell) -> String {
    let mut notes = Vec::new();
    if c.constant > 0 {
        notes.push(format!("{}/{} constant", c.constant, c.trajectories));
    }
    if c.diverged > 0 {
        notes.push(format!("{}/{} diverged", c.diverged, c.trajectories));
    }
    match notes.is_empty() {
        true => String::new(),
        false => format!(" ({})", notes.join(", ")),
    }
}

/// The cells of a CSV line: each argument's `to_string`.
macro_rules! cells {
    ($($x:expr),* $(,)?) => { vec![$($x.to_string()),*] };
}

fn strings(cells: &[&str]) -> Vec<String> {
    cells.iter().map(|c| c.to_string()).collect()
}

/// Serializes with `Display` (a mode as its name).
fn display<T: Display, S: Serializer>(x: &T, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.collect_str(x)
}

/// Serializes `(dataset, cell)` pairs as a map from dataset to cell.
fn by_dataset<S: Serializer>(
    pairs: &[(&str, &Cell)],
    s: S,
) -> std::result::Result<S::Ok, S::Error> {
    s.collect_map(pairs.iter().copied())
}

/// Markdown rows of a wide table: the consecutive rows of one `group` make one markdown
/// row, `lead` of its first row then the `cell` of each.
fn pivot<R>(
    rows: &[R],
    group: fn(&R) -> usize,
    lead: fn(&R) -> Vec<String>,
    cell: fn(&R) -> String,
) -> Vec<Vec<String>> {
    rows.chunk_by(|a, b| group(a) == group(b))
        .map(|g| {
            let mut row = lead(&g[0]);
            row.extend(g.iter().map(cell));
            row
        })
        .collect()
}

/// A row of the VOC table: one method on one dataset.
#[derive(Serialize)]
pub(super) struct VocRow<'a> {
    #[serde(skip)]
    row: usize,
    dataset: &'a str,
    method: &'a str,
    voc: &'a Cell,
}

impl Row for VocRow<'_> {
    const COLUMNS: &'static str =
        "dataset,method,trajectories,voc,ci_lower,ci_upper,pearson,kendall,constant,diverged";

    fn csv(&self) -> Vec<Vec<String>> {
        let c = self.voc;
        vec![cells![
            self.dataset,
            self.method,
            c.trajectories,
            c.voc,
            c.ci_lower,
            c.ci_upper,
            c.pearson,
            c.kendall,
            c.constant,
            c.diverged
        ]]
    }

    fn markdown(rows: &[Self]) -> Vec<Vec<String>> {
        pivot(
            rows,
            |r| r.row,
            |r| vec![r.dataset.into()],
            |r| md_cell(r.voc),
        )
    }
}

/// The VOC table (Table 1): row datasets × methods.
pub(super) fn voc_table(r: &EvalReport) -> Table<VocRow<'_>> {
    let mut md_header = vec!["dataset".to_string()];
    md_header.extend(r.methods.iter().map(|m| m.label.clone()));
    let rows = r
        .rows
        .iter()
        .flat_map(|&di| {
            r.methods.iter().enumerate().map(move |(mi, m)| VocRow {
                row: di,
                dataset: &r.datasets[di].name,
                method: &m.label,
                voc: &r.voc[mi][di],
            })
        })
        .collect();
    Table {
        stem: "voc",
        title: "VOC (mean over trajectories, bootstrap CI)".into(),
        md_header,
        rows,
        data: "test",
    }
}

/// A row of the BinVOC table: a method on one scripted dataset, or (no `voc_scripted`, the
/// dataset `avg`) the method's Avg BinVOC.
#[derive(Serialize)]
pub(super) struct BinVocRow<'a> {
    #[serde(skip)]
    row: usize,
    scripted_dataset: &'a str,
    method: &'a str,
    bin_voc: f64,
    voc_expert: &'a Cell,
    voc_scripted: Option<&'a Cell>,
}

impl Row for BinVocRow<'_> {
    const COLUMNS: &'static str = "scripted_dataset,method,bin_voc,voc_expert,voc_scripted";

    fn csv(&self) -> Vec<Vec<String>> {
        let (b, e) = (self.bin_voc, self.voc_expert.voc);
        let s = self
            .voc_scripted
            .map_or(String::new(), |s| s.voc.to_string());
        vec![cells![self.scripted_dataset, self.method, b, e, s]]
    }

    /// A row per scripted dataset (`bin (expert vs scripted)` per method), then Avg BinVOC.
    fn markdown(rows: &[Self]) -> Vec<Vec<String>> {
        pivot(
            rows,
            |b| b.row,
            |b| match b.voc_scripted {
                Some(_) => vec![b.scripted_dataset.to_string()],
                None => vec!["Avg BinVOC".to_string()],
            },
            |b| match b.voc_scripted {
                Some(s) => format!(
                    "{:.0} ({} vs {})",
                    b.bin_voc,
                    fixed4(b.voc_expert.voc),
                    fixed4(s.voc)
                ),
                None => fixed4(b.bin_voc),
            },
        )
    }

    /// `{"per_dataset": [...], "avg_bin_voc": {method: average}}`.
    fn results(rows: &[Self]) -> serde_json::Result<Value> {
        let (scripted, average): (Vec<&Self>, Vec<&Self>) =
            rows.iter().partition(|b| b.voc_scripted.is_some());
        let averages: serde_json::Map<String, Value> = average
            .iter()
            .map(|b| (b.method.to_string(), json!(b.bin_voc)))
            .collect();
        Ok(json!({"per_dataset": scripted, "avg_bin_voc": averages}))
    }
}

/// BinVOC (Table 2a) of every scripted dataset against the expert reference, and Avg
/// BinVOC; `None` without a reference or a scripted dataset.
pub(super) fn bin_voc_table(r: &EvalReport) -> Result<Option<Table<BinVocRow<'_>>>> {
    let Some(ri) = r.reference() else {
        return Ok(None);
    };
    let (per_dataset, averages) = r.bin_voc()?;
    let reference = &r.datasets[ri].name;
    let row = |k: usize, mi: usize, bin_voc: f64, scripted: Option<usize>| BinVocRow {
        row: k,
        scripted_dataset: scripted.map_or("avg", |si| &r.datasets[si].name),
        method: &r.methods[mi].label,
        bin_voc,
        voc_expert: &r.voc[mi][ri],
        voc_scripted: scripted.map(|si| &r.voc[mi][si]),
    };
    let mut rows = Vec::new();
    for (k, b) in per_dataset.iter().enumerate() {
        rows.extend((0..r.methods.len()).map(|mi| row(k, mi, b.bin_voc[mi], Some(b.scripted))));
    }
    let k = per_dataset.len();
    rows.extend((0..r.methods.len()).map(|mi| row(k, mi, averages[mi], None)));
    let mut md_header = vec![format!("scripted vs {reference}")];
    md_header.extend(r.methods.iter().map(|m| m.label.clone()));
    Ok(Some(Table {
        stem: "binvoc",
        title: format!("BinVOC: 1[VOC(expert {reference}) > VOC(scripted)], VOCs in brackets"),
        md_header,
        rows,
        data: "test",
    }))
}

/// `η 0.1 × 1` (and the window for TTT-EX).
fn setting(mode: Mode, inner: &InnerConfig) -> String {
    match mode {
        Mode::Frozen => "no update".into(),
        Mode::Window => format!("η {} × {}, window {}", inner.lr, inner.steps, inner.window),
        _ => format!("η {} × {}", inner.lr, inner.steps),
    }
}

/// The CSV cells of a TTT variant's line: checkpoint, mode, inner lr, steps and window,
/// `extra` (the validation VOC of a tuned row), the dataset and its VOC with the interval.
fn variant_csv(
    label: &str,
    mode: Mode,
    inner: &InnerConfig,
    extra: Option<f64>,
    dataset: &str,
    c: &Cell,
) -> Vec<String> {
    let mut line = cells![label, mode, inner.lr, inner.steps, inner.window];
    line.extend(extra.map(|x| x.to_string()));
    line.extend([
        dataset.to_string(),
        c.voc.to_string(),
        c.ci_lower.to_string(),
        c.ci_upper.to_string(),
    ]);
    line
}

/// A row of the ablation: a checkpoint's TTT variant on one dataset.
#[derive(Serialize)]
pub(super) struct VariantRow<'a> {
    #[serde(skip)]
    row: usize,
    checkpoint: &'a str,
    #[serde(serialize_with = "display")]
    mode: Mode,
    inner: &'a InnerConfig,
    dataset: &'a str,
    voc: &'a Cell,
}

impl Row for VariantRow<'_> {
    const COLUMNS: &'static str =
        "checkpoint,mode,inner_lr,inner_steps,window,dataset,voc,ci_lower,ci_upper";

    fn csv(&self) -> Vec<Vec<String>> {
        let v = self;
        vec![variant_csv(
            v.checkpoint,
            v.mode,
            v.inner,
            None,
            v.dataset,
            v.voc,
        )]
    }

    fn markdown(rows: &[Self]) -> Vec<Vec<String>> {
        pivot(
            rows,
            |v| v.row,
            |v| {
                vec![
                    format!("{}: {}", v.checkpoint, v.mode),
                    setting(v.mode, v.inner),
                ]
            },
            |v| md_cell(v.voc),
        )
    }
}

/// The TTT variants of every VITA checkpoint on the row datasets at the checkpoint's own
/// settings.
pub(super) fn ablation_table(r: &EvalReport) -> Option<Table<VariantRow<'_>>> {
    if r.ablations.is_empty() {
        return None;
    }
    let mut rows = Vec::new();
    for (ai, a) in r.ablations.iter().enumerate() {
        for (k, mode) in ABLATION_MODES.iter().enumerate() {
            for (j, &di) in r.rows.iter().enumerate() {
                rows.push(VariantRow {
                    row: ai * ABLATION_MODES.len() + k,
                    checkpoint: &a.label,
                    mode: *mode,
                    inner: &a.inner,
                    dataset: &r.datasets[di].name,
                    voc: &a.cells[k][j],
                });
            }
        }
    }
    let mut md_header = strings(&["checkpoint: mode", "setting"]);
    md_header.extend(r.rows.iter().map(|&i| r.datasets[i].name.clone()));
    Some(Table {
        stem: "ablation",
        title: "TTT variants at each checkpoint's own inner lr × steps (vita = sequential, reset = TTT-RS, window = TTT-EX over the training window w_tr, trajectory = TTT-TR, frozen = no update)".into(),
        md_header,
        rows,
        data: "test",
    })
}

/// One point of a tuned variant's validation grid.
#[derive(Serialize)]
pub(super) struct GridPoint {
    inner_lr: f64,
    inner_steps: usize,
    val_voc: f64,
}

/// A row of the tuned ablation: a checkpoint's TTT variant at its best setting on the
/// validation data, with its VOC on every row dataset.
#[derive(Serialize)]
pub(super) struct TunedRow<'a> {
    checkpoint: &'a str,
    #[serde(serialize_with = "display")]
    mode: Mode,
    inner: &'a InnerConfig,
    val_voc: f64,
    #[serde(serialize_with = "by_dataset")]
    per_dataset: Vec<(&'a str, &'a Cell)>,
    validation_grid: Vec<GridPoint>,
}

impl Row for TunedRow<'_> {
    const COLUMNS: &'static str =
        "checkpoint,mode,inner_lr,inner_steps,window,val_voc,dataset,voc,ci_lower,ci_upper";

    fn csv(&self) -> Vec<Vec<String>> {
        let t = self;
        t.per_dataset
            .iter()
            .map(|(name, c)| variant_csv(t.checkpoint, t.mode, t.inner, Some(t.val_voc), name, c))
            .collect()
    }

    fn markdown(rows: &[Self]) -> Vec<Vec<String>> {
        rows.iter()
            .map(|t| {
                let mut row = vec![
                    format!("{}: {}", t.checkpoint, t.mode),
                    setting(t.mode, t.inner),
                    fixed4(t.val_voc),
                ];
                row.extend(t.per_dataset.iter().map(|(_, c)| md_cell(c)));
                row
            })
            .collect()
    }
}

/// The TTT variants of every VITA checkpoint, each at its best inner lr × steps on the
/// validation data, on the row datasets (the paper's Table 6).
pub(super) fn tuned_table(r: &EvalReport) -> Option<Table<TunedRow<'_>>> {
    let v = r.validation.as_ref()?;
    if r.tuned.is_empty() {
        return None;
    }
    let names: Vec<&str> = r
        .rows
        .iter()
        .map(|&di| r.datasets[di].name.as_str())
        .collect();
    let rows = r
        .tuned
        .iter()
        .flat_map(|t| {
            let names = &names;
            t.modes.iter().map(move |m| TunedRow {
                checkpoint: &t.label,
                mode: m.mode,
                inner: &m.inner,
                val_voc: m.val_voc,
                per_dataset: names.iter().copied().zip(&m.cells).collect(),
                validation_grid: m
                    .grid
                    .iter()
                    .map(|p| GridPoint {
                        inner_lr: p.inner_lr,
                        inner_steps: p.inner_steps,
                        val_voc: p.mean_voc(),
                    })
                    .collect(),
            })
        })
        .collect();
    let mut md_header = strings(&["checkpoint: mode", "best setting", "val VOC"]);
    md_header.extend(names.iter().map(|n| n.to_string()));
    Some(Table {
        stem: "ablation_tuned",
        title: format!(
            "TTT variants, each at its best inner lr × steps on the validation data ({}; mean VOC over {}), on the test data",
            v.selection,
            v.rows.iter().map(|&i| v.datasets[i].name.as_str()).collect::<Vec<_>>().join(", ")
        ),
        md_header,
        rows,
        data: "test (settings chosen on validation)",
    })
}

/// A row of the probes: one method on one expert dataset, every probe's cell.
#[derive(Serialize)]
pub(super) struct ProbeRow<'a> {
    #[serde(skip)]
    row: usize,
    method: &'a str,
    dataset: &'a str,
    forward: &'a Cell,
    probes: &'a ProbeCells,
}

/// An instruction swap of one probe row.
type Swap = Option<InstructionSwap>;

/// The mean of `xs` (0 for none).
fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len().max(1) as f64
}

/// One method's markdown row of the probes: its means over the expert datasets, a swap's
/// over those where it applies.
fn probe_means(rows: &[ProbeRow]) -> Vec<String> {
    let all =
        |f: &dyn Fn(&ProbeRow) -> f64| -> f64 { mean(&rows.iter().map(f).collect::<Vec<_>>()) };
    // The means over the rows that have the swap: (VOC, own VOC, value, own value).
    let swap = |pick: &dyn Fn(&ProbeCells) -> &Swap| -> Option<[f64; 4]> {
        let xs: Vec<[f64; 4]> = rows
            .iter()
            .filter_map(|r| pick(r.probes).as_ref())
            .map(|s| [s.voc.voc, s.own_voc, s.value, s.own_value])
            .collect();
        (!xs.is_empty())
            .then(|| std::array::from_fn(|k| mean(&xs.iter().map(|x| x[k]).collect::<Vec<_>>())))
    };
    let swap_cells = |m: Option<[f64; 4]>| match m {
        Some([voc, own, value, own_value]) => [
            format!("{} ({})", fixed4(voc), fixed4(own)),
            format!("{} → {}", fixed4(own_value), fixed4(value)),
        ],
        None => ["-".to_string(), "-".to_string()],
    };
    let [other_voc, other_value] = swap_cells(swap(&|c| &c.other_task));
    let [opp_voc, opp_value] = swap_cells(swap(&|c| &c.opposite_task));
    vec![
        rows[0].method.to_string(),
        fixed4(all(&|r| r.forward.voc)),
        fixed4(all(&|r| r.probes.reversed.voc)),
        fixed4(all(&|r| r.probes.shuffled.voc)),
        other_voc,
        opp_voc,
        other_value,
        opp_value,
    ]
}

impl Row for ProbeRow<'_> {
    const COLUMNS: &'static str = "method,dataset,forward,reversed,shuffled,other_task,other_task_own,value_own_task,value_other_task,opposite_task,opposite_task_own,value_own_opposite,value_opposite_task";

    fn csv(&self) -> Vec<Vec<String>> {
        let o = |x: Option<f64>| x.map_or(String::new(), |v| v.to_string());
        let fields = |s: &Swap| {
            let s = s.as_ref();
            [
                o(s.map(|s| s.voc.voc)),
                o(s.map(|s| s.own_voc)),
                o(s.map(|s| s.own_value)),
                o(s.map(|s| s.value)),
            ]
        };
        let c = self.probes;
        let mut line = cells![
            self.method,
            self.dataset,
            self.forward.voc,
            c.reversed.voc,
            c.shuffled.voc
        ];
        line.extend(fields(&c.other_task));
        line.extend(fields(&c.opposite_task));
        vec![line]
    }

    fn markdown(rows: &[Self]) -> Vec<Vec<String>> {
        rows.chunk_by(|a, b| a.row == b.row)
            .map(probe_means)
            .collect()
    }
}

/// The shortcut probes of every method: VOC forward, reversed, shuffled, with another
/// task's instruction and with the opposite instruction (each beside the same trajectories'
/// VOC with their own), and the mean value with the own and the swapped instruction; each
/// the mean over the row datasets that have the probe (per dataset in the CSV and JSON).
pub(super) fn probes_table(r: &EvalReport) -> Option<Table<ProbeRow<'_>>> {
    if r.probes.is_empty() {
        return None;
    }
    let rows = r
        .probes
        .iter()
        .enumerate()
        .flat_map(|(mi, p)| {
            p.rows.iter().zip(&r.rows).map(move |(c, &di)| ProbeRow {
                row: mi,
                method: &p.label,
                dataset: &r.datasets[di].name,
                forward: &r.voc[mi][di],
                probes: c,
            })
        })
        .collect();
    Some(Table {
        stem: "probes",
        title: "Shortcut probes (mean VOC over the expert datasets; a swap over those where it applies, with the same trajectories' VOC under their own instruction in brackets): a value that reads progress from the frames flips when time is reversed and falls to ~0 shuffled; one that listens to the instruction falls with another task's, and turns negative with the opposite one (open <-> close, put in <-> take out)".into(),
        md_header: strings(&[
            "method",
            "forward",
            "reversed",
            "shuffled",
            "other task's instruction",
            "opposite instruction",
            "mean value: own → other",
            "mean value: own → opposite",
        ]),
        rows,
        data: "test",
    })
}

/// A row of the time-order probes: one method's VOC on one dataset forward, reversed and
/// shuffled.
#[derive(Serialize)]
pub(super) struct OrderRow<'a> {
    #[serde(skip)]
    row: usize,
    dataset: &'a str,
    method: &'a str,
    forward: f64,
    reversed: f64,
    shuffled: f64,
}

impl Row for OrderRow<'_> {
    const COLUMNS: &'static str = "dataset,method,forward,reversed,shuffled";

    fn csv(&self) -> Vec<Vec<String>> {
        vec![cells![
            self.dataset,
            self.method,
            self.forward,
            self.reversed,
            self.shuffled
        ]]
    }

    fn markdown(rows: &[Self]) -> Vec<Vec<String>> {
        pivot(
            rows,
            |o| o.row,
            |o| vec![o.dataset.to_string()],
            |o| format!("{:.2} / {:.2} / {:.2}", o.forward, o.reversed, o.shuffled),
        )
    }
}

/// The time-order probes per dataset: each method's VOC forward / reversed / shuffled. The
/// means of [`probes_table`] can hide a clock whose direction differs between datasets
/// (rising on some, falling on others); here each dataset shows it: a value that follows
/// elapsed time keeps its VOC reversed and shuffled, one that reads the frames flips reversed
/// and falls to ~0 shuffled.
pub(super) fn order_probes_table(r: &EvalReport) -> Option<Table<OrderRow<'_>>> {
    if r.probes.is_empty() {
        return None;
    }
    let mut md_header = vec!["dataset".to_string()];
    md_header.extend(r.probes.iter().map(|p| p.label.clone()));
    let rows = r
        .rows
        .iter()
        .enumerate()
        .flat_map(|(ri, &di)| {
            r.probes.iter().enumerate().map(move |(mi, p)| OrderRow {
                row: ri,
                dataset: &r.datasets[di].name,
                method: &p.label,
                forward: r.voc[mi][di].voc,
                reversed: p.rows[ri].reversed.voc,
                shuffled: p.rows[ri].shuffled.voc,
            })
        })
        .collect();
    Some(Table {
        stem: "probes_order",
        title: "Time-order probes per dataset (VOC forward / reversed / shuffled): a value that reads progress from the frames flips reversed and falls to ~0 shuffled; one that follows elapsed time keeps its VOC (or its sign) whatever the order".into(),
        md_header,
        rows,
        data: "test",
    })
}

/// A row of the sweep: one checkpoint at one inner lr × steps, its VOC per dataset.
#[derive(Serialize)]
pub(super) struct SweepRow<'a> {
    checkpoint: &'a str,
    inner_lr: f64,
    inner_steps: usize,
    mean_voc: f64,
    #[serde(serialize_with = "by_dataset")]
    per_dataset: Vec<(&'a str, &'a Cell)>,
}

impl Row for SweepRow<'_> {
    const COLUMNS: &'static str = "checkpoint,inner_lr,inner_steps,dataset,voc,diverged";

    /// A line per dataset, then the mean over them.
    fn csv(&self) -> Vec<Vec<String>> {
        let (lr, steps) = (self.inner_lr.to_string(), self.inner_steps.to_string());
        let line = |dataset: &str, voc: f64, diverged: usize| {
            vec![
                self.checkpoint.to_string(),
                lr.clone(),
                steps.clone(),
                dataset.to_string(),
                voc.to_string(),
                diverged.to_string(),
            ]
        };
        let mut lines: Vec<Vec<String>> = self
            .per_dataset
            .iter()
            .map(|(name, c)| line(name, c.voc, c.diverged))
            .collect();
        let diverged = self.per_dataset.iter().map(|(_, c)| c.diverged).sum();
        lines.push(line("mean", self.mean_voc, diverged));
        lines
    }

    fn markdown(rows: &[Self]) -> Vec<Vec<String>> {
        rows.iter()
            .map(|s| {
                let mut row = vec![
                    s.checkpoint.to_string(),
                    s.inner_lr.to_string(),
                    s.inner_steps.to_string(),
                    fixed4(s.mean_voc),
                ];
                row.extend(
                    s.per_dataset
                        .iter()
                        .map(|(_, c)| format!("{}{}", fixed4(c.voc), convention_note(c))),
                );
                row
            })
            .collect()
    }
}

/// The inner lr × steps sweep (Table 4) of every VITA checkpoint.
pub(super) fn sweep_table(r: &EvalReport) -> Option<Table<SweepRow<'_>>> {
    let first = r.sweeps.first()?;
    // All sweeps of one evaluation run on the same data.
    let (names, data): (Vec<&str>, _) = match (first.data, &r.validation) {
        (DataRole::Validation, Some(v)) => (
            v.rows
                .iter()
                .map(|&i| v.datasets[i].name.as_str())
                .collect(),
            format!("on the validation data ({})", v.selection),
        ),
        _ => (
            r.rows
                .iter()
                .map(|&i| r.datasets[i].name.as_str())
                .collect(),
            "on the test data: no validation data was given, so this is no tuning result".into(),
        ),
    };
    let rows = r
        .sweeps
        .iter()
        .flat_map(|s| {
            let names = &names;
            s.points.iter().map(move |p| SweepRow {
                checkpoint: &s.label,
                inner_lr: p.inner_lr,
                inner_steps: p.inner_steps,
                mean_voc: p.mean_voc(),
                per_dataset: names.iter().copied().zip(&p.cells).collect(),
            })
        })
        .collect();
    let mut md_header = strings(&["checkpoint", "inner lr", "steps", "mean VOC"]);
    md_header.extend(names.iter().map(|n| n.to_string()));
    Some(Table {
        stem: "sweep",
        title: format!(
            "Test-time inner lr × steps (vita mode, mean VOC over the expert datasets) {data}"
        ),
        md_header,
        rows,
        data: match first.data {
            DataRole::Validation => "validation",
            DataRole::Test => "test",
        },
    })
}
