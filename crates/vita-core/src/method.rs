//! Every method behind one scoring path: VITA checkpoints, the learned baselines' checkpoints
//! (CLIP-FT, CLIP-GRU) and the training-free baselines (VLM-CL, VLM-RM). `vita score`,
//! `vita eval` and library users all end in [`Method::score_embeddings`].

use std::path::{Path, PathBuf};

use tch::{Device, Kind};
use vita_artifacts::{Precision, TrainingData};
use vita_baselines::learned::{
    load_learned_from, LearnedMeta, LearnedMethod, LearnedModel, PlainLearned,
};
use vita_baselines::VlmRmConfig;
use vita_store::TrajectoryFeatures;
use vita_ttt::{
    load_checkpoint_from, CheckpointHeader, CheckpointMeta, InnerConfig, Mode, PlainHead, ValueHead,
};

use crate::error::{Error, Result};

/// The methods of the paper's tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MethodKind {
    /// The meta-learned test-time-training value head.
    Vita,
    /// A per-frame MLP on the frozen joint embedding.
    ClipFt,
    /// A GRU over time with VITA's head.
    ClipGru,
    /// `V_t = cos(img_t, txt)`, training-free.
    VlmCl,
    /// VLM-RM (Rocamonde et al. 2024), training-free.
    VlmRm,
    /// `V_t = t / T`: elapsed time and nothing else, a reference for what counting frames
    /// scores on every table (not a method of the paper).
    Clock,
}

vita_artifacts::names!(MethodKind, "method", {
    Vita => vita_artifacts::method_names::VITA,
    ClipFt => vita_artifacts::method_names::CLIP_FT,
    ClipGru => vita_artifacts::method_names::CLIP_GRU,
    VlmCl => vita_artifacts::method_names::VLM_CL,
    VlmRm => vita_artifacts::method_names::VLM_RM,
    Clock => vita_artifacts::method_names::CLOCK,
});

impl MethodKind {
    /// Whether the method has nothing to train (VLM-CL, VLM-RM, the clock).
    pub fn is_training_free(self) -> bool {
        matches!(
            self,
            MethodKind::VlmCl | MethodKind::VlmRm | MethodKind::Clock
        )
    }

    /// The learned baseline this is, if it is one.
    pub fn learned(self) -> Option<LearnedMethod> {
        match self {
            MethodKind::ClipFt => Some(LearnedMethod::ClipFt),
            MethodKind::ClipGru => Some(LearnedMethod::ClipGru),
            _ => None,
        }
    }
}

/// How [`Method::open`] loads a method.
#[derive(Debug, Clone)]
pub struct MethodOptions {
    /// Where the model runs.
    pub device: Device,
    /// The encoder the features were made with: VLM-RM embeds its baseline prompt with it.
    pub encoder: Option<PathBuf>,
    /// VLM-RM's prompt and α.
    pub vlm_rm: VlmRmConfig,
}

impl Default for MethodOptions {
    fn default() -> Self {
        MethodOptions {
            device: Device::Cpu,
            encoder: None,
            vlm_rm: VlmRmConfig::default(),
        }
    }
}

/// Test-time settings that override a method's own (VITA only): `None` keeps the
/// checkpoint's.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ScoreOptions {
    /// How the fast weights adapt (default [`Mode::Vita`]).
    pub mode: Option<Mode>,
    /// Inner learning rate η.
    pub inner_lr: Option<f64>,
    /// Inner steps per frame `t_ep`.
    pub inner_steps: Option<usize>,
    /// TTT-EX's window in frames (`window` mode; default: the checkpoint's, which is its
    /// training window `w_tr`).
    pub window: Option<usize>,
}

/// A method ready to score.
#[derive(Debug)]
pub struct Method {
    model: Model,
    /// The checkpoint folder it was loaded from.
    checkpoint: Option<PathBuf>,
}

