//! `vita eval`: the paper's evaluation protocol (sec. 4.3–4.5, appendix F–G) on feature
//! stores: the VOC table (datasets × methods, bootstrap 95 % CI over trajectories), BinVOC
//! of scripted against expert data, the TTT-variant ablation and the inner lr × steps sweep,
//! value-curve and VOC bar plots. Every method is scored through [`Method::score`], the
//! path of `vita score`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;
use vita_metrics::{stratified_bootstrap, BootstrapConfig, TrajectoryVoc};
use vita_store::Store;
use vita_ttt::{InnerConfig, Mode};

use crate::commands::device_arg;
use crate::methods::Method;
use crate::output::{fixed4, print_stdout, table};
use crate::plot::{bar_chart, value_curves, Bars, Curve};
use crate::progress::Progress;

/// Flags of `vita eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A method: a checkpoint folder (vita, clip-ft or clip-gru, from `vita train`) or a
    /// training-free baseline, vlm-cl or vlm-rm; `LABEL=SPEC` names its column (repeatable).
    #[arg(long = "method", value_name = "[LABEL=]DIR|NAME", required = true)]
    methods: Vec<String>,
    /// Feature store(s) to evaluate on (repeatable); each trajectory's dataset comes from its
    /// manifest line, or is NAME for every trajectory of a store given as `NAME=DIR`.
    #[arg(long = "store", value_name = "[NAME=]DIR", required = true)]
    stores: Vec<String>,
    /// Evaluate only these datasets (repeatable; default: every dataset in the stores).
    #[arg(long = "dataset", value_name = "NAME")]
    datasets: Vec<String>,
    /// The expert dataset that scripted datasets are compared with for BinVOC (the paper's
    /// in-distribution test set).
    #[arg(long, value_name = "NAME")]
    expert_dataset: Option<String>,
    /// Treat these datasets as scripted (default: the datasets whose trajectories are all
    /// marked non-expert in the store).
    #[arg(long = "scripted", value_name = "NAME")]
    scripted: Vec<String>,
    /// Treat these datasets as expert whatever their manifest lines say.
    #[arg(long = "expert", value_name = "NAME")]
    expert: Vec<String>,
    /// The encoder the stores were made with: vlm-rm embeds its baseline prompt with it.
    #[arg(long, value_name = "DIR")]
    encoder: Option<PathBuf>,
    /// Also sweep VITA's test-time inner lr × steps (the paper's Table 4).
    #[arg(long)]
    sweep: bool,
    /// Inner learning rates of --sweep.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "5.0,1.0,0.1,0.05,0.01,0.001"
    )]
    sweep_lr: Vec<f64>,
    /// Inner steps of --sweep.
    #[arg(long, value_delimiter = ',', default_value = "1,5,10")]
    sweep_steps: Vec<usize>,
    #[command(flatten)]
    vlm_rm: crate::methods::VlmRmArgs,
    /// Skip the TTT-variant ablation of VITA checkpoints.
    #[arg(long)]
    no_ablation: bool,
    /// Trajectories per dataset whose value curves are plotted.
    #[arg(long, default_value_t = 3)]
    plot_trajectories: usize,
    /// Bootstrap resamples of the confidence intervals.
    #[arg(long, default_value_t = 10_000)]
    bootstrap_reps: usize,
    /// Coverage of the intervals.
    #[arg(long, default_value_t = 0.95)]
    confidence: f64,
    /// Seed of the bootstrap.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder for the tables (markdown, CSV, JSON) and plots.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// One trajectory to score.
struct Trajectory {
    id: String,
    task: String,
    image: Vec<f32>,
    text: Vec<f32>,
}

/// A dataset of the stores.
struct Dataset {
    name: String,
    expert: bool,
    trajectories: Vec<Trajectory>,
}

/// The VOC of one dataset under one method (or mode, or sweep point).
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    /// Trajectories scored.
    pub trajectories: usize,
    /// Mean Spearman VOC.
    pub voc: f64,
    /// Bootstrap interval of the mean over trajectories.
    pub ci_lower: f64,
    /// Upper end.
    pub ci_upper: f64,
    /// Mean Pearson variant.
    pub pearson: f64,
    /// Mean Kendall tau-b variant.
    pub kendall: f64,
    /// Trajectories whose values were constant (VOC 0 by convention).
    pub constant: usize,
    /// Trajectories whose values were not finite (the fast weights diverged, e.g. at a
    /// large inner lr): VOC 0 by the same convention as a constant prediction.
    pub diverged: usize,
    /// Per-trajectory Spearman VOC, by id.
    pub per_trajectory: BTreeMap<String, f64>,
}

