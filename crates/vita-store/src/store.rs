//! Reading, checking and merging stores.

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::atomic::remove_temporaries;
use crate::error::{io, Error, Result};
use crate::format::{ManifestEntry, StoreMeta};
use crate::shard::{f32s, write_shard, Header, Shard, Span, TrajectoryFeatures};
use crate::writer::{read_meta, shard_files, write_manifest, write_meta, SHARDS_DIR};

/// A store opened for reading.
#[derive(Debug, Clone)]
pub struct Store {
    dir: PathBuf,
    meta: StoreMeta,
    entries: Vec<ManifestEntry>,
    /// Position of each id in `entries`.
    ids: HashMap<String, usize>,
}

/// What [`Store::check`] found in a valid store.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckReport {
    /// Trajectories.
    pub trajectories: usize,
    /// Frames over all trajectories.
    pub frames: usize,
    /// Shard files.
    pub shards: usize,
    /// Distinct datasets, sorted.
    pub datasets: Vec<String>,
}

impl Store {
    /// Opens `dir`: reads `store.json` and `manifest.jsonl` (errors name the file and line).
    pub fn open(dir: &Path) -> Result<Self> {
        if !dir.join("store.json").is_file() {
            return Err(Error::Invalid {
                dir: dir.to_path_buf(),
                reason: "no store.json here; make a store with `vita encode`".to_string(),
            });
        }
        let meta = read_meta(dir)?;
        let path = dir.join("manifest.jsonl");
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let mut entries = Vec::new();
        let mut ids = HashMap::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let entry: ManifestEntry =
                serde_json::from_str(line).map_err(|source| Error::Json {
                    path: path.clone(),
                    line: Some(i + 1),
                    source,
                })?;
            // A repeated id keeps its first line; `check` reports the repetition.
            ids.entry(entry.id.clone()).or_insert(entries.len());
            entries.push(entry);
        }
        Ok(Store {
            dir: dir.to_path_buf(),
            meta,
            entries,
            ids,
        })
    }

    /// The store's folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Its `store.json`.
    pub fn meta(&self) -> &StoreMeta {
        &self.meta
    }

    /// Its trajectories, in manifest order.
    pub fn entries(&self) -> &[ManifestEntry] {
        &self.entries
    }

    /// The entry with id `id`.
    pub fn entry(&self, id: &str) -> Option<&ManifestEntry> {
        self.ids.get(id).map(|&i| &self.entries[i])
    }

    /// The features of one trajectory (reads its shard).
    pub fn features(&self, entry: &ManifestEntry) -> Result<TrajectoryFeatures> {
        let path = self.dir.join(SHARDS_DIR).join(&entry.shard);
        Shard::read(&path)?.features(&path, entry, self.meta.embed_dim)
    }

    /// The features of every trajectory, in manifest order, reading each shard once and
    /// holding one shard's bytes at a time (the result is the store's size in memory).
    pub fn load_all(&self) -> Result<Vec<(ManifestEntry, TrajectoryFeatures)>> {
        let mut by_shard: HashMap<&str, Vec<usize>> = HashMap::new();
        let mut order: Vec<&str> = Vec::new();
        for (i, entry) in self.entries.iter().enumerate() {
            by_shard
                .entry(entry.shard.as_str())
                .or_insert_with(|| {
                    order.push(entry.shard.as_str());
                    Vec::new()
                })
                .push(i);
        }
        let mut out: Vec<Option<TrajectoryFeatures>> = Vec::new();
        out.resize_with(self.entries.len(), || None);
        for name in order {
            let path = self.dir.join(SHARDS_DIR).join(name);
            let shard = Shard::read(&path)?;
            for &i in &by_shard[name] {
                out[i] = Some(shard.features(&path, &self.entries[i], self.meta.embed_dim)?);
            }
        }
        Ok(self
            .entries
            .iter()
            .cloned()
            .zip(
                out.into_iter()
                    .map(|f| f.expect("every entry's shard was read")),
            )
            .collect())
    }

    /// Where every trajectory's features lie, from the shards' headers alone: a
    /// [`FeatureIndex`] reads one trajectory with two positioned reads, so that data larger
    /// than memory can be used a batch at a time (training reads this way). Checks each
    /// entry's tensors' presence, type and shape, not their values ([`Store::check`] does).
    pub fn index(&self) -> Result<FeatureIndex> {
        let mut shards: Vec<String> = Vec::new();
        let mut headers: HashMap<&str, (u32, Header)> = HashMap::new();
        let mut spans = Vec::with_capacity(self.entries.len());
        let dir = self.dir.join(SHARDS_DIR);
        for entry in &self.entries {
            let path = dir.join(&entry.shard);
            let (k, header) = match headers.entry(entry.shard.as_str()) {
                std::collections::hash_map::Entry::Occupied(o) => o.into_mut(),
                std::collections::hash_map::Entry::Vacant(v) => {
                    shards.push(entry.shard.clone());
                    v.insert(((shards.len() - 1) as u32, Header::read(&path)?))
                }
            };
            let (image, text) = header.locate(&path, entry, self.meta.embed_dim)?;
            spans.push(Location {
                shard: *k,
                image,
                text,
                frames: entry.frames,
            });
        }
        Ok(FeatureIndex {
            dir,
            dim: self.meta.embed_dim,
            shards,
            spans,
            files: Arc::default(),
        })
    }

    /// Validates the whole store: every shard parses; the manifest lists exactly the shards'
    /// trajectories, once each; every tensor has the shape its entry says, width `D` of
    /// `store.json`, finite values, and every row is a unit vector
    /// ([`crate::embedding_problem`]). The error names the first problem.
    pub fn check(&self) -> Result<CheckReport> {
        let invalid = |reason: String| Error::Invalid {
            dir: self.dir.clone(),
            reason,
        };
        let mut ids = HashSet::new();
        for e in &self.entries {
            if !ids.insert(e.id.as_str()) {
                return Err(invalid(format!("manifest.jsonl lists '{}' twice", e.id)));
            }
        }
        let mut in_shards = HashSet::new();
        let mut frames = 0;
        let names = shard_files(&self.dir)?;
        for name in &names {
            let path = self.dir.join(SHARDS_DIR).join(name);
            let shard = Shard::read(&path)?;
            for entry in &shard.entries {
                let listed = self.entry(&entry.id).ok_or_else(|| {
                    invalid(format!(
                        "shards/{name} holds '{}', which manifest.jsonl does not list",
                        entry.id
                    ))
                })?;
                if listed != entry {
                    return Err(invalid(format!(
                        "manifest.jsonl and shards/{name} disagree about '{}'",
                        entry.id
                    )));
                }
                let f = shard.features(&path, entry, self.meta.embed_dim)?;
                if let Some(problem) = f.embedding_problem() {
                    return Err(invalid(format!(
                        "shards/{name}: '{}': {problem}; re-encode it with vita encode",
                        entry.id
                    )));
                }
                frames += entry.frames;
                in_shards.insert(entry.id.clone());
            }
        }
        if let Some(missing) = self.entries.iter().find(|e| !in_shards.contains(&e.id)) {
            return Err(invalid(format!(
                "'{}' is in manifest.jsonl but in no shard ({})",
                missing.id, missing.shard
            )));
        }
        let mut datasets: Vec<String> = self.entries.iter().map(|e| e.dataset.clone()).collect();
        datasets.sort();
        datasets.dedup();
        Ok(CheckReport {
            trajectories: self.entries.len(),
            frames,
            shards: names.len(),
            datasets,
        })
    }
}

