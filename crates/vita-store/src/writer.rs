//! Writing a store: resumable, crash-safe, one shard at a time.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::atomic::{append_synced, remove_temporaries, write_atomic};
use crate::error::{io, Error, Result};
use crate::format::{Compute, ErrorRecord, ManifestEntry, StoreMeta, STORE_SCHEMA_VERSION};
use crate::shard::{write_shard, Shard, TrajectoryFeatures};

/// When a shard is written out (whichever comes first). A crash loses at most the pending
/// shard, so for slow encoders the time limit bounds the work lost.
#[derive(Debug, Clone, Copy)]
pub struct FlushPolicy {
    /// Trajectories per shard.
    pub max_trajectories: usize,
    /// Frames per shard.
    pub max_frames: usize,
    /// Age of the oldest pending trajectory.
    pub max_age: Duration,
}

impl Default for FlushPolicy {
    fn default() -> Self {
        FlushPolicy {
            max_trajectories: 256,
            max_frames: 8192,
            max_age: Duration::from_secs(30),
        }
    }
}

/// Adds trajectories to a store folder, skipping those it already holds.
///
/// Shards are written atomically and each carries its own manifest entries, so after a crash
/// at any moment [`StoreWriter::open`] finds every complete shard, rebuilds `manifest.jsonl`
/// from them and deletes temporaries; only the trajectories of the shard being written are
/// done again.
pub struct StoreWriter {
    // Held while the writer lives: a second writer of the folder is refused at once.
    _lock: vita_artifacts::FolderLock,
    first_compute: Option<Compute>,
    dir: PathBuf,
    meta: StoreMeta,
    done: HashSet<String>,
    pending: Vec<(ManifestEntry, TrajectoryFeatures)>,
    pending_frames: usize,
    pending_since: Option<Instant>,
    next_shard: usize,
    policy: FlushPolicy,
    written: usize,
    errors: usize,
}

/// What a writer did, returned by [`StoreWriter::finish`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteSummary {
    /// Trajectories in the store now.
    pub trajectories: usize,
    /// Trajectories added by this writer.
    pub added: usize,
    /// Trajectories skipped with an error by this writer.
    pub errors: usize,
}

pub(crate) const SHARDS_DIR: &str = "shards";

/// File names of the complete shards in `dir/shards`, sorted.
pub(crate) fn shard_files(dir: &Path) -> Result<Vec<String>> {
    let shards = dir.join(SHARDS_DIR);
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&shards).map_err(io(&shards))? {
        let name = entry
            .map_err(io(&shards))?
            .file_name()
            .to_string_lossy()
            .into_owned();
        if name.ends_with(".safetensors") && !name.starts_with('.') {
            names.push(name);
        }
    }
    names.sort();
    Ok(names)
}

/// Writes `manifest.jsonl` from `entries` atomically.
pub(crate) fn write_manifest(dir: &Path, entries: &[ManifestEntry]) -> Result<()> {
    let mut text = String::new();
    for e in entries {
        text.push_str(&serde_json::to_string(e).expect("entry serializes"));
        text.push('\n');
    }
    write_atomic(&dir.join("manifest.jsonl"), text.as_bytes())
}

pub(crate) fn write_meta(dir: &Path, meta: &StoreMeta) -> Result<()> {
    let mut text = serde_json::to_string_pretty(meta).expect("meta serializes");
    text.push('\n');
    write_atomic(&dir.join("store.json"), text.as_bytes())
}

/// Reads and checks a store's `dir/store.json` alone (not its manifest): what it was encoded
/// with. Errors name the file.
pub fn read_meta(dir: &Path) -> Result<StoreMeta> {
    let path = dir.join("store.json");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let meta: StoreMeta = serde_json::from_str(&text).map_err(|source| Error::Json {
        path: path.clone(),
        line: Some(source.line()),
        source,
    })?;
    if meta.schema_version != STORE_SCHEMA_VERSION {
        return Err(Error::Malformed {
            path,
            line: None,
            reason: format!(
                "schema_version {} (this vita reads {STORE_SCHEMA_VERSION}); re-encode with this version",
                meta.schema_version
            ),
        });
    }
    Ok(meta)
}