fn cell(scored: &Scored, boot: &BootstrapConfig, what: &str) -> Result<Cell> {
    let vocs = &scored.vocs;
    let stats: Vec<TrajectoryVoc> = vocs.iter().map(|(_, v)| *v).collect();
    let mean = vita_metrics::dataset_voc(what, &stats)?;
    let spearman: Vec<f64> = stats.iter().map(|v| v.spearman).collect();
    let interval = stratified_bootstrap(
        &[spearman],
        |x| x.iter().sum::<f64>() / x.len() as f64,
        boot,
    )?;
    Ok(Cell {
        trajectories: mean.trajectories,
        voc: mean.spearman,
        ci_lower: interval.lower,
        ci_upper: interval.upper,
        pearson: mean.pearson,
        kendall: mean.kendall,
        constant: mean.constant - scored.diverged,
        diverged: scored.diverged,
        per_trajectory: vocs
            .iter()
            .map(|(id, v)| (id.clone(), v.spearman))
            .collect(),
    })
}

fn md_cell(c: &Cell) -> String {
    format!(
        "{} [{}, {}]{}",
        fixed4(c.voc),
        fixed4(c.ci_lower),
        fixed4(c.ci_upper),
        diverged_note(c)
    )
}

/// How many trajectories got VOC 0 by convention: constant values, or diverged ones.
fn diverged_note(c: &Cell) -> String {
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

/// Cells by (mode index, dataset index).
type ModeTable = BTreeMap<(usize, usize), Cell>;

/// A sweep point: inner lr, steps, cells by dataset index.
type SweepPoint = (f64, usize, BTreeMap<usize, Cell>);

/// The VOCs of one dataset's trajectories under one method and setting.
struct Scored {
    vocs: Vec<(String, TrajectoryVoc)>,
    diverged: usize,
    kept: Vec<Vec<f64>>,
}

/// Splits `LABEL=SPEC`; a spec without a label (or whose '=' belongs to a path) is labelled
/// by the method's name.
fn split_label(spec: &str) -> (Option<&str>, &str) {
    if Path::new(spec).exists() {
        return (None, spec);
    }
    match spec.split_once('=') {
        Some((label, rest)) if !label.is_empty() && !rest.is_empty() && !label.contains('/') => {
            (Some(label), rest)
        }
        _ => (None, spec),
    }
}

/// The trajectories of the stores, grouped by dataset in order of first appearance.
fn load_datasets(args: &Args) -> Result<(Vec<Dataset>, String, serde_json::Value)> {
    let mut datasets: Vec<Dataset> = Vec::new();
    let mut hash: Option<String> = None;
    let mut record = Vec::new();
    for spec in &args.stores {
        let (name, path) = split_label(spec);
        let dir = Path::new(path);
        let store = Store::open(dir)?;
        let h = &store.meta().encoder_hash;
        if let Some(first) = &hash {
            if first != h {
                bail!("{}: made with another encoder than {} (encoder_hash {h} vs {first}); evaluate stores of one encoder together", dir.display(), split_label(&args.stores[0]).1);
            }
        }
        hash = Some(h.clone());
        let mut n = 0;
        for (mut entry, f) in store.load_all()? {
            if let Some(name) = name {
                entry.dataset = name.to_string();
            }
            if !args.datasets.is_empty() && !args.datasets.contains(&entry.dataset) {
                continue;
            }
            n += 1;
            let t = Trajectory {
                id: entry.id.clone(),
                task: entry.task.clone(),
                image: f.image_embeds,
                text: f.text_embeds,
            };
            match datasets.iter_mut().find(|d| d.name == entry.dataset) {
                Some(d) => {
                    // Scripted only when every trajectory is non-expert.
                    d.expert |= entry.expert;
                    d.trajectories.push(t);
                }
                None => datasets.push(Dataset {
                    name: entry.dataset.clone(),
                    expert: entry.expert,
                    trajectories: vec![t],
                }),
            }
        }
        if n == 0 {
            eprintln!(
                "note: {} contributes no trajectories{}",
                dir.display(),
                if args.datasets.is_empty() {
                    ""
                } else {
                    " of the --dataset names"
                }
            );
        }
        record.push(serde_json::json!({
            "store": dir.display().to_string(),
            "dataset": name,
            "encoder_hash": h,
            "encoder_model": store.meta().encoder["model"],
            "encoder_weights": store.meta().encoder["weights"],
            "trajectories": n,
        }));
    }
    for name in &args.datasets {
        if !datasets.iter().any(|d| &d.name == name) {
            bail!("--dataset {name}: no such dataset in the stores");
        }
    }
    if datasets.is_empty() {
        bail!("the stores hold no trajectories");
    }
    if !args.datasets.is_empty() {
        // The order the user listed them in.
        datasets.sort_by_key(|d| args.datasets.iter().position(|n| n == &d.name));
    }
    if let Some(both) = args.scripted.iter().find(|n| args.expert.contains(n)) {
        bail!("--scripted {both} and --expert {both}: choose one");
    }
    for (flag, names, expert) in [
        ("--scripted", &args.scripted, false),
        ("--expert", &args.expert, true),
    ] {
        for name in names {
            match datasets.iter_mut().find(|d| &d.name == name) {
                Some(d) => d.expert = expert,
                None => bail!("{flag} {name}: no such dataset in the stores"),
            }
        }
    }
    let short: usize = datasets
        .iter()
        .flat_map(|d| &d.trajectories)
        .filter(|t| t.image.len() < 2 * t.text.len().max(1))
        .count();
    if short > 0 {
        eprintln!("note: {short} trajectories have fewer than 2 frames; VOC is undefined for them and they are left out");
    }
    Ok((
        datasets,
        hash.unwrap_or_default(),
        serde_json::Value::Array(record),
    ))
}

struct Loaded {
    label: String,
    spec: String,
    method: Method,
}

/// Scores every trajectory of `ds` and returns the VOCs (trajectories under 2 frames are
/// skipped; non-finite values count as diverged, VOC 0) and the values of the first `keep`
/// trajectories.
fn score_dataset(
    method: &Method,
    ds: &Dataset,
    mode: Mode,
    inner: &InnerConfig,
    keep: usize,
    progress: &mut Progress,
    label: &str,
) -> Result<Scored> {
    let mut vocs = Vec::with_capacity(ds.trajectories.len());
    let mut kept = Vec::new();
    let mut diverged = 0;
    for (i, t) in ds.trajectories.iter().enumerate() {
        let values = method
            .score(&t.image, &t.text, mode, inner)
            .with_context(|| format!("{label} on {} trajectory {}", ds.name, t.id))?;
        if values.len() >= 2 {
            let v = if values.iter().all(|v| v.is_finite()) {
                vita_metrics::voc(&t.id, &values)?
            } else {
                diverged += 1;
                TrajectoryVoc {
                    frames: values.len(),
                    spearman: 0.0,
                    pearson: 0.0,
                    kendall: 0.0,
                    constant: true,
                }
            };
            vocs.push((t.id.clone(), v));
        }
        if i < keep {
            kept.push(values);
        }
        progress.advance(1, label);
    }
    if vocs.is_empty() {
        bail!(
            "dataset {}: no trajectory has 2 or more frames; VOC is undefined",
            ds.name
        );
    }
    Ok(Scored {
        vocs,
        diverged,
        kept,
    })
}

/// A table written as `<stem>.md`, `<stem>.csv` and `<stem>.json` into the out folder.
struct Tables<'a> {
    out: &'a Path,
    header_json: serde_json::Value,
    footer: String,
    written: Vec<String>,
}

