//! Zero-shot rewards for offline RL: an `.npz` dataset in the D4RL layout (flat per-step
//! arrays, episodes cut at `terminals` / `timeouts`) gets per-step rewards from any method's
//! values, computed episode by episode from its frames.
//!
//! The input's arrays: `rewards [N]`, `terminals [N]` and / or `timeouts [N]` (bool or
//! numbers), the frames as `frames [N, H, W, 3]` uint8 or `frame_paths [N]` (image files,
//! relative to the dataset's folder), and the task text per step in `tasks [N]` (constant
//! within an episode) unless [`RelabelPlan::task`] gives one for all; `observations`,
//! `actions` and anything else are copied through untouched. The output is the same archive
//! with `rewards` replaced, the original kept as `rewards_env` (unless the input already has
//! one: relabelling a relabelled file keeps the simulator's reward), the per-step `values`,
//! and `vita_relabel`, a JSON string saying how it was made. It loads straight into
//! d3rlpy's `MDPDataset(observations, actions, rewards, terminals, timeouts)`.
//!
//! Instead of frames, the embeddings can come from a feature store ([`Embeddings::Store`]):
//! then `episode_ids [N]` names each step's trajectory in the store (one id per episode, with
//! as many frames as the episode has steps), and the store's task text is used.
//!
//! Rewards (docs/METHOD.md, "Reward shaping"): `value` is `r_t = V_t`; `delta` is the potential
//! difference `r_t = V_{t+1} − V_t` within an episode, and 0 at its last step, which has no
//! next frame.
//!
//! Long datasets resume: every finished episode's values go to `.<out>.relabel.jsonl`
//! beside the output; a rerun with the same settings skips them, and the file is removed
//! once the output is written (atomically).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use vita_encoder::Encoder;
use vita_store::npz::{Dtype, Npy, NpzReader, NpzWriter};
use vita_store::Store;

use crate::journal::Journal;
use vita_core::Event;
use vita_core::OnEvent;
use vita_core::{Error, Result};
use vita_core::{InnerConfig, Method, Mode, ScoreOptions};

/// How values become rewards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardKind {
    /// `r_t = V_t`.
    Value,
    /// `r_t = V_{t+1} − V_t` (0 at an episode's last step).
    Delta,
}

impl RewardKind {
    /// The rewards of one episode's values.
    pub fn rewards(self, values: &[f64]) -> Vec<f64> {
        match self {
            RewardKind::Value => values.to_vec(),
            RewardKind::Delta => {
                let mut r: Vec<f64> = values.windows(2).map(|w| w[1] - w[0]).collect();
                if !values.is_empty() {
                    r.push(0.0);
                }
                r
            }
        }
    }
}

impl std::fmt::Display for RewardKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RewardKind::Value => "value",
            RewardKind::Delta => "delta",
        })
    }
}

/// Where the embeddings of the dataset's frames come from.
#[derive(Clone, Copy)]
pub enum Embeddings<'a> {
    /// The dataset's `frames` / `frame_paths`, embedded by `encoder` (exported in `dir`, whose
    /// `encoder.json` must be the one the method was trained with).
    Encode {
        /// The encoder.
        encoder: &'a Encoder,
        /// Its folder.
        dir: &'a Path,
    },
    /// A feature store holding every episode under its `episode_ids` entry.
    Store(&'a Path),
}

/// What [`relabel`] does.
#[derive(Debug, Clone)]
pub struct RelabelPlan {
    /// The input `.npz`.
    pub input: PathBuf,
    /// Where the relabelled `.npz` goes (not the input).
    pub output: PathBuf,
    /// The task text of every episode (instead of a `tasks` array).
    pub task: Option<String>,
    /// `value` or `delta`.
    pub reward: RewardKind,
    /// The method's test-time settings (mode, η, …).
    pub options: ScoreOptions,
    /// Frames per encoder batch.
    pub batch: usize,
    /// Input arrays left out of the output (the frames, say, once the rewards are in: a
    /// policy learner needs only states and actions). Everything else is copied.
    pub drop: Vec<String>,
}

