//! Metrics of numbers users already have: the VOC of per-frame values in a JSON file, the
//! IQM with a stratified bootstrap interval of per-run scores in a CSV file. Errors name the
//! file, the line and the field.

use std::collections::HashSet;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use vita_metrics::{
    dataset_voc, iqm_interval_with_progress, voc, BootstrapConfig, DatasetVoc, TrajectoryVoc,
};

use vita_core::Event;
use vita_core::{Error, Result};

/// The dataset of trajectories that name none, and the method of rows without a `method`.
pub const DEFAULT_GROUP: &str = "default";

/// Reads `path` as JSON into `T`. A malformed file fails with one message:
/// `FILE:LINE:COLUMN: field `PATH`: what is wrong`.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        Error::Io {
            path: path.to_path_buf(),
            source: e,
        }
        .context("cannot read")
    })?;
    let mut de = serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(&mut de).map_err(|err| {
        let field = err.path().to_string();
        let inner = err.inner();
        let (line, column) = (inner.line(), inner.column());
        // serde_json appends " at line L column C"; the position leads the message instead.
        let mut what = inner.to_string();
        if let Some(at) = what.rfind(" at line ") {
            what.truncate(at);
        }
        if starts_with_non_json_number(&text, line, column) {
            what.push_str(" (NaN and Infinity are not JSON; values must be finite numbers)");
        }
        let field = if field == "." {
            String::new()
        } else {
            format!(": field `{field}`")
        };
        Error::invalid(format!("{}:{line}:{column}{field}", path.display()), what)
    })
}

/// Whether the text at 1-based (`line`, `column`) reads NaN or [-]Infinity, which Python's
/// `json.dump` writes by default but JSON does not allow.
fn starts_with_non_json_number(text: &str, line: usize, column: usize) -> bool {
    let Some(row) = text.lines().nth(line.saturating_sub(1)) else {
        return false;
    };
    let start = column.saturating_sub(1).min(row.len());
    // serde_json points at the offending character or just past it; look around both.
    let from = row[..start].rfind([',', '[', ':']).map_or(0, |i| i + 1);
    let rest = row[from..].trim_start();
    ["NaN", "Infinity", "-Infinity"]
        .iter()
        .any(|w| rest.starts_with(w))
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

/// One trajectory's VOC.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrajectoryRow {
    /// Its id.
    pub id: String,
    /// Its dataset ([`DEFAULT_GROUP`] when the file names none).
    pub dataset: String,
    /// Its VOC and variants.
    #[serde(flatten)]
    pub voc: TrajectoryVoc,
}

/// One dataset's mean VOC.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetRow {
    /// Its name.
    pub dataset: String,
    /// Means over its trajectories.
    #[serde(flatten)]
    pub voc: DatasetVoc,
}

/// The VOC of every trajectory of a values file, and of every dataset (in order of first
/// appearance). Reports the frames done through `on_event`.
pub fn voc_of_values(
    path: &Path,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<(Vec<TrajectoryRow>, Vec<DatasetRow>)> {
    let file: ValuesFile = read_json(path)?;
    let shown = path.display();
    if file.trajectories.is_empty() {
        return Err(Error::invalid(
            shown,
            "field `trajectories` is empty; give at least one trajectory",
        ));
    }
    let mut seen = HashSet::new();
    let mut rows = Vec::with_capacity(file.trajectories.len());
    let frames: usize = file.trajectories.iter().map(|t| t.values.len()).sum();
    on_event(Event::Begin {
        total: frames as u64,
        unit: "frames",
    });
    for (i, t) in file.trajectories.into_iter().enumerate() {
        if !seen.insert(t.id.clone()) {
            return Err(Error::invalid(
                format!("{shown}: trajectories[{i}]: field `id`"),
                format!("'{}' appears twice; ids must be unique", t.id),
            ));
        }
        let v = voc(&t.id, &t.values).map_err(|e| {
            Error::from(e).context(format!("{shown}: trajectories[{i}]: field `values`"))
        })?;
        on_event(Event::Advance {
            n: t.values.len() as u64,
            message: &t.id,
        });
        let dataset = t.dataset.unwrap_or_else(|| DEFAULT_GROUP.to_string());
        rows.push(TrajectoryRow {
            id: t.id,
            dataset,
            voc: v,
        });
    }
    on_event(Event::End);
    let mut names: Vec<&str> = Vec::new();
    for row in &rows {
        if !names.contains(&row.dataset.as_str()) {
            names.push(&row.dataset);
        }
    }
    let mut datasets = Vec::with_capacity(names.len());
    for name in names {
        let members: Vec<TrajectoryVoc> = rows
            .iter()
            .filter(|r| r.dataset == name)
            .map(|r| r.voc)
            .collect();
        datasets.push(DatasetRow {
            dataset: name.to_string(),
            voc: dataset_voc(name, &members)?,
        });
    }
    Ok((rows, datasets))
}

/// One method's IQM over its runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodIqm {
    /// The method ([`DEFAULT_GROUP`] without a `method` column).
    pub method: String,
    /// Its tasks.
    pub tasks: usize,
    /// Its runs.
    pub runs: usize,
    /// The IQM of all its runs.
    pub iqm: f64,
    /// Lower end of the stratified bootstrap interval.
    pub ci_lower: f64,
    /// Upper end.
    pub ci_upper: f64,
    /// Its IQM minus the `versus` method's, with its interval (absent for that method itself
    /// and when no `versus` was asked).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub versus: Option<IqmDifference>,
}

