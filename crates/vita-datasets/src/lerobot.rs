//! Values and rewards written back for LeRobot datasets: one Parquet row per frame, keyed
//! the dataset's way (`episode_index`, `frame_index`, `index`), so that pandas, pyarrow or
//! LeRobot's own tables join it on those columns.
//!
//! The input is a feature store made by `vita encode --lerobot` (its manifest keeps each
//! episode's `episode_index`, `task_index` and first `index`). Two tables:
//!
//! - [`Columns::Values`] (`vita score --format lerobot`): `value` (float64) and `delta`
//!   (float64, `V_t − V_{t−1}`, 0 at an episode's first frame: the progress made at that
//!   frame, as `vita serve` reports it).
//! - [`Columns::Rewards`] (`vita relabel --format lerobot`): `reward` (float32, `value` or
//!   `delta` as for `.npz` datasets: `V_{t+1} − V_t`, 0 at the last frame, the reward of the
//!   row's action) and `value` (float32).
//!
//! The file's key-value metadata `vita` holds the provenance (JSON: vita version, method and
//! checkpoint sha256, encoder hash, store, mode, η). It is written atomically (a temporary
//! file beside it, then renamed). Long runs resume: each finished episode goes to
//! `.<out>.lerobot.jsonl` beside the output; a rerun with the same settings skips them, and
//! the file is removed once the table is written.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{ArrayRef, Float32Array, Float64Array, Int64Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use serde::{Deserialize, Serialize};
use vita_store::{ManifestEntry, Store};

use crate::journal::Journal;
use crate::relabel::RewardKind;
use vita_core::Event;
use vita_core::{log, OnEvent};
use vita_core::{Error, Result};
use vita_core::{Method, ScoreOptions};

/// Which columns beside the keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Columns {
    /// `value` and `delta` (float64).
    Values,
    /// `reward` of this kind and `value` (float32).
    Rewards(RewardKind),
}

/// What [`write_lerobot_table`] does.
#[derive(Debug, Clone)]
pub struct LeRobotPlan {
    /// The feature store (made by `vita encode --lerobot`).
    pub store: PathBuf,
    /// The trajectories to write (empty: every one of the store).
    pub ids: Vec<String>,
    /// The Parquet file to write.
    pub out: PathBuf,
    /// Which columns.
    pub columns: Columns,
    /// The method's test-time settings.
    pub options: ScoreOptions,
}

/// What [`write_lerobot_table`] did.
#[derive(Debug, Clone, Serialize)]
pub struct LeRobotSummary {
    /// Episodes written.
    pub episodes: usize,
    /// Rows (frames) written.
    pub rows: usize,
    /// Episodes taken from the resume file of an interrupted run.
    pub resumed: usize,
    /// Mean of the `value` column.
    pub mean_value: f64,
    /// The provenance stored in the file's metadata under `vita`.
    pub provenance: serde_json::Value,
}

/// The resume file of `out`: `.<name>.lerobot.jsonl` beside it.
pub fn resume_file(out: &Path) -> PathBuf {
    crate::journal::resume_file(out, "lerobot")
}

#[derive(Serialize, Deserialize)]
struct Done {
    id: String,
    values: Vec<f64>,
    /// Its shard's size and modification time when it was scored.
    shard: serde_json::Value,
}

