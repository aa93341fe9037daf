//! One trajectory's features from wherever they are: a safetensors file, a store, a folder
//! of frames or a video (encoded on the fly), and scoring them with any [`Method`].

use std::path::{Path, PathBuf};

use tch::{Device, Kind, Tensor};
use vita_encoder::Encoder;
use vita_store::{Store, TrajectoryFeatures};
use vita_ttt::{InnerConfig, Mode};

use crate::error::{Error, Result};
use crate::method::{Method, ScoreOptions};

/// Where one trajectory's features come from.
#[derive(Debug, Clone)]
pub enum FeatureSource {
    /// A safetensors file with `image_embeds [T, D]` and `text_embeds [D]`.
    File(PathBuf),
    /// Trajectory `id` of a feature store.
    Store {
        /// The store folder.
        dir: PathBuf,
        /// The trajectory's id.
        id: String,
    },
    /// Frames (a folder of images in natural order, or a video file) encoded now.
    Encode {
        /// The folder or video.
        input: FrameInput,
        /// The task text.
        task: String,
        /// The encoder folder.
        encoder: PathBuf,
        /// Every `stride`-th frame.
        stride: usize,
        /// At most this many frames (after the stride).
        max_frames: Option<usize>,
        /// The most pixels a frame may have ([`vita_encoder::check_frame_size`]; default
        /// [`vita_encoder::DEFAULT_MAX_PIXELS`]).
        max_pixels: u64,
    },
}

/// Where the frames of [`FeatureSource::Encode`] are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameInput {
    /// A folder of `.jpg`/`.jpeg`/`.png` frames, in natural order.
    Folder(PathBuf),
    /// A video file, decoded by ffmpeg.
    Video(PathBuf),
}

impl FrameInput {
    /// The folder or the video file.
    pub fn path(&self) -> &Path {
        match self {
            FrameInput::Folder(p) | FrameInput::Video(p) => p,
        }
    }
}

/// Features loaded from a [`FeatureSource`].
#[derive(Debug, Clone)]
pub struct LoadedFeatures {
    /// The embeddings.
    pub features: TrajectoryFeatures,
    /// What they came from, for messages and reports (`store#id`, a path).
    pub input: String,
    /// The `encoder.json` hash of their encoder, where it is known (not for a bare file).
    pub encoder_hash: Option<String>,
}

impl FeatureSource {
    /// The encoder hash of the features, where it is known without loading them.
    pub fn encoder_hash(&self) -> Result<Option<String>> {
        Ok(match self {
            FeatureSource::File(_) => None,
            FeatureSource::Store { dir, .. } => Some(vita_store::read_meta(dir)?.encoder_hash),
            FeatureSource::Encode { encoder, .. } => {
                Some(vita_artifacts::encoder_dir_hash(encoder)?)
            }
        })
    }

    /// The image tower's precision of the features, where it is known without loading them
    /// (a store's record; `--encoder` encodes in fp32; `None` for a bare file).
    pub fn precision(&self) -> Result<Option<vita_artifacts::Precision>> {
        Ok(match self {
            FeatureSource::File(_) => None,
            FeatureSource::Store { dir, .. } => Some(vita_store::read_meta(dir)?.precision()),
            FeatureSource::Encode { .. } => Some(vita_artifacts::Precision::Fp32),
        })
    }

    /// Loads (or encodes) the features on `device`.
    pub fn load(&self, device: Device) -> Result<LoadedFeatures> {
        crate::cuda::require_device(device)?;
        let (features, input, encoder_hash) = match self {
            FeatureSource::File(path) => (read_features(path)?, path.display().to_string(), None),
            FeatureSource::Store { dir, id } => {
                let store = Store::open(dir)?;
                let hash = store.meta().encoder_hash.clone();
                let entry = entry_in(&store, dir, id)?;
                (
                    store.features(entry)?,
                    format!("{}#{id}", dir.display()),
                    Some(hash),
                )
            }
            FeatureSource::Encode {
                input,
                task,
                encoder,
                stride,
                max_frames,
                max_pixels,
            } => {
                let hash = vita_artifacts::encoder_dir_hash(encoder)?;
                let encoder = Encoder::load(encoder, device)?.with_max_pixels(*max_pixels);
                let features = match input {
                    FrameInput::Video(path) => {
                        encode_video(&encoder, path, task, *stride, *max_frames)?
                    }
                    FrameInput::Folder(dir) => {
                        let files = vita_store::image_files(dir)?;
                        if files.is_empty() {
                            return Err(Error::invalid(dir.display(), "no .jpg/.jpeg/.png frames"));
                        }
                        encode_frames(
                            &encoder,
                            &vita_store::select_frames(files, *stride, *max_frames),
                            task,
                        )?
                    }
                };
                (features, input.path().display().to_string(), Some(hash))
            }
        };
        Ok(LoadedFeatures {
            features,
            input,
            encoder_hash,
        })
    }
}

