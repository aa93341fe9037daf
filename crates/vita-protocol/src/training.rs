//! Training runs: meta-train VITA, or train a learned baseline on the same windows, from
//! feature stores into a checkpoint folder, with validation VOC after every epoch, a
//! checkpoint after every epoch, and `resume` that continues a crashed run bit-identically.

use std::borrow::Cow;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::{Device, Kind};
use vita_artifacts::TrainingData;
use vita_baselines::learned::{
    load_learned, read_learned_meta, save_learned, LearnedConfig, LearnedMeta, LearnedMethod,
    LearnedModel,
};
use vita_sampling::SamplerKind;
use vita_store::{FeatureIndex, Store};
use vita_ttt::{
    load_checkpoint, load_optimizer, read_checkpoint_meta, save_checkpoint, AdamW, Batching,
    CheckpointMeta, HeadConfig, InnerConfig, Mode, Objective, Sequence, StepReport, TrainConfig,
    Trajectories, ValueHead,
};

use crate::selection::{check_one_split, Selection, SplitCounts};
use vita_core::MethodKind;
use vita_core::{io, Error, Result};
use vita_core::{log, Event, OnEvent};

/// The `--config` file of `vita train`: any part may be left out.
///
/// `inner.window`, the window of TTT-EX (`window` mode), defaults to the training window
/// `train.sampler.window_len` (the paper: "matching the window size used during
/// meta-training"); a file that sets it keeps its value. A [`TrainingConfig`] built in Rust
/// sets both itself (the defaults agree: 8).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(from = "TrainingConfigFile")]
pub struct TrainingConfig {
    /// VITA's widths (`embed_dim` is set from the stores).
    pub head: HeadConfig,
    /// The outer loop: epochs, lr, batch, sampler, seed, inner settings of training.
    pub train: TrainConfig,
    /// Test-time settings recorded in the checkpoint as its scoring defaults.
    pub inner: InnerConfig,
    /// Widths of CLIP-FT and CLIP-GRU.
    pub baseline: LearnedConfig,
    /// Seed of the initialization (default: `train.seed`).
    pub init_seed: Option<u64>,
}

