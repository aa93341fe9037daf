//! Every method behind one scoring path: VITA checkpoints, the learned baselines' checkpoints
//! (CLIP-FT, CLIP-GRU) and the training-free baselines (VLM-CL, VLM-RM). `vita score` and
//! `vita eval` both go through [`Method::score`].

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use tch::{Device, Kind, Tensor};
use vita_baselines::learned::{load_learned, LearnedMeta, LearnedModel};
use vita_baselines::VlmRmConfig;
use vita_ttt::{load_checkpoint, CheckpointMeta, InnerConfig, Mode, ValueHead};

/// A method ready to score.
#[derive(Debug)]
pub enum Method {
    /// A VITA checkpoint.
    Vita {
        /// The head.
        head: ValueHead,
        /// Its config.json.
        meta: Box<CheckpointMeta>,
    },
    /// A CLIP-FT or CLIP-GRU checkpoint.
    Learned {
        /// The model.
        model: LearnedModel,
        /// Its config.json.
        meta: Box<LearnedMeta>,
    },
    /// `V_t = cos(img_t, txt)`.
    VlmCl,
    /// VLM-RM with the baseline prompt's text embedding.
    VlmRm {
        /// Prompt and α.
        config: VlmRmConfig,
        /// The embedding of `config.baseline_prompt`.
        baseline: Vec<f32>,
    },
}

/// The training-free methods, by name.
pub const TRAINING_FREE: [&str; 2] = ["vlm-cl", "vlm-rm"];

impl Method {
    /// Loads the checkpoint in `dir`, whichever method wrote it.
    pub fn from_checkpoint(dir: &Path, device: Device) -> Result<Method> {
        let method = vita_ttt::read_method(dir)?;
        match method.as_str() {
            "vita" => {
                let (head, meta) = load_checkpoint(dir, device, Kind::Float)?;
                Ok(Method::Vita {
                    head,
                    meta: Box::new(meta),
                })
            }
            "clip-ft" | "clip-gru" => {
                let (model, meta) = load_learned(dir, device, Kind::Float)?;
                Ok(Method::Learned {
                    model,
                    meta: Box::new(meta),
                })
            }
            other => bail!(
                "{}: unknown method '{other}' (this vita knows vita, clip-ft, clip-gru)",
                dir.join("config.json").display()
            ),
        }
    }

    /// The training-free method `name`; VLM-RM embeds its baseline prompt with `encoder`
    /// (which must be the encoder of the features it will score).
    pub fn training_free(
        name: &str,
        encoder: Option<&Path>,
        vlm_rm: &VlmRmConfig,
        device: Device,
    ) -> Result<Method> {
        match name {
            "vlm-cl" => Ok(Method::VlmCl),
            "vlm-rm" => {
                let Some(dir) = encoder else {
                    bail!("vlm-rm needs the text embedding of its baseline prompt: give --encoder DIR (the encoder the features were made with)");
                };
                if !(vlm_rm.alpha.is_finite() && (0.0..=1.0).contains(&vlm_rm.alpha)) {
                    bail!("--vlm-rm-alpha {}: must be in [0, 1]", vlm_rm.alpha);
                }
                let config = vlm_rm.clone();
                let encoder = vita_encoder::Encoder::load(dir, device)?;
                let baseline = Vec::<f32>::try_from(
                    encoder
                        .encode_texts(&[&config.baseline_prompt])?
                        .flatten(0, -1)
                        .to_kind(Kind::Float)
                        .to_device(Device::Cpu),
                )?;
                Ok(Method::VlmRm { config, baseline })
            }
            other => bail!("unknown training-free method '{other}' (vlm-cl, vlm-rm)"),
        }
    }

    /// A checkpoint folder, or `vlm-cl` / `vlm-rm` (with `vlm_rm`'s prompt and α).
    pub fn load(
        spec: &str,
        encoder: Option<&Path>,
        vlm_rm: &VlmRmConfig,
        device: Device,
    ) -> Result<Method> {
        if TRAINING_FREE.contains(&spec) {
            Method::training_free(spec, encoder, vlm_rm, device)
        } else {
            let dir = PathBuf::from(spec);
            if !dir.is_dir() {
                bail!("{spec}: not a checkpoint folder (made by `vita train --out DIR`) nor one of vlm-cl, vlm-rm");
            }
            Method::from_checkpoint(&dir, device)
        }
    }