/// Arrays the output writes anew (the input's are not copied).
const WRITTEN: [&str; 3] = ["rewards", "values", "vita_relabel"];

/// Arrays [`RelabelPlan::drop`] may not name: the output's own and the episode ends.
const KEPT: [&str; 6] = [
    WRITTEN[0],
    WRITTEN[1],
    WRITTEN[2],
    "rewards_env",
    "terminals",
    "timeouts",
];

/// What [`relabel`] did.
#[derive(Debug, Clone, Serialize)]
pub struct RelabelSummary {
    /// Episodes relabelled.
    pub episodes: usize,
    /// Steps (rows) relabelled.
    pub steps: usize,
    /// Episodes taken from the resume file of an earlier, interrupted run.
    pub resumed: usize,
    /// Mean of the new rewards.
    pub mean_reward: f64,
    /// The provenance written into the file (`vita_relabel`).
    pub provenance: serde_json::Value,
}

/// Where a dataset's frames are.
enum Frames {
    Array {
        height: usize,
        width: usize,
    },
    Paths(Vec<String>),
    /// One store id per episode.
    Store(Vec<String>),
}

/// One episode: rows `start..end` and its task.
#[derive(Debug, Clone, PartialEq)]
struct Episode {
    start: usize,
    end: usize,
    task: String,
}

/// One finished episode in the resume file.
#[derive(Debug, Serialize, Deserialize)]
struct ResumeLine {
    episode: usize,
    start: usize,
    values: Vec<f64>,
}

fn invalid(path: &Path, reason: impl Into<String>) -> Error {
    Error::invalid(path.display(), reason)
}

/// Cuts rows `0..n` into episodes at every row where `ends[row]` is set; rows after the last
/// end make a last episode.
pub(crate) fn episodes_of(ends: &[bool]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, &end) in ends.iter().enumerate() {
        if end {
            out.push((start, i + 1));
            start = i + 1;
        }
    }
    if start < ends.len() {
        out.push((start, ends.len()));
    }
    out
}

/// The resume file of `output`: `.<name>.relabel.jsonl` beside it.
pub fn resume_file(output: &Path) -> PathBuf {
    crate::journal::resume_file(output, "relabel")
}

/// The arrays of the D4RL layout (and of this module) that have one row per step.
const PER_STEP: [&str; 14] = [
    "observations",
    "next_observations",
    "actions",
    "rewards",
    "rewards_env",
    "values",
    "terminals",
    "timeouts",
    "frames",
    "frame_paths",
    "tasks",
    "episode_ids",
    "task_index",
    "infos/success",
];

/// Reads the dataset's layout and checks it: lengths, episodes, tasks, frames.
fn read_layout(
    npz: &mut NpzReader,
    plan: &RelabelPlan,
    from_store: bool,
) -> Result<(usize, Vec<Episode>, Frames)> {
    let path = &plan.input;
    let n = step_count(npz, path)?;
    let ends = episode_ends(npz, path, n)?;
    let episodes = episodes_with_tasks(npz, plan, from_store, &ends)?;
    let frames = if from_store {
        Frames::Store(store_ids(npz, path, &episodes)?)
    } else {
        frames_of(npz, path, &episodes)?
    };
    Ok((n, episodes, frames))
}

/// The steps `N` (the rows of `rewards`), with every per-step array checked to have `N` rows.
fn step_count(npz: &mut NpzReader, path: &Path) -> Result<usize> {
    if !npz.contains("rewards") {
        return Err(invalid(path, "no 'rewards' array: an offline-RL dataset has rewards [N] (and terminals, timeouts) per step"));
    }
    let n = npz.info("rewards")?.shape.first().copied().unwrap_or(0);
    if n == 0 {
        return Err(invalid(
            path,
            "'rewards' is empty or 0-d: there are no steps to relabel",
        ));
    }
    // Every per-step array has N rows (others, such as metadata, are copied as they are).
    for name in npz.names() {
        if !PER_STEP.contains(&name.as_str()) {
            continue;
        }
        let info = npz.info(&name)?;
        let rows = info.shape.first().copied();
        if rows != Some(n) {
            return Err(invalid(path, format!("array '{name}' has {} rows, 'rewards' has {n}: every per-step array needs one row per step", rows.map_or("no".to_string(), |r| r.to_string()))));
        }
    }
    Ok(n)
}