/// [`TrainingConfig`] as written in a file, where `inner.window` may be left out.
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct TrainingConfigFile {
    head: HeadConfig,
    train: TrainConfig,
    inner: InnerFile,
    baseline: LearnedConfig,
    init_seed: Option<u64>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct InnerFile {
    lr: Option<f64>,
    steps: Option<usize>,
    window: Option<usize>,
}

impl From<TrainingConfigFile> for TrainingConfig {
    fn from(f: TrainingConfigFile) -> TrainingConfig {
        let d = InnerConfig::default();
        TrainingConfig {
            inner: InnerConfig {
                lr: f.inner.lr.unwrap_or(d.lr),
                steps: f.inner.steps.unwrap_or(d.steps),
                window: f.inner.window.unwrap_or(f.train.sampler.window_len),
            },
            head: f.head,
            train: f.train,
            baseline: f.baseline,
            init_seed: f.init_seed,
        }
    }
}

impl TrainingConfig {
    /// Applies the command line's overrides: `epochs`, `seed` (of training and of the
    /// initialization) and the window sampler.
    pub fn with_overrides(
        mut self,
        epochs: Option<usize>,
        seed: Option<u64>,
        sampler: Option<SamplerKind>,
    ) -> Self {
        if let Some(e) = epochs {
            self.train.epochs = e;
        }
        if let Some(s) = seed {
            self.train.seed = s;
            self.init_seed = Some(s);
        }
        if let Some(k) = sampler {
            self.train.sampler.kind = k;
        }
        self
    }
}

/// One training run.
#[derive(Debug, Clone)]
pub struct TrainPlan {
    /// What to train: `vita`, `clip-ft` (10× the optimizer steps) or `clip-gru`.
    pub method: MethodKind,
    /// The stores whose expert trajectories are the training data.
    pub stores: Vec<PathBuf>,
    /// Which of their trajectories: the training split and/or datasets. Stores whose
    /// trajectories carry more than one split need the split named.
    pub data: Selection,
    /// The checkpoint folder.
    pub out: PathBuf,
    /// The resolved settings.
    pub config: TrainingConfig,
    /// A store whose expert trajectories give the validation VOC after every epoch (with
    /// `val`, only those it selects).
    pub val_store: Option<PathBuf>,
    /// The validation trajectories: of `val_store`, or without one of the training stores
    /// (then it must name a split or datasets). Empty and no `val_store`: no validation.
    pub val: Selection,
    /// Continue the run in `out` from its last completed epoch.
    pub resume: bool,
    /// Where to train.
    pub device: Device,
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    /// Epochs of the run.
    pub epochs: usize,
    /// Optimizer steps per epoch (CLIP-FT: 10× VITA's).
    pub steps_per_epoch: usize,
    /// The epoch the run started from (0 unless resumed).
    pub start_epoch: usize,
    /// Training trajectories.
    pub trajectories: usize,
    /// Validation VOC after each epoch trained now (with validation data).
    pub val_voc: Vec<f64>,
    /// The same with every validation trajectory played backwards: about `-val_voc` for a
    /// value read from the frames, about `val_voc` for one that follows elapsed time.
    pub val_voc_reversed: Vec<f64>,
}

/// The expert trajectories of feature stores that a selection takes, read from the shards
/// when a training step asks for them ([`vita_ttt::Trajectories`]): it holds each store's
/// [`FeatureIndex`] (a few dozen bytes a trajectory), not the features, so training on a
/// store larger than memory needs memory for a batch. A trajectory's values are checked as
/// they are read: a NaN or an infinity stops training with an error naming the trajectory.
#[derive(Debug, Clone)]
pub struct StoreTrajectories {
    stores: Vec<(PathBuf, FeatureIndex)>,
    /// `(store, position in its manifest, id)` of each trajectory taken, in store and
    /// manifest order.
    taken: Vec<(u32, u32, String)>,
}

impl StoreTrajectories {
    fn read(&self, i: usize) -> Result<vita_store::TrajectoryFeatures> {
        let (k, at, id) = &self.taken[i];
        let (dir, index) = &self.stores[*k as usize];
        let f = index.read(*at as usize)?;
        check_embeddings(dir, id, &f.image_embeds, &f.text_embeds)?;
        Ok(f)
    }

    /// Every trajectory, read into memory in order.
    pub fn load(&self) -> Result<Vec<Sequence>> {
        (0..self.taken.len())
            .map(|i| {
                let f = self.read(i)?;
                Ok(Sequence::from_embeddings(&f.image_embeds, &f.text_embeds))
            })
            .collect()
    }
}

impl vita_ttt::Trajectories for StoreTrajectories {
    fn len(&self) -> usize {
        self.taken.len()
    }

    fn frames(&self, i: usize) -> usize {
        let (k, at, _) = &self.taken[i];
        self.stores[*k as usize].1.frames(*at as usize)
    }

    fn get(&self, i: usize) -> vita_ttt::Result<Cow<'_, Sequence>> {
        let f = self
            .read(i)
            .map_err(|e| vita_ttt::Error::Data(Box::new(e)))?;
        Ok(Cow::Owned(Sequence::from_embeddings(
            &f.image_embeds,
            &f.text_embeds,
        )))
    }

    fn push_row(&self, i: usize, t: usize, out: &mut Vec<f32>) -> vita_ttt::Result<()> {
        let (k, at, id) = &self.taken[i];
        let (dir, index) = &self.stores[*k as usize];
        let read = || -> Result<(Vec<f32>, Vec<f32>)> {
            let (image, text) = index.read_frame(*at as usize, t)?;
            // One frame's row: named by its frame index in the trajectory.
            let problem = vita_store::embedding_problem(&text)
                .map(|p| format!("text_embeds {p}"))
                .or_else(|| {
                    vita_store::embedding_problem(&image)
                        .map(|p| format!("image_embeds row {t} {p}"))
                });
            match problem {
                Some(problem) => Err(bad_trajectory(dir, id, &problem)),
                None => Ok((image, text)),
            }
        };
        let (image, text) = read().map_err(|e| vita_ttt::Error::Data(Box::new(e)))?;
        out.extend_from_slice(&image);
        out.extend_from_slice(&text);
        Ok(())
    }
}

/// Refuses a trajectory `id` of the store `dir` whose features break the rule of every
/// embedding (finite, unit rows: [`vita_store::features_problem`]).
fn check_embeddings(dir: &Path, id: &str, image: &[f32], text: &[f32]) -> Result<()> {
    match vita_store::features_problem(image, text) {
        None => Ok(()),
        Some(problem) => Err(bad_trajectory(dir, id, &problem)),
    }
}

/// The error for a trajectory `id` of the store `dir` whose features have `problem`: the
/// data's fault, named, with what to do (not counted as a method that diverged).
pub(crate) fn bad_trajectory(dir: &Path, id: &str, problem: &str) -> Error {
    Error::invalid(
        dir.display(),
        format!(
            "trajectory '{id}': {problem}; re-encode it (or leave it out with `dataset` / `split`)"
        ),
    )
}

