//! Writing an [`EvalReport`]: each table as `<stem>.md`, `<stem>.csv` (long format, one
//! `# vita …` provenance line first) and `<stem>.json` (the resolved config and the
//! results), all tables in `tables.md`, the config and the list of files in `eval.json`,
//! and the plots under `plots/` (feature `plot`). Every file is written atomically.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use vita_artifacts::{EncoderConfig, Weights};
use vita_ttt::{InnerConfig, Mode};

use super::{Cell, DataRole, EvalReport, SweepTable, ABLATION_MODES};
use vita_core::{Error, Result};

/// What [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportFiles {
    /// The tables' files, relative to the folder (`voc.md`, `voc.csv`, …).
    pub tables: Vec<String>,
    /// The plots, relative to the folder.
    pub plots: Vec<String>,
    /// All markdown tables in one text (what `tables.md` holds).
    pub markdown: String,
}

impl ReportFiles {
    /// One line saying what was written into `out` (the count of table files includes
    /// `tables.md`).
    pub fn summary(&self, out: &Path) -> String {
        format!(
            "{}: {} files of tables, {} plots (the markdown with CIs in tables.md)",
            out.display(),
            self.tables.len() + 1,
            self.plots.len()
        )
    }
}

/// One table in its three forms.
struct Table {
    stem: &'static str,
    title: String,
    md_header: Vec<String>,
    md_rows: Vec<Vec<String>>,
    /// Rows of the long CSV, the first one its header.
    csv: Vec<Vec<String>>,
    /// The JSON document's `results`.
    json: Value,
    /// Which data its numbers come from (the document's `table_data`).
    data: &'static str,
}

fn fixed4(x: f64) -> String {
    format!("{x:.4}")
}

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

fn header(cells: &[&str]) -> Vec<String> {
    cells.iter().map(|c| c.to_string()).collect()
}

/// Writes every table, plot and `eval.json` of `report` into `out` (created if needed).
pub fn write_report(report: &EvalReport, out: &Path) -> Result<ReportFiles> {
    report.check_shapes()?;
    vita_artifacts::create_output_dir(out)?;
    let version = env!("CARGO_PKG_VERSION");
    let boot = &report.bootstrap;
    let header_json = json!({
        "vita_version": version,
        "seed": boot.seed,
        "bootstrap": boot,
        "stores": report.stores,
        "methods": report.methods,
        "datasets": report.datasets,
        "expert_dataset": report.expert_dataset,
        "data": {"test": report.test, "validation": report.validation},
    });
    let footer = format!(
        "vita {version}; bootstrap {} resamples, {:.0} % percentile CI over trajectories, seed {}; resolved config in eval.json",
        boot.reps,
        boot.confidence * 100.0,
        boot.seed
    );
    let mut writer = Writer {
        out,
        written: Vec::new(),
    };
    let mut markdown = String::new();
    let tables = [
        Some(voc_table(report)),
        bin_voc_table(report)?,
        ablation_table(report),
        tuned_table(report),
        sweep_table(report),
        probes_table(report),
        order_probes_table(report),
    ];
    for (i, table) in tables.into_iter().flatten().enumerate() {
        if i > 0 {
            markdown.push('\n');
        }
        markdown.push_str(&writer.emit(&table, &header_json, &footer)?);
    }
    writer.write("values.jsonl", &values_jsonl(report)?)?;
    let plots = plots(report, out)?;
    let mut doc = header_json;
    doc["tables"] = json!(writer.written);
    doc["plots"] = json!(plots);
    let tables = writer.written.clone();
    writer.write("eval.json", &pretty(&doc)?)?;
    writer.write("tables.md", markdown.as_bytes())?;
    Ok(ReportFiles {
        tables,
        plots,
        markdown,
    })
}

#[cfg(feature = "plot")]
fn plots(report: &EvalReport, out: &Path) -> Result<Vec<String>> {
    super::plot::write_plots(report, out)
}

#[cfg(not(feature = "plot"))]
fn plots(_: &EvalReport, _: &Path) -> Result<Vec<String>> {
    Ok(Vec::new())
}

