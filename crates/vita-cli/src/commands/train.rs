//! `vita train`: meta-trains the VITA value head on feature stores, or trains a learned
//! baseline (CLIP-FT, CLIP-GRU) on the same windows.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};
use vita_baselines::learned::{
    load_learned, read_learned_meta, save_learned, LearnedConfig, LearnedMeta, LearnedMethod,
    LearnedModel,
};
use vita_sampling::SamplerKind;
use vita_store::Store;
use vita_ttt::{
    load_checkpoint, load_optimizer, read_checkpoint_meta, save_checkpoint, train, AdamW,
    CheckpointMeta, HeadConfig, InnerConfig, Mode, Objective, Sequence, TrainConfig, ValueHead,
};

use crate::commands::device_arg;
use crate::progress::Progress;

/// Flags of `vita train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Feature store(s) to train on (their expert trajectories).
    #[arg(long = "store", value_name = "DIR", required = true)]
    stores: Vec<PathBuf>,
    /// Train only on these datasets of the stores (repeatable; default: all).
    #[arg(long = "dataset", value_name = "NAME")]
    datasets: Vec<String>,
    /// What to train: VITA, or a learned baseline on the same windows (CLIP-FT gets 10x
    /// the optimizer steps, as in the paper).
    #[arg(long, value_enum, default_value = "vita")]
    method: MethodArg,
    /// Checkpoint folder to write.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// JSON config: {"head": {...}, "train": {...}, "inner": {...}, "baseline": {...}} (any
    /// part may be left out; "baseline" holds CLIP-FT/CLIP-GRU widths).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Epochs (overrides the config; for CLIP-FT, VITA-equivalent epochs, run 10x).
    #[arg(long)]
    epochs: Option<usize>,
    /// Seed of the initialization, shuffles and sampler (overrides the config).
    #[arg(long)]
    seed: Option<u64>,
    /// Window sampler (overrides the config).
    #[arg(long, value_enum)]
    sampler: Option<SamplerArg>,
    /// A store whose expert trajectories give the validation VOC after every epoch.
    #[arg(long, value_name = "DIR")]
    val_store: Option<PathBuf>,
    /// Continue the run in --out from its last completed epoch.
    #[arg(long)]
    resume: bool,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// `--method` of `vita train`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// The meta-learned TTT value head.
    Vita,
    /// Per-frame MLP on the frozen embeddings.
    ClipFt,
    /// GRU over time with VITA's head.
    ClipGru,
}

/// `--sampler`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum SamplerArg {
    /// Dissimilarity-based (the paper's).
    Dissimilarity,
    /// Uniform without replacement.
    Random,
    /// Every window.
    Full,
}

/// The `--config` file.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RunConfig {
    head: HeadConfig,
    train: TrainConfig,
    inner: InnerConfig,
    baseline: LearnedConfig,
    init_seed: Option<u64>,
}

/// Expert trajectories of the stores as joint sequences, and a record of where they came from.
pub fn load_sequences(
    stores: &[PathBuf],
    experts_only: bool,
    datasets: &[String],
) -> Result<(Vec<Sequence>, usize, serde_json::Value)> {
    let mut sequences = Vec::new();
    let mut dim = None;
    let mut record = Vec::new();
    for dir in stores {
        let store = Store::open(dir)?;
        let d = store.meta().embed_dim;
        if *dim.get_or_insert(d) != d {
            bail!(
                "{}: embeddings are {d} wide, the other stores' {}",
                dir.display(),
                dim.unwrap_or(0)
            );
        }
        let mut n = 0;
        for (entry, f) in store.load_all()? {
            if (experts_only && !entry.expert)
                || (!datasets.is_empty() && !datasets.contains(&entry.dataset))
            {
                continue;
            }
            sequences.push(Sequence::from_embeddings(&f.image_embeds, &f.text_embeds));
            n += 1;
        }
        // The absolute path, so that a resumed run matches from any working folder.
        let shown = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.clone());
        record.push(serde_json::json!({
            "store": shown.display().to_string(),
            "encoder_hash": store.meta().encoder_hash,
            "encoder_model": store.meta().encoder["model"],
            "trajectories": n,
            "datasets": datasets,
        }));
    }
    Ok((
        sequences,
        dim.unwrap_or(0),
        serde_json::Value::Array(record),
    ))
}

/// Mean VOC of `score` (one trajectory's values) over `val`.
pub fn validation_voc(
    val: &[Sequence],
    mut score: impl FnMut(&Tensor, &Tensor) -> vita_ttt::Result<Tensor>,
    two_d: usize,
) -> Result<f64> {
    let mut total = 0.0;
    for (i, s) in val.iter().enumerate() {
        let z = Tensor::from_slice(&s.joint).view([1, s.frames as i64, two_d as i64]);
        let mask = Tensor::ones([1, s.frames as i64], (Kind::Float, Device::Cpu));
        let values = score(&z, &mask)?;
        let values = Vec::<f64>::try_from(
            values
                .flatten(0, -1)
                .to_kind(Kind::Double)
                .to_device(Device::Cpu),
        )?;
        total += vita_metrics::voc_spearman(&format!("validation trajectory {i}"), &values)?;
    }
    Ok(total / val.len().max(1) as f64)
}