/// Expert trajectories of `stores` that `selection` takes, as joint sequences in memory,
/// their embedding width and the record of where they came from ([`select_trajectories`],
/// read whole).
pub fn load_sequences(
    stores: &[PathBuf],
    selection: &Selection,
    setting: &'static str,
) -> Result<(Vec<Sequence>, usize, Vec<TrainingData>)> {
    let (taken, dim, record) = select_trajectories(stores, selection, setting)?;
    Ok((taken.load()?, dim, record))
}

/// Expert trajectories of `stores` that `selection` takes, to be read on demand, their
/// embedding width and the record of where they came from. `setting` names the flag of the
/// split (`split`, `val_split`) in errors; trajectories of several splits with none named are
/// an error, and so are training trajectories (`setting` = `split`) a store cut at its
/// `--max-frames` (their labels would be wrong: the cut frame would get progress 1).
pub fn select_trajectories(
    stores: &[PathBuf],
    selection: &Selection,
    setting: &'static str,
) -> Result<(StoreTrajectories, usize, Vec<TrainingData>)> {
    let mut out = StoreTrajectories {
        stores: Vec::new(),
        taken: Vec::new(),
    };
    let mut record = Vec::new();
    let mut splits = SplitCounts::default();
    let mut first: Option<FirstStore<'_>> = None;
    for dir in stores {
        let store = Store::open(dir)?;
        let this = FirstStore {
            dir,
            hash: store.meta().encoder_hash.clone(),
            precision: store.meta().precision(),
            dim: store.meta().embed_dim,
        };
        match &first {
            Some(first) => first.check(&this)?,
            None => first = Some(this),
        }
        let taken = expert_entries(&store, dir, selection, setting)?;
        let k = out.stores.len() as u32;
        for (at, entry) in &taken {
            splits.add(entry.split.as_deref());
            out.taken.push((k, *at as u32, entry.id.clone()));
        }
        out.stores.push((dir.clone(), store.index()?));
        // The absolute path, so that a resumed run matches from any working folder.
        let shown = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.clone());
        record.push(TrainingData {
            datasets: selection.datasets.clone(),
            encoder_hash: store.meta().encoder_hash.clone(),
            encoder_model: store.meta().encoder.model.clone(),
            precision: store.meta().precision(),
            split: selection.split.clone(),
            store: shown.display().to_string(),
            trajectories: taken.len(),
        });
    }
    if selection.split.is_none() {
        let purpose = match setting {
            "split" => "to train on",
            _ => "to validate on",
        };
        check_one_split(&splits, setting, purpose)?;
    }
    Ok((out, first.map_or(0, |f| f.dim), record))
}

/// What every store of one training run must share with the first: the encoder, the
/// precision and the embedding width.
struct FirstStore<'a> {
    dir: &'a PathBuf,
    hash: String,
    precision: vita_store::Precision,
    dim: usize,
}

impl FirstStore<'_> {
    /// An error naming `other`'s folder when it differs from this first store.
    fn check(&self, other: &FirstStore<'_>) -> Result<()> {
        let (dir, hash, h) = (other.dir, &other.hash, &self.hash);
        if h != hash {
            return Err(Error::invalid(
                dir.display(),
                format!(
                    "encoded with another encoder (encoder_hash {}…) than {} ({}…); a model \
                     trained on both could score neither: train on stores of one encoder",
                    &hash[..hash.len().min(12)],
                    self.dir.display(),
                    &h[..h.len().min(12)]
                ),
            ));
        }
        let (p, q) = (other.precision, self.precision);
        if q != p {
            return Err(Error::invalid(
                dir.display(),
                format!(
                    "encoded with `precision` {p}, {} with `precision` {q}: train on \
                     features of one precision",
                    self.dir.display()
                ),
            ));
        }
        if other.dim != self.dim {
            return Err(Error::invalid(
                dir.display(),
                format!(
                    "embeddings are {} wide, the other stores' {}",
                    other.dim, self.dim
                ),
            ));
        }
        Ok(())
    }
}

/// The expert trajectories of `store` that `selection` takes, with their manifest positions;
/// for training (`setting` "split"), none that `--max-frames` may have cut short.
fn expert_entries<'s>(
    store: &'s Store,
    dir: &Path,
    selection: &Selection,
    setting: &str,
) -> Result<Vec<(usize, &'s vita_store::ManifestEntry)>> {
    // Cut trajectories have wrong labels; validation VOC uses none.
    let limit = store
        .meta()
        .source
        .max_frames
        .filter(|_| setting == "split");
    let taken: Vec<(usize, &vita_store::ManifestEntry)> = store
        .entries()
        .iter()
        .enumerate()
        .filter(|(_, e)| e.expert && selection.matches_entry(e))
        .collect();
    if let Some(max) = limit {
        let cut = taken.iter().filter(|(_, e)| e.frames >= max).count();
        if cut > 0 {
            return Err(Error::invalid(dir.display(), format!(
                "encoded with `max_frames` {max}, and {cut} of the trajectories to train on have {max} frames: they may have been cut short, and progress labels t/T would give the cut frame 1; encode the training data without `max_frames` (or with a larger one)"
            )));
        }
    }
    Ok(taken)
}