/// `values.jsonl`: a first line with the vita version, then one line per method and
/// trajectory of the VOC table: method (its label), dataset, id, VOC and the per-frame values.
fn values_jsonl(report: &EvalReport) -> Result<Vec<u8>> {
    let line = |v: &Value| {
        serde_json::to_string(v).map_err(|source| Error::Json {
            path: "values.jsonl".into(),
            source,
        })
    };
    let mut text = line(&json!({
        "vita_version": env!("CARGO_PKG_VERSION"),
        "what": "per-frame values of every trajectory of the VOC table; config in eval.json",
    }))? + "\n";
    for (mi, m) in report.methods.iter().enumerate() {
        for (di, d) in report.datasets.iter().enumerate() {
            for (id, values) in d.ids.iter().zip(&report.values[mi][di]) {
                let voc = report.voc[mi][di].per_trajectory.get(id);
                text.push_str(&line(&json!({
                    "method": m.label, "dataset": d.name, "id": id, "voc": voc, "values": values,
                }))?);
                text.push('\n');
            }
        }
    }
    Ok(text.into_bytes())
}

fn pretty(doc: &Value) -> Result<Vec<u8>> {
    let mut bytes = serde_json::to_vec_pretty(doc).map_err(|source| Error::Json {
        path: "eval.json".into(),
        source,
    })?;
    bytes.push(b'\n');
    Ok(bytes)
}

/// Writes into the out folder and remembers what.
struct Writer<'a> {
    out: &'a Path,
    written: Vec<String>,
}

impl Writer<'_> {
    fn write(&mut self, name: &str, bytes: &[u8]) -> Result<()> {
        let path: PathBuf = self.out.join(name);
        vita_artifacts::write_atomic(&path, bytes)?;
        self.written.push(name.to_string());
        Ok(())
    }

    /// Writes `table` as `.md`, `.csv` and `.json`; returns the markdown.
    fn emit(&mut self, table: &Table, header_json: &Value, footer: &str) -> Result<String> {
        let escape = |c: &String| c.replace('|', "\\|");
        let header: Vec<String> = table.md_header.iter().map(escape).collect();
        let mut md = format!("## {}\n\n| {} |\n|", table.title, header.join(" | "));
        for i in 0..table.md_header.len() {
            md.push_str(if i == 0 { "---|" } else { "---:|" });
        }
        md.push('\n');
        for row in &table.md_rows {
            let cells: Vec<String> = row.iter().map(escape).collect();
            md.push_str(&format!("| {} |\n", cells.join(" | ")));
        }
        md.push_str(&format!("\n{footer}\n"));
        self.write(&format!("{}.md", table.stem), md.as_bytes())?;
        let mut text = format!("# {footer}\n");
        for row in &table.csv {
            let cells: Vec<String> = row
                .iter()
                .map(|c| match c.contains([',', '"', '\n']) {
                    true => format!("\"{}\"", c.replace('"', "\"\"")),
                    false => c.clone(),
                })
                .collect();
            text.push_str(&cells.join(","));
            text.push('\n');
        }
        self.write(&format!("{}.csv", table.stem), text.as_bytes())?;
        let mut doc = header_json.clone();
        doc["table"] = json!(table.stem);
        doc["table_data"] = json!(table.data);
        doc["results"] = table.json.clone();
        self.write(&format!("{}.json", table.stem), &pretty(&doc)?)?;
        Ok(md)
    }
}

/// The VOC table (Table 1): row datasets × methods.
fn voc_table(r: &EvalReport) -> Table {
    let labels: Vec<&String> = r.methods.iter().map(|m| &m.label).collect();
    let mut md_header = vec!["dataset".to_string()];
    md_header.extend(labels.iter().map(|l| l.to_string()));
    let md_rows = r
        .rows
        .iter()
        .map(|&di| {
            let mut row = vec![r.datasets[di].name.clone()];
            row.extend(r.voc.iter().map(|m| md_cell(&m[di])));
            row
        })
        .collect();
    let mut csv = vec![header(&[
        "dataset",
        "method",
        "trajectories",
        "voc",
        "ci_lower",
        "ci_upper",
        "pearson",
        "kendall",
        "constant",
        "diverged",
    ])];
    let mut json = Vec::new();
    for &di in &r.rows {
        let name = &r.datasets[di].name;
        for (mi, label) in labels.iter().enumerate() {
            let c = &r.voc[mi][di];
            csv.push(vec![
                name.clone(),
                label.to_string(),
                c.trajectories.to_string(),
                c.voc.to_string(),
                c.ci_lower.to_string(),
                c.ci_upper.to_string(),
                c.pearson.to_string(),
                c.kendall.to_string(),
                c.constant.to_string(),
                c.diverged.to_string(),
            ]);
            json.push(json!({"dataset": name, "method": label, "voc": c}));
        }
    }
    Table {
        stem: "voc",
        title: "VOC (mean over trajectories, bootstrap CI)".into(),
        md_header,
        md_rows,
        csv,
        json: Value::Array(json),
        data: "test",
    }
}