/// A method's IQM minus another's over the same tasks, with the percentile interval of a
/// stratified bootstrap that resamples both ([`vita_metrics::iqm_difference_interval`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IqmDifference {
    /// The method compared with.
    pub method: String,
    /// IQM(this) − IQM(that).
    pub difference: f64,
    /// Lower end of the interval.
    pub ci_lower: f64,
    /// Upper end.
    pub ci_upper: f64,
}

/// One method's runs, grouped by task in order of first appearance.
struct MethodRuns {
    method: String,
    tasks: Vec<String>,
    /// `scores[i]` are the runs of `tasks[i]`; `seeds[i]` their seeds, for duplicate checks.
    scores: Vec<Vec<f64>>,
    seeds: Vec<Vec<String>>,
}

/// The IQM and its interval per method of a scores CSV (columns `method,task,seed,score`,
/// `method` optional, any order, other columns ignored; one row per run). With `versus`,
/// every other method also gets its IQM minus that method's with an interval
/// ([`MethodIqm::versus`]); it must be in the file and have the same tasks. Reports the
/// resamples done through `on_event` (the cost is resamples × runs: minutes for a million).
pub fn iqm_of_scores(
    path: &Path,
    config: &BootstrapConfig,
    versus: Option<&str>,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<Vec<MethodIqm>> {
    let methods = read_scores(path)?;
    let baseline = match versus {
        None => None,
        Some(name) => match methods.iter().find(|m| m.method == name) {
            Some(b) => Some(b),
            None => {
                let have: Vec<&str> = methods.iter().map(|m| m.method.as_str()).collect();
                return Err(Error::invalid(
                    format!("{}: `versus` {name}", path.display()),
                    format!("no method '{name}' in the file; it has {}", have.join(", ")),
                ));
            }
        },
    };
    on_event(Event::Begin {
        total: (methods.len() * config.reps) as u64,
        unit: "resamples",
    });
    let mut rows = Vec::new();
    for m in &methods {
        let message = format!("method {}", m.method);
        let mut advance = |k: usize| {
            on_event(Event::Advance {
                n: k as u64,
                message: &message,
            })
        };
        let ci = iqm_interval_with_progress(&m.scores, config, &mut advance).map_err(|e| {
            Error::from(e).context(format!("{}: method '{}'", path.display(), m.method))
        })?;
        let versus = match baseline {
            Some(b) if b.method != m.method => Some(difference(path, m, b, config)?),
            _ => None,
        };
        rows.push(MethodIqm {
            runs: m.scores.iter().map(Vec::len).sum(),
            tasks: m.tasks.len(),
            method: m.method.clone(),
            iqm: ci.estimate,
            ci_lower: ci.lower,
            ci_upper: ci.upper,
            versus,
        });
    }
    on_event(Event::End);
    Ok(rows)
}

/// `m`'s IQM minus `b`'s, task by task in `m`'s order; tasks that differ are an error.
fn difference(
    path: &Path,
    m: &MethodRuns,
    b: &MethodRuns,
    config: &BootstrapConfig,
) -> Result<IqmDifference> {
    let context = || {
        format!(
            "{}: method '{}' against '{}'",
            path.display(),
            m.method,
            b.method
        )
    };
    let mut theirs = Vec::with_capacity(m.tasks.len());
    for task in &m.tasks {
        match b.tasks.iter().position(|t| t == task) {
            Some(i) => theirs.push(b.scores[i].clone()),
            None => {
                return Err(Error::invalid(
                    context(),
                    format!(
                        "task '{task}' has no run of '{}'; a difference needs the same tasks",
                        b.method
                    ),
                ))
            }
        }
    }
    if let Some(task) = b.tasks.iter().find(|t| !m.tasks.contains(t)) {
        return Err(Error::invalid(
            context(),
            format!(
                "task '{task}' has no run of '{}'; a difference needs the same tasks",
                m.method
            ),
        ));
    }
    let ci = vita_metrics::iqm_difference_interval(&m.scores, &theirs, config)
        .map_err(|e| Error::from(e).context(context()))?;
    Ok(IqmDifference {
        method: b.method.clone(),
        difference: ci.estimate,
        ci_lower: ci.lower,
        ci_upper: ci.upper,
    })
}

/// Adds one run to its method and task; a (method, task, seed) seen before is an error.
fn add_run(
    methods: &mut Vec<MethodRuns>,
    method: &str,
    task: &str,
    seed: &str,
    score: f64,
) -> std::result::Result<(), String> {
    let m = match methods.iter().position(|m| m.method == method) {
        Some(i) => i,
        None => {
            methods.push(MethodRuns {
                method: method.to_string(),
                tasks: Vec::new(),
                scores: Vec::new(),
                seeds: Vec::new(),
            });
            methods.len() - 1
        }
    };
    let m = &mut methods[m];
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
        return Err(format!("field `seed`: method '{method}', task '{task}' has seed '{seed}' twice; each (method, task, seed) is one run"));
    }
    m.seeds[t].push(seed.to_string());
    m.scores[t].push(score);
    Ok(())
}

