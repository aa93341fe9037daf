//! Experiments that take several training runs: the sampler ablation (the paper's appendix
//! G, Table 5), which meta-trains VITA with five window samplers and compares how well each
//! tells expert from scripted trajectories (Disc@VOC, BinVOC by another name).

use std::path::PathBuf;

use serde_json::json;
use tch::Device;
use vita_metrics::BootstrapConfig;
use vita_sampling::{SamplerConfig, SamplerKind};

use crate::eval::{evaluate, write_report, EvalPlan, EvalReport, MethodSpec, StoreSpec};
use crate::selection::{check_one_split, Selection, SplitCounts};
use crate::training::{run_training, TrainPlan, TrainingConfig};
use vita_core::MethodKind;
use vita_core::{log, Event};
use vita_core::{Error, Result};

/// One sampler of the ablation: its label (the paper's), kind, `w_tr` and `k`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SamplerVariant {
    /// The column's label, e.g. `Diss (8,8)`.
    pub label: &'static str,
    /// The folder name of its checkpoint, e.g. `diss-8-8`.
    pub name: &'static str,
    /// The sampler.
    pub kind: SamplerKind,
    /// `w_tr`.
    pub window_len: usize,
    /// `k` (unused by `full`).
    pub windows: usize,
}

/// The paper's five samplers (Table 5): FT (8,–), Rand (8,8), Diss (8,4), Diss (4,8), Diss (8,8).
pub const SAMPLER_VARIANTS: [SamplerVariant; 5] = [
    SamplerVariant {
        label: "FT (8,-)",
        name: "ft-8",
        kind: SamplerKind::Full,
        window_len: 8,
        windows: 8,
    },
    SamplerVariant {
        label: "Rand (8,8)",
        name: "rand-8-8",
        kind: SamplerKind::Random,
        window_len: 8,
        windows: 8,
    },
    SamplerVariant {
        label: "Diss (8,4)",
        name: "diss-8-4",
        kind: SamplerKind::Dissimilarity,
        window_len: 8,
        windows: 4,
    },
    SamplerVariant {
        label: "Diss (4,8)",
        name: "diss-4-8",
        kind: SamplerKind::Dissimilarity,
        window_len: 4,
        windows: 8,
    },
    SamplerVariant {
        label: "Diss (8,8)",
        name: "diss-8-8",
        kind: SamplerKind::Dissimilarity,
        window_len: 8,
        windows: 8,
    },
];

/// The sampler ablation: where the data is and how to train and evaluate.
#[derive(Debug, Clone)]
pub struct SamplerExperiment {
    /// The stores: training data (`train`) and the tables' data (`test`).
    pub stores: Vec<PathBuf>,
    /// The training trajectories (their experts).
    pub train: Selection,
    /// The split of the tables' data (expert reference and scripted datasets).
    pub test_split: Option<String>,
    /// The expert dataset the scripted ones are compared with (the paper's `tk_pnp`).
    pub expert_dataset: String,
    /// The folder: `checkpoints/<variant>/` and `eval/`.
    pub out: PathBuf,
    /// The training settings every variant shares (its sampler is set per variant; the TTT-EX
    /// window follows each variant's `w_tr`).
    pub config: TrainingConfig,
    /// The bootstrap of the intervals.
    pub bootstrap: BootstrapConfig,
    /// Where to train and score.
    pub device: Device,
}

/// What [`run_sampler_experiment`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplerReport {
    /// The evaluation of the five checkpoints (methods in [`SAMPLER_VARIANTS`]' order).
    pub eval: EvalReport,
    /// The Disc@VOC table in markdown (also `eval/disc_voc.md`).
    pub markdown: String,
}

/// The training config of one variant: `base` with the variant's sampler, and TTT-EX's
/// window set to its `w_tr`.
pub fn variant_config(base: &TrainingConfig, v: &SamplerVariant) -> TrainingConfig {
    let mut config = base.clone();
    config.train.sampler = SamplerConfig {
        kind: v.kind,
        window_len: v.window_len,
        windows_per_trajectory: v.windows,
        ..base.train.sampler
    };
    config.inner.window = v.window_len;
    config
}