/// The store's entries to write, each from a LeRobot dataset, in `episode_index` order.
fn entries<'a>(store: &'a Store, plan: &LeRobotPlan) -> Result<Vec<&'a ManifestEntry>> {
    let mut chosen: Vec<&ManifestEntry> = if plan.ids.is_empty() {
        store.entries().iter().collect()
    } else {
        plan.ids
            .iter()
            .map(|id| {
                store.entry(id).ok_or_else(|| {
                    Error::invalid(
                        plan.store.display(),
                        format!("no trajectory '{id}' in manifest.jsonl"),
                    )
                })
            })
            .collect::<Result<_>>()?
    };
    if let Some(e) = chosen.iter().find(|e| e.lerobot.is_none()) {
        return Err(Error::invalid(
            plan.store.display(),
            format!("trajectory '{}' was not read from a LeRobot dataset, so it has no episode_index / frame_index to write; encode the dataset with `vita encode --lerobot DIR`", e.id),
        ));
    }
    chosen.sort_by_key(|e| {
        let l = e.lerobot.as_ref().expect("checked");
        (e.dataset.clone(), l.episode_index)
    });
    if let Some(w) = chosen.windows(2).find(|w| {
        w[0].dataset == w[1].dataset
            && w[0].lerobot.as_ref().map(|l| l.episode_index)
                == w[1].lerobot.as_ref().map(|l| l.episode_index)
    }) {
        return Err(Error::invalid(
            plan.store.display(),
            format!(
                "'{}' and '{}' are the same episode: give each once",
                w[0].id, w[1].id
            ),
        ));
    }
    Ok(chosen)
}

/// Scores the store's LeRobot episodes with `method` and writes the table `plan.out` (see the
/// module doc); progress in frames through `on_event`.
pub fn write_lerobot_table(
    method: &Method,
    plan: &LeRobotPlan,
    on_event: OnEvent<'_>,
) -> Result<LeRobotSummary> {
    let store = Store::open(&plan.store)?;
    method.check_encoder(&store.meta().encoder_hash)?;
    let (mode, inner) = method.resolve(&plan.options)?;
    let chosen = entries(&store, plan)?;
    check_whole_episodes(&chosen, plan)?;
    // Before any work: the output's folder, the lock on it, what a killed run left.
    let _lock = crate::journal::claim_output(&plan.out)?;
    let settings = settings_of(method, &store, plan, &chosen, mode, inner)?;
    // The shards as they are now: an episode whose shard has changed since (a store encoded
    // again in place) is scored again.
    let stamps = shard_stamps(&plan.store, &chosen);
    let resume = resume_file(&plan.out);
    let frames: HashMap<&str, (usize, &serde_json::Value)> = chosen
        .iter()
        .map(|e| (e.id.as_str(), (e.frames, &stamps[&e.shard])))
        .collect();
    // A line counts if its episode is asked for, whole, and its shard unchanged.
    let keep = |d: &Done| frames.get(d.id.as_str()) == Some(&(d.values.len(), &d.shard));
    let total = (chosen.len(), "episodes");
    let (mut journal, earlier) = Journal::open(&resume, &settings, keep, total, on_event)?;
    let mut done: HashMap<String, Vec<f64>> =
        earlier.into_iter().map(|d| (d.id, d.values)).collect();
    let resumed = done.len();
    let scoring = Scoring {
        method,
        mode,
        inner: inner.unwrap_or_default(),
        store: &store,
        plan,
        stamps: &stamps,
    };
    scoring.score_entries(&chosen, &mut done, &mut journal, on_event)?;
    let table = Table::build(&chosen, &done, plan.columns);
    let mut provenance = settings;
    provenance["rows"] = table.rows.into();
    write_table(&plan.out, table.batch, &provenance)?;
    journal.finish();
    let earlier = match resumed {
        0 => String::new(),
        n => format!(" ({n} from the interrupted run)"),
    };
    log(
        on_event,
        &format!(
            "wrote {}: {} episodes, {} rows{earlier}; mean value {:.4}",
            plan.out.display(),
            chosen.len(),
            table.rows,
            table.mean_value
        ),
    );
    Ok(LeRobotSummary {
        episodes: chosen.len(),
        rows: table.rows,
        resumed,
        mean_value: table.mean_value,
        provenance,
    })
}

/// Refuses rewards on trajectories that hold only some of their episode's frames.
fn check_whole_episodes(chosen: &[&ManifestEntry], plan: &LeRobotPlan) -> Result<()> {
    if let Columns::Rewards(_) = plan.columns {
        // A reward is for the step to the next frame: every frame must be there.
        if let Some(e) = chosen
            .iter()
            .find(|e| !e.lerobot.as_ref().expect("checked").is_whole(e.frames))
        {
            let l = e.lerobot.as_ref().expect("checked");
            return Err(Error::invalid(plan.store.display(), format!("trajectory '{}' holds {} of its episode's {} frames (stride {}): rewards need every frame; encode the dataset without `stride` and `max_frames`", e.id, e.frames, l.length, l.frame_stride)));
        }
    }
    Ok(())
}