/// Where one trajectory's tensors lie.
#[derive(Debug, Clone)]
struct Location {
    shard: u32,
    image: Span,
    text: Span,
    frames: usize,
}

/// Where each trajectory of a store lies in its shard ([`Store::index`]): reads one
/// trajectory, or one frame, without reading its shard. Holds a few dozen bytes per
/// trajectory, and keeps the [`OPEN_SHARDS`] shard files it read most recently open (shared
/// by its clones; on Unix, where reads at an offset share a file safely), so reading frame
/// after frame does not open a file each time.
#[derive(Debug, Clone)]
pub struct FeatureIndex {
    dir: PathBuf,
    dim: usize,
    shards: Vec<String>,
    spans: Vec<Location>,
    files: Arc<Mutex<OpenFiles>>,
}

/// Shard files a [`FeatureIndex`] keeps open at most.
pub const OPEN_SHARDS: usize = 64;

/// The shard files open now, the least recently read first.
#[derive(Debug, Default)]
struct OpenFiles {
    by_shard: HashMap<u32, Arc<std::fs::File>>,
    order: VecDeque<u32>,
}

impl FeatureIndex {
    /// Trajectories, in the store's manifest order.
    pub fn len(&self) -> usize {
        self.spans.len()
    }

    /// Whether the store holds no trajectory.
    pub fn is_empty(&self) -> bool {
        self.spans.is_empty()
    }