/// Whether each of the `n` steps ends its episode (`terminals` or `timeouts`).
fn episode_ends(npz: &mut NpzReader, path: &Path, n: usize) -> Result<Vec<bool>> {
    let flag = |npz: &mut NpzReader, name: &str| -> Result<Option<Vec<bool>>> {
        if !npz.contains(name) {
            return Ok(None);
        }
        let values = npz
            .read(name)?
            .to_f64()
            .map_err(|e| invalid(path, format!("array '{name}' {e}")))?;
        Ok(Some(values.iter().map(|&v| v != 0.0).collect()))
    };
    let terminals = flag(npz, "terminals")?;
    let timeouts = flag(npz, "timeouts")?;
    if terminals.is_none() && timeouts.is_none() {
        return Err(invalid(
            path,
            "neither 'terminals' nor 'timeouts': without them the episodes' ends are unknown",
        ));
    }
    Ok((0..n)
        .map(|i| {
            terminals.as_ref().is_some_and(|t| t[i]) || timeouts.as_ref().is_some_and(|t| t[i])
        })
        .collect())
}

/// The episodes cut at `ends`, each with its task (`--task`, its `tasks` rows, or none when
/// a store gives it).
fn episodes_with_tasks(
    npz: &mut NpzReader,
    plan: &RelabelPlan,
    from_store: bool,
    ends: &[bool],
) -> Result<Vec<Episode>> {
    let path = &plan.input;
    let tasks: Option<Vec<String>> = match (&plan.task, npz.contains("tasks")) {
        (Some(_), _) => None,
        // The store's trajectories carry their own task text.
        (None, _) if from_store => None,
        (None, true) => Some(
            npz.read("tasks")?
                .to_strings()
                .map_err(|e| invalid(path, format!("array 'tasks' {e}: it holds each step's task text")))?,
        ),
        (None, false) => {
            return Err(invalid(path, "no 'tasks' array: give the task text of every episode with `task`, or store tasks [N] (one string per step)"))
        }
    };
    let mut episodes = Vec::new();
    for (e, (start, end)) in episodes_of(ends).into_iter().enumerate() {
        let task = match (&plan.task, &tasks) {
            (Some(t), _) => t.clone(),
            (None, None) if from_store => String::new(),
            (None, Some(tasks)) => {
                let task = tasks[start].trim().to_string();
                if task.is_empty() {
                    return Err(invalid(path, format!("episode {e} (rows {start}..{end}) has no task: 'tasks' row {start} is blank; fill it or give `task`")));
                }
                if let Some(i) = (start..end).find(|&i| tasks[i].trim() != task) {
                    return Err(invalid(path, format!("episode {e} (rows {start}..{end}) changes task at row {i} ('{task}' then '{}'): one episode has one task; check terminals/timeouts", tasks[i].trim())));
                }
                task
            }
            (None, None) => unreachable!("checked above"),
        };
        episodes.push(Episode { start, end, task });
    }
    Ok(episodes)
}

/// Each episode's store id (`episode_ids`, one per step, the same within an episode).
fn store_ids(npz: &mut NpzReader, path: &Path, episodes: &[Episode]) -> Result<Vec<String>> {
    if !npz.contains("episode_ids") {
        return Err(invalid(path, "no 'episode_ids' array: with a store, each step needs the store id of its episode (episode_ids [N], one string per step)"));
    }
    let ids = npz
        .read("episode_ids")?
        .to_strings()
        .map_err(|e| invalid(path, format!("array 'episode_ids' {e}")))?;
    let mut per_episode = Vec::new();
    for (e, ep) in episodes.iter().enumerate() {
        let id = ids[ep.start].trim();
        if let Some(i) = (ep.start..ep.end).find(|&i| ids[i].trim() != id || id.is_empty()) {
            return Err(invalid(path, format!("episode {e} (rows {}..{}): 'episode_ids' row {i} is '{}', not the episode's one id '{id}'", ep.start, ep.end, ids[i].trim())));
        }
        per_episode.push(id.to_string());
    }
    Ok(per_episode)
}