/// The settings a resume journal must match (and the table's provenance records).
fn settings_of(
    method: &Method,
    store: &Store,
    plan: &LeRobotPlan,
    chosen: &[&ManifestEntry],
    mode: vita_core::Mode,
    inner: Option<vita_core::InnerConfig>,
) -> Result<serde_json::Value> {
    let checkpoint_sha256 = crate::journal::checkpoint_sha256(method)?;
    Ok(serde_json::json!({
        "vita_version": env!("CARGO_PKG_VERSION"),
        "method": method.describe(),
        "checkpoint_sha256": checkpoint_sha256,
        "encoder": format!("{} ({})", store.meta().encoder.model, store.meta().encoder.weights.label()),
        "encoder_hash": store.meta().encoder_hash,
        "store": std::fs::canonicalize(&plan.store).unwrap_or(plan.store.clone()),
        "camera": store.meta().source.camera,
        "mode": mode,
        "inner": inner,
        "columns": match plan.columns {
            Columns::Values => "value, delta".to_string(),
            Columns::Rewards(kind) => format!("reward ({kind}), value"),
        },
        "ids": chosen.iter().map(|e| e.id.as_str()).collect::<Vec<_>>(),
    }))
}

/// What scoring the chosen trajectories one by one needs.
struct Scoring<'a> {
    method: &'a Method,
    mode: vita_core::Mode,
    inner: vita_core::InnerConfig,
    store: &'a Store,
    plan: &'a LeRobotPlan,
    stamps: &'a HashMap<String, serde_json::Value>,
}

impl Scoring<'_> {
    /// Scores every chosen trajectory not `done` yet, each journalled as it is done
    /// (progress in frames).
    fn score_entries(
        &self,
        chosen: &[&ManifestEntry],
        done: &mut HashMap<String, Vec<f64>>,
        journal: &mut Journal,
        on_event: OnEvent<'_>,
    ) -> Result<()> {
        let todo: u64 = chosen
            .iter()
            .filter(|e| !done.contains_key(&e.id))
            .map(|e| e.frames as u64)
            .sum();
        on_event(Event::Begin {
            total: todo,
            unit: "frames",
        });
        for entry in chosen {
            if done.contains_key(&entry.id) {
                continue;
            }
            let f = self.store.features(entry)?;
            vita_core::check_normalized(
                &format!("{}#{}", self.plan.store.display(), entry.id),
                &f,
            )?;
            let values = self
                .method
                .score_embeddings(&f.image_embeds, &f.text_embeds, self.mode, &self.inner)
                .map_err(|e| e.context(format!("trajectory '{}'", entry.id)))?;
            if let Some(t) = values.iter().position(|v| !v.is_finite()) {
                return Err(Error::invalid(self.plan.store.display(), format!("trajectory '{}': the value of frame {t} is not finite; check the checkpoint and the features", entry.id)));
            }
            journal.append(&Done {
                id: entry.id.clone(),
                values: values.clone(),
                shard: self.stamps[&entry.shard].clone(),
            })?;
            done.insert(entry.id.clone(), values);
            on_event(Event::Advance {
                n: entry.frames as u64,
                message: &entry.id,
            });
        }
        on_event(Event::End);
        Ok(())
    }
}