impl Tables<'_> {
    fn write(&mut self, name: &str, bytes: &[u8]) -> Result<()> {
        let path = self.out.join(name);
        vita_store::write_atomic(&path, bytes).with_context(|| path.display().to_string())?;
        self.written.push(name.to_string());
        Ok(())
    }

    /// `md_header`/`md_rows`: the markdown table; `csv`: rows of the long CSV (first row
    /// the header); `json`: the document's body.
    fn emit(
        &mut self,
        stem: &str,
        title: &str,
        md_header: &[String],
        md_rows: &[Vec<String>],
        csv: &[Vec<String>],
        json: serde_json::Value,
    ) -> Result<String> {
        let header: Vec<String> = md_header.iter().map(|c| c.replace('|', "\\|")).collect();
        let mut md = format!("## {title}\n\n| {} |\n|", header.join(" | "));
        for i in 0..md_header.len() {
            md.push_str(if i == 0 { "---|" } else { "---:|" });
        }
        md.push('\n');
        for row in md_rows {
            let cells: Vec<String> = row.iter().map(|c| c.replace('|', "\\|")).collect();
            md.push_str(&format!("| {} |\n", cells.join(" | ")));
        }
        md.push_str(&format!("\n{}\n", self.footer));
        self.write(&format!("{stem}.md"), md.as_bytes())?;
        let mut text = format!("# {}\n", self.footer);
        for row in csv {
            let cells: Vec<String> = row
                .iter()
                .map(|c| {
                    if c.contains([',', '"', '\n']) {
                        format!("\"{}\"", c.replace('"', "\"\""))
                    } else {
                        c.clone()
                    }
                })
                .collect();
            text.push_str(&cells.join(","));
            text.push('\n');
        }
        self.write(&format!("{stem}.csv"), text.as_bytes())?;
        let mut doc = self.header_json.clone();
        doc["table"] = serde_json::json!(stem);
        doc["results"] = json;
        let mut bytes = serde_json::to_vec_pretty(&doc)?;
        bytes.push(b'\n');
        self.write(&format!("{stem}.json"), &bytes)?;
        Ok(md)
    }
}

fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Vita => "vita",
        Mode::Reset => "reset",
        Mode::Window => "window",
        Mode::Trajectory => "trajectory",
        Mode::Frozen => "frozen",
    }
}

fn safe_name(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Runs `vita eval`.
pub fn run(args: Args) -> Result<()> {
    let device = device_arg(&args.device)?;
    let boot = BootstrapConfig {
        reps: args.bootstrap_reps,
        confidence: args.confidence,
        seed: args.seed,
    };
    boot.validate()
        .map_err(|e| anyhow::anyhow!("--bootstrap-reps/--confidence: {e}"))?;
    if args.sweep && (args.sweep_lr.is_empty() || args.sweep_steps.is_empty()) {
        bail!("--sweep needs at least one --sweep-lr and one --sweep-steps");
    }
    let (datasets, hash, stores_record) = load_datasets(&args)?;
    if let Some(enc) = &args.encoder {
        let h = crate::methods::encoder_hash(enc)?;
        if h != hash {
            bail!("--encoder {}: not the encoder the stores were made with (encoder_hash {h}, the stores' {hash})", enc.display());
        }
    }
    let mut methods: Vec<Loaded> = Vec::new();
    for spec in &args.methods {
        let (label, path) = split_label(spec);
        let method = Method::load(path, args.encoder.as_deref(), &args.vlm_rm.config(), device)
            .with_context(|| format!("--method {spec}"))?;
        let base = label.unwrap_or(method.name()).to_string();
        let mut label = base.clone();
        let mut n = 2;
        while methods.iter().any(|m| m.label == label) {
            label = format!("{base}-{n}");
            n += 1;
        }
        method
            .check_encoder(&hash)
            .with_context(|| format!("method {label}"))?;
        methods.push(Loaded {
            label,
            spec: path.to_string(),
            method,
        });
    }
    let experts: Vec<&Dataset> = datasets.iter().filter(|d| d.expert).collect();
    let scripted: Vec<&Dataset> = datasets.iter().filter(|d| !d.expert).collect();
    let expert_ref = match &args.expert_dataset {
        Some(name) => match experts.iter().find(|d| &d.name == name) {
            Some(d) => Some(*d),
            None => bail!(
                "--expert-dataset {name}: not an expert dataset of the stores (they have: {})",
                experts
                    .iter()
                    .map(|d| d.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        },
        None => None,
    };
    if !scripted.is_empty() && expert_ref.is_none() {
        eprintln!(
            "note: no BinVOC table without --expert-dataset NAME (the expert test set to compare {} with)",
            scripted.iter().map(|d| d.name.as_str()).collect::<Vec<_>>().join(", ")
        );
    }
    let vita_methods: Vec<&Loaded> = methods
        .iter()
        .filter(|m| matches!(m.method, Method::Vita { .. }))
        .collect();
    let modes = [
        Mode::Vita,
        Mode::Reset,
        Mode::Window,
        Mode::Trajectory,
        Mode::Frozen,
    ];
    // The rows of the VOC table, the ablation and the sweep: the expert datasets, or every
    // dataset when none is expert.
    let main_idx: Vec<usize> = (0..datasets.len())
        .filter(|&i| datasets[i].expert || experts.is_empty())
        .collect();
    let expert_trajs: usize = main_idx
        .iter()
        .map(|&i| datasets[i].trajectories.len())
        .sum();
    if args.sweep && vita_methods.is_empty() {
        eprintln!("note: --sweep sweeps VITA checkpoints' inner lr x steps; no --method is one, so there is no sweep table");
    }
    // Every test-time setting of the sweep is checked before any scoring.
    for &lr in args.sweep_lr.iter().filter(|_| args.sweep) {
        for &steps in &args.sweep_steps {
            InnerConfig {
                lr,
                steps,
                ..InnerConfig::default()
            }
            .validate()
            .map_err(|e| anyhow::anyhow!("--sweep-lr {lr} --sweep-steps {steps}: {e}"))?;
        }
    }
    let all_trajs: usize = datasets.iter().map(|d| d.trajectories.len()).sum();
    let ablation = !args.no_ablation && !vita_methods.is_empty();
    let grid = args.sweep_lr.len() * args.sweep_steps.len();
    let total = methods.len() * all_trajs
        + if ablation {
            vita_methods.len() * (modes.len() - 1) * expert_trajs
        } else {
            0
        }
        + if args.sweep {
            vita_methods.len() * grid * expert_trajs
        } else {
            0
        };
    std::fs::create_dir_all(args.out.join("plots"))
        .with_context(|| args.out.display().to_string())?;
    let mut progress = Progress::new(total as u64, "trajectories");

    // Every method on every dataset.
    let mut cells: BTreeMap<(usize, usize), Cell> = BTreeMap::new();
    let mut curves: BTreeMap<(usize, usize), Vec<Vec<f64>>> = BTreeMap::new();
    for (mi, m) in methods.iter().enumerate() {
        let inner = m.method.default_inner().unwrap_or_default();
        for (di, ds) in datasets.iter().enumerate() {
            let scored = score_dataset(
                &m.method,
                ds,
                Mode::Vita,
                &inner,
                args.plot_trajectories,
                &mut progress,
                &m.label,
            )?;
            cells.insert((mi, di), cell(&scored, &boot, &ds.name)?);
            curves.insert((mi, di), scored.kept);
        }
    }
    // The TTT variants of every VITA checkpoint on the expert datasets.
    let mut ablations: Vec<(String, ModeTable)> = Vec::new();
    if ablation {
        for m in &vita_methods {
            let mi = methods
                .iter()
                .position(|x| std::ptr::eq(x, *m))
                .unwrap_or(0);
            let inner = m.method.default_inner().unwrap_or_default();
            let mut table = BTreeMap::new();
            for (k, &mode) in modes.iter().enumerate() {
                for (di, ds) in datasets
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| main_idx.contains(i))
                {
                    let c = if mode == Mode::Vita {
                        cells[&(mi, di)].clone()
                    } else {
                        let label = format!("{} {}", m.label, mode_name(mode));
                        let scored =
                            score_dataset(&m.method, ds, mode, &inner, 0, &mut progress, &label)?;
                        cell(&scored, &boot, &ds.name)?
                    };
                    table.insert((k, di), c);
                }
            }
            ablations.push((m.label.clone(), table));
        }
    }
    // The inner lr × steps sweep.
    let mut sweeps: Vec<(String, Vec<SweepPoint>)> = Vec::new();
    if args.sweep {
        for m in &vita_methods {
            let base = m.method.default_inner().unwrap_or_default();
            let mut points = Vec::new();
            for &lr in &args.sweep_lr {
                for &steps in &args.sweep_steps {
                    let inner = InnerConfig { lr, steps, ..base };
                    let label = format!("{} lr {lr} x {steps}", m.label);
                    let mut per = BTreeMap::new();
                    for (di, ds) in datasets
                        .iter()
                        .enumerate()
                        .filter(|(i, _)| main_idx.contains(i))
                    {
                        let scored = score_dataset(
                            &m.method,
                            ds,
                            Mode::Vita,
                            &inner,
                            0,
                            &mut progress,
                            &label,
                        )?;
                        per.insert(di, cell(&scored, &boot, &ds.name)?);
                    }
                    points.push((lr, steps, per));
                }
            }
            sweeps.push((m.label.clone(), points));
        }
    }
    progress.finish();

    // Tables.
    let version = env!("CARGO_PKG_VERSION");
    let header_json = serde_json::json!({
        "vita_version": version,
        "seed": args.seed,
        "bootstrap": boot,
        "stores": stores_record,
        "methods": methods.iter().map(|m| serde_json::json!({
            "label": m.label, "spec": m.spec, "method": m.method.name(), "config": m.method.describe(),
        })).collect::<Vec<_>>(),
        "datasets": datasets.iter().map(|d| serde_json::json!({
            "name": d.name, "expert": d.expert, "trajectories": d.trajectories.len(),
        })).collect::<Vec<_>>(),
        "expert_dataset": expert_ref.map(|d| d.name.clone()),
    });
    let footer = format!(
        "vita {version}; bootstrap {} resamples, {:.0} % percentile CI over trajectories, seed {}; resolved config in eval.json",
        boot.reps,
        boot.confidence * 100.0,
        boot.seed
    );
    let mut tables = Tables {
        out: &args.out,
        header_json: header_json.clone(),
        footer,
        written: Vec::new(),
    };
    let labels: Vec<String> = methods.iter().map(|m| m.label.clone()).collect();
    let mut report = String::new();

    // VOC table: expert datasets (all datasets if none is expert) × methods.
    let voc_rows: Vec<usize> = main_idx.clone();
    let mut md_header = vec!["dataset".to_string()];
    md_header.extend(labels.iter().cloned());
    let md_rows: Vec<Vec<String>> = voc_rows
        .iter()
        .map(|&di| {
            let mut row = vec![datasets[di].name.clone()];
            row.extend((0..methods.len()).map(|mi| md_cell(&cells[&(mi, di)])));
            row
        })
        .collect();
    let mut csv = vec![[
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
    ]
    .map(String::from)
    .to_vec()];
    let mut json = Vec::new();
    for &di in &voc_rows {
        for (mi, label) in labels.iter().enumerate() {
            let c = &cells[&(mi, di)];
            csv.push(vec![
                datasets[di].name.clone(),
                label.clone(),
                c.trajectories.to_string(),
                c.voc.to_string(),
                c.ci_lower.to_string(),
                c.ci_upper.to_string(),
                c.pearson.to_string(),
                c.kendall.to_string(),
                c.constant.to_string(),
                c.diverged.to_string(),
            ]);
            json.push(serde_json::json!({"dataset": datasets[di].name, "method": label, "voc": c}));
        }
    }
    report.push_str(&tables.emit(
        "voc",
        "VOC (mean over trajectories, bootstrap CI)",
        &md_header,
        &md_rows,
        &csv,
        serde_json::Value::Array(json),
    )?);
    let terminal = {
        let mut header = vec!["dataset"];
        header.extend(labels.iter().map(String::as_str));
        let rows: Vec<Vec<String>> = voc_rows
            .iter()
            .map(|&di| {
                let mut row = vec![datasets[di].name.clone()];
                row.extend((0..methods.len()).map(|mi| fixed4(cells[&(mi, di)].voc)));
                row
            })
            .collect();
        table(&header, &rows)
    };

    // BinVOC.
    if let (Some(reference), false) = (expert_ref, scripted.is_empty()) {
        let ri = datasets
            .iter()
            .position(|d| d.name == reference.name)
            .unwrap_or(0);
        let scripted_idx: Vec<usize> = (0..datasets.len())
            .filter(|&i| !datasets[i].expert)
            .collect();
        let mut md_rows = Vec::new();
        let mut csv = vec![[
            "scripted_dataset",
            "method",
            "bin_voc",
            "voc_expert",
            "voc_scripted",
        ]
        .map(String::from)
        .to_vec()];
        let mut json = Vec::new();
        for &si in &scripted_idx {
            let mut row = vec![datasets[si].name.clone()];
            for (mi, label) in labels.iter().enumerate() {
                let (e, s) = (cells[&(mi, ri)].voc, cells[&(mi, si)].voc);
                let b = vita_metrics::bin_voc(e, s);
                row.push(format!("{b:.0} ({} vs {})", fixed4(e), fixed4(s)));
                csv.push(vec![
                    datasets[si].name.clone(),
                    label.clone(),
                    b.to_string(),
                    e.to_string(),
                    s.to_string(),
                ]);
                json.push(serde_json::json!({
                    "scripted_dataset": datasets[si].name, "method": label, "bin_voc": b,
                    "voc_expert": cells[&(mi, ri)], "voc_scripted": cells[&(mi, si)],
                }));
            }
            md_rows.push(row);
        }
        let mut avg_row = vec!["Avg BinVOC".to_string()];
        let mut averages = serde_json::Map::new();
        for (mi, label) in labels.iter().enumerate() {
            let s: Vec<f64> = scripted_idx
                .iter()
                .map(|&si| cells[&(mi, si)].voc)
                .collect();
            let avg = vita_metrics::avg_bin_voc(cells[&(mi, ri)].voc, &s)?;
            avg_row.push(fixed4(avg));
            averages.insert(label.clone(), serde_json::json!(avg));
            csv.push(vec![
                "avg".into(),
                label.clone(),
                avg.to_string(),
                cells[&(mi, ri)].voc.to_string(),
                String::new(),
            ]);
        }
        md_rows.push(avg_row);
        let mut md_header = vec![format!("scripted vs {}", reference.name)];
        md_header.extend(labels.iter().cloned());
        report.push('\n');
        report.push_str(&tables.emit(
            "binvoc",
            &format!(
                "BinVOC: 1[VOC(expert {}) > VOC(scripted)], VOCs in brackets",
                reference.name
            ),
            &md_header,
            &md_rows,
            &csv,
            serde_json::json!({"per_dataset": json, "avg_bin_voc": averages}),
        )?);
    }

    // TTT variants.
    if !ablations.is_empty() {
        let mut md_rows = Vec::new();
        let mut csv = vec![[
            "checkpoint",
            "mode",
            "dataset",
            "voc",
            "ci_lower",
            "ci_upper",
        ]
        .map(String::from)
        .to_vec()];
        let mut json = Vec::new();
        let expert_idx: Vec<usize> = main_idx.clone();
        for (label, t) in &ablations {
            for (k, &mode) in modes.iter().enumerate() {
                let mut row = vec![format!("{label}: {}", mode_name(mode))];
                for &di in &expert_idx {
                    let c = &t[&(k, di)];
                    row.push(md_cell(c));
                    csv.push(vec![
                        label.clone(),
                        mode_name(mode).into(),
                        datasets[di].name.clone(),
                        c.voc.to_string(),
                        c.ci_lower.to_string(),
                        c.ci_upper.to_string(),
                    ]);
                    json.push(
                        serde_json::json!({"checkpoint": label, "mode": mode_name(mode),
                                                  "dataset": datasets[di].name, "voc": c}),
                    );
                }
                md_rows.push(row);
            }
        }
        let mut md_header = vec!["checkpoint: mode".to_string()];
        md_header.extend(expert_idx.iter().map(|&i| datasets[i].name.clone()));
        report.push('\n');
        report.push_str(&tables.emit(
            "ablation",
            "TTT variants (vita = sequential, reset = TTT-RS, window = TTT-EX, trajectory = TTT-TR, frozen = no update)",
            &md_header,
            &md_rows,
            &csv,
            serde_json::Value::Array(json),
        )?);
    }

    // The sweep.
    if !sweeps.is_empty() {
        let expert_idx: Vec<usize> = main_idx.clone();
        let mut md_rows = Vec::new();
        let mut csv = vec![[
            "checkpoint",
            "inner_lr",
            "inner_steps",
            "dataset",
            "voc",
            "diverged",
        ]
        .map(String::from)
        .to_vec()];
        let mut json = Vec::new();
        for (label, points) in &sweeps {
            for (lr, steps, per) in points {
                let mean = per.values().map(|c| c.voc).sum::<f64>() / per.len().max(1) as f64;
                let mut row = vec![
                    label.clone(),
                    lr.to_string(),
                    steps.to_string(),
                    fixed4(mean),
                ];
                row.extend(
                    expert_idx
                        .iter()
                        .map(|di| format!("{}{}", fixed4(per[di].voc), diverged_note(&per[di]))),
                );
                md_rows.push(row);
                for di in &expert_idx {
                    csv.push(vec![
                        label.clone(),
                        lr.to_string(),
                        steps.to_string(),
                        datasets[*di].name.clone(),
                        per[di].voc.to_string(),
                        per[di].diverged.to_string(),
                    ]);
                }
                let diverged: usize = per.values().map(|c| c.diverged).sum();
                csv.push(vec![
                    label.clone(),
                    lr.to_string(),
                    steps.to_string(),
                    "mean".into(),
                    mean.to_string(),
                    diverged.to_string(),
                ]);
                json.push(serde_json::json!({
                    "checkpoint": label, "inner_lr": lr, "inner_steps": steps, "mean_voc": mean,
                    "per_dataset": expert_idx.iter().map(|di| (datasets[*di].name.clone(), per[di].clone())).collect::<BTreeMap<_, _>>(),
                }));
            }
        }
        let mut md_header = ["checkpoint", "inner lr", "steps", "mean VOC"]
            .map(String::from)
            .to_vec();
        md_header.extend(expert_idx.iter().map(|&i| datasets[i].name.clone()));
        report.push('\n');
        report.push_str(&tables.emit(
            "sweep",
            "Test-time inner lr × steps (vita mode, mean VOC over the expert datasets)",
            &md_header,
            &md_rows,
            &csv,
            serde_json::Value::Array(json),
        )?);
    }

    // Plots: value curves of the first trajectories of every dataset, every method on one
    // axes; VOC per dataset × method as grouped bars.
    let mut plots = Vec::new();
    for (di, ds) in datasets.iter().enumerate() {
        for (k, t) in ds
            .trajectories
            .iter()
            .take(args.plot_trajectories)
            .enumerate()
        {
            let labelled: Vec<String> = methods
                .iter()
                .enumerate()
                .map(|(mi, m)| {
                    let v = cells[&(mi, di)]
                        .per_trajectory
                        .get(&t.id)
                        .copied()
                        .unwrap_or(0.0);
                    format!("{} (VOC {v:.2})", m.label)
                })
                .collect();
            let series: Vec<Curve> = methods
                .iter()
                .enumerate()
                .map(|(mi, _)| Curve {
                    label: &labelled[mi],
                    values: &curves[&(mi, di)][k],
                })
                .collect();
            let name = format!("plots/curves_{}_{k}.png", safe_name(&ds.name));
            value_curves(
                &args.out.join(&name),
                &format!("{}: \"{}\"", ds.name, t.task),
                &series,
            )?;
            plots.push(name);
        }
    }
    let bar_rows: Vec<usize> = (0..datasets.len()).collect();
    let groups: Vec<String> = bar_rows
        .iter()
        .map(|&di| datasets[di].name.clone())
        .collect();
    let bars: Vec<Bars> = methods
        .iter()
        .enumerate()
        .map(|(mi, m)| Bars {
            label: m.label.clone(),
            values: bar_rows
                .iter()
                .map(|&di| {
                    let c = &cells[&(mi, di)];
                    (c.voc, c.ci_lower, c.ci_upper)
                })
                .collect(),
        })
        .collect();
    bar_chart(
        &args.out.join("plots/voc.png"),
        &format!(
            "VOC per dataset (vita {version}, {:.0} % CI)",
            boot.confidence * 100.0
        ),
        &groups,
        &bars,
    )?;
    plots.push("plots/voc.png".to_string());

    let mut doc = header_json;
    doc["tables"] = serde_json::json!(tables.written);
    doc["plots"] = serde_json::json!(plots);
    let mut bytes = serde_json::to_vec_pretty(&doc)?;
    bytes.push(b'\n');
    tables.write("eval.json", &bytes)?;
    tables.write("tables.md", report.as_bytes())?;
    eprintln!(
        "{}: {} files of tables, {} plots (the markdown with CIs in tables.md)",
        args.out.display(),
        tables.written.len() - 1,
        plots.len()
    );
    print_stdout(&terminal)
}