/// Where the frames are: a `frames` array (its size from the header) or `frame_paths`.
fn frames_of(npz: &mut NpzReader, path: &Path, episodes: &[Episode]) -> Result<Frames> {
    if npz.contains("frames") {
        let info = npz.info("frames")?;
        return match (info.dtype, &info.shape[..]) {
            (Dtype::Uint(1), [_, h, w, 3]) if *h > 0 && *w > 0 => Ok(Frames::Array {
                height: *h,
                width: *w,
            }),
            _ => Err(invalid(
                path,
                format!(
                    "array 'frames' is {} {:?}: frames are uint8 [N, H, W, 3] (RGB)",
                    info.dtype.descr(),
                    info.shape
                ),
            )),
        };
    }
    if !npz.contains("frame_paths") {
        return Err(invalid(path, "no frames: store frames [N, H, W, 3] uint8 or frame_paths [N] (image files relative to the dataset's folder)"));
    }
    let paths = npz
        .read("frame_paths")?
        .to_strings()
        .map_err(|e| invalid(path, format!("array 'frame_paths' {e}")))?;
    if let Some(i) = paths.iter().position(|p| p.trim().is_empty()) {
        let e = episodes.iter().position(|ep| i < ep.end).unwrap_or(0);
        return Err(invalid(
            path,
            format!("episode {e}: 'frame_paths' row {i} is blank: every step needs its frame"),
        ));
    }
    Ok(Frames::Paths(paths))
}

/// Relabels `plan.input` with `method`'s values, writing `plan.output`; `encoder` embeds the
/// frames and task texts (it must be the encoder the method was trained with). Reports
/// progress in frames; see the module docs for the layout, the rewards and resuming.
pub fn relabel(
    method: &Method,
    embeddings: Embeddings<'_>,
    plan: &RelabelPlan,
    on_event: OnEvent<'_>,
) -> Result<RelabelSummary> {
    check_not_the_input(plan)?;
    // Before any work: the output's folder, the lock on it, what a killed run left.
    let _lock = crate::journal::claim_output(&plan.output)?;
    let (encoder, store) = match embeddings {
        Embeddings::Encode { encoder, dir } => (Some((encoder, dir)), None),
        Embeddings::Store(dir) => (None, Some((Store::open(dir)?, dir))),
    };
    let encoder_hash = match (&encoder, &store) {
        (Some((_, dir)), _) => vita_artifacts::encoder_dir_hash(dir)?,
        (None, Some((store, _))) => store.meta().encoder_hash.clone(),
        (None, None) => unreachable!("one of the two"),
    };
    method.check_encoder(&encoder_hash)?;
    let (mode, inner) = method.resolve(&plan.options)?;
    let mut npz = NpzReader::open(&plan.input)?;
    check_drop(&npz, plan)?;
    let (n, episodes, frames) = read_layout(&mut npz, plan, store.is_some())?;
    // The frames' size, from the array's header, against the encoder's limits (the rule of
    // every frame source) before any frame is read.
    if let (Frames::Array { height, width }, Some((encoder, _))) = (&frames, &encoder) {
        vita_encoder::check_frame_size(*width as u64, *height as u64, encoder.max_pixels())
            .map_err(|why| invalid(&plan.input, format!("array 'frames' holds frames of {why}")))?;
    }
    if let (Frames::Store(ids), Some((store, dir))) = (&frames, &store) {
        check_store_episodes(ids, &episodes, store, dir, &plan.input)?;
    }
    let store_dir = store.as_ref().map(|(_, dir)| *dir);
    let settings = settings_of(method, plan, &encoder_hash, store_dir, mode, inner)?;
    // Values of episodes an interrupted run finished.
    let (mut journal, mut values, resumed) =
        resume_values(&episodes, &settings, &plan.output, on_event)?;
    let rows = match &frames {
        Frames::Array { .. } => Some(npz.rows("frames")?),
        _ => None,
    };
    let scoring = Scoring {
        method,
        mode,
        inner: inner.unwrap_or_default(),
        plan,
        frames: &frames,
        encoder: encoder.map(|(encoder, _)| encoder),
        store: store.as_ref().map(|(store, _)| store),
        dataset_dir: plan
            .input
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default(),
    };
    scoring.score_episodes(&episodes, &mut values, &mut journal, rows, on_event)?;
    let columns = Columns::of(&episodes, &values, n, plan.reward);
    let encoder = encoder.map(|(encoder, _)| encoder);
    let provenance = provenance(plan.reward, (episodes.len(), n), encoder, settings);
    write_output(&mut npz, plan, &columns, &provenance)?;
    journal.finish();
    let mean_reward = columns.rewards.iter().map(|&r| f64::from(r)).sum::<f64>() / n as f64;
    Ok(RelabelSummary {
        episodes: episodes.len(),
        steps: n,
        resumed,
        mean_reward,
        provenance,
    })
}