/// How many expert trajectories of `stores` both selections take.
fn overlap(stores: &[PathBuf], a: &Selection, b: &Selection) -> Result<usize> {
    let mut n = 0;
    for dir in stores {
        let store = Store::open(dir)?;
        n += store
            .entries()
            .iter()
            .filter(|e| e.expert && a.matches_entry(e) && b.matches_entry(e))
            .count();
    }
    Ok(n)
}

/// Mean VOC of `score` (one trajectory's values) over `val`.
pub fn validation_voc(
    val: &[Sequence],
    score: impl FnMut(&Sequence) -> vita_ttt::Result<Vec<f64>>,
) -> Result<f64> {
    Ok(validation_stats(val, score)?.0)
}

/// [`validation_voc`] and the mean spread of the values over a trajectory (max − min): a
/// spread near 0 is a near-constant head, whose VOC says little.
fn validation_stats(
    val: &[Sequence],
    mut score: impl FnMut(&Sequence) -> vita_ttt::Result<Vec<f64>>,
) -> Result<(f64, f64)> {
    let (mut total, mut spread) = (0.0, 0.0);
    for (i, s) in val.iter().enumerate() {
        let values = score(s)?;
        total += vita_metrics::voc_spearman(&format!("validation trajectory {i}"), &values)?;
        let (lo, hi) = values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        spread += hi - lo;
    }
    let n = val.len().max(1) as f64;
    Ok((total / n, spread / n))
}

/// Below this mean spread of validation values over a trajectory, training warns that the
/// head is near-constant.
const FLAT_SPREAD: f64 = 0.02;

/// The training data of a plan, checked: sequences, width, provenance and the validation set.
struct Data {
    sequences: StoreTrajectories,
    dim: usize,
    record: Vec<TrainingData>,
    val: Option<Vec<Sequence>>,
}

fn load_data(plan: &TrainPlan) -> Result<Data> {
    let (sequences, dim, record) = select_trajectories(&plan.stores, &plan.data, "split")?;
    if sequences.is_empty() {
        return Err(nothing_to_train_on(&plan.data));
    }
    // The flag errors about the validation data name: the filter when there is one.
    let (setting, shown) = match (
        &plan.val.split,
        plan.val.datasets.is_empty(),
        &plan.val_store,
    ) {
        (Some(split), _, _) => ("val_split", split.clone()),
        (None, false, _) => ("val_dataset", plan.val.datasets.join(", ")),
        (None, true, Some(dir)) => ("val_store", dir.display().to_string()),
        (None, true, None) => {
            return Ok(Data {
                sequences,
                dim,
                record,
                val: None,
            })
        }
    };
    let dirs = match &plan.val_store {
        Some(dir) => std::slice::from_ref(dir),
        None => &plan.stores[..],
    };
    if plan.val_store.is_none() {
        let both = overlap(&plan.stores, &plan.data, &plan.val)?;
        if both > 0 {
            return Err(Error::setting(
                setting,
                shown,
                format!("selects {both} of the training trajectories too; validate on another split or other datasets"),
            ));
        }
    }
    let (val, val_dim, val_record) = load_sequences(dirs, &plan.val, "val_split")?;
    if val.is_empty() {
        return Err(Error::setting(
            setting,
            shown,
            "no expert trajectories to validate on",
        ));
    }
    check_like_training((setting, &shown), (val_dim, &val_record), (dim, &record))?;
    Ok(Data {
        sequences,
        dim,
        record,
        val: Some(val),
    })
}

/// The error of a training selection that takes no expert trajectory, naming its filter.
fn nothing_to_train_on(data: &Selection) -> Error {
    match (&data.split, data.datasets.is_empty()) {
        (None, true) => Error::invalid("stores", "they hold no expert trajectories to train on"),
        (Some(split), _) => Error::setting(
            "split",
            split,
            "the stores hold no expert trajectories of this split (of the `dataset` names)",
        ),
        (None, false) => Error::setting(
            "dataset",
            data.datasets.join(", "),
            "the stores hold no expert trajectories of it",
        ),
    }
}

