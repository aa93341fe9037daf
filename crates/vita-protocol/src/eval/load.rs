//! Loading what an evaluation needs: the stores' trajectories grouped by dataset, and the
//! methods with their columns' labels.

use vita_store::Store;

use super::tables::{DatasetRecord, StoreRecord};
use super::EvalPlan;
use crate::selection::{check_one_split, SplitCounts};
use vita_core::{log, OnEvent};
use vita_core::{Error, Result};
use vita_core::{Method, MethodOptions};

/// One trajectory to score.
pub(super) struct Trajectory {
    pub(super) id: String,
    pub(super) task: String,
    pub(super) image: Vec<f32>,
    pub(super) text: Vec<f32>,
}

/// A dataset of the stores.
pub(super) struct Dataset {
    pub(super) name: String,
    pub(super) expert: bool,
    pub(super) trajectories: Vec<Trajectory>,
}

impl Dataset {
    /// The report's record of the dataset, with its first `plotted` trajectories.
    pub(super) fn record(&self, plotted: usize) -> DatasetRecord {
        DatasetRecord {
            name: self.name.clone(),
            expert: self.expert,
            trajectories: self.trajectories.len(),
            plotted: self
                .trajectories
                .iter()
                .take(plotted)
                .map(|t| (t.id.clone(), t.task.clone()))
                .collect(),
            ids: self.trajectories.iter().map(|t| t.id.clone()).collect(),
        }
    }
}

/// The datasets of the stores, the stores' encoder hash and their records.
pub(super) struct Loaded {
    /// The tables' data.
    pub(super) datasets: Vec<Dataset>,
    /// The validation data (empty without a validation selection).
    pub(super) validation: Vec<Dataset>,
    pub(super) hash: String,
    pub(super) stores: Vec<StoreRecord>,
}

/// Adds a trajectory to its dataset (made on first sight, in order of appearance).
fn push(datasets: &mut Vec<Dataset>, name: String, expert: bool, t: Trajectory) {
    match datasets.iter_mut().find(|d| d.name == name) {
        Some(d) => {
            // Scripted only when every trajectory is non-expert.
            d.expert |= expert;
            d.trajectories.push(t);
        }
        None => datasets.push(Dataset {
            name,
            expert,
            trajectories: vec![t],
        }),
    }
}

/// The trajectories of the stores, grouped by dataset in order of first appearance: the
/// validation selection's apart, the rest (of `plan.split` and `plan.datasets`) for the
/// tables.
pub(super) fn load_datasets(plan: &EvalPlan, on_event: OnEvent<'_>) -> Result<Loaded> {
    let mut datasets: Vec<Dataset> = Vec::new();
    let mut validation: Vec<Dataset> = Vec::new();
    let (mut test_splits, mut val_splits) = (SplitCounts::default(), SplitCounts::default());
    let mut hash: Option<String> = None;
    let mut records = Vec::new();
    for spec in &plan.stores {
        let dir = &spec.dir;
        let store = Store::open(dir)?;
        let h = &store.meta().encoder_hash;
        if let Some(first) = &hash {
            if first != h {
                let other = plan.stores[0].dir.display();
                return Err(Error::invalid(dir.display(), format!("made with another encoder than {other} (encoder_hash {h} vs {first}); evaluate stores of one encoder together")));
            }
        }
        hash = Some(h.clone());
        let (mut n, mut n_val) = (0, 0);
        // Only the trajectories taken are read (a split of a large store costs its own size).
        let index = store.index()?;
        for (i, entry) in store.entries().iter().enumerate() {
            let dataset = spec.name.clone().unwrap_or_else(|| entry.dataset.clone());
            let split = entry.split.as_deref();
            let read = || -> Result<Trajectory> {
                let f = index.read(i)?;
                // Bad features are the data's fault: named here, not counted as a method that
                // diverged.
                if let Some(problem) = f.embedding_problem() {
                    return Err(crate::training::bad_trajectory(dir, &entry.id, &problem));
                }
                Ok(Trajectory {
                    id: entry.id.clone(),
                    task: entry.task.clone(),
                    image: f.image_embeds,
                    text: f.text_embeds,
                })
            };
            if !plan.validation.is_empty() && plan.validation.matches(&dataset, split) {
                val_splits.add(split);
                n_val += 1;
                push(&mut validation, dataset, entry.expert, read()?);
                continue;
            }
            let of_split = plan.split.as_deref().is_none_or(|s| split == Some(s));
            if !of_split || (!plan.datasets.is_empty() && !plan.datasets.contains(&dataset)) {
                continue;
            }
            n += 1;
            test_splits.add(split);
            push(&mut datasets, dataset, entry.expert, read()?);
        }
        if n + n_val == 0 {
            let of = match (&plan.split, plan.datasets.is_empty()) {
                (None, true) => String::new(),
                (Some(s), true) => format!(" of split {s}"),
                (None, false) => " of the `dataset` names".to_string(),
                (Some(s), false) => format!(" of split {s} and the `dataset` names"),
            };
            log(
                on_event,
                &format!("note: {} contributes no trajectories{of}", dir.display()),
            );
        }
        records.push(StoreRecord {
            dataset: spec.name.clone(),
            encoder_hash: h.clone(),
            encoder_model: store.meta().encoder.model.clone(),
            encoder_weights: store.meta().encoder.weights.clone(),
            store: dir.display().to_string(),
            trajectories: n,
            precision: store.meta().precision(),
        });
    }
    if plan.split.is_none() {
        check_one_split(&test_splits, "split", "to evaluate")?;
    }
    if !plan.validation.is_empty() {
        if validation.is_empty() {
            let (setting, value) = match &plan.validation.split {
                Some(s) => ("val_split", s.clone()),
                None => ("val_dataset", plan.validation.datasets.join(", ")),
            };
            return Err(Error::setting(
                setting,
                value,
                "selects no trajectories of the stores",
            ));
        }
        if plan.validation.split.is_none() {
            check_one_split(&val_splits, "val_split", "to tune on")?;
        }
        if let Some(d) = plan
            .datasets
            .iter()
            .find(|d| plan.validation.datasets.contains(d))
        {
            return Err(Error::setting(
                "val_dataset",
                d,
                "is also a `dataset` of the tables: tune and report on different data",
            ));
        }
    }
    select_datasets(plan, &mut datasets)?;
    let short = datasets
        .iter()
        .chain(&validation)
        .flat_map(|d| &d.trajectories)
        .filter(|t| t.image.len() < 2 * t.text.len().max(1))
        .count();
    if short > 0 {
        log(on_event, &format!("note: {short} trajectories have fewer than 2 frames; VOC is undefined for them and they are left out"));
    }
    Ok(Loaded {
        datasets,
        validation,
        hash: hash.unwrap_or_default(),
        stores: records,
    })
}

