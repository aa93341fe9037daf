//! `vita metrics iqm`: IQM with a stratified bootstrap CI of scores read from a CSV file.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use vita_metrics::{iqm_interval, BootstrapConfig};

use crate::output::{fixed4, print_json, print_stdout, table, Format};

/// The method of rows when the file has no `method` column.
const DEFAULT_METHOD: &str = "default";

/// Flags of `vita metrics iqm`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// CSV file with a header and columns method,task,seed,score (method optional, any order,
    /// other columns ignored); one row per (method, task, seed) run.
    #[arg(long, value_name = "FILE")]
    input: PathBuf,
    /// Bootstrap resamples.
    #[arg(long, default_value_t = BootstrapConfig::default().reps)]
    reps: usize,
    /// Seed of the bootstrap; the same seed gives the same interval.
    #[arg(long, default_value_t = BootstrapConfig::default().seed)]
    seed: u64,
    /// Coverage of the confidence interval, in (0, 1).
    #[arg(long, default_value_t = BootstrapConfig::default().confidence)]
    confidence: f64,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// One method's runs, grouped by task in order of first appearance.
#[derive(Debug)]
struct MethodRuns {
    method: String,
    tasks: Vec<String>,
    /// `scores[i]` are the runs of `tasks[i]`; `seeds[i]` their seeds, for duplicate checks.
    scores: Vec<Vec<f64>>,
    seeds: Vec<Vec<String>>,
}

#[derive(Debug, Serialize)]
struct MethodRow {
    method: String,
    tasks: usize,
    runs: usize,
    iqm: f64,
    ci_lower: f64,
    ci_upper: f64,
}

#[derive(Debug, Serialize)]
struct Report<'a> {
    vita_version: &'static str,
    command: &'static str,
    input: &'a Path,
    config: BootstrapConfig,
    methods: Vec<MethodRow>,
}

/// Runs `vita metrics iqm`.
pub fn run(args: Args) -> Result<()> {
    let config = BootstrapConfig {
        reps: args.reps,
        confidence: args.confidence,
        seed: args.seed,
    };
    config
        .validate()
        .map_err(|e| anyhow!("{e} (flag --{})", flag_of(&e)))?;
    let methods = read_scores(&args.input)?;
    let mut rows = Vec::with_capacity(methods.len());
    for m in methods {
        let ci = iqm_interval(&m.scores, &config)
            .with_context(|| format!("{}: method '{}'", args.input.display(), m.method))?;
        rows.push(MethodRow {
            runs: m.scores.iter().map(Vec::len).sum(),
            tasks: m.tasks.len(),
            method: m.method,
            iqm: ci.estimate,
            ci_lower: ci.lower,
            ci_upper: ci.upper,
        });
    }
    let report = Report {
        vita_version: env!("CARGO_PKG_VERSION"),
        command: "metrics iqm",
        input: &args.input,
        config,
        methods: rows,
    };
    match args.format {
        Format::Json => print_json(&report),
        Format::Text => {
            let pct = config.confidence * 100.0;
            let body: Vec<Vec<String>> = report
                .methods
                .iter()
                .map(|m| {
                    vec![
                        m.method.clone(),
                        m.tasks.to_string(),
                        m.runs.to_string(),
                        fixed4(m.iqm),
                        format!("[{}, {}]", fixed4(m.ci_lower), fixed4(m.ci_upper)),
                    ]
                })
                .collect();
            let ci_header = format!("{pct}% CI");
            let mut text = table(&["method", "tasks", "runs", "iqm", &ci_header], &body);
            text.push_str(&format!(
                "\nstratified bootstrap over tasks: {} resamples, seed {}\n",
                config.reps, config.seed
            ));
            print_stdout(&text)
        }
    }
}

fn flag_of(err: &vita_metrics::Error) -> &'static str {
    match err {
        vita_metrics::Error::InvalidConfig { field, .. } => field,
        _ => "reps",
    }
}

/// Reads the CSV into runs per method and task; errors name the file, line and column.
fn read_scores(path: &Path) -> Result<Vec<MethodRuns>> {
    let name = path.display();
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .with_context(|| format!("cannot read {name}"))?;
    let header = reader
        .headers()
        .with_context(|| format!("{name}:1: cannot read the header"))?
        .clone();
    let column = |want: &str| header.iter().position(|h| h == want);
    let need = |want: &str| {
        column(want).ok_or_else(|| {
            anyhow!(
                "{name}:1: the header has no column `{want}` (expected method,task,seed,score; \
                 method is optional), found: {}",
                header.iter().collect::<Vec<_>>().join(",")
            )
        })
    };
    let (task_col, seed_col, score_col) = (need("task")?, need("seed")?, need("score")?);
    let method_col = column("method");

    let mut methods: Vec<MethodRuns> = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line());
            match e.kind() {
                csv::ErrorKind::UnequalLengths {
                    expected_len, len, ..
                } => {
                    anyhow!("{name}:{line}: the row has {len} field(s), the header {expected_len}")
                }
                _ => anyhow!("{name}:{line}: {e}"),
            }
        })?;
        let line = record.position().map_or(0, |p| p.line());
        let field = |col: usize, what: &str| -> Result<&str> {
            match record.get(col) {
                Some(v) if !v.is_empty() => Ok(v),
                _ => bail!("{name}:{line}: field `{what}` is empty"),
            }
        };
        let method = match method_col {
            Some(c) => field(c, "method")?,
            None => DEFAULT_METHOD,
        };
        let task = field(task_col, "task")?;
        let seed = field(seed_col, "seed")?;
        let text = field(score_col, "score")?;
        let score: f64 = text
            .parse()
            .ok()
            .filter(|s: &f64| s.is_finite())
            .ok_or_else(|| {
                anyhow!("{name}:{line}: field `score`: '{text}' is not a finite number")
            })?;

        let m = match methods.iter().position(|m| m.method == method) {
            Some(i) => &mut methods[i],
            None => {
                methods.push(MethodRuns {
                    method: method.to_string(),
                    tasks: Vec::new(),
                    scores: Vec::new(),
                    seeds: Vec::new(),
                });
                methods.last_mut().expect("just pushed")
            }
        };
        let t = match m.tasks.iter().position(|t| t == task) {
            Some(i) => i,
            None => {
                m.tasks.push(task.to_string());
                m.scores.push(Vec::new());
                m.seeds.push(Vec::new());
                m.tasks.len() - 1
            }
        };
        if m.seeds[t].iter().any(|s| s == seed) {
            bail!(
                "{name}:{line}: field `seed`: method '{method}', task '{task}' has seed '{seed}' \
                 twice; each (method, task, seed) is one run"
            );
        }
        m.seeds[t].push(seed.to_string());
        m.scores[t].push(score);
    }
    if methods.is_empty() {
        bail!("{name}: no rows after the header; give one row per (method, task, seed)");
    }
    Ok(methods)
}