#[derive(Debug)]
enum Model {
    Vita {
        head: ValueHead,
        /// The same parameters on the CPU, for frame-by-frame scoring.
        plain: Box<PlainHead>,
        meta: Box<CheckpointMeta>,
    },
    Learned {
        model: LearnedModel,
        plain: Box<PlainLearned>,
        meta: Box<LearnedMeta>,
    },
    VlmCl,
    Clock,
    VlmRm {
        config: VlmRmConfig,
        /// The embedding of `config.baseline_prompt`.
        baseline: Vec<f32>,
        /// The `encoder.json` hash of the encoder that embedded it.
        encoder_hash: String,
    },
}

impl Method {
    /// A checkpoint folder (any method's, from `vita train`), or the name of a training-free
    /// method (`vlm-cl`, `vlm-rm`).
    pub fn open(spec: &str, options: &MethodOptions) -> Result<Method> {
        match spec.parse::<MethodKind>() {
            Ok(kind) if kind.is_training_free() => Method::training_free(kind, options),
            _ if Path::new(spec).is_dir() => Method::from_checkpoint(Path::new(spec), options.device),
            _ => Err(Error::setting(
                "method",
                spec,
                "not a checkpoint folder (made by `vita train --out DIR`) nor one of vlm-cl, vlm-rm, clock",
            )),
        }
    }

    /// Loads the checkpoint in `dir`, whichever method wrote it.
    pub fn from_checkpoint(dir: &Path, device: Device) -> Result<Method> {
        crate::cuda::require_device(device)?;
        // config.json read once; its method says which loader takes the header.
        let header = CheckpointHeader::read(dir)?;
        let model = match header.method().parse::<MethodKind>() {
            Ok(MethodKind::Vita) => {
                let (head, meta) = load_checkpoint_from(&header, device, Kind::Float)?;
                Model::Vita {
                    plain: Box::new(PlainHead::new(&head)?),
                    head,
                    meta: Box::new(meta),
                }
            }
            Ok(MethodKind::ClipFt | MethodKind::ClipGru) => {
                let (model, meta) = load_learned_from(&header, device, Kind::Float)?;
                Model::Learned {
                    plain: Box::new(PlainLearned::new(&model)?),
                    model,
                    meta: Box::new(meta),
                }
            }
            _ => {
                return Err(Error::invalid(
                    header.path().display(),
                    format!(
                        "unknown method '{}' (this vita knows vita, clip-ft, clip-gru)",
                        header.method()
                    ),
                ))
            }
        };
        Ok(Method {
            model,
            checkpoint: Some(dir.to_path_buf()),
        })
    }

    /// The training-free method `kind`; VLM-RM embeds its baseline prompt with
    /// `options.encoder` (which must be the encoder of the features it will score).
    pub fn training_free(kind: MethodKind, options: &MethodOptions) -> Result<Method> {
        let model = match kind {
            MethodKind::VlmCl => Model::VlmCl,
            MethodKind::Clock => Model::Clock,
            MethodKind::VlmRm => {
                let Some(dir) = &options.encoder else {
                    return Err(Error::setting("encoder", "", "vlm-rm needs the text embedding of its baseline prompt: give the encoder the features were made with"));
                };
                let alpha = options.vlm_rm.alpha;
                if !(alpha.is_finite() && (0.0..=1.0).contains(&alpha)) {
                    return Err(Error::setting("vlm_rm_alpha", alpha, "must be in [0, 1]"));
                }
                crate::cuda::require_device(options.device)?;
                let encoder = vita_encoder::Encoder::load(dir, options.device)?;
                Model::VlmRm {
                    baseline: encoder.encode_text(&options.vlm_rm.baseline_prompt)?,
                    config: options.vlm_rm.clone(),
                    encoder_hash: vita_artifacts::encoder_dir_hash(dir)?,
                }
            }
            other => {
                return Err(Error::setting(
                    "method",
                    other,
                    "is trained: load its checkpoint folder",
                ))
            }
        };
        Ok(Method {
            model,
            checkpoint: None,
        })
    }

    /// The checkpoint folder the method was loaded from (`None` for the training-free ones).
    pub fn checkpoint(&self) -> Option<&Path> {
        self.checkpoint.as_deref()
    }

