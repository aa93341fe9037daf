//! `encoder.json`: what an exported encoder folder holds (written by
//! `scripts/export_openclip.py`, read by `vita-encoder`, copied into every feature store).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{io, Result};

/// The `encoder.json` schema this crate reads and describes.
pub const ENCODER_SCHEMA_VERSION: u32 = 1;

/// The description of an exported encoder (`encoder.json`).
///
/// Fields are declared in alphabetical order, the order `serde_json` gives a JSON object's
/// keys, so that the copy a store keeps reads as it did when it was a JSON value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderConfig {
    /// Token context length, 77 for CLIP.
    pub context_length: usize,
    /// Embedding width `D` of both towers.
    pub embed_dim: usize,
    /// File names inside the folder.
    pub files: EncoderFiles,
    /// Side of the square model input, e.g. 224.
    pub image_size: usize,
    /// Resize filter; only `bicubic` is supported.
    pub interpolation: String,
    /// Per-channel mean of the normalization (RGB), as written (the encoder uses it as f32).
    pub mean: [f64; 3],
    /// open_clip model name, e.g. `ViT-B-32-quickgelu`, or `vita-tiny`.
    pub model: String,
    /// Resize mode; only `shortest` (shortest side to `image_size`, then center crop).
    pub resize_mode: String,
    /// Version of this file's layout ([`ENCODER_SCHEMA_VERSION`]).
    pub schema_version: u32,
    /// Per-channel standard deviation of the normalization (RGB), as written.
    pub std: [f64; 3],
    /// Device the TorchScript graphs were traced on (`cpu` or `cuda`).
    pub traced_device: String,
    /// Versions of open_clip and torch that exported it.
    pub versions: ExportVersions,
    /// Vocabulary size of the text tower.
    pub vocab_size: usize,
    /// Where the weights came from.
    pub weights: Weights,
}

/// Where an encoder's weights came from.
///
/// Written with `kind` first; the fields of each kind follow in alphabetical order (for
/// `pretrained` and `random-init` that is also `serde_json`'s sorted order of the whole
/// object; a `file` record puts `kind` before `file`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Weights {
    /// open_clip's pretrained weights of a tag, e.g. `openai`.
    Pretrained {
        /// sha256 of the weights file.
        sha256: String,
        /// The pretrained tag.
        tag: String,
    },
    /// A local weights file.
    File {
        /// Its file name.
        file: String,
        /// Its sha256.
        sha256: String,
    },
    /// Untrained weights drawn from a seed: numbers made with them are not the paper's.
    RandomInit {
        /// The exporter's preset (`tiny`), if any.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        preset: Option<String>,
        /// The seed.
        seed: u64,
    },
    /// Pretrained in this project by `scripts/pretrain_clip.py` (contrastive, open_clip's
    /// `ClipLoss`) on a caption corpus (`vita synth --corpus`, or Meta-World's 40 tasks outside
    /// MT10): it knows that world only, and it is never OpenAI's or any published model's
    /// weights.
    PretrainedInHouse {
        /// Images per optimizer step.
        batch: u64,
        /// What it was pretrained on (`vita synth corpus`, `Meta-World corpus of the 40 tasks
        /// outside MT10`).
        corpus: String,
        /// The corpus's seed.
        corpus_seed: u64,
        /// One line for people: "pretrained on the vita synth corpus, seed …, N pairs".
        description: String,
        /// Peak learning rate.
        lr: f64,
        /// Image-caption records of the corpus.
        pairs: u64,
        /// The script's model preset (`small`, `tiny`).
        preset: String,
        /// The training seed.
        seed: u64,
        /// Optimizer steps.
        steps: u64,
        /// Set when the token embeddings of tokens no training text has were zeroed after
        /// training (`--zero-unseen-tokens`): a word outside the corpus adds nothing.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        unseen_tokens_zeroed: Option<TokensZeroed>,
    },
}

/// How many token embeddings `--zero-unseen-tokens` kept and zeroed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TokensZeroed {
    /// Tokens some training text has: trained, kept.
    pub kept: u64,
    /// Tokens no training text has: set to zero.
    pub zeroed: u64,
}

impl Weights {
    /// A short label: `pretrained:openai`, `file:<name>`, `random-init:seed=0`.
    pub fn label(&self) -> String {
        match self {
            Weights::Pretrained { tag, .. } => format!("pretrained:{tag}"),
            Weights::File { file, .. } => format!("file:{file}"),
            Weights::RandomInit { seed, .. } => format!("random-init:seed={seed}"),
            Weights::PretrainedInHouse {
                corpus_seed, seed, ..
            } => format!("pretrained-in-house:corpus_seed={corpus_seed},seed={seed}"),
        }
    }