/// What a relabelled dataset records of how it was made (`vita_relabel`): the version, the
/// date, the reward, the episodes and steps, the encoder's config and the `settings`.
pub(crate) fn provenance(
    reward: RewardKind,
    (episodes, steps): (usize, usize),
    encoder: Option<&Encoder>,
    settings: serde_json::Value,
) -> serde_json::Value {
    serde_json::json!({
        "kind": "vita-relabel",
        "vita_version": env!("CARGO_PKG_VERSION"),
        "created": vita_artifacts::date_utc(),
        "reward": reward,
        "rewards_env": "the input's rewards",
        "episodes": episodes,
        "steps": steps,
        "encoder": encoder.map(|e| serde_json::to_value(e.config()).unwrap_or_default()),
        "settings": settings,
    })
}

/// The resume journal of `output` and the values of the episodes it holds (an episode's
/// line kept only where it fits the episode, once), with how many there are.
fn resume_values(
    episodes: &[Episode],
    settings: &serde_json::Value,
    output: &Path,
    on_event: OnEvent<'_>,
) -> Result<(Journal, EpisodeValues, usize)> {
    let mut values: EpisodeValues = vec![None; episodes.len()];
    let mut seen = vec![false; episodes.len()];
    let keep = |done: &ResumeLine| {
        let fits = episodes
            .get(done.episode)
            .is_some_and(|e| e.start == done.start && e.end - e.start == done.values.len());
        fits && !std::mem::replace(&mut seen[done.episode], true)
    };
    let total = (episodes.len(), "episodes");
    let (journal, earlier) = Journal::open(&resume_file(output), settings, keep, total, on_event)?;
    let resumed = earlier.len();
    for done in earlier {
        values[done.episode] = Some(done.values);
    }
    Ok((journal, values, resumed))
}

/// Each episode's values, `None` until it is scored.
type EpisodeValues = Vec<Option<Vec<f64>>>;

/// What scoring the episodes one by one needs.
struct Scoring<'a> {
    method: &'a Method,
    mode: Mode,
    inner: InnerConfig,
    plan: &'a RelabelPlan,
    frames: &'a Frames,
    encoder: Option<&'a Encoder>,
    store: Option<&'a Store>,
    dataset_dir: PathBuf,
}

