//! Writing an [`EvalReport`]: each table as `<stem>.md`, `<stem>.csv` (long format, one
//! `# vita …` provenance line first) and `<stem>.json` (the resolved config and the
//! results), all tables in `tables.md`, the config and the list of files in `eval.json`,
//! and the plots under `plots/` (feature `plot`). Every file is written atomically.

use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use vita_artifacts::{EncoderConfig, Weights};

use super::rows::{
    ablation_table, bin_voc_table, order_probes_table, probes_table, sweep_table, tuned_table,
    voc_table, Row, Table,
};
use super::EvalReport;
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
    let (h, f) = (&header_json, footer.as_str());
    let mut markdown = vec![writer.emit(&voc_table(report), h, f)?];
    markdown.extend(writer.emit_some(bin_voc_table(report)?, h, f)?);
    markdown.extend(writer.emit_some(ablation_table(report), h, f)?);
    markdown.extend(writer.emit_some(tuned_table(report), h, f)?);
    markdown.extend(writer.emit_some(sweep_table(report), h, f)?);
    markdown.extend(writer.emit_some(probes_table(report), h, f)?);
    markdown.extend(writer.emit_some(order_probes_table(report), h, f)?);
    let markdown = markdown.join("\n");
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
    fn emit<R: Row>(
        &mut self,
        table: &Table<R>,
        header_json: &Value,
        footer: &str,
    ) -> Result<String> {
        let escape = |c: &String| c.replace('|', "\\|");
        let header: Vec<String> = table.md_header.iter().map(escape).collect();
        let mut md = format!("## {}\n\n| {} |\n|", table.title, header.join(" | "));
        for i in 0..table.md_header.len() {
            md.push_str(if i == 0 { "---|" } else { "---:|" });
        }
        md.push('\n');
        for row in table.markdown() {
            let cells: Vec<String> = row.iter().map(escape).collect();
            md.push_str(&format!("| {} |\n", cells.join(" | ")));
        }
        md.push_str(&format!("\n{footer}\n"));
        self.write(&format!("{}.md", table.stem), md.as_bytes())?;
        let mut text = format!("# {footer}\n");
        for line in table.csv() {
            let cells: Vec<String> = line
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
        doc["results"] = table.results()?;
        self.write(&format!("{}.json", table.stem), &pretty(&doc)?)?;
        Ok(md)
    }

    /// [`Writer::emit`] of a table that may not have been made.
    fn emit_some<R: Row>(
        &mut self,
        table: Option<Table<R>>,
        header_json: &Value,
        footer: &str,
    ) -> Result<Option<String>> {
        table
            .map(|t| self.emit(&t, header_json, footer))
            .transpose()
    }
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