    /// Whether the weights are untrained.
    pub fn is_random_init(&self) -> bool {
        matches!(self, Weights::RandomInit { .. })
    }
}

/// The versions of the Python packages that exported an encoder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExportVersions {
    /// open_clip's version.
    pub open_clip: String,
    /// torch's version (without the `+cu…` suffix).
    pub torch: String,
}

/// File names of an encoder folder's parts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EncoderFiles {
    /// TorchScript image tower (fp32).
    pub image: String,
    /// TorchScript text tower (fp32).
    pub text: String,
    /// Hugging Face `tokenizer.json`.
    pub tokenizer: String,
    /// Image towers in other precisions (`scripts/export_openclip.py --precision`), by
    /// precision; absent in folders exported without.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub image_precisions: std::collections::BTreeMap<Precision, String>,
}

/// The arithmetic of an image tower: the exported graph's own (the text tower is always
/// fp32). Embeddings of one precision differ from another's by float rounding (bf16: cosine
/// ≥ 0.9999 to fp32; int8: ≥ 0.995, tested on the parity images).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// 32-bit floats, the reference.
    #[default]
    Fp32,
    /// The whole tower in bfloat16 (fast where the CPU has AMX; slower than fp32 without).
    Bf16,
    /// The Linear layers dynamically quantized to int8 (CPU only).
    Int8,
}

crate::names!(Precision, "precision", {
    Fp32 => "fp32",
    Bf16 => "bf16",
    Int8 => "int8",
});

/// Whether `p` is fp32 (serde's `skip_serializing_if` of optional precision fields).
pub fn is_fp32(p: &Precision) -> bool {
    *p == Precision::Fp32
}

impl EncoderConfig {
    /// The image tower's file of `precision`, if the folder has one.
    pub fn image_file(&self, precision: Precision) -> Option<&str> {
        match precision {
            Precision::Fp32 => Some(&self.files.image),
            p => self.files.image_precisions.get(&p).map(String::as_str),
        }
    }

    /// The precisions the folder's image towers come in, fp32 first.
    pub fn precisions(&self) -> Vec<Precision> {
        Precision::ALL
            .into_iter()
            .filter(|&p| self.image_file(p).is_some())
            .collect()
    }

    /// Checks what the Rust side supports: the schema version, the preprocessing, positive
    /// widths and a positive std. The message says what is wrong.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.schema_version != ENCODER_SCHEMA_VERSION {
            return Err(format!(
                "schema_version {} (this vita reads {ENCODER_SCHEMA_VERSION})",
                self.schema_version
            ));
        }
        if self.interpolation != "bicubic" || self.resize_mode != "shortest" {
            return Err(format!(
                "preprocessing {}/{} is not supported (only bicubic/shortest)",
                self.interpolation, self.resize_mode
            ));
        }
        if self.embed_dim == 0 || self.image_size == 0 || self.context_length < 2 {
            return Err("embed_dim, image_size and context_length must be positive".into());
        }
        if self.std.iter().any(|&s| s <= 0.0) {
            return Err(format!("std {:?} must be positive", self.std));
        }
        Ok(())
    }
}

/// sha256 (lower-case hex) of an `encoder.json`'s bytes: how stores, checkpoints and
/// results name the encoder of their features.
pub fn encoder_hash(encoder_json: &[u8]) -> String {
    use sha2::Digest;
    let hash = sha2::Sha256::digest(encoder_json);
    hash.iter().map(|b| format!("{b:02x}")).collect()
}

/// [`encoder_hash`] of `dir/encoder.json`.
pub fn encoder_dir_hash(dir: &Path) -> Result<String> {
    let path = dir.join("encoder.json");
    let bytes = std::fs::read(&path).map_err(io(&path))?;
    Ok(encoder_hash(&bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_read_as_the_exporter_writes_them() {
        let w: Weights =
            serde_json::from_str(r#"{"kind": "random-init", "seed": 0, "preset": "tiny"}"#)
                .unwrap();
        assert!(w.is_random_init());
        assert_eq!(w.label(), "random-init:seed=0");
        // The same bytes as the JSON value with its keys sorted.
        assert_eq!(
            serde_json::to_string(&w).unwrap(),
            r#"{"kind":"random-init","preset":"tiny","seed":0}"#
        );
        let w: Weights =
            serde_json::from_str(r#"{"kind": "pretrained", "tag": "openai", "sha256": "ab"}"#)
                .unwrap();
        assert_eq!(w.label(), "pretrained:openai");
        assert!(serde_json::from_str::<Weights>(r#"{"kind": "magic"}"#).is_err());
    }

    #[test]
    fn the_hash_is_the_sha256_of_the_bytes() {
        // sha256("abc"), FIPS 180-2's test vector.
        assert_eq!(
            encoder_hash(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