    /// Frames `T` of trajectory `i` (manifest order).
    ///
    /// # Panics
    /// If `i >= self.len()`.
    pub fn frames(&self, i: usize) -> usize {
        self.spans[i].frames
    }

    /// The features of trajectory `i` (manifest order), read from its shard.
    ///
    /// # Panics
    /// If `i >= self.len()`.
    pub fn read(&self, i: usize) -> Result<TrajectoryFeatures> {
        let at = &self.spans[i];
        let (path, file) = self.open(at)?;
        Ok(TrajectoryFeatures {
            image_embeds: read_span(&path, &file, at.image.clone())?,
            text_embeds: read_span(&path, &file, at.text.clone())?,
            frames: at.frames,
            dim: self.dim,
        })
    }

    /// Frame `t` of trajectory `i`: its `[D]` image embedding and the `[D]` text embedding.
    ///
    /// # Panics
    /// If `i >= self.len()` or `t >= self.frames(i)`.
    pub fn read_frame(&self, i: usize, t: usize) -> Result<(Vec<f32>, Vec<f32>)> {
        let at = &self.spans[i];
        assert!(
            t < at.frames,
            "frame {t} of a {}-frame trajectory",
            at.frames
        );
        let (path, file) = self.open(at)?;
        let row = (self.dim * 4) as u64;
        let start = at.image.start + t as u64 * row;
        Ok((
            read_span(&path, &file, start..start + row)?,
            read_span(&path, &file, at.text.clone())?,
        ))
    }

    /// The shard file of `at`, open (reads at an offset need no lock: many threads may use
    /// it at once).
    fn open(&self, at: &Location) -> Result<(PathBuf, Arc<std::fs::File>)> {
        let path = self.dir.join(&self.shards[at.shard as usize]);
        if cfg!(not(unix)) {
            // There a read seeks the file's one cursor first: a shared file could race.
            let file = std::fs::File::open(&path).map_err(io(&path))?;
            return Ok((path, Arc::new(file)));
        }
        // A poisoned lock only means another reader panicked; the map is still whole.
        let mut files = self.files.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(file) = files.by_shard.get(&at.shard).map(Arc::clone) {
            if let Some(k) = files.order.iter().position(|&s| s == at.shard) {
                files.order.remove(k);
                files.order.push_back(at.shard);
            }
            return Ok((path, file));
        }
        let file = Arc::new(std::fs::File::open(&path).map_err(io(&path))?);
        if files.order.len() == OPEN_SHARDS {
            if let Some(oldest) = files.order.pop_front() {
                files.by_shard.remove(&oldest);
            }
        }
        files.by_shard.insert(at.shard, Arc::clone(&file));
        files.order.push_back(at.shard);
        Ok((path, file))
    }
}

/// Bytes `span` of `file` as f32 values.
fn read_span(path: &Path, file: &std::fs::File, span: Span) -> Result<Vec<f32>> {
    let mut buf = vec![0u8; (span.end - span.start) as usize];
    read_at(file, &mut buf, span.start).map_err(io(path))?;
    Ok(f32s(&buf))
}