/// Refuses validation data of another width, encoder or precision than the training data
/// (`setting` and `shown` name the flag that chose it).
fn check_like_training(
    (setting, shown): (&'static str, &str),
    (val_dim, val_record): (usize, &[TrainingData]),
    (dim, record): (usize, &[TrainingData]),
) -> Result<()> {
    if val_dim != dim {
        return Err(Error::setting(setting, shown, format!("embeddings are {val_dim} wide, the training stores' {dim}; validate on features of the same encoder")));
    }
    let (v, t) = (&val_record[0].encoder_hash, &record[0].encoder_hash);
    if v != t {
        return Err(Error::setting(
            setting,
            shown,
            format!("made with another encoder than the training stores (encoder_hash {v} vs {t})"),
        ));
    }
    let (v, t) = (val_record[0].precision, record[0].precision);
    if v != t {
        return Err(Error::setting(
            setting,
            shown,
            format!("encoded with `precision` {v}, the training stores with `precision` {t}; validate on features of the same precision"),
        ));
    }
    Ok(())
}

/// Validation VOC on `val` and on the same trajectories `reversed`, and the mean spread of
/// the values over a trajectory; an error as the training loop reports one.
fn validate(
    val: &[Sequence],
    reversed: &[Sequence],
    score: impl Fn(&Sequence) -> vita_ttt::Result<Vec<f64>>,
) -> vita_ttt::Result<(f64, f64, f64)> {
    let as_config = |e: Error| vita_ttt::Error::InvalidConfig {
        field: "val_store",
        reason: vita_core::error_chain(&e),
    };
    let (voc, spread) = validation_stats(val, &score).map_err(as_config)?;
    let back = validation_voc(reversed, &score).map_err(as_config)?;
    Ok((voc, back, spread))
}

/// The notes of the last epoch's validation (the value follows elapsed time, the head is
/// near-constant): each is said when its reading changes, not again every epoch.
#[derive(Default)]
struct EpochNotes {
    time: bool,
    flat: bool,
}

impl EpochNotes {
    /// The validation line of `epoch` (0-based), with the notes whose reading changed.
    fn message(&mut self, epoch: usize, voc: f64, back: f64, spread: f64) -> String {
        let mut message = format!(
            "epoch {}: validation VOC {voc:.4} (the same videos reversed: {back:.4})",
            epoch + 1
        );
        let (time, flat) = (counts_time(voc, back), spread < FLAT_SPREAD);
        match (self.time, time) {
            (false, true) => message.push_str("; note: reversed videos score about as high as forward ones, so the value follows elapsed time, not the frames (train longer or at a higher lr; said again only when that changes)"),
            (true, false) => message.push_str("; reversed videos now score lower than forward ones: the value no longer follows elapsed time alone"),
            _ => {}
        }
        match (self.flat, flat) {
            (false, true) => message.push_str(&format!("; note: the values vary by only {spread:.4} over a validation trajectory on average: the head is still near-constant (train longer or at a higher lr)")),
            (true, false) => message.push_str(&format!("; the values now vary by {spread:.4} over a validation trajectory: no longer near-constant")),
            _ => {}
        }
        (self.time, self.flat) = (time, flat);
        message
    }
}

/// Runs `plan`: trains, writes a checkpoint into `plan.out` after every epoch (and
/// `train_log.jsonl`), and reports progress, validation VOC and a summary through
/// `on_event`.
pub fn run_training(plan: &TrainPlan, on_event: &mut dyn FnMut(Event<'_>)) -> Result<TrainSummary> {
    vita_core::require_device(plan.device)?;
    let mut run = plan.config.clone();
    let data = load_data(plan)?;
    run.head.embed_dim = data.dim;
    run.baseline.embed_dim = data.dim;
    run.train.validate().map_err(|e| {
        let field = match &e {
            vita_ttt::Error::InvalidConfig { field, .. } => *field,
            _ => "?",
        };
        Error::invalid(
            "training settings",
            format!("{e} (field train.{field} of `config`, or the flag that sets it)"),
        )
    })?;
    run.inner.validate()?;
    if let Some(note) = window_len_note(&run.train.sampler, &data.sequences) {
        log(on_event, &note);
    }
    let out = &plan.out;
    // Held to the end: a second `vita train` into this folder is refused at once.
    let _lock = vita_artifacts::FolderLock::acquire(out)?;
    if out.join("config.json").is_file() && !plan.resume {
        return Err(Error::invalid(
            out.display(),
            "already holds a checkpoint; pass `resume` to continue it or choose another `out`",
        ));
    }
    let start = Start {
        resuming: plan.resume && out.join("config.json").is_file(),
        init_seed: run.init_seed.unwrap_or(run.train.seed),
    };
    match plan.method {
        MethodKind::Vita => train_vita(plan, &run, &data, start, on_event),
        kind => {
            let method = kind.learned().ok_or_else(|| {
                Error::setting(
                    "method",
                    kind,
                    "is training-free: there is nothing to train",
                )
            })?;
            train_learned(plan, method, &run, &data, start, on_event)
        }
    }
}

/// The note for a training window longer than every training trajectory: each window is
/// then a whole trajectory (what `--sampler full` does), so meta-training is the same as with
/// a window of the longest trajectory's length, while the checkpoint records the setting (and
/// TTT-EX at test time uses it).
fn window_len_note(
    sampler: &vita_sampling::SamplerConfig,
    train: &impl Trajectories,
) -> Option<String> {
    let longest = (0..train.len()).map(|i| train.frames(i)).max().unwrap_or(0);
    (sampler.kind != SamplerKind::Full && longest > 0 && sampler.window_len > longest).then(|| {
        format!(
            "note: train.sampler.window_len {} is longer than every training trajectory (the \
             longest has {longest} frames): every window is a whole trajectory, as with \
             `sampler` full, so training is what window_len {longest} gives; the checkpoint \
             records {} as its TTT-EX window (`mode` window), so set window_len to at most \
             {longest} unless that is meant",
            sampler.window_len, sampler.window_len
        )
    })
}

/// How a run starts: from a checkpoint to resume, or from an initialization seed.
#[derive(Clone, Copy)]
struct Start {
    resuming: bool,
    init_seed: u64,
}

/// Meta-trains the VITA head.
fn train_vita(
    plan: &TrainPlan,
    run: &TrainingConfig,
    data: &Data,
    start: Start,
    on_event: OnEvent<'_>,
) -> Result<TrainSummary> {
    let (out, device) = (&plan.out, plan.device);
    let meta = |epochs_done| CheckpointMeta {
        vita_version: env!("CARGO_PKG_VERSION").to_string(),
        method: vita_artifacts::method_names::VITA.to_string(),
        head: run.head,
        train: run.train,
        inner: run.inner,
        init_seed: start.init_seed,
        epochs_done,
        data: data.record.clone(),
    };
    let mut optimizer = AdamW::new(run.train.weight_decay);
    let (head, first) = if start.resuming {
        let found = read_checkpoint_meta(out)?;
        mismatch(out, &found, &meta(found.epochs_done))?;
        load_optimizer(out, &mut optimizer, device)?;
        (
            load_checkpoint(out, device, Kind::Float)?.0,
            found.epochs_done,
        )
    } else {
        (
            ValueHead::new(run.head, device, Kind::Float, start.init_seed)?,
            0,
        )
    };
    let inner = run.inner;
    let fit = Fit {
        out,
        sequences: &data.sequences,
        config: &run.train,
        batching: Batching::Windows,
        start: first,
        val: data.val.as_deref(),
    };
    fit.run(
        &head,
        optimizer,
        |h: &ValueHead, s| h.score_sequence(s, Mode::Vita, &inner),
        |epoch, h, opt| save_checkpoint(out, h, opt, &meta(epoch + 1)),
        on_event,
    )
}

/// Trains CLIP-FT (supervised regression on shuffled frames, 10× VITA's steps) or CLIP-GRU
/// (on the sampler's windows, as VITA).
fn train_learned(
    plan: &TrainPlan,
    method: LearnedMethod,
    run: &TrainingConfig,
    data: &Data,
    start: Start,
    on_event: OnEvent<'_>,
) -> Result<TrainSummary> {
    let (out, device) = (&plan.out, plan.device);
    let train = run.train;
    let batching = method.batching();
    let meta = |epochs_done| LearnedMeta {
        vita_version: env!("CARGO_PKG_VERSION").to_string(),
        method,
        model: run.baseline,
        train,
        batching,
        init_seed: start.init_seed,
        epochs_done,
        data: data.record.clone(),
    };
    let mut optimizer = AdamW::new(train.weight_decay);
    let (model, first) = if start.resuming {
        let found = read_learned_meta(out)?;
        mismatch(out, &found, &meta(found.epochs_done))?;
        load_optimizer(out, &mut optimizer, device)?;
        (load_learned(out, device, Kind::Float)?.0, found.epochs_done)
    } else {
        (
            LearnedModel::new(method, run.baseline, device, Kind::Float, start.init_seed)?,
            0,
        )
    };
    let fit = Fit {
        out,
        sequences: &data.sequences,
        config: &train,
        batching,
        start: first,
        val: data.val.as_deref(),
    };
    fit.run(
        &model,
        optimizer,
        |m: &LearnedModel, s| m.score_sequence(s),
        |epoch, m, opt| save_learned(out, m, opt, &meta(epoch + 1)),
        on_event,
    )
}

/// The training loop of one run with its log, validation and checkpoints, for any method.
struct Fit<'a> {
    out: &'a Path,
    sequences: &'a StoreTrajectories,
    config: &'a TrainConfig,
    batching: Batching,
    start: usize,
    val: Option<&'a [Sequence]>,
}

impl Fit<'_> {
    fn run<M: Objective>(
        &self,
        model: &M,
        mut optimizer: AdamW,
        score: impl Fn(&M, &Sequence) -> vita_ttt::Result<Vec<f64>>,
        mut save: impl FnMut(usize, &M, &AdamW) -> vita_ttt::Result<()>,
        on_event: OnEvent<'_>,
    ) -> Result<TrainSummary> {
        let (out, config, start) = (self.out, self.config, self.start);
        let mut summary = self.summary();
        if self.announce(on_event) {
            return Ok(summary);
        }
        let (log_path, mut steps_log, mut epochs_log) = self.open_log()?;
        let per_epoch = self.batching.steps_per_epoch(self.sequences.len(), config);
        log(on_event, &self.plan_line(per_epoch));
        on_event(Event::Begin {
            total: (per_epoch * (config.epochs - start)) as u64,
            unit: "steps",
        });
        let mut log_err = None;
        // on_step and on_epoch both report; they take turns with `on_event`.
        let on_event = std::cell::RefCell::new(on_event);
        let on_step = |r: &StepReport| {
            if let Err(e) = writeln!(steps_log, "{}", step_line(r)) {
                log_err.get_or_insert(e);
            }
            let message = format!("epoch {} loss {:.4}", r.epoch + 1, r.loss);
            (on_event.borrow_mut())(Event::Advance {
                n: 1,
                message: &message,
            });
        };
        let reversed_val: Vec<Sequence> =
            self.val.unwrap_or_default().iter().map(reversed).collect();
        let mut notes = EpochNotes::default();
        let on_epoch = |epoch: usize, m: &M, opt: &AdamW| {
            let mut line = serde_json::json!({"epoch_done": epoch + 1});
            if let Some(val) = self.val {
                let (voc, back, spread) = validate(val, &reversed_val, |s| score(m, s))?;
                let message = notes.message(epoch, voc, back, spread);
                line["val_value_spread"] = serde_json::json!(spread);
                log(*on_event.borrow_mut(), &message);
                line["val_voc"] = serde_json::json!(voc);
                line["val_voc_reversed"] = serde_json::json!(back);
                summary.val_voc.push(voc);
                summary.val_voc_reversed.push(back);
            }
            let _ = writeln!(epochs_log, "{line}");
            save(epoch, m, opt)
        };
        vita_ttt::train_with(
            model,
            &mut optimizer,
            self.sequences,
            config,
            self.batching,
            start,
            on_step,
            on_epoch,
        )?;
        let on_event = on_event.into_inner();
        on_event(Event::End);
        if let Some(e) = log_err {
            return Err(Error::Io {
                path: log_path,
                source: e,
            });
        }
        log(
            on_event,
            &format!(
                "{}: trained {} epochs on {} trajectories",
                out.display(),
                config.epochs,
                self.sequences.len()
            ),
        );
        Ok(summary)
    }

    /// The line that says how many steps the run takes (and that too few leave the head
    /// near its initialization).
    fn plan_line(&self, per_epoch: usize) -> String {
        let epochs = self.config.epochs;
        let total = per_epoch * epochs;
        let mut line = format!(
            "{} trajectories: {epochs} epochs × {per_epoch} optimizer steps = {total} steps",
            self.sequences.len(),
        );
        if total < FEW_STEPS {
            line.push_str(&format!("; note: only {total} optimizer steps: the head will stay near its initialization, and a near-constant head's VOC follows elapsed time (more epochs, more data or a higher lr)"));
        }
        line
    }

    /// What the run does, before any validation.
    fn summary(&self) -> TrainSummary {
        TrainSummary {
            epochs: self.config.epochs,
            steps_per_epoch: self
                .batching
                .steps_per_epoch(self.sequences.len(), self.config),
            start_epoch: self.start,
            trajectories: self.sequences.len(),
            val_voc: Vec::new(),
            val_voc_reversed: Vec::new(),
        }
    }

    /// Says whether the run is done already, or from which epoch it resumes; true when
    /// there is nothing left to train.
    fn announce(&self, on_event: OnEvent<'_>) -> bool {
        let (out, epochs) = (self.out.display(), self.config.epochs);
        if self.start >= epochs {
            log(on_event, &format!("{out}: all {epochs} epochs are done"));
            return true;
        }
        if self.start > 0 {
            log(
                on_event,
                &format!("resuming {out} after epoch {}", self.start),
            );
        }
        false
    }

    /// Opens `train_log.jsonl` for appending, twice: for the steps and for the epochs. A
    /// resumed run first drops the lines of epochs its checkpoint does not hold (those of an
    /// epoch that was killed half-way), so every step is logged once.
    fn open_log(&self) -> Result<(PathBuf, std::fs::File, std::fs::File)> {
        std::fs::create_dir_all(self.out).map_err(io(self.out))?;
        let path = self.out.join("train_log.jsonl");
        if path.is_file() {
            let text = std::fs::read_to_string(&path).map_err(io(&path))?;
            let start = self.start as u64;
            let kept = |line: &str| match serde_json::from_str::<serde_json::Value>(line) {
                Ok(v) => match (v["epoch"].as_u64(), v["epoch_done"].as_u64()) {
                    (Some(e), _) => e < start,
                    (None, Some(done)) => done <= start,
                    (None, None) => true,
                },
                // A line cut by the kill.
                Err(_) => false,
            };
            let keep: String = text
                .lines()
                .filter(|l| kept(l))
                .map(|l| format!("{l}\n"))
                .collect();
            if keep.len() != text.len() {
                vita_artifacts::write_atomic(&path, keep.as_bytes())?;
            }
        }
        let open = || {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(io(&path))
        };
        let (steps, epochs) = (open()?, open()?);
        Ok((path, steps, epochs))
    }
}