    /// Which method this is.
    pub fn kind(&self) -> MethodKind {
        match &self.model {
            Model::Vita { .. } => MethodKind::Vita,
            Model::Learned { model, .. } => match model.method() {
                LearnedMethod::ClipFt => MethodKind::ClipFt,
                LearnedMethod::ClipGru => MethodKind::ClipGru,
            },
            Model::VlmCl => MethodKind::VlmCl,
            Model::Clock => MethodKind::Clock,
            Model::VlmRm { .. } => MethodKind::VlmRm,
        }
    }

    /// The embedding width the method needs, if it is fixed.
    pub fn embed_dim(&self) -> Option<usize> {
        match &self.model {
            Model::Vita { head, .. } => Some(head.config().embed_dim),
            Model::Learned { model, .. } => Some(model.config().embed_dim),
            Model::VlmCl | Model::Clock => None,
            Model::VlmRm { baseline, .. } => Some(baseline.len()),
        }
    }

    /// The test-time settings of a VITA checkpoint (`None` for the other methods).
    pub fn default_inner(&self) -> Option<InnerConfig> {
        match &self.model {
            Model::Vita { meta, .. } => Some(checkpoint_inner(meta)),
            _ => None,
        }
    }

    /// The stores a checkpoint was trained on (`None` for the training-free methods).
    pub fn trained_on(&self) -> Option<&[TrainingData]> {
        match &self.model {
            Model::Vita { meta, .. } => Some(&meta.data),
            Model::Learned { meta, .. } => Some(&meta.data),
            _ => None,
        }
    }

    /// A warning when the method was trained on features of another image-tower precision
    /// than `precision` (the features of the store it is about to score): the encoder is the
    /// same, the embeddings differ by more than rounding (int8: cosine ≈ 0.9998 to fp32).
    pub fn precision_note(&self, precision: Precision) -> Option<String> {
        let trained = self
            .trained_on()?
            .iter()
            .find(|d| d.precision != precision)?;
        Some(format!(
            "note: {} was trained on {} features ({}), these are {precision}: the values may \
             differ from those of {}-encoded features; encode with `precision` {} to match",
            self.checkpoint
                .as_ref()
                .map_or_else(|| "the method".to_string(), |d| d.display().to_string()),
            trained.precision,
            trained.store,
            trained.precision,
            trained.precision
        ))
    }

    /// The training window `w_tr` of a checkpoint trained on windows (VITA, CLIP-GRU).
    pub fn training_window(&self) -> Option<u64> {
        self.describe()["train"]["sampler"]["window_len"].as_u64()
    }

    /// The resolved config to record beside results: a checkpoint's `config.json`, or the
    /// training-free method's settings.
    pub fn describe(&self) -> serde_json::Value {
        let value = match &self.model {
            Model::Vita { meta, .. } => serde_json::to_value(meta),
            Model::Learned { meta, .. } => serde_json::to_value(meta),
            Model::VlmCl => Ok(serde_json::json!({"method": "vlm-cl"})),
            Model::Clock => Ok(serde_json::json!({"method": "clock"})),
            Model::VlmRm { config, .. } => {
                Ok(serde_json::json!({"method": "vlm-rm", "config": config}))
            }
        };
        value.unwrap_or(serde_json::Value::Null)
    }

    /// Features of another encoder than the method's (`encoder_hash`: an `encoder.json`'s
    /// sha256, as stores record it) are an error: a checkpoint trained on other features, or
    /// VLM-RM's baseline prompt embedded by another encoder, would give meaningless numbers.
    /// VLM-CL fits any features.
    pub fn check_encoder(&self, encoder_hash: &str) -> Result<()> {
        let mismatch = |store: &str, trained: &str| Error::EncoderMismatch {
            store: store.to_string(),
            trained: trained.to_string(),
            given: encoder_hash.to_string(),
        };
        let error = match &self.model {
            Model::VlmRm {
                encoder_hash: h, ..
            } if h != encoder_hash => Some(Error::setting(
                "encoder",
                "",
                format!("not the encoder the features were made with (encoder_hash {h}, theirs {encoder_hash}); vlm-rm embeds its baseline prompt with the features' encoder"),
            )),
            _ => self
                .trained_on()
                .unwrap_or_default()
                .iter()
                .find(|d| d.encoder_hash != encoder_hash)
                .map(|d| mismatch(&d.store, &d.encoder_hash)),
        };
        match (error, &self.checkpoint) {
            (None, _) => Ok(()),
            (Some(e), Some(dir)) => Err(e.context(dir.display().to_string())),
            (Some(e), None) => Err(e),
        }
    }