#[cfg(unix)]
fn read_at(file: &std::fs::File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::read_exact_at(file, buf, offset)
}

#[cfg(not(unix))]
fn read_at(mut file: &std::fs::File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    use std::io::{Read, Seek};
    file.seek(std::io::SeekFrom::Start(offset))?;
    file.read_exact(buf)
}

/// Joins stores made with `--shard i/n` (or any stores of the same encoder and input
/// settings) into `out`, which must not exist. Shards are copied (renamed `p<k>-...`), the
/// manifest is the union; ids must be distinct. The result is built in a temporary folder
/// beside `out` and renamed into place.
pub fn merge_stores(inputs: &[&Path], out: &Path) -> Result<CheckReport> {
    if out.exists() {
        return Err(Error::Invalid {
            dir: out.to_path_buf(),
            reason: "already exists; merge into a new folder".to_string(),
        });
    }
    let stores: Vec<Store> = inputs
        .iter()
        .map(|p| Store::open(p))
        .collect::<Result<_>>()?;
    let first = stores.first().ok_or_else(|| Error::Invalid {
        dir: out.to_path_buf(),
        reason: "no stores to merge".to_string(),
    })?;
    for s in &stores[1..] {
        check_mergeable(first, s)?;
    }
    vita_artifacts::build_dir_atomic(out, |tmp| {
        std::fs::create_dir_all(tmp.join(SHARDS_DIR)).map_err(io(tmp))?;
        let mut entries = Vec::new();
        let mut ids = HashSet::new();
        for (k, s) in stores.iter().enumerate() {
            s.check()?;
            for name in shard_files(&s.dir)? {
                // Each shard is rewritten under its new name, its entries saying so.
                let new_name = format!("p{k:03}-{name}");
                let path = s.dir.join(SHARDS_DIR).join(&name);
                let shard = Shard::read(&path)?;
                let mut items = Vec::with_capacity(shard.entries.len());
                for e in &shard.entries {
                    if !ids.insert(e.id.clone()) {
                        return Err(Error::Invalid {
                            dir: s.dir.clone(),
                            reason: format!("trajectory '{}' is also in an earlier store", e.id),
                        });
                    }
                    let features = shard.features(&path, e, s.meta.embed_dim)?;
                    let mut e = e.clone();
                    e.shard = new_name.clone();
                    entries.push(e.clone());
                    items.push((e, features));
                }
                write_shard(&tmp.join(SHARDS_DIR).join(&new_name), &items)?;
            }
        }
        let mut meta = first.meta.clone();
        meta.shard = None;
        meta.merged_from = stores.iter().map(|s| s.dir.display().to_string()).collect();
        write_meta(tmp, &meta)?;
        write_manifest(tmp, &entries)?;
        std::fs::write(tmp.join("errors.jsonl"), b"").map_err(io(tmp))?;
        remove_temporaries(tmp)?;
        Store::open(tmp)?.check()
    })
}

/// `Ok` when store `s` was encoded like `first` (same encoder, precision and input
/// settings); otherwise why the two cannot be merged.
fn check_mergeable(first: &Store, s: &Store) -> Result<()> {
    if s.meta.encoder_hash != first.meta.encoder_hash {
        return Err(Error::Invalid {
            dir: s.dir.clone(),
            reason: format!("encoded with another encoder than {}", first.dir.display()),
        });
    }
    if s.meta.precision() != first.meta.precision() {
        return Err(Error::Invalid {
            dir: s.dir.clone(),
            reason: format!(
                "encoded with `precision` {}, {} with `precision` {}: a store holds one \
                 precision's embeddings; re-encode the part in the others' precision",
                s.meta.precision(),
                first.dir.display(),
                first.meta.precision()
            ),
        });
    }
    if s.meta.source != first.meta.source {
        return Err(Error::Invalid {
            dir: s.dir.clone(),
            reason: format!(
                "made from other input settings than {}",
                first.dir.display()
            ),
        });
    }
    Ok(())
}