/// Runs `vita train`.
pub fn run(args: Args) -> Result<()> {
    let device = device_arg(&args.device)?;
    let mut run: RunConfig = match &args.config {
        Some(path) => crate::input::read_json(path)?,
        None => RunConfig::default(),
    };
    if let Some(e) = args.epochs {
        run.train.epochs = e;
    }
    if let Some(s) = args.seed {
        run.train.seed = s;
        run.init_seed = Some(s);
    }
    if let Some(k) = args.sampler {
        run.train.sampler.kind = match k {
            SamplerArg::Dissimilarity => SamplerKind::Dissimilarity,
            SamplerArg::Random => SamplerKind::Random,
            SamplerArg::Full => SamplerKind::Full,
        };
    }
    let (sequences, dim, data) = load_sequences(&args.stores, true, &args.datasets)?;
    if sequences.is_empty() {
        match args.datasets.is_empty() {
            true => bail!("the stores hold no expert trajectories to train on"),
            false => bail!(
                "the stores hold no expert trajectories of --dataset {}",
                args.datasets.join(", ")
            ),
        }
    }
    run.head.embed_dim = dim;
    run.baseline.embed_dim = dim;
    run.train
        .validate()
        .map_err(|e| anyhow!("{e} (config field train.{})", field_of(&e)))?;
    run.inner.validate()?;
    let val = match &args.val_store {
        Some(dir) => {
            let (val, val_dim, record) = load_sequences(std::slice::from_ref(dir), true, &[])?;
            if val.is_empty() {
                bail!(
                    "--val-store {}: no expert trajectories to validate on",
                    dir.display()
                );
            }
            if val_dim != dim {
                bail!("--val-store {}: embeddings are {val_dim} wide, the training stores' {dim}; validate on features of the same encoder", dir.display());
            }
            let hash = |r: &serde_json::Value| r[0]["encoder_hash"].clone();
            if hash(&record) != hash(&data) {
                bail!("--val-store {}: made with another encoder than the training stores (encoder_hash {} vs {})", dir.display(), hash(&record), hash(&data));
            }
            Some(val)
        }
        None => None,
    };
    if args.out.join("config.json").is_file() && !args.resume {
        bail!(
            "{} already holds a checkpoint; pass --resume to continue it or choose another --out",
            args.out.display()
        );
    }
    let resuming = args.resume && args.out.join("config.json").is_file();
    let init_seed = run.init_seed.unwrap_or(run.train.seed);
    match args.method {
        MethodArg::Vita => {
            let meta = |epochs_done| CheckpointMeta {
                vita_version: env!("CARGO_PKG_VERSION").to_string(),
                method: "vita".to_string(),
                head: run.head,
                train: run.train,
                inner: run.inner,
                init_seed,
                epochs_done,
                data: data.clone(),
            };
            let (head, optimizer, start_epoch) = if resuming {
                let found = read_checkpoint_meta(&args.out)?;
                mismatch(&args.out, &found, &meta(found.epochs_done))?;
                let (head, _) = load_checkpoint(&args.out, device, Kind::Float)?;
                let mut opt = AdamW::new(run.train.weight_decay);
                load_optimizer(&args.out, &mut opt, device)?;
                (head, opt, found.epochs_done)
            } else {
                let head = ValueHead::new(run.head, device, Kind::Float, init_seed)?;
                (head, AdamW::new(run.train.weight_decay), 0)
            };
            let inner = run.inner;
            fit(
                &args,
                &head,
                optimizer,
                &sequences,
                &run.train,
                start_epoch,
                val.as_deref(),
                |h: &ValueHead, z, m| h.score(z, m, Mode::Vita, &inner),
                |epoch, h, opt| save_checkpoint(&args.out, h, opt, &meta(epoch + 1)),
            )
        }
        MethodArg::ClipFt | MethodArg::ClipGru => {
            let method = match args.method {
                MethodArg::ClipFt => LearnedMethod::ClipFt,
                _ => LearnedMethod::ClipGru,
            };
            let mut train_cfg = run.train;
            train_cfg.epochs *= method.step_factor();
            let meta = |epochs_done| LearnedMeta {
                vita_version: env!("CARGO_PKG_VERSION").to_string(),
                method,
                model: run.baseline,
                train: train_cfg,
                init_seed,
                epochs_done,
                data: data.clone(),
            };
            let (model, optimizer, start_epoch) = if resuming {
                let found = read_learned_meta(&args.out)?;
                mismatch(&args.out, &found, &meta(found.epochs_done))?;
                let (model, _) = load_learned(&args.out, device, Kind::Float)?;
                let mut opt = AdamW::new(train_cfg.weight_decay);
                load_optimizer(&args.out, &mut opt, device)?;
                (model, opt, found.epochs_done)
            } else {
                let model =
                    LearnedModel::new(method, run.baseline, device, Kind::Float, init_seed)?;
                (model, AdamW::new(train_cfg.weight_decay), 0)
            };
            fit(
                &args,
                &model,
                optimizer,
                &sequences,
                &train_cfg,
                start_epoch,
                val.as_deref(),
                |m: &LearnedModel, z, mask| m.score(z, mask),
                |epoch, m, opt| save_learned(&args.out, m, opt, &meta(epoch + 1)),
            )
        }
    }
}