/// Writes `batch` with `provenance` as the Parquet file `out` (atomically): in the footer's
/// key-value metadata (for any Parquet reader) and on the Arrow schema (pyarrow:
/// `table.schema.metadata[b"vita"]`).
fn write_table(out: &Path, batch: RecordBatch, provenance: &serde_json::Value) -> Result<()> {
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_key_value_metadata(Some(vec![KeyValue::new(
            "vita".to_string(),
            provenance.to_string(),
        )]))
        .build();
    let meta = HashMap::from([("vita".to_string(), provenance.to_string())]);
    let schema = Arc::new(batch.schema().as_ref().clone().with_metadata(meta));
    let batch = batch
        .with_schema(schema)
        .expect("the same fields with metadata");
    vita_artifacts::write_atomic_with(out, |tmp| {
        let file = std::fs::File::create(tmp)?;
        let mut writer = ArrowWriter::try_new(file, batch.schema(), Some(props))
            .map_err(std::io::Error::other)?;
        writer.write(&batch).map_err(std::io::Error::other)?;
        writer.close().map_err(std::io::Error::other)?;
        Ok(())
    })?;
    Ok(())
}

/// Size and modification time of every shard `chosen` lives in.
fn shard_stamps(store: &Path, chosen: &[&ManifestEntry]) -> HashMap<String, serde_json::Value> {
    let mut stamps = HashMap::new();
    for e in chosen {
        if stamps.contains_key(&e.shard) {
            continue;
        }
        let meta = std::fs::metadata(store.join("shards").join(&e.shard)).ok();
        let modified = meta
            .as_ref()
            .and_then(|m| m.modified().ok())
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map(|d| d.as_nanos().to_string());
        let stamp = serde_json::json!([meta.map(|m| m.len()), modified]);
        stamps.insert(e.shard.clone(), stamp);
    }
    stamps
}

/// The columns assembled.
struct Table {
    batch: RecordBatch,
    rows: usize,
    mean_value: f64,
}

impl Table {
    fn build(
        chosen: &[&ManifestEntry],
        done: &HashMap<String, Vec<f64>>,
        columns: Columns,
    ) -> Table {
        let (mut episode, mut frame, mut index) = (Vec::new(), Vec::new(), Vec::new());
        let (mut first, mut second) = (Vec::new(), Vec::new());
        for entry in chosen {
            let l = entry.lerobot.as_ref().expect("checked");
            let values = &done[&entry.id];
            for k in 0..values.len() {
                let (f, i) = l.frame(k);
                episode.push(l.episode_index);
                frame.push(f);
                index.push(i);
            }
            match columns {
                Columns::Values => {
                    first.extend(values);
                    second.extend((0..values.len()).map(|k| {
                        if k == 0 {
                            0.0
                        } else {
                            values[k] - values[k - 1]
                        }
                    }));
                }
                Columns::Rewards(kind) => {
                    first.extend(kind.rewards(values));
                    second.extend(values);
                }
            }
        }
        let rows = episode.len();
        let value_column = match columns {
            Columns::Values => &first,
            Columns::Rewards(_) => &second,
        };
        let mean_value = value_column.iter().sum::<f64>() / rows.max(1) as f64;
        let key = |name: &str| Field::new(name, DataType::Int64, false);
        let mut fields = vec![key("episode_index"), key("frame_index"), key("index")];
        let mut arrays: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from(episode)),
            Arc::new(Int64Array::from(frame)),
            Arc::new(Int64Array::from(index)),
        ];
        match columns {
            Columns::Values => {
                fields.push(Field::new("value", DataType::Float64, false));
                fields.push(Field::new("delta", DataType::Float64, false));
                arrays.push(Arc::new(Float64Array::from(first)));
                arrays.push(Arc::new(Float64Array::from(second)));
            }
            Columns::Rewards(_) => {
                let f32s = |v: Vec<f64>| {
                    Float32Array::from(v.into_iter().map(|x| x as f32).collect::<Vec<_>>())
                };
                fields.push(Field::new("reward", DataType::Float32, false));
                fields.push(Field::new("value", DataType::Float32, false));
                arrays.push(Arc::new(f32s(first)));
                arrays.push(Arc::new(f32s(second)));
            }
        }
        let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays)
            .expect("columns of one length and their declared types");
        Table {
            batch,
            rows,
            mean_value,
        }
    }
}