/// The manifest entry `id` of `store` (the folder `dir`), or an error naming both.
fn entry_in<'a>(store: &'a Store, dir: &Path, id: &str) -> Result<&'a vita_store::ManifestEntry> {
    store.entry(id).ok_or_else(|| {
        Error::invalid(
            dir.display(),
            format!("no trajectory '{id}' in manifest.jsonl"),
        )
    })
}

/// Reads a safetensors file with `image_embeds [T, D]` and `text_embeds [D]` (any float
/// kind; returned as f32).
pub fn read_features(path: &Path) -> Result<TrajectoryFeatures> {
    let bad = |reason: String| Error::invalid(path.display(), reason);
    if !path.is_file() {
        return Err(bad(
            "no such file; `features` takes a safetensors file with image_embeds [T, D] and \
             text_embeds [D] (CLIP embeddings, each row L2-normalized)"
                .to_string(),
        ));
    }
    if let Some(why) = vita_artifacts::safetensors_problem(path) {
        return Err(bad(why));
    }
    let tensors = Tensor::read_safetensors(path).map_err(|e| {
        Error::from(e).context(format!("{}: not a safetensors file", path.display()))
    })?;
    let get = |name: &str| {
        tensors
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, t)| t.shallow_clone())
            .ok_or_else(|| {
                bad(format!(
                    "no tensor '{name}' (need image_embeds [T, D] and text_embeds [D])"
                ))
            })
    };
    let (image, text) = (get("image_embeds")?, get("text_embeds")?);
    if image.dim() != 2 || text.dim() != 1 || image.size()[1] != text.size()[0] {
        return Err(bad(format!(
            "image_embeds is {:?} and text_embeds {:?}; need [T, D] and [D]",
            image.size(),
            text.size()
        )));
    }
    let to_vec = |t: Tensor| Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1));
    let (frames, dim) = (image.size()[0] as usize, text.size()[0] as usize);
    Ok(TrajectoryFeatures {
        image_embeds: to_vec(image)?,
        text_embeds: to_vec(text)?,
        frames,
        dim,
    })
}

/// Refuses features whose rows are not unit vectors (the encoder L2-normalizes every
/// embedding, and the models were trained on such features): the error names the row, so a
/// user sees the features are at fault rather than the method's settings.
pub fn check_normalized(input: &str, f: &TrajectoryFeatures) -> Result<()> {
    match f.embedding_problem() {
        None => Ok(()),
        Some(problem) => Err(Error::invalid(
            input,
            format!("{problem}: the features are not CLIP embeddings as the encoder writes them; divide each row by its L2 norm"),
        )),
    }
}

/// Refuses a blank task text, as `vita score --task` does: the value of a trajectory for no
/// instruction means nothing.
pub fn check_task(task: &str) -> Result<()> {
    match task.trim().is_empty() {
        true => Err(Error::setting(
            "task",
            "",
            "must not be empty (give the task's instruction)",
        )),
        false => Ok(()),
    }
}

/// Encodes image files (in order) and the task text.
pub fn encode_frames(
    encoder: &Encoder,
    files: &[PathBuf],
    task: &str,
) -> Result<TrajectoryFeatures> {
    if files.is_empty() {
        return Err(Error::invalid("frames", "no .jpg/.jpeg/.png frames"));
    }
    let pixels = encoder.preprocess_files(files)?;
    features(encoder, &pixels, files.len(), task)
}

/// Decodes a video with ffmpeg (every `stride`-th frame, at most `max_frames`) and encodes
/// its frames and the task text.
pub fn encode_video(
    encoder: &Encoder,
    video: &Path,
    task: &str,
    stride: usize,
    max_frames: Option<usize>,
) -> Result<TrajectoryFeatures> {
    let (pixels, frames) = encoder.preprocess_video(video, stride, max_frames)?;
    if frames == 0 {
        return Err(Error::invalid(video.display(), "ffmpeg decoded no frames"));
    }
    features(encoder, &pixels, frames, task)
}

fn features(
    encoder: &Encoder,
    pixels: &[f32],
    frames: usize,
    task: &str,
) -> Result<TrajectoryFeatures> {
    Ok(TrajectoryFeatures {
        image_embeds: encoder.encode_preprocessed(pixels, 32)?,
        text_embeds: encoder.encode_text(task)?,
        frames,
        dim: encoder.embed_dim(),
    })
}

