//! `encoder.json`: what an exported encoder folder holds (written by
//! `scripts/export_openclip.py`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The `encoder.json` schema this crate reads.
pub const SCHEMA_VERSION: u32 = 1;

/// The description of an exported encoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderConfig {
    /// Version of this file's layout ([`SCHEMA_VERSION`]).
    pub schema_version: u32,
    /// open_clip model name, e.g. `ViT-B-32-quickgelu`, or `vita-tiny`.
    pub model: String,
    /// Embedding width `D` of both towers.
    pub embed_dim: usize,
    /// Side of the square model input, e.g. 224.
    pub image_size: usize,
    /// Per-channel mean of the normalization (RGB).
    pub mean: [f32; 3],
    /// Per-channel standard deviation of the normalization (RGB).
    pub std: [f32; 3],
    /// Resize filter; only `bicubic` is supported.
    pub interpolation: String,
    /// Resize mode; only `shortest` (shortest side to `image_size`, then center crop).
    pub resize_mode: String,
    /// Token context length, 77 for CLIP.
    pub context_length: usize,
    /// Vocabulary size of the text tower.
    pub vocab_size: usize,
    /// Where the weights came from: `{"kind": "pretrained", "tag", "sha256"}`,
    /// `{"kind": "file", "file", "sha256"}` or `{"kind": "random-init", "seed"}`.
    pub weights: serde_json::Value,
    /// Device the TorchScript graphs were traced on (`cpu` or `cuda`).
    pub traced_device: String,
    /// File names inside the folder.
    pub files: EncoderFiles,
    /// Versions of open_clip and torch that exported it.
    pub versions: serde_json::Value,
}

/// File names of an encoder folder's parts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderFiles {
    /// TorchScript image tower.
    pub image: String,
    /// TorchScript text tower.
    pub text: String,
    /// Hugging Face `tokenizer.json`.
    pub tokenizer: String,
}

impl EncoderConfig {
    /// Reads and validates `dir/encoder.json`.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join("encoder.json");
        if !dir.is_dir() || !path.is_file() {
            return Err(Error::MissingEncoder {
                dir: dir.to_path_buf(),
                missing: "encoder.json",
            });
        }
        let text = std::fs::read_to_string(&path).map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
        let config: EncoderConfig = serde_json::from_str(&text).map_err(|e| Error::BadConfig {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        config.validate(&path)?;
        Ok(config)
    }

    /// The weights' kind as a short label: `pretrained:openai`, `file`, `random-init:seed=0`.
    pub fn weights_label(&self) -> String {
        let kind = self.weights["kind"].as_str().unwrap_or("unknown");
        match kind {
            "pretrained" => format!("pretrained:{}", self.weights["tag"].as_str().unwrap_or("?")),
            "random-init" => format!("random-init:seed={}", self.weights["seed"]),
            other => other.to_string(),
        }
    }

    /// Whether the weights are untrained (numbers from such an encoder are not the paper's).
    pub fn is_random_init(&self) -> bool {
        self.weights["kind"] == "random-init"
    }

    fn validate(&self, path: &Path) -> Result<()> {
        let bad = |reason: String| Error::BadConfig {
            path: path.to_path_buf(),
            reason,
        };
        if self.schema_version != SCHEMA_VERSION {
            return Err(bad(format!(
                "schema_version {} (this vita reads {SCHEMA_VERSION})",
                self.schema_version
            )));
        }
        if self.interpolation != "bicubic" || self.resize_mode != "shortest" {
            return Err(bad(format!(
                "preprocessing {}/{} is not supported (only bicubic/shortest)",
                self.interpolation, self.resize_mode
            )));
        }
        if self.embed_dim == 0 || self.image_size == 0 || self.context_length < 2 {
            return Err(bad(
                "embed_dim, image_size and context_length must be positive".into(),
            ));
        }
        if self.std.iter().any(|&s| s <= 0.0) {
            return Err(bad(format!("std {:?} must be positive", self.std)));
        }
        Ok(())
    }
}
