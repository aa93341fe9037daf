//! Checkpoints: a folder with `model.safetensors` (the SPEC's tensor names, `[out, in]`
//! weights, f32), `optimizer.safetensors` (AdamW's moments, for `--resume`) and
//! `config.json` (the resolved config, seeds, epochs done, project version, provenance).
//! Every file is written to a temporary name in the folder and renamed; `config.json` last.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};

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
    pub data: serde_json::Value,
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Checkpoint {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

fn tmp_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!(".tmp-{}-{name}", std::process::id()))
}

fn rename(dir: &Path, name: &str) -> Result<()> {
    let (tmp, path) = (tmp_path(dir, name), dir.join(name));
    std::fs::rename(&tmp, &path).map_err(|e| io_err(&path, e))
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
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    // The model in f32 whatever kind it trains in.
    let mut named: Vec<(String, Tensor)> = vars
        .variables()
        .into_iter()
        .map(|(n, t)| (n, t.to_kind(Kind::Float).to_device(Device::Cpu)))
        .collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    let model_tmp = tmp_path(dir, "model.safetensors");
    Tensor::write_safetensors(&named, &model_tmp).map_err(|e| io_err(&model_tmp, e))?;
    rename(dir, "model.safetensors")?;
    let opt_tmp = tmp_path(dir, "optimizer.safetensors");
    let state: Vec<(String, Tensor)> = optimizer
        .state()
        .into_iter()
        .map(|(n, t)| (n, t.to_device(Device::Cpu)))
        .collect();
    Tensor::write_safetensors(&state, &opt_tmp).map_err(|e| io_err(&opt_tmp, e))?;
    rename(dir, "optimizer.safetensors")?;
    let mut json = serde_json::to_string_pretty(meta).expect("meta serializes");
    json.push('\n');
    let cfg_tmp = tmp_path(dir, "config.json");
    std::fs::write(&cfg_tmp, json).map_err(|e| io_err(&cfg_tmp, e))?;
    rename(dir, "config.json")
}

/// The `method` field of a checkpoint's `config.json` (`vita`, `clip-ft`, `clip-gru`), to
/// know which loader reads it.
pub fn read_method(dir: &Path) -> Result<String> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(|e| {
        io_err(
            &path,
            format!("{e}; a checkpoint folder is made by `vita train --out DIR`"),
        )
    })?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| io_err(&path, e))?;
    value["method"]
        .as_str()
        .map(str::to_string)
        .ok_or_else(|| io_err(&path, "no string field 'method'"))
}

/// Reads a VITA checkpoint's `config.json` (another method's is an error naming it).
pub fn read_checkpoint_meta(dir: &Path) -> Result<CheckpointMeta> {
    let method = read_method(dir)?;
    let path = dir.join("config.json");
    if method != "vita" {
        return Err(io_err(
            &path,
            format!("a '{method}' checkpoint, not a VITA one (vita-baselines loads it)"),
        ));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| io_err(&path, e))?;
    serde_json::from_str(&text).map_err(|e| io_err(&path, e))
}

/// Loads a checkpoint onto `device` in `kind`; a tensor whose name or shape does not match
/// `config.json` is an error naming it.
pub fn load_checkpoint(
    dir: &Path,
    device: Device,
    kind: Kind,
) -> Result<(ValueHead, CheckpointMeta)> {
    let meta = read_checkpoint_meta(dir)?;
    meta.head
        .validate()
        .and_then(|()| meta.inner.validate())
        .map_err(|e| io_err(&dir.join("config.json"), e))?;
    let mut head = ValueHead::new(meta.head, device, kind, meta.init_seed)?;
    load_variables(dir, head.var_store_mut(), device, kind)?;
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
    let tensors = Tensor::read_safetensors(&path).map_err(|e| io_err(&path, e))?;
    let vars = vars.variables();
    if tensors.len() != vars.len() {
        return Err(io_err(
            &path,
            format!(
                "{} tensors, the config's model has {}",
                tensors.len(),
                vars.len()
            ),
        ));
    }
    tch::no_grad(|| -> Result<()> {
        for (name, t) in &tensors {
            let mut var = vars
                .get(name)
                .map(Tensor::shallow_clone)
                .ok_or_else(|| io_err(&path, format!("unknown tensor '{name}'")))?;
            if var.size() != t.size() {
                return Err(io_err(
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

/// Restores the optimizer state saved beside the model.
pub fn load_optimizer(dir: &Path, optimizer: &mut AdamW, device: Device) -> Result<()> {
    let path = dir.join("optimizer.safetensors");
    let state = Tensor::read_safetensors(&path).map_err(|e| io_err(&path, e))?;
    optimizer.load_state(
        state
            .into_iter()
            .map(|(n, t)| (n, t.to_device(device)))
            .collect(),
    );
    Ok(())
}
