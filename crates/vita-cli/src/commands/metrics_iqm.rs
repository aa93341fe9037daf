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
    #[arg(long, default_value_t = BootstrapConfig::default().reps, value_parser = crate::args::count, allow_negative_numbers = true)]
    reps: usize,
    /// Seed of the bootstrap; the same seed gives the same interval.
    #[arg(long, default_value_t = BootstrapConfig::default().seed, allow_negative_numbers = true)]
    seed: u64,
    /// Coverage of the confidence interval, in (0, 1).
    #[arg(long, default_value_t = BootstrapConfig::default().confidence, value_parser = crate::args::confidence, allow_negative_numbers = true)]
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
    let span = |lo: f64, hi: f64| format!("[{}, {}]", fixed4(lo), fixed4(hi));
    let versus = |d: &vita::IqmDifference| {
        format!("{} {}", fixed4(d.difference), span(d.ci_lower, d.ci_upper))
    };
    let columns = 5 + usize::from(args.versus.is_some());
    let body: Vec<Vec<String>> = report
        .methods
        .iter()
        .map(|m| {
            let (n, runs) = (m.tasks.to_string(), m.runs.to_string());
            let d = m.versus.as_ref().map_or("-".into(), versus);
            let row = [
                m.method.clone(),
                n,
                runs,
                fixed4(m.iqm),
                span(m.ci_lower, m.ci_upper),
                d,
            ];
            row[..columns].to_vec()
        })
        .collect();
    let ci_header = format!("{}% CI", config.confidence * 100.0);
    let versus_header = format!("minus {} [CI]", args.versus.as_deref().unwrap_or(""));
    let header = ["method", "tasks", "runs", "iqm", &ci_header, &versus_header];
    let mut text = table(&header[..columns], &body);
    text.push_str(&format!(
        "\nstratified bootstrap over tasks: {} resamples, seed {}\n",
        config.reps, config.seed
    ));
    print_stdout(&text)
}