/// One trajectory scored by [`score_trajectory`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct ScoredTrajectory {
    /// The method's name.
    pub method: &'static str,
    /// The checkpoint folder (`None` for a training-free method).
    pub checkpoint: Option<String>,
    /// What the features came from.
    pub input: String,
    /// The mode the values were computed in.
    pub mode: Mode,
    /// VITA's test-time settings (`None` for the other methods).
    pub inner: Option<InnerConfig>,
    /// Frames scored.
    pub frames: usize,
    /// One value per frame.
    pub values: Vec<f64>,
    /// Their VOC; `None` for a single frame, where a correlation with time is undefined.
    pub voc: Option<f64>,
}

impl ScoredTrajectory {
    /// ` (mode, η × t_ep[, window])`, what `vita score` prints after the VOC; for `window`
    /// mode, whether the window was given (`window_given`), is the checkpoint's training
    /// window `trained` (`w_tr`), or its default.
    pub fn settings_note(&self, window_given: bool, trained: Option<u64>) -> String {
        match (&self.inner, self.mode) {
            (Some(i), Mode::Window) => {
                let whose = match (window_given, trained == Some(i.window as u64)) {
                    (true, _) => "",
                    (false, true) => ": the checkpoint's training window",
                    (false, false) => ": the checkpoint's default",
                };
                format!(
                    " ({} mode, η {} × {}, window {} frames{whose})",
                    self.mode, i.lr, i.steps, i.window
                )
            }
            (Some(_), Mode::Frozen) => " (frozen mode: no update)".to_string(),
            (Some(i), mode) => format!(" ({mode} mode, η {} × {})", i.lr, i.steps),
            (None, _) => String::new(),
        }
    }
}

/// Loads the features of `source`, checks that they come from the method's encoder (see
/// [`Method::check_encoder`]), scores them and takes their VOC. Non-finite
/// embeddings and values that diverge are errors that say what to do.
pub fn score_trajectory(
    method: &Method,
    source: &FeatureSource,
    options: &ScoreOptions,
    device: Device,
) -> Result<ScoredTrajectory> {
    if let Some(hash) = source.encoder_hash()? {
        method.check_encoder(&hash)?;
    }
    let LoadedFeatures {
        features, input, ..
    } = source.load(device)?;
    if let FeatureSource::File(_) = source {
        // A file made by hand (a store's and an encoder's features are unit vectors).
        check_normalized(&input, &features)?;
    }
    score_features(method, features, input, options)
}

/// Scores the trajectories `ids` of the store `dir` (in that order), opening the store once:
/// [`score_trajectory`] on each, for the cost of one call. An id the store lacks is an error
/// naming it, before anything is scored.
pub fn score_store(
    method: &Method,
    dir: &Path,
    ids: &[String],
    options: &ScoreOptions,
    device: Device,
) -> Result<Vec<ScoredTrajectory>> {
    crate::cuda::require_device(device)?;
    let store = Store::open(dir)?;
    method.check_encoder(&store.meta().encoder_hash)?;
    let entries = ids
        .iter()
        .map(|id| entry_in(&store, dir, id))
        .collect::<Result<Vec<_>>>()?;
    entries
        .into_iter()
        .map(|entry| {
            let input = format!("{}#{}", dir.display(), entry.id);
            score_features(method, store.features(entry)?, input, options)
        })
        .collect()
}

/// [`score_trajectory`] on features already loaded (and checked against the encoder);
/// `input` names them in messages. Embeddings that hold NaN and values that diverge are
/// errors that say what to do; unit norms are the caller's to check ([`check_normalized`]).
pub fn score_features(
    method: &Method,
    features: TrajectoryFeatures,
    input: String,
    options: &ScoreOptions,
) -> Result<ScoredTrajectory> {
    if features.frames == 0 {
        return Err(Error::invalid(&input, "the trajectory has no frames"));
    }
    let all = features.image_embeds.iter().chain(&features.text_embeds);
    if let Some(i) = all.clone().position(|v| !v.is_finite()) {
        return Err(Error::invalid(
            &input,
            format!("the embeddings hold NaN or Inf (value {i}); re-encode the trajectory"),
        ));
    }
    let (mode, inner) = method.resolve(options)?;
    let values = method
        .score_embeddings(
            &features.image_embeds,
            &features.text_embeds,
            mode,
            &inner.unwrap_or_default(),
        )
        .map_err(|e| e.context(input.clone()))?;
    if let Some(t) = values.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(&input, match inner {
            Some(i) => format!("the values diverged (not finite from frame {t} on) with inner lr {:?} x {} steps; lower `inner_lr` or `inner_steps`", i.lr, i.steps),
            None => format!("{} gave a non-finite value at frame {t}; check the features", method.kind()),
        }));
    }
    let voc = match values.len() {
        0 | 1 => None,
        _ => Some(vita_metrics::voc_spearman(&input, &values)?),
    };
    Ok(ScoredTrajectory {
        method: method.kind().name(),
        checkpoint: method.checkpoint().map(|p| p.display().to_string()),
        input,
        mode,
        inner,
        frames: values.len(),
        values,
        voc,
    })
}
