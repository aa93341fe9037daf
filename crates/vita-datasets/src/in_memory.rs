//! Relabelling offline-RL data held in memory (what `vita relabel` does to an `.npz`, for a
//! caller that already has the arrays: a d3rlpy `MDPDataset`, a Python dict of numpy arrays).
//! The episodes are cut at the same ends, scored by the same path and turned into rewards by
//! the same [`RewardKind`]; nothing is read or written.

use vita_core::{Encoder, Error, Method, Result, ScoreOptions};

use crate::relabel::{episodes_of, provenance, RewardKind};

/// The per-step frames of a dataset in memory.
#[derive(Clone, Copy)]
pub enum StepFrames<'a> {
    /// `frames [N, H, W, 3]` RGB bytes, embedded by the encoder.
    Rgb {
        /// `N · H · W · 3` bytes, row-major.
        frames: &'a [u8],
        /// `H`.
        height: usize,
        /// `W`.
        width: usize,
    },
    /// `embeddings [N, D]`: each step's image embedding as the encoder gives it (unit rows).
    Embeddings {
        /// `N · D` values, row-major.
        image: &'a [f32],
        /// `D`.
        dim: usize,
    },
}

/// The task of every episode.
#[derive(Clone, Copy)]
pub enum StepTasks<'a> {
    /// One instruction for every episode.
    One(&'a str),
    /// One instruction per step (`tasks [N]`), constant within an episode.
    PerStep(&'a [String]),
    /// The task's text embedding `[D]`, for every episode (no encoder needed).
    Embedding(&'a [f32]),
}

/// What [`relabel_arrays`] does.
#[derive(Clone, Copy)]
pub struct ArraysPlan<'a> {
    /// Per-step episode ends: `terminals | timeouts` (the last step of each episode is true;
    /// steps after the last true one form a final, unfinished episode).
    pub ends: &'a [bool],
    /// The frames or their embeddings.
    pub frames: StepFrames<'a>,
    /// The task of every episode.
    pub tasks: StepTasks<'a>,
    /// `value` or `delta`.
    pub reward: RewardKind,
    /// The method's test-time settings.
    pub options: &'a ScoreOptions,
    /// Frames per encoder batch (as `vita relabel --batch`).
    pub batch: usize,
}

/// The new per-step columns.
#[derive(Debug, Clone, PartialEq)]
pub struct RelabelledArrays {
    /// `V_t` of every step, as `vita relabel` writes it (float32).
    pub values: Vec<f32>,
    /// The rewards from them.
    pub rewards: Vec<f32>,
    /// Episodes found.
    pub episodes: usize,
    /// How they were made, as `vita relabel` records it in `vita_relabel`.
    pub provenance: serde_json::Value,
}

/// Scores every episode of an in-memory dataset with `method` and gives its values and
/// rewards; `encoder` (the method's) embeds frames and task texts where the plan needs it.
/// Errors name the episode and the steps it spans.
pub fn relabel_arrays(
    method: &Method,
    encoder: Option<&Encoder>,
    plan: &ArraysPlan<'_>,
) -> Result<RelabelledArrays> {
    let encoder = check_plan(plan, encoder)?;
    let (mode, inner) = method.resolve(plan.options)?;
    let n = plan.ends.len();
    let mut values = Vec::with_capacity(n);
    let mut rewards = Vec::with_capacity(n);
    let episodes = episodes_of(plan.ends);
    let mut text_cache: Option<(&str, Vec<f32>)> = None;
    for (e, &(start, end)) in episodes.iter().enumerate() {
        let at = || format!("episode {e} (steps {start}..{end})");
        let text = match plan.tasks {
            StepTasks::Embedding(text) => text.to_vec(),
            StepTasks::One(task) => text_of(encoder, task, &mut text_cache, &at)?,
            StepTasks::PerStep(tasks) => text_of(encoder, &tasks[start], &mut text_cache, &at)?,
        };
        let image = episode_embeddings(plan, encoder, (start, end), &text, &at)?;
        let v = method
            .score_embeddings(&image, &text, mode, &inner.unwrap_or_default())
            .map_err(|err| err.context(at()))?;
        if let Some(t) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::invalid(
                at(),
                format!(
                    "the value at step {} is not finite; check the checkpoint and the frames",
                    start + t
                ),
            ));
        }
        rewards.extend(plan.reward.rewards(&v).into_iter().map(|r| r as f32));
        values.extend(v.into_iter().map(|x| x as f32));
    }
    let task = match plan.tasks {
        StepTasks::One(task) => Some(task),
        _ => None,
    };
    let settings = serde_json::json!({
        "input": "arrays in memory",
        "method": method.describe(),
        "checkpoint_sha256": crate::journal::checkpoint_sha256(method)?,
        "mode": mode,
        "inner": inner,
        "task": task,
    });
    let provenance = provenance(plan.reward, (episodes.len(), n), encoder, settings);
    Ok(RelabelledArrays {
        values,
        rewards,
        episodes: episodes.len(),
        provenance,
    })
}

