//! Checkpoints: a folder with `model.safetensors` (the tensor names of docs/METHOD.md, `[out, in]`
//! weights, f32), `optimizer.safetensors` (AdamW's moments, for `--resume`) and
//! `config.json` (the resolved config, seeds, epochs done, project version, provenance).
//! Every file is written through the workspace's atomic writer
//! ([`vita_artifacts::write_atomic_with`]: a temporary name in the folder, synced, renamed);
//! `config.json` last.

use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};
use vita_artifacts::{write_atomic, write_atomic_with, TrainingData};

use crate::config::{HeadConfig, InnerConfig};
use crate::error::{Error, Result};
use crate::model::ValueHead;
use crate::optim::AdamW;
use crate::train::TrainConfig;

/// `config.json` of a checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMeta {
    /// Version of vita that wrote it.
    pub vita_version: String,
    /// The method (`vita`).
    pub method: String,
    /// The architecture.
    pub head: HeadConfig,
    /// The meta-training settings (with their seed).
    pub train: TrainConfig,
    /// Default test-time settings for scoring.
    pub inner: InnerConfig,
    /// Seed of the head's initialization.
    pub init_seed: u64,
    /// Epochs completed.
    pub epochs_done: usize,
    /// Where the training data came from (stores, their encoder hashes, trajectory counts).
    pub data: Vec<TrainingData>,
}