/// `s` played backwards.
fn reversed(s: &Sequence) -> Sequence {
    let w = s.width();
    let mut joint = Vec::with_capacity(s.joint.len());
    for t in (0..s.frames).rev() {
        joint.extend_from_slice(&s.joint[t * w..(t + 1) * w]);
    }
    Sequence {
        joint,
        frames: s.frames,
    }
}

/// Whether validation VOCs forward and reversed say the value follows elapsed time: the
/// same sign, the reversed one at least half as large (a value read from the frames flips
/// its sign when time runs backwards; a drift up or down does not).
/// Fewer optimizer steps than this in a whole run earn a note.
const FEW_STEPS: usize = 100;

fn counts_time(forward: f64, reversed: f64) -> bool {
    forward * reversed > 0.0 && reversed.abs() >= 0.5 * forward.abs()
}

/// One step's line of `train_log.jsonl`.
fn step_line(r: &StepReport) -> serde_json::Value {
    serde_json::json!({"epoch": r.epoch, "step": r.step, "loss": r.loss, "pred": r.pred,
                       "self": r.self_loss, "lr": r.lr, "windows": r.windows})
}

/// `resume` continues a run only with the settings and data it was started with; the error
/// names the fields of config.json that differ.
fn mismatch<T: Serialize>(out: &Path, found: &T, want: &T) -> Result<()> {
    let json = |v: &T| {
        serde_json::to_value(v).map_err(|source| Error::Json {
            path: out.join("config.json"),
            source,
        })
    };
    let (mut f, w) = (json(found)?, json(want)?);
    // Checkpoints of vita 0.1.0 before this check recorded store paths as typed: compare them
    // as the folders they name.
    if let Some(stores) = f.get_mut("data").and_then(|d| d.as_array_mut()) {
        for store in stores {
            if let Some(abs) = store["store"]
                .as_str()
                .and_then(|p| std::fs::canonicalize(p).ok())
            {
                store["store"] = serde_json::json!(abs.display().to_string());
            }
        }
    }
    let differ = differing_fields(&f, &w);
    if differ.is_empty() {
        return Ok(());
    }
    Err(Error::invalid(out.display(), format!(
        "the checkpoint was trained with other settings or data ({} differ in config.json); resume with the same flags and stores, or use another `out`",
        differ.join(", ")
    )))
}

