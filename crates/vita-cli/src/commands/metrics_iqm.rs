//! `vita metrics iqm`: IQM with a stratified bootstrap CI of scores read from a CSV file
//! (`vita::iqm_of_scores`).

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::Serialize;
use vita::{BootstrapConfig, MethodIqm};

use crate::output::{fixed4, print_json, print_stdout, table, Format};

/// Flags of `vita metrics iqm`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// CSV file with a header and columns method,task,seed,score (method optional, any order,
    /// other columns ignored); one row per (method, task, seed) run.
    #[arg(long, value_name = "FILE")]
    input: PathBuf,
    /// Bootstrap resamples.
    #[arg(long, default_value_t = BootstrapConfig::default().reps, value_parser = crate::args::count)]
    reps: usize,
    /// Seed of the bootstrap; the same seed gives the same interval.
    #[arg(long, default_value_t = BootstrapConfig::default().seed)]
    seed: u64,
    /// Coverage of the confidence interval, in (0, 1).
    #[arg(long, default_value_t = BootstrapConfig::default().confidence, value_parser = crate::args::confidence)]
    confidence: f64,
    /// Also each other method's IQM minus this method's, with its stratified bootstrap
    /// interval (both methods resampled): e.g. `--versus bc` says whether and by how much a
    /// reward beats behaviour cloning.
    #[arg(long, value_name = "METHOD")]
    versus: Option<String>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

#[derive(Debug, Serialize)]
struct Report<'a> {
    vita_version: &'static str,
    command: &'static str,
    input: &'a Path,
    config: BootstrapConfig,
    methods: Vec<MethodIqm>,
}

/// Runs `vita metrics iqm`.
pub fn run(args: Args) -> Result<()> {
    let config = BootstrapConfig {
        reps: args.reps,
        confidence: args.confidence,
        seed: args.seed,
    };
    config.validate().map_err(|e| {
        let flag = match &e {
            vita::crates::metrics::Error::InvalidConfig { field, .. } => *field,
            _ => "reps",
        };
        anyhow::anyhow!("{e} (flag --{flag})")
    })?;
    let mut printer = crate::progress::Printer::default();
    let methods = vita::iqm_of_scores(&args.input, &config, args.versus.as_deref(), &mut |e| {
        printer.show(e)
    })?;
    let report = Report {
        vita_version: env!("CARGO_PKG_VERSION"),
        command: "metrics iqm",
        input: &args.input,
        config,
        methods,
    };
    if let Format::Json = args.format {
        return print_json(&report);
    }
    let body: Vec<Vec<String>> = report
        .methods
        .iter()
        .map(|m| {
            let ci = format!("[{}, {}]", fixed4(m.ci_lower), fixed4(m.ci_upper));
            let mut row = vec![
                m.method.clone(),
                m.tasks.to_string(),
                m.runs.to_string(),
                fixed4(m.iqm),
                ci,
            ];
            if args.versus.is_some() {
                row.push(match &m.versus {
                    Some(d) => format!(
                        "{} [{}, {}]",
                        fixed4(d.difference),
                        fixed4(d.ci_lower),
                        fixed4(d.ci_upper)
                    ),
                    None => "-".into(),
                });
            }
            row
        })
        .collect();
    let ci_header = format!("{}% CI", config.confidence * 100.0);
    let versus_header = format!("minus {} [CI]", args.versus.as_deref().unwrap_or(""));
    let mut header = vec!["method", "tasks", "runs", "iqm", &ci_header];
    if args.versus.is_some() {
        header.push(&versus_header);
    }
    let mut text = table(&header, &body);
    text.push_str(&format!(
        "\nstratified bootstrap over tasks: {} resamples, seed {}\n",
        config.reps, config.seed
    ));
    print_stdout(&text)
}