/// BinVOC (Table 2a) of every scripted dataset against the expert reference, and Avg
/// BinVOC; `None` without a reference or a scripted dataset.
fn bin_voc_table(r: &EvalReport) -> Result<Option<Table>> {
    let Some(ri) = r.reference() else {
        return Ok(None);
    };
    let (rows, averages) = r.bin_voc()?;
    let reference = &r.datasets[ri].name;
    let mut md_rows = Vec::new();
    let mut csv = vec![header(&[
        "scripted_dataset",
        "method",
        "bin_voc",
        "voc_expert",
        "voc_scripted",
    ])];
    let mut json = Vec::new();
    for row in &rows {
        let si = row.scripted;
        let name = &r.datasets[si].name;
        let mut md = vec![name.clone()];
        for (mi, m) in r.methods.iter().enumerate() {
            let (e, s, b) = (&r.voc[mi][ri], &r.voc[mi][si], row.bin_voc[mi]);
            md.push(format!("{b:.0} ({} vs {})", fixed4(e.voc), fixed4(s.voc)));
            csv.push(vec![
                name.clone(),
                m.label.clone(),
                b.to_string(),
                e.voc.to_string(),
                s.voc.to_string(),
            ]);
            json.push(json!({
                "scripted_dataset": name, "method": m.label, "bin_voc": b,
                "voc_expert": e, "voc_scripted": s,
            }));
        }
        md_rows.push(md);
    }
    let mut avg_row = vec!["Avg BinVOC".to_string()];
    let mut by_label = serde_json::Map::new();
    for (mi, m) in r.methods.iter().enumerate() {
        let avg = averages[mi];
        avg_row.push(fixed4(avg));
        by_label.insert(m.label.clone(), json!(avg));
        csv.push(vec![
            "avg".into(),
            m.label.clone(),
            avg.to_string(),
            r.voc[mi][ri].voc.to_string(),
            String::new(),
        ]);
    }
    md_rows.push(avg_row);
    let mut md_header = vec![format!("scripted vs {reference}")];
    md_header.extend(r.methods.iter().map(|m| m.label.clone()));
    Ok(Some(Table {
        stem: "binvoc",
        title: format!("BinVOC: 1[VOC(expert {reference}) > VOC(scripted)], VOCs in brackets"),
        md_header,
        md_rows,
        csv,
        json: json!({"per_dataset": json, "avg_bin_voc": by_label}),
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

/// The CSV cells of a TTT variant's row: checkpoint, mode, inner lr, steps and window,
/// `extra` (the validation VOC of a tuned row), the dataset and its VOC with the interval.
fn variant_csv(
    label: &str,
    mode: Mode,
    inner: &InnerConfig,
    extra: Option<f64>,
    dataset: &str,
    c: &Cell,
) -> Vec<String> {
    let mut row = vec![
        label.to_string(),
        mode.to_string(),
        inner.lr.to_string(),
        inner.steps.to_string(),
        inner.window.to_string(),
    ];
    row.extend(extra.map(|x| x.to_string()));
    row.extend([
        dataset.to_string(),
        c.voc.to_string(),
        c.ci_lower.to_string(),
        c.ci_upper.to_string(),
    ]);
    row
}

/// The TTT variants of every VITA checkpoint on the row datasets at the checkpoint's own
/// settings.
fn ablation_table(r: &EvalReport) -> Option<Table> {
    if r.ablations.is_empty() {
        return None;
    }
    let mut md_rows = Vec::new();
    let mut csv = vec![header(&[
        "checkpoint",
        "mode",
        "inner_lr",
        "inner_steps",
        "window",
        "dataset",
        "voc",
        "ci_lower",
        "ci_upper",
    ])];
    let mut json = Vec::new();
    for a in &r.ablations {
        let i = &a.inner;
        for (k, mode) in ABLATION_MODES.iter().enumerate() {
            let mut row = vec![format!("{}: {mode}", a.label), setting(*mode, i)];
            for (j, &di) in r.rows.iter().enumerate() {
                let (c, name) = (&a.cells[k][j], &r.datasets[di].name);
                row.push(md_cell(c));
                csv.push(variant_csv(&a.label, *mode, i, None, name, c));
                json.push(json!({"checkpoint": a.label, "mode": mode.to_string(), "inner": i, "dataset": name, "voc": c}));
            }
            md_rows.push(row);
        }
    }
    let mut md_header = header(&["checkpoint: mode", "setting"]);
    md_header.extend(r.rows.iter().map(|&i| r.datasets[i].name.clone()));
    Some(Table {
        stem: "ablation",
        title: "TTT variants at each checkpoint's own inner lr × steps (vita = sequential, reset = TTT-RS, window = TTT-EX over the training window w_tr, trajectory = TTT-TR, frozen = no update)".into(),
        md_header,
        md_rows,
        csv,
        json: Value::Array(json),
        data: "test",
    })
}

/// The TTT variants of every VITA checkpoint, each at its best inner lr × steps on the
/// validation data, on the row datasets (the paper's Table 6).
fn tuned_table(r: &EvalReport) -> Option<Table> {
    let v = r.validation.as_ref()?;
    if r.tuned.is_empty() {
        return None;
    }
    let mut md_rows = Vec::new();
    let mut csv = vec![header(&[
        "checkpoint",
        "mode",
        "inner_lr",
        "inner_steps",
        "window",
        "val_voc",
        "dataset",
        "voc",
        "ci_lower",
        "ci_upper",
    ])];
    let mut json = Vec::new();
    for t in &r.tuned {
        for m in &t.modes {
            let i = &m.inner;
            let mut row = vec![
                format!("{}: {}", t.label, m.mode),
                setting(m.mode, i),
                fixed4(m.val_voc),
            ];
            for (c, &di) in m.cells.iter().zip(&r.rows) {
                let name = &r.datasets[di].name;
                row.push(md_cell(c));
                csv.push(variant_csv(&t.label, m.mode, i, Some(m.val_voc), name, c));
            }
            let per: BTreeMap<&String, &Cell> = r
                .rows
                .iter()
                .map(|&di| &r.datasets[di].name)
                .zip(&m.cells)
                .collect();
            let grid: Vec<Value> = m
                .grid
                .iter()
                .map(|p| json!({"inner_lr": p.inner_lr, "inner_steps": p.inner_steps, "val_voc": p.mean_voc()}))
                .collect();
            json.push(json!({
                "checkpoint": t.label, "mode": m.mode.to_string(), "inner": i,
                "val_voc": m.val_voc, "per_dataset": per, "validation_grid": grid,
            }));
            md_rows.push(row);
        }
    }
    let mut md_header = header(&["checkpoint: mode", "best setting", "val VOC"]);
    md_header.extend(r.rows.iter().map(|&i| r.datasets[i].name.clone()));
    Some(Table {
        stem: "ablation_tuned",
        title: format!(
            "TTT variants, each at its best inner lr × steps on the validation data ({}; mean VOC over {}), on the test data",
            v.selection,
            v.rows.iter().map(|&i| v.datasets[i].name.as_str()).collect::<Vec<_>>().join(", ")
        ),
        md_header,
        md_rows,
        csv,
        json: Value::Array(json),
        data: "test (settings chosen on validation)",
    })
}

/// The shortcut probes of every method: VOC forward, reversed, shuffled, with another
/// task's instruction and with the opposite instruction (each beside the same trajectories'
/// VOC with their own), and the mean value with the own and the swapped instruction; each
/// the mean over the row datasets that have the probe (per dataset in the CSV and JSON).
fn probes_table(r: &EvalReport) -> Option<Table> {
    if r.probes.is_empty() {
        return None;
    }
    let mut md_rows = Vec::new();
    let mut csv = vec![header(&[
        "method",
        "dataset",
        "forward",
        "reversed",
        "shuffled",
        "other_task",
        "other_task_own",
        "value_own_task",
        "value_other_task",
        "opposite_task",
        "opposite_task_own",
        "value_own_opposite",
        "value_opposite_task",
    ])];
    let mut json = Vec::new();
    for (mi, p) in r.probes.iter().enumerate() {
        let forward: Vec<f64> = r.rows.iter().map(|&di| r.voc[mi][di].voc).collect();
        md_rows.push(probe_means(p, &forward));
        for ((c, &di), f) in p.rows.iter().zip(&r.rows).zip(&forward) {
            let name = &r.datasets[di].name;
            csv.push(probe_fields(&p.label, name, *f, c));
            json.push(
                json!({"method": p.label, "dataset": name, "forward": r.voc[mi][di], "probes": c}),
            );
        }
    }
    Some(Table {
        stem: "probes",
        title: "Shortcut probes (mean VOC over the expert datasets; a swap over those where it applies, with the same trajectories' VOC under their own instruction in brackets): a value that reads progress from the frames flips when time is reversed and falls to ~0 shuffled; one that listens to the instruction falls with another task's, and turns negative with the opposite one (open <-> close, put in <-> take out)".into(),
        md_header: header(&[
            "method",
            "forward",
            "reversed",
            "shuffled",
            "other task's instruction",
            "opposite instruction",
            "mean value: own → other",
            "mean value: own → opposite",
        ]),
        md_rows,
        csv,
        json: Value::Array(json),
        data: "test",
    })
}

/// An instruction swap of one probe row.
type Swap = Option<super::InstructionSwap>;

/// The mean of `xs` (0 for none).
fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len().max(1) as f64
}

/// One method's row of the probes table: its means over the expert datasets (`forward` their
/// VOC), a swap's over those where it applies.
fn probe_means(p: &super::Probes, forward: &[f64]) -> Vec<String> {
    let all = |f: &dyn Fn(&super::ProbeCells) -> f64| -> f64 {
        mean(&p.rows.iter().map(f).collect::<Vec<_>>())
    };
    // The means over the rows that have the swap: (VOC, own VOC, value, own value).
    let swap = |pick: &dyn Fn(&super::ProbeCells) -> &Swap| -> Option<[f64; 4]> {
        let xs: Vec<[f64; 4]> = p
            .rows
            .iter()
            .filter_map(|c| pick(c).as_ref())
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
        p.label.clone(),
        fixed4(mean(forward)),
        fixed4(all(&|c| c.reversed.voc)),
        fixed4(all(&|c| c.shuffled.voc)),
        other_voc,
        opp_voc,
        other_value,
        opp_value,
    ]
}

/// One CSV line of the probes: a method on one dataset, every probe's number.
fn probe_fields(label: &str, dataset: &str, forward: f64, c: &super::ProbeCells) -> Vec<String> {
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
    let mut line = vec![
        label.to_string(),
        dataset.to_string(),
        forward.to_string(),
        c.reversed.voc.to_string(),
        c.shuffled.voc.to_string(),
    ];
    line.extend(fields(&c.other_task));
    line.extend(fields(&c.opposite_task));
    line
}

/// The time-order probes per dataset: each method's VOC forward / reversed / shuffled. The
/// means of [`probes_table`] can hide a clock whose direction differs between datasets
/// (rising on some, falling on others); here each dataset shows it: a value that follows
/// elapsed time keeps its VOC reversed and shuffled, one that reads the frames flips reversed
/// and falls to ~0 shuffled.
fn order_probes_table(r: &EvalReport) -> Option<Table> {
    let (md_header, md_rows) = r.order_probes_summary()?;
    let mut csv = vec![header(&[
        "dataset", "method", "forward", "reversed", "shuffled",
    ])];
    let mut json = Vec::new();
    for (ri, &di) in r.rows.iter().enumerate() {
        let name = &r.datasets[di].name;
        for (mi, p) in r.probes.iter().enumerate() {
            let (f, c) = (r.voc[mi][di].voc, &p.rows[ri]);
            let (rev, shuf) = (c.reversed.voc, c.shuffled.voc);
            csv.push(vec![
                name.clone(),
                p.label.clone(),
                f.to_string(),
                rev.to_string(),
                shuf.to_string(),
            ]);
            json.push(json!({
                "dataset": name, "method": p.label,
                "forward": f, "reversed": rev, "shuffled": shuf,
            }));
        }
    }
    Some(Table {
        stem: "probes_order",
        title: "Time-order probes per dataset (VOC forward / reversed / shuffled): a value that reads progress from the frames flips reversed and falls to ~0 shuffled; one that follows elapsed time keeps its VOC (or its sign) whatever the order".into(),
        md_header,
        md_rows,
        csv,
        json: Value::Array(json),
        data: "test",
    })
}

/// The inner lr × steps sweep (Table 4) of every VITA checkpoint.
fn sweep_table(r: &EvalReport) -> Option<Table> {
    let first = r.sweeps.first()?;
    // All sweeps of one evaluation run on the same data.
    let (names, data): (Vec<&String>, _) = match (first.data, &r.validation) {
        (DataRole::Validation, Some(v)) => (
            v.rows.iter().map(|&i| &v.datasets[i].name).collect(),
            format!("on the validation data ({})", v.selection),
        ),
        _ => (
            r.rows.iter().map(|&i| &r.datasets[i].name).collect(),
            "on the test data: no validation data was given, so this is no tuning result".into(),
        ),
    };
    let mut md_rows = Vec::new();
    let mut csv = vec![header(&[
        "checkpoint",
        "inner_lr",
        "inner_steps",
        "dataset",
        "voc",
        "diverged",
    ])];
    let mut json = Vec::new();
    for SweepTable { label, points, .. } in &r.sweeps {
        for p in points {
            let (lr, steps, mean) = (
                p.inner_lr.to_string(),
                p.inner_steps.to_string(),
                p.mean_voc(),
            );
            let mut row = vec![label.clone(), lr.clone(), steps.clone(), fixed4(mean)];
            row.extend(
                p.cells
                    .iter()
                    .map(|c| format!("{}{}", fixed4(c.voc), convention_note(c))),
            );
            md_rows.push(row);
            for (c, name) in p.cells.iter().zip(&names) {
                csv.push(vec![
                    label.clone(),
                    lr.clone(),
                    steps.clone(),
                    name.to_string(),
                    c.voc.to_string(),
                    c.diverged.to_string(),
                ]);
            }
            let diverged: usize = p.cells.iter().map(|c| c.diverged).sum();
            csv.push(vec![
                label.clone(),
                lr,
                steps,
                "mean".into(),
                mean.to_string(),
                diverged.to_string(),
            ]);
            let per: BTreeMap<&String, &Cell> = names.iter().copied().zip(&p.cells).collect();
            json.push(json!({
                "checkpoint": label, "inner_lr": p.inner_lr, "inner_steps": p.inner_steps, "mean_voc": mean,
                "per_dataset": per,
            }));
        }
    }
    let mut md_header = header(&["checkpoint", "inner lr", "steps", "mean VOC"]);
    md_header.extend(names.iter().map(|n| n.to_string()));
    Some(Table {
        stem: "sweep",
        title: format!(
            "Test-time inner lr × steps (vita mode, mean VOC over the expert datasets) {data}"
        ),
        md_header,
        md_rows,
        csv,
        json: Value::Array(json),
        data: match first.data {
            DataRole::Validation => "validation",
            DataRole::Test => "test",
        },
    })
}

/// The first line of a report on features of `encoder`: what its numbers can and cannot
/// mean (random-init or in-house weights are no reproduction of the paper's results).
pub fn disclaimer(encoder: &EncoderConfig) -> String {
    let model = &encoder.model;
    match &encoder.weights {
        Weights::RandomInit { seed, .. } => format!(
            "> **Encoder `{model}` with random-init weights (seed {seed}): pretrained weights cannot be downloaded here, so these numbers test the pipeline on a synthetic world; they are not the paper's results.**"
        ),
        Weights::PretrainedInHouse { description, .. } => format!(
            "> **Encoder `{model}` {description}: it has seen only this synthetic world, so these numbers test the method on a synthetic benchmark; they are not the paper's BridgeData V2 results.**"
        ),
        weights => format!(
            "> **Encoder `{model}` with weights {} on the synthetic world of `vita synth`: a protocol check, not the paper's BridgeData V2 results.**",
            serde_json::to_string(weights).unwrap_or_default()
        ),
    }
}