impl Scoring<'_> {
    /// Scores every episode without a value yet, in order, each journalled as it is done
    /// (progress in frames).
    fn score_episodes(
        &self,
        episodes: &[Episode],
        values: &mut [Option<Vec<f64>>],
        journal: &mut Journal,
        mut rows: Option<vita_store::npz::RowReader<'_>>,
        on_event: OnEvent<'_>,
    ) -> Result<()> {
        let todo: u64 = episodes
            .iter()
            .zip(values.iter())
            .filter(|(_, v)| v.is_none())
            .map(|(e, _)| (e.end - e.start) as u64)
            .sum();
        on_event(Event::Begin {
            total: todo,
            unit: "frames",
        });
        let mut text_cache: Option<(String, Vec<f32>)> = None;
        for (e, episode) in episodes.iter().enumerate() {
            let len = episode.end - episode.start;
            if values[e].is_some() {
                // The frames array is read in order, also past the episodes done earlier.
                if let Some(rows) = rows.as_mut() {
                    rows.skip_rows(len)
                        .map_err(|err| stopped(err.into(), journal))?;
                }
                continue;
            }
            let source = match (self.frames, self.encoder, self.store) {
                (Frames::Store(ids), _, Some(store)) => Source::Store(store, &ids[e]),
                (_, Some(encoder), _) => Source::Encode(encoder, &mut text_cache),
                _ => unreachable!("an encoder for frames, a store for ids"),
            };
            let v = self
                .score_episode(source, rows.as_mut(), episode, e)
                .map_err(|err| stopped(err, journal))?;
            journal.append(&ResumeLine {
                episode: e,
                start: episode.start,
                values: v.clone(),
            })?;
            values[e] = Some(v);
            on_event(Event::Advance {
                n: len as u64,
                message: &episode.task,
            });
        }
        on_event(Event::End);
        Ok(())
    }

    /// The values of episode `e`, checked to be finite.
    fn score_episode(
        &self,
        source: Source<'_>,
        rows: Option<&mut vita_store::npz::RowReader<'_>>,
        episode: &Episode,
        e: usize,
    ) -> Result<Vec<f64>> {
        let plan = self.plan;
        let (image, text) = embed_episode(
            source,
            self.frames,
            rows,
            plan,
            &self.dataset_dir,
            episode,
            e,
        )?;
        let v = self
            .method
            .score_embeddings(&image, &text, self.mode, &self.inner)
            .map_err(|err| {
                err.context(format!(
                    "episode {e} (rows {}..{})",
                    episode.start, episode.end
                ))
            })?;
        if let Some(t) = v.iter().position(|x| !x.is_finite()) {
            return Err(invalid(&plan.input, format!("episode {e}: the value at row {} is not finite; check the checkpoint and the frames", episode.start + t)));
        }
        Ok(v)
    }
}

/// An error after some episodes are done says that a rerun keeps them.
fn stopped(err: Error, journal: &Journal) -> Error {
    match journal.units() {
        0 => err,
        n => err.context(format!(
            "relabel stopped ({n} finished episode(s) are kept in {}; a rerun with the same settings resumes from there)",
            journal.path().display()
        )),
    }
}

/// Refuses an output that is the input file.
fn check_not_the_input(plan: &RelabelPlan) -> Result<()> {
    let same = std::fs::canonicalize(&plan.input)
        .ok()
        .zip(std::fs::canonicalize(&plan.output).ok());
    if plan.input == plan.output || same.is_some_and(|(a, b)| a == b) {
        return Err(Error::setting(
            "out",
            plan.output.display(),
            "is the input: write the relabelled dataset to another file (the input stays as it is)",
        ));
    }
    Ok(())
}

/// The settings a resume journal must match (and the provenance records): the input, the
/// method and its checkpoint's hash, the features' encoder, the scoring settings.
fn settings_of(
    method: &Method,
    plan: &RelabelPlan,
    encoder_hash: &str,
    store: Option<&Path>,
    mode: Mode,
    inner: Option<InnerConfig>,
) -> Result<serde_json::Value> {
    let checkpoint_sha256 = crate::journal::checkpoint_sha256(method)?;
    Ok(serde_json::json!({
        "input": std::fs::canonicalize(&plan.input).unwrap_or(plan.input.clone()),
        "input_bytes": std::fs::metadata(&plan.input).map(|m| m.len()).unwrap_or(0),
        "method": method.describe(),
        "checkpoint_sha256": checkpoint_sha256,
        "encoder_hash": encoder_hash,
        "store": store.map(|dir| std::fs::canonicalize(dir).unwrap_or(dir.to_path_buf())),
        "mode": mode,
        "inner": inner,
        "task": plan.task,
        "dropped": plan.drop,
    }))
}