    /// A mode other than `vita` is an error for methods without test-time adaptation.
    fn check_mode(&self, mode: Mode) -> Result<()> {
        match (&self.model, mode) {
            (Model::Vita { .. }, _) | (_, Mode::Vita) => Ok(()),
            _ => Err(Error::setting(
                "mode",
                mode,
                format!("applies only to VITA checkpoints, not {}", self.kind()),
            )),
        }
    }

    /// The mode and test-time settings `options` resolve to: the checkpoint's unless
    /// overridden. Overrides are errors for methods without test-time adaptation.
    pub fn resolve(&self, options: &ScoreOptions) -> Result<(Mode, Option<InnerConfig>)> {
        let mode = options.mode.unwrap_or(Mode::Vita);
        self.check_mode(mode)?;
        let Some(mut inner) = self.default_inner() else {
            if options.inner_lr.is_some()
                || options.inner_steps.is_some()
                || options.window.is_some()
            {
                let (setting, value) = match (options.inner_lr, options.inner_steps, options.window)
                {
                    (Some(lr), _, _) => ("inner_lr", lr.to_string()),
                    (_, Some(steps), _) => ("inner_steps", steps.to_string()),
                    (_, _, w) => ("window", w.unwrap_or_default().to_string()),
                };
                return Err(Error::setting(
                    setting,
                    value,
                    format!(
                        "test-time settings apply only to VITA checkpoints, not {}",
                        self.kind()
                    ),
                ));
            }
            return Ok((mode, None));
        };
        inner.lr = options.inner_lr.unwrap_or(inner.lr);
        inner.steps = options.inner_steps.unwrap_or(inner.steps);
        inner.window = options.window.unwrap_or(inner.window);
        Ok((mode, Some(inner)))
    }

    /// Per-frame values of one trajectory with the method's own settings.
    pub fn score(&self, features: &TrajectoryFeatures) -> Result<Vec<f64>> {
        self.score_with(features, &ScoreOptions::default())
    }

    /// Per-frame values of one trajectory, with `options` overriding the test-time settings.
    ///
    /// # Shapes
    /// `features.image_embeds: [T, D]`, `features.text_embeds: [D]` → `T` values (in (0, 1)
    /// for the learned methods; VLM-CL and VLM-RM have their own ranges).
    pub fn score_with(
        &self,
        features: &TrajectoryFeatures,
        options: &ScoreOptions,
    ) -> Result<Vec<f64>> {
        let (frames, dim) = (features.frames, features.dim);
        if features.text_embeds.len() != dim || features.image_embeds.len() != frames * dim {
            return Err(Error::invalid(
                "features",
                format!(
                    "{} image values and {} text values do not make {frames} frames of width {dim}",
                    features.image_embeds.len(),
                    features.text_embeds.len()
                ),
            ));
        }
        let (mode, inner) = self.resolve(options)?;
        self.score_embeddings(
            &features.image_embeds,
            &features.text_embeds,
            mode,
            &inner.unwrap_or_default(),
        )
    }