impl StoreWriter {
    /// The compute settings of the run that created the store (this one's for a new store;
    /// `None` for a store that did not record them).
    pub fn first_compute(&self) -> Option<&Compute> {
        self.first_compute.as_ref()
    }

    /// Opens `dir` for writing: creates it with `meta`, or resumes it when it already holds a
    /// store made with the same settings (another encoder, input or option is an error that
    /// names the setting). Holds the folder's [`FolderLock`](vita_artifacts::FolderLock) until
    /// dropped: while one writer has it open, another fails at once, naming the first.
    pub fn open(dir: &Path, meta: StoreMeta, policy: FlushPolicy) -> Result<Self> {
        let lock = vita_artifacts::FolderLock::acquire(dir)?;
        std::fs::create_dir_all(dir.join(SHARDS_DIR)).map_err(io(dir))?;
        remove_temporaries(dir)?;
        remove_temporaries(&dir.join(SHARDS_DIR))?;
        let mut done = HashSet::new();
        let mut next_shard = 0;
        let mut first_compute = meta.compute.clone();
        if dir.join("store.json").is_file() {
            let existing = read_meta(dir)?;
            check_same_settings(dir, &existing, &meta)?;
            first_compute = existing.compute.clone();
            // The shards are the truth; the manifest is rebuilt from them.
            let mut entries = Vec::new();
            for name in shard_files(dir)? {
                let path = dir.join(SHARDS_DIR).join(&name);
                let shard = Shard::read(&path).map_err(|e| Error::Invalid {
                    dir: dir.to_path_buf(),
                    reason: format!(
                        "shard {} cannot be read ({}); it was damaged after it was written \
                         (a copy cut short, a full disk): delete that file and run again, and \
                         the trajectories it held are encoded again",
                        path.display(),
                        std::error::Error::source(&e).map_or(e.to_string(), |s| s.to_string())
                    ),
                })?;
                if let Some(n) = name
                    .strip_prefix("shard-")
                    .and_then(|s| s.strip_suffix(".safetensors"))
                {
                    next_shard = next_shard.max(n.parse::<usize>().map_or(0, |n| n + 1));
                }
                for entry in shard.entries {
                    done.insert(entry.id.clone());
                    entries.push(entry);
                }
            }
            write_manifest(dir, &entries)?;
        } else {
            write_meta(dir, &meta)?;
            write_manifest(dir, &[])?;
        }
        // Errors are found again: failed trajectories are retried on every run.
        write_atomic(&dir.join("errors.jsonl"), b"")?;
        Ok(StoreWriter {
            _lock: lock,
            first_compute,
            dir: dir.to_path_buf(),
            meta,
            done,
            pending: Vec::new(),
            pending_frames: 0,
            pending_since: None,
            next_shard,
            policy,
            written: 0,
            errors: 0,
        })
    }

    /// Whether the store already holds trajectory `id` (a rerun skips it).
    pub fn contains(&self, id: &str) -> bool {
        self.done.contains(id)
    }

    /// How many trajectories the store holds (written or pending).
    pub fn len(&self) -> usize {
        self.done.len()
    }

    /// Whether the store holds no trajectory yet.
    pub fn is_empty(&self) -> bool {
        self.done.is_empty()
    }