/// Refuses a `--drop` of an array the output needs or the input lacks.
fn check_drop(npz: &NpzReader, plan: &RelabelPlan) -> Result<()> {
    for name in &plan.drop {
        if KEPT.contains(&name.as_str()) {
            return Err(Error::setting(
                "drop",
                name,
                format!(
                    "cannot be dropped: the relabelled dataset needs it ({} are always written)",
                    KEPT.join(", ")
                ),
            ));
        }
        if !npz.contains(name) {
            return Err(Error::setting(
                "drop",
                name,
                format!(
                    "is not an array of {} (it has {})",
                    plan.input.display(),
                    npz.names().join(", ")
                ),
            ));
        }
    }
    Ok(())
}

/// Checks that every episode's store trajectory exists and has one frame per step.
fn check_store_episodes(
    ids: &[String],
    episodes: &[Episode],
    store: &Store,
    dir: &Path,
    input: &Path,
) -> Result<()> {
    for (e, (id, ep)) in ids.iter().zip(episodes).enumerate() {
        let entry = store.entry(id).ok_or_else(|| {
            invalid(
                dir,
                format!("no trajectory '{id}' (episode_ids of episode {e}) in manifest.jsonl"),
            )
        })?;
        if entry.frames != ep.end - ep.start {
            return Err(invalid(input, format!("episode {e} (rows {}..{}) has {} steps, its store trajectory '{id}' {} frames: encode the episode's every frame (no `stride`)", ep.start, ep.end, ep.end - ep.start, entry.frames)));
        }
    }
    Ok(())
}

/// The `values` and `rewards` columns of every row, from each episode's values.
struct Columns {
    values: Vec<f32>,
    rewards: Vec<f32>,
}

impl Columns {
    fn of(
        episodes: &[Episode],
        values: &[Option<Vec<f64>>],
        n: usize,
        reward: RewardKind,
    ) -> Columns {
        let mut all_values = vec![0f32; n];
        let mut rewards = vec![0f32; n];
        for (episode, v) in episodes.iter().zip(values) {
            let v = v.as_ref().expect("every episode scored");
            for (i, (value, r)) in v.iter().zip(reward.rewards(v)).enumerate() {
                all_values[episode.start + i] = *value as f32;
                rewards[episode.start + i] = r as f32;
            }
        }
        Columns {
            values: all_values,
            rewards,
        }
    }
}

/// The relabelled archive: the input's arrays (but those dropped or rewritten), the old
/// rewards as `rewards_env`, the new `rewards` and `values`, and the provenance.
fn write_output(
    npz: &mut NpzReader,
    plan: &RelabelPlan,
    columns: &Columns,
    provenance: &serde_json::Value,
) -> Result<()> {
    let n = columns.values.len();
    let mut out = NpzWriter::new();
    for name in npz.names() {
        if !WRITTEN.contains(&name.as_str()) && !plan.drop.contains(&name) {
            out.copy(&name, &name);
        }
    }
    if !npz.contains("rewards_env") {
        out.copy("rewards_env", "rewards");
    }
    out.add("rewards", Npy::from_f32(vec![n], &columns.rewards));
    out.add("values", Npy::from_f32(vec![n], &columns.values));
    out.add(
        "vita_relabel",
        Npy::text(&serde_json::to_string(provenance).expect("json")),
    );
    out.write(&plan.output, Some(npz))?;
    Ok(())
}

/// Where one episode's embeddings come from.
enum Source<'a> {
    /// Its trajectory in the store.
    Store(&'a Store, &'a str),
    /// Its frames through the encoder; the task text's embedding is kept for the next episode.
    Encode(&'a Encoder, &'a mut Option<(String, Vec<f32>)>),
}