/// Refuses a plan whose arrays disagree in length; the encoder where the plan needs one.
fn check_plan<'e>(
    plan: &ArraysPlan<'_>,
    encoder: Option<&'e Encoder>,
) -> Result<Option<&'e Encoder>> {
    let n = plan.ends.len();
    let rows = match plan.frames {
        StepFrames::Rgb {
            frames,
            height,
            width,
        } => frames.len() / (height * width * 3).max(1),
        StepFrames::Embeddings { image, dim } => image.len() / dim.max(1),
    };
    if n == 0 || rows != n {
        return Err(Error::invalid(
            "dataset",
            format!("{rows} frames for {n} steps: give one frame (or embedding) per step and at least one step"),
        ));
    }
    if let StepTasks::PerStep(tasks) = plan.tasks {
        if tasks.len() != n {
            return Err(Error::invalid(
                "tasks",
                format!("{} rows for {n} steps", tasks.len()),
            ));
        }
    }
    let needs_encoder = matches!(plan.frames, StepFrames::Rgb { .. })
        || !matches!(plan.tasks, StepTasks::Embedding(_));
    match (encoder, needs_encoder) {
        (None, true) => Err(Error::setting(
            "encoder",
            "",
            "is needed to embed frames or task texts: give the encoder the method was trained with",
        )),
        (encoder, _) => Ok(encoder),
    }
}

/// The image embeddings of the steps `start..end`: given (checked to be unit vectors), or
/// the frames embedded `plan.batch` at a time as `vita relabel` embeds them.
fn episode_embeddings(
    plan: &ArraysPlan<'_>,
    encoder: Option<&Encoder>,
    (start, end): (usize, usize),
    text: &[f32],
    at: &dyn Fn() -> String,
) -> Result<Vec<f32>> {
    match plan.frames {
        StepFrames::Embeddings { image, dim } => {
            let features = vita_core::TrajectoryFeatures {
                image_embeds: image[start * dim..end * dim].to_vec(),
                text_embeds: text.to_vec(),
                frames: end - start,
                dim,
            };
            vita_core::check_normalized(&at(), &features)?;
            Ok(features.image_embeds)
        }
        StepFrames::Rgb {
            frames,
            height,
            width,
        } => {
            let encoder = encoder.expect("checked by check_plan");
            let size = height * width * 3;
            let batch = plan.batch.max(1);
            let mut out = Vec::with_capacity((end - start) * encoder.embed_dim());
            for chunk in frames[start * size..end * size].chunks(size * batch) {
                let pixels = encoder.preprocess_rgb(chunk, height, width);
                out.extend(encoder.encode_preprocessed(&pixels, batch)?);
            }
            Ok(out)
        }
    }
}

/// The text embedding of `task`, from the cache when the last episode had the same task.
fn text_of<'t>(
    encoder: Option<&Encoder>,
    task: &'t str,
    cache: &mut Option<(&'t str, Vec<f32>)>,
    at: &dyn Fn() -> String,
) -> Result<Vec<f32>> {
    if task.trim().is_empty() {
        return Err(Error::invalid(
            at(),
            "has no task: its `tasks` row is blank; fill it or give `task`",
        ));
    }
    if let Some((cached, embeds)) = cache.as_ref() {
        if *cached == task {
            return Ok(embeds.clone());
        }
    }
    let embeds = encoder.expect("checked by the caller").encode_text(task)?;
    *cache = Some((task, embeds.clone()));
    Ok(embeds)
}