    /// Per-frame values of `image [T, D]` (row-major) and `text [D]`; `mode` and `inner`
    /// apply to VITA (the others have no test-time adaptation; `mode` must be `vita`).
    pub fn score_embeddings(
        &self,
        image: &[f32],
        text: &[f32],
        mode: Mode,
        inner: &InnerConfig,
    ) -> Result<Vec<f64>> {
        let d = text.len();
        self.check_embed_width(d)?;
        if image.is_empty() || d == 0 || !image.len().is_multiple_of(d) {
            return Err(Error::invalid("features", "the trajectory has no frames"));
        }
        self.check_mode(mode)?;
        if self.streams(mode) {
            // Frame by frame, as `vita serve` scores: one path, the same values bit for bit.
            let mut episode = self.start_episode_with(text, mode, inner)?;
            return image
                .chunks(d)
                .map(|row| Ok(self.step_values(&mut episode, row)?.value))
                .collect();
        }
        Ok(match &self.model {
            // The causal modes by the head's plain-Rust copy made once at load (the same
            // values bit for bit as `ValueHead::score`, which would copy the head per call).
            Model::Vita { plain, .. }
                if mode != Mode::Trajectory && plain.embed_dim() == text.len() =>
            {
                plain.score(image, text, mode, inner)?
            }
            Model::Vita { head, .. } => head.score_features(image, text, mode, inner)?,
            Model::Learned { model, .. } => model.score_features(image, text)?,
            Model::Clock => {
                let frames = image.len() / d;
                (1..=frames).map(|t| t as f64 / frames as f64).collect()
            }
            Model::VlmCl | Model::VlmRm { .. } => {
                unreachable!("the training-free methods always stream")
            }
        })
    }

    /// Whether [`Method::score_embeddings`] scores frame by frame ([`Method::step_episode`]):
    /// on the CPU for every method and mode that can (not the clock, not `trajectory` mode);
    /// on a GPU the batched libtorch path is faster.
    fn streams(&self, mode: Mode) -> bool {
        match &self.model {
            Model::Vita { head, .. } => {
                head.device_kind().0 == Device::Cpu && mode != Mode::Trajectory
            }
            Model::Learned { model, .. } => model.var_store().device() == Device::Cpu,
            Model::VlmCl | Model::VlmRm { .. } => true,
            Model::Clock => false,
        }
    }

    /// Embeddings `width` wide are an error unless the method takes that width.
    pub(crate) fn check_embed_width(&self, width: usize) -> Result<()> {
        match self.embed_dim() {
            Some(want) if width != want => Err(Error::invalid(
                "features",
                format!(
                    "embeddings are {width} wide, {} needs {want} (the same encoder as its training stores)",
                    self.kind()
                ),
            )),
            _ => Ok(()),
        }
    }

    /// The VITA head's parameters on the CPU, for a VITA checkpoint.
    pub(crate) fn plain_head(&self) -> Option<&PlainHead> {
        match &self.model {
            Model::Vita { plain, .. } => Some(plain),
            _ => None,
        }
    }

    /// A learned baseline's parameters on the CPU.
    pub(crate) fn plain_learned(&self) -> Option<&PlainLearned> {
        match &self.model {
            Model::Learned { plain, .. } => Some(plain),
            _ => None,
        }
    }

    /// VLM-CL's or VLM-RM's value of one frame.
    pub(crate) fn training_free_value(&self, image: &[f32], text: &[f32]) -> Result<f64> {
        if image.len() != text.len() {
            return Err(Error::invalid(
                "features",
                format!(
                    "the image embedding is {} wide, the task's {}",
                    image.len(),
                    text.len()
                ),
            ));
        }
        Ok(match &self.model {
            Model::VlmCl => vita_baselines::vlm_cl(image, text)[0],
            Model::VlmRm {
                config, baseline, ..
            } => vita_baselines::vlm_rm(image, text, baseline, config.alpha)[0],
            _ => unreachable!("called for the training-free methods"),
        })
    }

    /// The VITA head, for a VITA checkpoint.
    pub fn value_head(&self) -> Option<&ValueHead> {
        match &self.model {
            Model::Vita { head, .. } => Some(head),
            _ => None,
        }
    }
}

/// A VITA checkpoint's test-time defaults. vita 0.1 recorded TTT-EX's window as 8 (its
/// default) whatever the training window was; for its checkpoints that 8 means the training
/// window `w_tr` (from vita 0.2 on, training records exactly that unless the config set
/// another).
fn checkpoint_inner(meta: &CheckpointMeta) -> InnerConfig {
    let mut inner = meta.inner;
    if meta.vita_version.starts_with("0.1.") && inner.window == InnerConfig::default().window {
        inner.window = meta.train.sampler.window_len;
    }
    inner
}
