//! `vita metrics voc`: VOC of per-frame values read from a JSON file (`vita::voc_of_values`).

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::Serialize;
use vita::{DatasetRow, TrajectoryRow};

use crate::output::{fixed4, print_json, print_stdout, table, Format};

/// Flags of `vita metrics voc`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// JSON file: {"trajectories": [{"id": "...", "values": [...], "dataset": "..."}, ...]};
    /// "dataset" is optional.
    #[arg(long, value_name = "FILE")]
    input: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

#[derive(Debug, Serialize)]
struct Report<'a> {
    vita_version: &'static str,
    command: &'static str,
    input: &'a Path,
    trajectories: Vec<TrajectoryRow>,
    datasets: Vec<DatasetRow>,
}

/// Runs `vita metrics voc`.
pub fn run(args: Args) -> Result<()> {
    let mut printer = crate::progress::Printer::default();
    let (trajectories, datasets) = vita::voc_of_values(&args.input, &mut |e| printer.show(e))?;
    let report = Report {
        vita_version: env!("CARGO_PKG_VERSION"),
        command: "metrics voc",
        input: &args.input,
        trajectories,
        datasets,
    };
    match args.format {
        Format::Json => print_json(&report),
        Format::Text => print_stdout(&render_text(&report)),
    }
}

fn render_text(report: &Report) -> String {
    let note = |constant: bool| if constant { "constant" } else { "" }.to_string();
    let rows: Vec<Vec<String>> = report
        .trajectories
        .iter()
        .map(|r| {
            let v = &r.voc;
            let (s, p, k) = (fixed4(v.spearman), fixed4(v.pearson), fixed4(v.kendall));
            vec![
                r.id.clone(),
                r.dataset.clone(),
                v.frames.to_string(),
                s,
                p,
                k,
                note(v.constant),
            ]
        })
        .collect();
    let mut text = table(
        &[
            "trajectory",
            "dataset",
            "frames",
            "voc",
            "pearson",
            "kendall",
            "",
        ],
        &rows,
    );
    text.push('\n');
    let rows: Vec<Vec<String>> = report
        .datasets
        .iter()
        .map(|d| {
            let v = &d.voc;
            let (s, p, k) = (fixed4(v.spearman), fixed4(v.pearson), fixed4(v.kendall));
            vec![
                d.dataset.clone(),
                v.trajectories.to_string(),
                s,
                p,
                k,
                v.constant.to_string(),
            ]
        })
        .collect();
    text.push_str(&table(
        &[
            "dataset",
            "trajectories",
            "voc",
            "pearson",
            "kendall",
            "constant",
        ],
        &rows,
    ));
    text
}
