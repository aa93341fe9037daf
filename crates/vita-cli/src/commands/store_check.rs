//! `vita store check`: validates a feature store.

use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;
use vita::Store;

use crate::output::{print_json, print_stdout, Format};

/// Flags of `vita store check`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Store folder.
    #[arg(value_name = "DIR")]
    store: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

#[derive(Debug, Serialize)]
struct Report {
    vita_version: &'static str,
    store: String,
    valid: bool,
    trajectories: usize,
    frames: usize,
    shards: usize,
    datasets: Vec<String>,
    embed_dim: usize,
    encoder: vita::EncoderConfig,
}

/// Runs `vita store check`: exit 0 and a summary when valid, exit 1 naming the first problem.
pub fn run(args: Args) -> Result<()> {
    let store = Store::open(&args.store)?;
    let report = store.check()?;
    let out = Report {
        vita_version: env!("CARGO_PKG_VERSION"),
        store: args.store.display().to_string(),
        valid: true,
        trajectories: report.trajectories,
        frames: report.frames,
        shards: report.shards,
        datasets: report.datasets,
        embed_dim: store.meta().embed_dim,
        encoder: store.meta().encoder.clone(),
    };
    match args.format {
        Format::Json => print_json(&out),
        Format::Text => print_stdout(&format!(
            "{}: valid, {} trajectories, {} frames, {} shards, D = {}, datasets: {}\n",
            out.store,
            out.trajectories,
            out.frames,
            out.shards,
            out.embed_dim,
            out.datasets.join(", ")
        )),
    }
}