    /// Adds one trajectory; writes a shard when the flush policy says so. `entry.shard` is set
    /// here. Errors on a duplicate id, features whose size does not match `entry.frames`
    /// and the store's width, or a row that is not a finite unit vector
    /// ([`crate::features_problem`]): a store holds only what an encoder writes.
    pub fn add(&mut self, mut entry: ManifestEntry, features: TrajectoryFeatures) -> Result<()> {
        let dim = self.meta.embed_dim;
        if features.dim != dim || features.image_embeds.len() != entry.frames * dim {
            return Err(Error::Shape {
                id: entry.id,
                what: "image_embeds",
                expected: entry.frames * dim,
                got: features.image_embeds.len(),
            });
        }
        if features.text_embeds.len() != dim {
            return Err(Error::Shape {
                id: entry.id,
                what: "text_embeds",
                expected: dim,
                got: features.text_embeds.len(),
            });
        }
        if let Some(problem) = features.embedding_problem() {
            return Err(Error::Invalid {
                dir: self.dir.clone(),
                reason: format!(
                    "trajectory '{}': {problem}; divide each row by its L2 norm before adding it",
                    entry.id
                ),
            });
        }
        if !self.done.insert(entry.id.clone()) {
            return Err(Error::Invalid {
                dir: self.dir.clone(),
                reason: format!("trajectory id '{}' appears twice in the input", entry.id),
            });
        }
        entry.shard = shard_name(self.next_shard);
        self.pending_frames += entry.frames;
        self.pending_since.get_or_insert_with(Instant::now);
        self.pending.push((entry, features));
        let age = self.pending_since.map_or(Duration::ZERO, |t| t.elapsed());
        if self.pending.len() >= self.policy.max_trajectories
            || self.pending_frames >= self.policy.max_frames
            || age >= self.policy.max_age
        {
            self.flush()?;
        }
        Ok(())
    }

    /// Records a skipped trajectory in `errors.jsonl`.
    pub fn record_error(&mut self, record: &ErrorRecord) -> Result<()> {
        self.errors += 1;
        let mut line = serde_json::to_string(record).expect("record serializes");
        line.push('\n');
        append_synced(&self.dir.join("errors.jsonl"), line.as_bytes())
    }

    /// Writes the pending trajectories as one shard and appends them to the manifest.
    pub fn flush(&mut self) -> Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let name = shard_name(self.next_shard);
        write_shard(&self.dir.join(SHARDS_DIR).join(&name), &self.pending)?;
        let mut lines = String::new();
        for (entry, _) in &self.pending {
            lines.push_str(&serde_json::to_string(entry).expect("entry serializes"));
            lines.push('\n');
        }
        append_synced(&self.dir.join("manifest.jsonl"), lines.as_bytes())?;
        self.written += self.pending.len();
        self.pending.clear();
        self.pending_frames = 0;
        self.pending_since = None;
        self.next_shard += 1;
        Ok(())
    }

    /// Flushes what is pending and reports.
    pub fn finish(mut self) -> Result<WriteSummary> {
        self.flush()?;
        Ok(WriteSummary {
            trajectories: self.done.len(),
            added: self.written,
            errors: self.errors,
        })
    }
}

fn shard_name(index: usize) -> String {
    format!("shard-{index:05}.safetensors")
}

fn check_same_settings(dir: &Path, found: &StoreMeta, asked: &StoreMeta) -> Result<()> {
    let mismatch = |field: &str, f: String, a: String| Error::SettingsMismatch {
        dir: dir.to_path_buf(),
        field: field.to_string(),
        found: f,
        asked: a,
    };
    if found.encoder_hash != asked.encoder_hash {
        return Err(mismatch(
            "encoder",
            format!(
                "{} ({})",
                found.encoder.model,
                &found.encoder_hash[..12.min(found.encoder_hash.len())]
            ),
            format!(
                "{} ({})",
                asked.encoder.model,
                &asked.encoder_hash[..12.min(asked.encoder_hash.len())]
            ),
        ));
    }
    if found.source != asked.source {
        return Err(mismatch(
            "input",
            serde_json::to_string(&found.source).expect("serializes"),
            serde_json::to_string(&asked.source).expect("serializes"),
        ));
    }
    if found.shard != asked.shard {
        let show = |s: &Option<crate::format::ShardSpec>| {
            s.map_or("none".to_string(), |s| format!("{}/{}", s.index, s.count))
        };
        return Err(mismatch("`shard`", show(&found.shard), show(&asked.shard)));
    }
    Ok(())
}