/// The top-level fields (`key`, `key.sub`, `key[i].sub`) where `found` differs from `want`.
fn differing_fields(found: &serde_json::Value, want: &serde_json::Value) -> Vec<String> {
    use serde_json::Value;
    let mut differ = Vec::new();
    let (Some(f), Some(w)) = (found.as_object(), want.as_object()) else {
        return differ;
    };
    for (key, wv) in w {
        match (f.get(key), wv) {
            (Some(Value::Object(fo)), Value::Object(wo)) => {
                differ.extend(
                    wo.iter()
                        .filter(|(k, v)| fo.get(*k) != Some(*v))
                        .map(|(k, _)| format!("{key}.{k}")),
                );
            }
            (Some(Value::Array(fa)), Value::Array(wa)) => {
                if fa.len() != wa.len() {
                    differ.push(format!("{key} ({} entries vs {})", fa.len(), wa.len()));
                }
                for (i, (fe, we)) in fa.iter().zip(wa).enumerate() {
                    for (k, v) in we.as_object().into_iter().flatten() {
                        if fe.get(k) != Some(v) {
                            differ.push(format!("{key}[{i}].{k}"));
                        }
                    }
                }
            }
            (fv, wv) if fv != Some(wv) => differ.push(key.clone()),
            _ => {}
        }
    }
    differ
}