/// `Error::Checkpoint` for `path`.
fn bad(path: &Path, reason: impl Into<String>) -> Error {
    Error::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// `Error::Io` for `path`.
fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes named tensors as safetensors to `path`, atomically.
fn write_tensors(path: &Path, named: &[(String, Tensor)]) -> Result<()> {
    Ok(write_atomic_with(path, |tmp| {
        Tensor::write_safetensors(named, tmp).map_err(std::io::Error::other)
    })?)
}

/// Reads a safetensors file of the checkpoint (a truncated one is named as such).
fn read_tensors(path: &Path) -> Result<Vec<(String, Tensor)>> {
    if let Some(why) = vita_artifacts::safetensors_problem(path) {
        return Err(bad(path, why));
    }
    Tensor::read_safetensors(path).map_err(|source| Error::Tensors {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes `head`, `optimizer` and `meta` into `dir` (created if needed).
pub fn save_checkpoint(
    dir: &Path,
    head: &ValueHead,
    optimizer: &AdamW,
    meta: &CheckpointMeta,
) -> Result<()> {
    save_variables(dir, head.var_store(), optimizer, meta)
}

/// Writes any model's variables (`model.safetensors`, f32, sorted by name), the optimizer's
/// state (`optimizer.safetensors`) and `meta` (`config.json`, last) into `dir`, each through
/// a temporary file and a rename. The format of every checkpoint of the project (VITA and
/// the learned baselines).
pub fn save_variables(
    dir: &Path,
    vars: &nn::VarStore,
    optimizer: &AdamW,
    meta: &impl Serialize,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    // The model in f32 whatever kind it trains in.
    let mut named: Vec<(String, Tensor)> = vars
        .variables()
        .into_iter()
        .map(|(n, t)| (n, t.to_kind(Kind::Float).to_device(Device::Cpu)))
        .collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    write_tensors(&dir.join("model.safetensors"), &named)?;
    let state: Vec<(String, Tensor)> = optimizer
        .state()
        .into_iter()
        .map(|(n, t)| (n, t.to_device(Device::Cpu)))
        .collect();
    write_tensors(&dir.join("optimizer.safetensors"), &state)?;
    let path = dir.join("config.json");
    let mut json = serde_json::to_string_pretty(meta).map_err(|source| Error::Json {
        path: path.clone(),
        source,
    })?;
    json.push('\n');
    Ok(write_atomic(&path, json.as_bytes())?)
}

/// A checkpoint's `config.json`, read and parsed once: its `method` (`vita`, `clip-ft`,
/// `clip-gru`, which says which loader reads it) and the document, from which each method's
/// meta is taken ([`CheckpointHeader::vita_meta`], or `vita-baselines`' learned meta).
#[derive(Debug, Clone)]
pub struct CheckpointHeader {
    dir: std::path::PathBuf,
    method: String,
    document: serde_json::Value,
    /// The file's text, for errors with a line and column.
    text: String,
}

impl CheckpointHeader {
    /// Reads `dir/config.json`.
    pub fn read(dir: &Path) -> Result<CheckpointHeader> {
        let path = dir.join("config.json");
        if !path.is_file() {
            return Err(bad(
                &path,
                "no such file; a checkpoint folder is made by `vita train --out DIR`",
            ));
        }
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let document: serde_json::Value =
            serde_json::from_str(&text).map_err(|source| Error::Json {
                path: path.clone(),
                source,
            })?;
        let method = document["method"]
            .as_str()
            .map(str::to_string)
            .ok_or_else(|| bad(&path, "no string field 'method'"))?;
        Ok(CheckpointHeader {
            dir: dir.to_path_buf(),
            method,
            document,
            text,
        })
    }

    /// The checkpoint folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Its `config.json`.
    pub fn path(&self) -> std::path::PathBuf {
        self.dir.join("config.json")
    }

    /// The `method` field.
    pub fn method(&self) -> &str {
        &self.method
    }

    /// The document as `T` (any method's meta), an error naming the file and field.
    pub fn meta<T: serde::de::DeserializeOwned>(&self) -> Result<T> {
        // Read from the parsed document; on an error, again from the text, whose error
        // says the line and column of the field.
        T::deserialize(&self.document)
            .or_else(|_| serde_json::from_str(&self.text))
            .map_err(|source| Error::Json {
                path: self.path(),
                source,
            })
    }

    /// The meta of a VITA checkpoint (another method's is an error naming it).
    pub fn vita_meta(&self) -> Result<CheckpointMeta> {
        if self.method != vita_artifacts::method_names::VITA {
            return Err(bad(
                &self.path(),
                format!(
                    "a '{}' checkpoint, not a VITA one (vita-baselines loads it)",
                    self.method
                ),
            ));
        }
        self.meta()
    }
}

/// The `method` field of a checkpoint's `config.json` (`vita`, `clip-ft`, `clip-gru`), to
/// know which loader reads it.
pub fn read_method(dir: &Path) -> Result<String> {
    Ok(CheckpointHeader::read(dir)?.method)
}

/// Reads a VITA checkpoint's `config.json` (another method's is an error naming it).
pub fn read_checkpoint_meta(dir: &Path) -> Result<CheckpointMeta> {
    CheckpointHeader::read(dir)?.vita_meta()
}

/// Reads a checkpoint's `config.json` as `T` (any method's meta).
pub fn read_meta<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Loads a checkpoint onto `device` in `kind`; a tensor whose name or shape does not match
/// `config.json` is an error naming it.
pub fn load_checkpoint(
    dir: &Path,
    device: Device,
    kind: Kind,
) -> Result<(ValueHead, CheckpointMeta)> {
    load_checkpoint_from(&CheckpointHeader::read(dir)?, device, kind)
}

/// [`load_checkpoint`] of a header already read.
pub fn load_checkpoint_from(
    header: &CheckpointHeader,
    device: Device,
    kind: Kind,
) -> Result<(ValueHead, CheckpointMeta)> {
    let meta = header.vita_meta()?;
    meta.head
        .validate()
        .and_then(|()| meta.inner.validate())
        .map_err(|e| bad(&header.path(), e.to_string()))?;
    let mut head = ValueHead::new(meta.head, device, kind, meta.init_seed)?;
    load_variables(header.dir(), head.var_store_mut(), device, kind)?;
    Ok((head, meta))
}

/// Copies `model.safetensors` of `dir` into `vars` (on `device`, in `kind`); a missing,
/// unknown or mis-shaped tensor is an error naming it.
pub fn load_variables(
    dir: &Path,
    vars: &mut nn::VarStore,
    device: Device,
    kind: Kind,
) -> Result<()> {
    let path = dir.join("model.safetensors");
    let tensors = read_tensors(&path)?;
    let vars = vars.variables();
    if let Some(why) = names_differ(&vars, &tensors) {
        return Err(bad(&path, why));
    }
    if let Some(name) = crate::train::first_non_finite(&tensors) {
        return Err(bad(
            &path,
            format!(
                "tensor '{name}' holds NaN or infinite weights: the training that wrote it \
                 diverged; train again with a lower lr"
            ),
        ));
    }
    if let Some((name, magnitude)) = largest_weight(&tensors).filter(|(_, m)| *m > MAX_WEIGHT) {
        return Err(bad(
            &path,
            format!(
                "tensor '{name}' holds a weight of magnitude {magnitude:.1e} (more than \
                 {MAX_WEIGHT:.0e}): the training that wrote it diverged, and its values would \
                 be saturated constants; train again with a lower lr"
            ),
        ));
    }
    tch::no_grad(|| -> Result<()> {
        for (name, t) in &tensors {
            let mut var = vars
                .get(name)
                .map(Tensor::shallow_clone)
                .ok_or_else(|| bad(&path, format!("unknown tensor '{name}'")))?;
            if var.size() != t.size() {
                return Err(bad(
                    &path,
                    format!(
                        "tensor '{name}' is {:?}, config.json's model needs {:?}",
                        t.size(),
                        var.size()
                    ),
                ));
            }
            var.copy_(&t.to_kind(kind).to_device(device));
        }
        Ok(())
    })
}

/// What the model's variables `vars` and the file's `tensors` do not share, as the error's
/// reason; `None` when their names agree.
fn names_differ(
    vars: &std::collections::HashMap<String, Tensor>,
    tensors: &[(String, Tensor)],
) -> Option<String> {
    let mut missing: Vec<&str> = vars
        .keys()
        .filter(|k| !tensors.iter().any(|(n, _)| n == *k))
        .map(String::as_str)
        .collect();
    let mut extra: Vec<&str> = tensors
        .iter()
        .filter(|(n, _)| !vars.contains_key(n))
        .map(|(n, _)| n.as_str())
        .collect();
    if missing.is_empty() && extra.is_empty() {
        return None;
    }
    missing.sort_unstable();
    extra.sort_unstable();
    let list = |v: &[&str]| {
        v.iter()
            .map(|n| format!("'{n}'"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut parts = Vec::new();
    if !missing.is_empty() {
        parts.push(format!(
            "lacks {} that config.json's model has",
            list(&missing)
        ));
    }
    if !extra.is_empty() {
        parts.push(format!(
            "holds {} that config.json's model has not",
            list(&extra)
        ));
    }
    Some(format!(
        "{}; the files are of two runs (or damaged): train again",
        parts.join(" and ")
    ))
}

/// The largest weight magnitude a loaded model may hold: trained heads stay within a few
/// units; 1e6 is far past any of them and well below the 1e15 of a run that diverged.
pub const MAX_WEIGHT: f64 = 1e6;

/// The tensor with the largest absolute weight, and that magnitude.
fn largest_weight(named: &[(String, Tensor)]) -> Option<(&str, f64)> {
    named
        .iter()
        .filter(|(_, t)| t.numel() > 0)
        .map(|(n, t)| (n.as_str(), t.abs().max().double_value(&[])))
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// Restores the optimizer state saved beside the model.
pub fn load_optimizer(dir: &Path, optimizer: &mut AdamW, device: Device) -> Result<()> {
    let path = dir.join("optimizer.safetensors");
    if !path.is_file() {
        return Err(bad(
            &path,
            "missing: `resume` needs the optimizer state that `vita train` writes beside \
             model.safetensors after every epoch; train into a new `out`, or copy the file back"
                .to_string(),
        ));
    }
    let state = read_tensors(&path)?;
    optimizer.load_state(
        state
            .into_iter()
            .map(|(n, t)| (n, t.to_device(device)))
            .collect(),
    );
    Ok(())
}