/// The training loop with progress, `train_log.jsonl`, validation and a checkpoint after
/// every epoch, for any method.
#[allow(clippy::too_many_arguments)]
fn fit<M: Objective>(
    args: &Args,
    model: &M,
    mut optimizer: AdamW,
    sequences: &[Sequence],
    config: &TrainConfig,
    start_epoch: usize,
    val: Option<&[Sequence]>,
    score: impl Fn(&M, &Tensor, &Tensor) -> vita_ttt::Result<Tensor>,
    mut save: impl FnMut(usize, &M, &AdamW) -> vita_ttt::Result<()>,
) -> Result<()> {
    if start_epoch >= config.epochs {
        eprintln!(
            "{}: all {} epochs are done",
            args.out.display(),
            config.epochs
        );
        return Ok(());
    }
    if start_epoch > 0 {
        eprintln!("resuming {} after epoch {start_epoch}", args.out.display());
    }
    std::fs::create_dir_all(&args.out).with_context(|| args.out.display().to_string())?;
    let log_path = args.out.join("train_log.jsonl");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| log_path.display().to_string())?;
    let per_epoch = sequences.len().div_ceil(config.batch_trajectories);
    let mut progress = Progress::new((per_epoch * (config.epochs - start_epoch)) as u64, "steps");
    let mut log_err = None;
    let mut write_log = |value: serde_json::Value, log: &mut std::fs::File| {
        if let Err(e) = writeln!(log, "{value}") {
            log_err.get_or_insert(e);
        }
    };
    let mut log2 = log
        .try_clone()
        .with_context(|| log_path.display().to_string())?;
    let two_d = 2 * model.embed_dim();
    train(
        model,
        &mut optimizer,
        sequences,
        config,
        start_epoch,
        |r| {
            write_log(
                serde_json::json!({"epoch": r.epoch, "step": r.step, "loss": r.loss, "pred": r.pred,
                                   "self": r.self_loss, "lr": r.lr, "windows": r.windows}),
                &mut log,
            );
            progress.advance(1, &format!("epoch {} loss {:.4}", r.epoch + 1, r.loss));
        },
        |epoch, m, opt| {
            let mut line = serde_json::json!({"epoch_done": epoch + 1});
            if let Some(val) = val {
                let voc = validation_voc(val, |z, mask| score(m, z, mask), two_d).map_err(|e| {
                    vita_ttt::Error::InvalidConfig {
                        field: "val_store",
                        reason: format!("{e:#}"),
                    }
                })?;
                eprintln!("epoch {}: validation VOC {voc:.4}", epoch + 1);
                line["val_voc"] = serde_json::json!(voc);
            }
            let _ = writeln!(log2, "{line}");
            save(epoch, m, opt)
        },
    )?;
    progress.finish();
    if let Some(e) = log_err {
        return Err(e).with_context(|| log_path.display().to_string());
    }
    eprintln!(
        "{}: trained {} epochs on {} trajectories",
        args.out.display(),
        config.epochs,
        sequences.len()
    );
    Ok(())
}

/// `--resume` continues a run only with the settings and data it was started with; the error
/// names the fields of config.json that differ.
fn mismatch<T: Serialize>(out: &std::path::Path, found: &T, want: &T) -> Result<()> {
    let (mut f, w) = (serde_json::to_value(found)?, serde_json::to_value(want)?);
    // Checkpoints of vita 0.1.0 before this check recorded store paths as typed: compare them
    // as the folders they name.
    if let Some(stores) = f.get_mut("data").and_then(|d| d.as_array_mut()) {
        for store in stores {
            if let Some(path) = store["store"].as_str() {
                if let Ok(abs) = std::fs::canonicalize(path) {
                    store["store"] = serde_json::json!(abs.display().to_string());
                }
            }
        }
    }
    let mut differ = Vec::new();
    if let (Some(f), Some(w)) = (f.as_object(), w.as_object()) {
        for (key, wv) in w {
            match (f.get(key), wv) {
                (Some(serde_json::Value::Object(fo)), serde_json::Value::Object(wo)) => {
                    for (k, v) in wo {
                        if fo.get(k) != Some(v) {
                            differ.push(format!("{key}.{k}"));
                        }
                    }
                }
                (Some(serde_json::Value::Array(fa)), serde_json::Value::Array(wa)) => {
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
    }
    if differ.is_empty() {
        return Ok(());
    }
    bail!(
        "{}: the checkpoint was trained with other settings or data ({} differ in config.json); resume with the same flags and stores, or use another --out",
        out.display(),
        differ.join(", ")
    )
}

fn field_of(err: &vita_ttt::Error) -> &'static str {
    match err {
        vita_ttt::Error::InvalidConfig { field, .. } => field,
        _ => "?",
    }
}