    /// `vita`, `clip-ft`, `clip-gru`, `vlm-cl` or `vlm-rm`.
    pub fn name(&self) -> &'static str {
        match self {
            Method::Vita { .. } => "vita",
            Method::Learned { model, .. } => model.method().name(),
            Method::VlmCl => "vlm-cl",
            Method::VlmRm { .. } => "vlm-rm",
        }
    }

    /// The embedding width the method needs, if it is fixed.
    pub fn embed_dim(&self) -> Option<usize> {
        match self {
            Method::Vita { head, .. } => Some(head.config().embed_dim),
            Method::Learned { model, .. } => Some(model.config().embed_dim),
            Method::VlmCl => None,
            Method::VlmRm { baseline, .. } => Some(baseline.len()),
        }
    }

    /// The test-time settings of a VITA checkpoint.
    pub fn default_inner(&self) -> Option<InnerConfig> {
        match self {
            Method::Vita { meta, .. } => Some(meta.inner),
            _ => None,
        }
    }

    /// The resolved config to record beside results.
    pub fn describe(&self) -> serde_json::Value {
        match self {
            Method::Vita { meta, .. } => serde_json::to_value(meta).expect("serializes"),
            Method::Learned { meta, .. } => serde_json::to_value(meta).expect("serializes"),
            Method::VlmCl => serde_json::json!({"method": "vlm-cl"}),
            Method::VlmRm { config, .. } => {
                serde_json::json!({"method": "vlm-rm", "config": config})
            }
        }
    }

    /// A checkpoint trained on features of another encoder than `hash` (an `encoder.json`'s
    /// sha256, as stores record it) is an error: its numbers would mean nothing.
    pub fn check_encoder(&self, hash: &str) -> Result<()> {
        let data = match self {
            Method::Vita { meta, .. } => &meta.data,
            Method::Learned { meta, .. } => &meta.data,
            _ => return Ok(()),
        };
        for store in data.as_array().into_iter().flatten() {
            if let Some(h) = store["encoder_hash"].as_str() {
                if h != hash {
                    bail!("trained on features of another encoder (store {}, encoder_hash {h}) than these ({hash}); use features made with its encoder", store["store"]);
                }
            }
        }
        Ok(())
    }

    /// Per-frame values of one trajectory: `image [T, D]`, `text [D]`. `mode` and `inner`
    /// apply to VITA (the others have no test-time adaptation; `mode` must be `vita`).
    pub fn score(
        &self,
        image: &[f32],
        text: &[f32],
        mode: Mode,
        inner: &InnerConfig,
    ) -> Result<Vec<f64>> {
        let d = text.len();
        if let Some(want) = self.embed_dim() {
            if d != want {
                bail!("embeddings are {d} wide, {} needs {want} (the same encoder as its training stores)", self.name());
            }
        }
        if image.is_empty() || d == 0 || image.len() % d != 0 {
            bail!("the trajectory has no frames");
        }
        if !matches!(self, Method::Vita { .. }) && mode != Mode::Vita {
            bail!(
                "--mode {} applies only to VITA checkpoints, not {}",
                format!("{mode:?}").to_lowercase(),
                self.name()
            );
        }
        let frames = image.len() / d;
        let tensors = |device: Device| {
            let seq = vita_ttt::Sequence::from_embeddings(image, text);
            let z = Tensor::from_slice(&seq.joint)
                .view([1, frames as i64, 2 * d as i64])
                .to_device(device);
            let mask = Tensor::ones([1, frames as i64], (Kind::Float, device));
            (z, mask)
        };
        let to_vec = |t: Tensor| -> Result<Vec<f64>> {
            Ok(Vec::<f64>::try_from(
                t.flatten(0, -1)
                    .to_kind(Kind::Double)
                    .to_device(Device::Cpu),
            )?)
        };
        match self {
            Method::Vita { head, .. } => {
                let (z, mask) = tensors(head.device_kind().0);
                to_vec(head.score(&z, &mask, mode, inner)?)
            }
            Method::Learned { model, .. } => {
                let (z, mask) = tensors(model.var_store().device());
                to_vec(model.score(&z, &mask)?)
            }
            Method::VlmCl => Ok(vita_baselines::vlm_cl(image, text)),
            Method::VlmRm { config, baseline } => {
                Ok(vita_baselines::vlm_rm(image, text, baseline, config.alpha))
            }
        }
    }
}

/// The flags that set VLM-RM (SPEC: α configurable; the prompt should describe the scene).
#[derive(Debug, Clone, clap::Args)]
pub struct VlmRmArgs {
    /// VLM-RM's baseline prompt b.
    #[arg(long = "vlm-rm-prompt", value_name = "TEXT", default_value_t = VlmRmConfig::default().baseline_prompt)]
    pub prompt: String,
    /// VLM-RM's α, the weight of the projection onto g − b, in [0, 1].
    #[arg(long = "vlm-rm-alpha", value_name = "A", default_value_t = VlmRmConfig::default().alpha)]
    pub alpha: f64,
}

impl VlmRmArgs {
    /// As the library's config.
    pub fn config(&self) -> VlmRmConfig {
        VlmRmConfig {
            baseline_prompt: self.prompt.clone(),
            alpha: self.alpha,
        }
    }
}

/// The sha256 of `dir/encoder.json`, to compare with a store's `encoder_hash`.
pub fn encoder_hash(dir: &Path) -> Result<String> {
    let path = dir.join("encoder.json");
    let bytes = std::fs::read(&path).with_context(|| path.display().to_string())?;
    Ok(vita_store::encoder_hash(&bytes))
}