/// Checks the plan's dataset names, orders the datasets as listed and applies `scripted` /
/// `expert`.
fn select_datasets(plan: &EvalPlan, datasets: &mut [Dataset]) -> Result<()> {
    for name in &plan.datasets {
        if !datasets.iter().any(|d| &d.name == name) {
            return Err(Error::setting(
                "dataset",
                name,
                "no such dataset in the stores",
            ));
        }
    }
    if datasets.is_empty() {
        return Err(match &plan.split {
            Some(split) => Error::setting(
                "split",
                split,
                "the stores hold no trajectories of this split to evaluate",
            ),
            None => Error::invalid("stores", "they hold no trajectories to evaluate"),
        });
    }
    if !plan.datasets.is_empty() {
        // The order the user listed them in.
        datasets.sort_by_key(|d| plan.datasets.iter().position(|n| n == &d.name));
    }
    if let Some(both) = plan.scripted.iter().find(|n| plan.expert.contains(n)) {
        return Err(Error::setting(
            "scripted",
            both,
            format!("and `expert` {both}: choose one"),
        ));
    }
    for (setting, names, expert) in [
        ("scripted", &plan.scripted, false),
        ("expert", &plan.expert, true),
    ] {
        for name in names {
            match datasets.iter_mut().find(|d| &d.name == name) {
                Some(d) => d.expert = expert,
                None => {
                    return Err(Error::setting(
                        setting,
                        name,
                        "no such dataset in the stores",
                    ))
                }
            }
        }
    }
    Ok(())
}

/// A loaded method and its column's label.
pub(super) struct Column {
    pub(super) label: String,
    pub(super) spec: String,
    pub(super) method: Method,
}

/// Loads the plan's methods with unique labels; each must fit the stores' encoder.
pub(super) fn load_methods(plan: &EvalPlan, hash: &str) -> Result<Vec<Column>> {
    let options = MethodOptions {
        device: plan.device,
        encoder: plan.encoder.clone(),
        vlm_rm: plan.vlm_rm.clone(),
    };
    let mut columns: Vec<Column> = Vec::new();
    for spec in &plan.methods {
        let method = Method::open(&spec.spec, &options).map_err(|e| match e {
            Error::Setting {
                setting: "method", ..
            } => e,
            e => {
                let shown = match &spec.label {
                    Some(label) => format!("{label}={}", spec.spec),
                    None => spec.spec.clone(),
                };
                e.in_setting("method", shown)
            }
        })?;
        let base = spec
            .label
            .clone()
            .unwrap_or_else(|| method.kind().name().to_string());
        let mut label = base.clone();
        let mut n = 2;
        while columns.iter().any(|m| m.label == label) {
            label = format!("{base}-{n}");
            n += 1;
        }
        method
            .check_encoder(hash)
            .map_err(|e| e.context(format!("method {label}")))?;
        columns.push(Column {
            label,
            spec: spec.spec.clone(),
            method,
        });
    }
    Ok(columns)
}