/// The image embeddings `[T, D]` and the text embedding of episode `e`; `rows` reads the
/// frames array at the episode's first row. The frames are read, preprocessed and encoded
/// `plan.batch` at a time, so an episode of any length needs the memory of one batch of
/// pixels and its `T × D` embeddings.
fn embed_episode(
    source: Source<'_>,
    frames: &Frames,
    mut rows: Option<&mut vita_store::npz::RowReader<'_>>,
    plan: &RelabelPlan,
    dataset_dir: &Path,
    episode: &Episode,
    e: usize,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let at = || format!("episode {e} (rows {}..{})", episode.start, episode.end);
    match source {
        Source::Store(store, id) => {
            let f = store.features(store.entry(id).expect("checked before"))?;
            vita_core::check_normalized(&format!("{}#{id}", store.dir().display()), &f)?;
            Ok((f.image_embeds, f.text_embeds))
        }
        Source::Encode(encoder, text_cache) => {
            let batch = plan.batch.max(1);
            let files = match frames {
                Frames::Paths(paths) => frame_files(&plan.input, dataset_dir, paths, episode, e)?,
                _ => Vec::new(),
            };
            let len = episode.end - episode.start;
            let mut image = Vec::with_capacity(len * encoder.embed_dim());
            for chunk in (0..len).step_by(batch) {
                let k = batch.min(len - chunk);
                let pixels = match (frames, rows.as_deref_mut()) {
                    (Frames::Array { height, width }, Some(rows)) => {
                        encoder.preprocess_rgb(&rows.next_rows(k)?, *height, *width)
                    }
                    (Frames::Paths(_), _) => encoder
                        .preprocess_files(&files[chunk..chunk + k])
                        .map_err(|err| Error::from(err).context(at()))?,
                    _ => unreachable!("rows exist for an array"),
                };
                image.extend(encoder.encode_preprocessed(&pixels, batch)?);
            }
            let text = match text_cache.as_ref() {
                Some((t, embeds)) if *t == episode.task => embeds.clone(),
                _ => {
                    let embeds = encoder.encode_text(&episode.task)?;
                    *text_cache = Some((episode.task.clone(), embeds.clone()));
                    embeds
                }
            };
            Ok((image, text))
        }
    }
}

/// The image files of one episode, checked to exist and to share the first frame's size.
fn frame_files(
    input: &Path,
    dir: &Path,
    paths: &[String],
    episode: &Episode,
    e: usize,
) -> Result<Vec<PathBuf>> {
    let files: Vec<PathBuf> = paths[episode.start..episode.end]
        .iter()
        .map(|p| dir.join(p))
        .collect();
    let mut first: Option<(u32, u32)> = None;
    for (i, file) in files.iter().enumerate() {
        let row = episode.start + i;
        let size = image_size(file).map_err(|why| {
            invalid(
                input,
                format!(
                    "episode {e}: 'frame_paths' row {row} ({}): {why}",
                    file.display()
                ),
            )
        })?;
        match first {
            None => first = Some(size),
            Some(want) if want != size => {
                return Err(invalid(input, format!("episode {e}: frame at row {row} ({}) is {}x{}, the episode's first is {}x{}: one episode's frames share a size", file.display(), size.0, size.1, want.0, want.1)))
            }
            Some(_) => {}
        }
    }
    Ok(files)
}

fn image_size(file: &Path) -> std::result::Result<(u32, u32), String> {
    let bytes = std::fs::read(file).map_err(|e| e.to_string())?;
    vita_encoder::image_dimensions(&bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episodes_cut_at_ends_and_keep_a_trailing_one() {
        assert_eq!(
            episodes_of(&[false, true, false, false, true]),
            vec![(0, 2), (2, 5)]
        );
        assert_eq!(episodes_of(&[false, true, false]), vec![(0, 2), (2, 3)]);
        assert_eq!(episodes_of(&[true]), vec![(0, 1)]);
    }

    #[test]
    fn rewards_follow_the_spec() {
        let v = [0.1, 0.4, 0.3];
        assert_eq!(RewardKind::Value.rewards(&v), v.to_vec());
        let d = RewardKind::Delta.rewards(&v);
        assert!((d[0] - 0.3).abs() < 1e-12 && (d[1] + 0.1).abs() < 1e-12 && d[2] == 0.0);
        assert_eq!(RewardKind::Delta.rewards(&[0.5]), vec![0.0]);
    }

    #[test]
    fn the_resume_file_sits_beside_the_output() {
        assert_eq!(
            resume_file(Path::new("/d/out.npz")),
            Path::new("/d/.out.npz.relabel.jsonl")
        );
    }
}