/// Trains the five samplers' checkpoints (each resumed where it stopped), evaluates them on
/// the expert reference and the scripted datasets, and writes the tables into `out/eval`,
/// with the Disc@VOC table as `disc_voc.md` / `.csv` / `.json`.
pub fn run_sampler_experiment(
    plan: &SamplerExperiment,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<SamplerReport> {
    check_data(plan)?;
    let checkpoints = plan.out.join("checkpoints");
    for v in &SAMPLER_VARIANTS {
        log(on_event, &format!("sampler {}: training", v.label));
        let train = TrainPlan {
            method: MethodKind::Vita,
            stores: plan.stores.clone(),
            data: plan.train.clone(),
            out: checkpoints.join(v.name),
            config: variant_config(&plan.config, v),
            val_store: None,
            val: Selection::default(),
            resume: true,
            device: plan.device,
        };
        run_training(&train, on_event)?;
    }
    let methods = SAMPLER_VARIANTS
        .iter()
        .map(|v| MethodSpec {
            label: Some(v.label.to_string()),
            spec: checkpoints.join(v.name).display().to_string(),
        })
        .collect();
    let stores = plan
        .stores
        .iter()
        .map(|d| StoreSpec {
            name: None,
            dir: d.clone(),
        })
        .collect();
    let mut eval = EvalPlan::new(methods, stores);
    eval.split = plan.test_split.clone();
    eval.expert_dataset = Some(plan.expert_dataset.clone());
    eval.ablation = false;
    eval.plot_trajectories = 0;
    eval.bootstrap = plan.bootstrap;
    eval.device = plan.device;
    // The tables' split is this plan's `test_split` (its `split` is the training split).
    let report = evaluate(&eval, on_event).map_err(|e| match e {
        Error::Setting {
            setting: "split",
            value,
            reason,
        } => Error::Setting {
            setting: "test_split",
            value,
            reason,
        },
        e => e,
    })?;
    if report.reference().is_none() {
        return Err(Error::setting(
            "expert_dataset",
            &plan.expert_dataset,
            "the test data holds no scripted dataset to compare it with",
        ));
    }
    let dir = plan.out.join("eval");
    let files = write_report(&report, &dir)?;
    let markdown = disc_voc_table(&report, &dir)?;
    log(on_event, &files.summary(&dir));
    Ok(SamplerReport {
        eval: report,
        markdown,
    })
}

/// Before any training: the test data holds expert trajectories of the reference dataset,
/// none of which is a training trajectory, and non-expert (scripted) trajectories.
fn check_data(plan: &SamplerExperiment) -> Result<()> {
    let test = Selection {
        split: plan.test_split.clone(),
        datasets: Vec::new(),
    };
    let (mut reference, mut scripted, mut trained) = (0, 0, 0);
    let mut splits = SplitCounts::default();
    for dir in &plan.stores {
        let store = vita_store::Store::open(dir)?;
        for e in store.entries().iter().filter(|e| test.matches_entry(e)) {
            splits.add(e.split.as_deref());
            if e.expert && e.dataset == plan.expert_dataset {
                reference += 1;
                trained += usize::from(plan.train.matches_entry(e));
            }
            scripted += usize::from(!e.expert);
        }
    }
    if plan.test_split.is_none() {
        check_one_split(&splits, "test_split", "to evaluate")?;
    }
    let name = &plan.expert_dataset;
    if reference == 0 {
        return Err(Error::setting(
            "expert_dataset",
            name,
            "the test data (`test_split`) holds no expert trajectories of it",
        ));
    }
    if scripted == 0 {
        return Err(Error::setting(
            "expert_dataset",
            name,
            "the test data (`test_split`) holds no scripted trajectories to compare it with",
        ));
    }
    if trained > 0 {
        return Err(Error::setting(
            "test_split",
            plan.test_split.as_deref().unwrap_or(""),
            format!("{trained} of the {reference} trajectories of {name} to compare with are training trajectories too; keep them apart with `split` and `test_split`"),
        ));
    }
    Ok(())
}

/// Writes the Disc@VOC table (a check mark where `VOC(expert) > VOC(scripted)`) into `dir`
/// and returns its markdown.
fn disc_voc_table(report: &EvalReport, dir: &std::path::Path) -> Result<String> {
    let (rows, averages) = report.bin_voc()?;
    let labels: Vec<&str> = report.methods.iter().map(|m| m.label.as_str()).collect();
    let reference = report.expert_dataset.clone().unwrap_or_default();
    let footer = format!(
        "vita {}; each column a VITA checkpoint meta-trained with that sampler (w_tr, k) and otherwise the same settings; expert reference {reference}; VOCs in eval/voc.md, resolved configs in eval/eval.json",
        env!("CARGO_PKG_VERSION")
    );
    let mut md = format!(
        "## Disc@VOC by training sampler (✓ = VOC({reference}) > VOC(scripted))\n\n| dataset | {} |\n|---|{}\n",
        labels.join(" | "),
        "---:|".repeat(labels.len())
    );
    let mut csv = format!("# {footer}\nscripted_dataset,sampler,disc_voc\n");
    let mut per = Vec::new();
    for row in &rows {
        let name = &report.datasets[row.scripted].name;
        let marks: Vec<&str> = row
            .bin_voc
            .iter()
            .map(|&b| if b > 0.5 { "✓" } else { "" })
            .collect();
        md.push_str(&format!("| {name} | {} |\n", marks.join(" | ")));
        for (label, b) in labels.iter().zip(&row.bin_voc) {
            csv.push_str(&format!("{name},\"{label}\",{b}\n"));
            per.push(json!({"scripted_dataset": name, "sampler": label, "disc_voc": b}));
        }
    }
    let avg: Vec<String> = averages.iter().map(|a| format!("{a:.2}")).collect();
    md.push_str(&format!(
        "| **Avg. Disc@VOC** | {} |\n\n{footer}\n",
        avg.join(" | ")
    ));
    for (label, a) in labels.iter().zip(&averages) {
        csv.push_str(&format!("avg,\"{label}\",{a}\n"));
    }
    let doc = json!({
        "vita_version": env!("CARGO_PKG_VERSION"),
        "seed": report.bootstrap.seed,
        "expert_dataset": reference,
        "methods": report.methods,
        "samplers": SAMPLER_VARIANTS.iter().map(|v| json!({
            "label": v.label, "kind": v.kind.to_string(), "window_len": v.window_len, "windows": v.windows,
        })).collect::<Vec<_>>(),
        "results": {"per_dataset": per, "avg_disc_voc": labels.iter().zip(&averages).map(|(l, a)| (l.to_string(), json!(a))).collect::<serde_json::Map<_, _>>()},
    });
    let mut json_bytes = serde_json::to_vec_pretty(&doc).map_err(|source| Error::Json {
        path: dir.join("disc_voc.json"),
        source,
    })?;
    json_bytes.push(b'\n');
    vita_artifacts::write_atomic(&dir.join("disc_voc.md"), md.as_bytes())?;
    vita_artifacts::write_atomic(&dir.join("disc_voc.csv"), csv.as_bytes())?;
    vita_artifacts::write_atomic(&dir.join("disc_voc.json"), &json_bytes)?;
    Ok(md)
}
