//! `vita metrics voc`: VOC of per-frame values read from a JSON file.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use vita_metrics::{dataset_voc, voc, DatasetVoc, TrajectoryVoc};

use crate::input::read_json;
use crate::output::{fixed4, print_json, print_stdout, table, Format};

/// The dataset of trajectories that name none.
const DEFAULT_DATASET: &str = "default";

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

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ValuesFile {
    trajectories: Vec<TrajectoryValues>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrajectoryValues {
    id: String,
    #[serde(default)]
    dataset: Option<String>,
    values: Vec<f64>,
}

#[derive(Debug, Serialize)]
struct TrajectoryRow<'a> {
    id: &'a str,
    dataset: &'a str,
    #[serde(flatten)]
    voc: TrajectoryVoc,
}

#[derive(Debug, Serialize)]
struct DatasetRow<'a> {
    dataset: &'a str,
    #[serde(flatten)]
    voc: DatasetVoc,
}

#[derive(Debug, Serialize)]
struct Report<'a> {
    vita_version: &'static str,
    command: &'static str,
    input: &'a Path,
    trajectories: Vec<TrajectoryRow<'a>>,
    datasets: Vec<DatasetRow<'a>>,
}

/// Runs `vita metrics voc`.
pub fn run(args: Args) -> Result<()> {
    let file: ValuesFile = read_json(&args.input)?;
    let path = args.input.display();
    if file.trajectories.is_empty() {
        bail!("{path}: field `trajectories` is empty; give at least one trajectory");
    }
    let mut seen = HashSet::new();
    let mut trajectories = Vec::with_capacity(file.trajectories.len());
    for (i, traj) in file.trajectories.iter().enumerate() {
        if !seen.insert(traj.id.as_str()) {
            bail!(
                "{path}: trajectories[{i}]: field `id`: '{}' appears twice; ids must be unique",
                traj.id
            );
        }
        let voc = voc(&traj.id, &traj.values)
            .with_context(|| format!("{path}: trajectories[{i}]: field `values`"))?;
        let dataset = traj.dataset.as_deref().unwrap_or(DEFAULT_DATASET);
        trajectories.push(TrajectoryRow {
            id: &traj.id,
            dataset,
            voc,
        });
    }

    // Datasets in order of first appearance.
    let mut names: Vec<&str> = Vec::new();
    for row in &trajectories {
        if !names.contains(&row.dataset) {
            names.push(row.dataset);
        }
    }
    let mut datasets = Vec::with_capacity(names.len());
    for name in names {
        let members: Vec<TrajectoryVoc> = trajectories
            .iter()
            .filter(|r| r.dataset == name)
            .map(|r| r.voc)
            .collect();
        datasets.push(DatasetRow {
            dataset: name,
            voc: dataset_voc(name, &members)?,
        });
    }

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
            vec![
                r.id.to_string(),
                r.dataset.to_string(),
                r.voc.frames.to_string(),
                fixed4(r.voc.spearman),
                fixed4(r.voc.pearson),
                fixed4(r.voc.kendall),
                note(r.voc.constant),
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
            vec![
                d.dataset.to_string(),
                d.voc.trajectories.to_string(),
                fixed4(d.voc.spearman),
                fixed4(d.voc.pearson),
                fixed4(d.voc.kendall),
                d.voc.constant.to_string(),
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