/// Reads the CSV into runs per method and task; errors name the file, line and column.
fn read_scores(path: &Path) -> Result<Vec<MethodRuns>> {
    let name = path.display();
    let at = |line: u64, reason: String| Error::invalid(format!("{name}:{line}"), reason);
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| Error::invalid(format!("cannot read {name}"), e.to_string()))?;
    let header = reader
        .headers()
        .map_err(|e| at(1, format!("cannot read the header: {e}")))?
        .clone();
    for want in ["method", "task", "seed", "score"] {
        if header.iter().filter(|h| *h == want).count() > 1 {
            return Err(at(1, format!("the header has column `{want}` twice; keep one (which one is meant cannot be guessed)")));
        }
    }
    let column = |want: &str| header.iter().position(|h| h == want);
    let need = |want: &str| {
        column(want).ok_or_else(|| {
            let found = header.iter().collect::<Vec<_>>().join(",");
            at(1, format!("the header has no column `{want}` (expected method,task,seed,score; method is optional), found: {found}"))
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
                } => at(
                    line,
                    format!("the row has {len} field(s), the header {expected_len}"),
                ),
                _ => at(line, e.to_string()),
            }
        })?;
        let line = record.position().map_or(0, |p| p.line());
        let field = |col: usize, what: &str| -> Result<&str> {
            match record.get(col) {
                Some(v) if !v.is_empty() => Ok(v),
                _ => Err(at(line, format!("field `{what}` is empty"))),
            }
        };
        let method = match method_col {
            Some(c) => field(c, "method")?,
            None => DEFAULT_GROUP,
        };
        let (task, seed, text) = (
            field(task_col, "task")?,
            field(seed_col, "seed")?,
            field(score_col, "score")?,
        );
        let score: f64 = text
            .parse()
            .ok()
            .filter(|s: &f64| s.is_finite())
            .ok_or_else(|| {
                at(
                    line,
                    format!("field `score`: '{text}' is not a finite number"),
                )
            })?;
        add_run(&mut methods, method, task, seed, score).map_err(|reason| at(line, reason))?;
    }
    if methods.is_empty() {
        return Err(Error::invalid(
            name,
            "no rows after the header; give one row per (method, task, seed)",
        ));
    }
    Ok(methods)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spots_python_nan() {
        let text = "{\"values\": [0.1,\n NaN, 2]}";
        assert!(starts_with_non_json_number(text, 2, 2));
        assert!(!starts_with_non_json_number(text, 1, 14));
    }
}
