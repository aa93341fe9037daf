//! One safetensors shard: several trajectories' embeddings plus their manifest entries.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::atomic::write_atomic;
use crate::error::{io, Error, Result};
use crate::format::ManifestEntry;

/// Metadata key holding the shard's manifest entries as a JSON array.
const ENTRIES_KEY: &str = "entries";

/// The embeddings of one trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryFeatures {
    /// `[T, D]` row-major image embeddings, L2-normalized.
    pub image_embeds: Vec<f32>,
    /// `[D]` text embedding of the task, L2-normalized.
    pub text_embeds: Vec<f32>,
    /// `T`.
    pub frames: usize,
    /// `D`.
    pub dim: usize,
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Writes a shard atomically.
pub(crate) fn write_shard(
    path: &Path,
    items: &[(ManifestEntry, TrajectoryFeatures)],
) -> Result<()> {
    let buffers: Vec<(String, Vec<usize>, Vec<u8>)> = items
        .iter()
        .flat_map(|(entry, f)| {
            [
                (
                    entry.image_key(),
                    vec![f.frames, f.dim],
                    f32_bytes(&f.image_embeds),
                ),
                (entry.text_key(), vec![f.dim], f32_bytes(&f.text_embeds)),
            ]
        })
        .collect();
    let views: Vec<(String, TensorView)> = buffers
        .iter()
        .map(|(name, shape, data)| {
            let view =
                TensorView::new(Dtype::F32, shape.clone(), data).expect("shape matches data");
            (name.clone(), view)
        })
        .collect();
    let entries: Vec<&ManifestEntry> = items.iter().map(|(e, _)| e).collect();
    let metadata = HashMap::from([(
        ENTRIES_KEY.to_string(),
        serde_json::to_string(&entries).expect("entries serialize"),
    )]);
    let bytes = safetensors::serialize(views, Some(metadata)).map_err(|source| Error::Tensors {
        path: path.to_path_buf(),
        what: "cannot serialize the shard",
        source,
    })?;
    write_atomic(path, &bytes)
}

/// A shard read into memory.
pub(crate) struct Shard {
    bytes: Vec<u8>,
    pub(crate) entries: Vec<ManifestEntry>,
}

impl Shard {
    /// Reads and parses a shard; errors name the file.
    pub(crate) fn read(path: &Path) -> Result<Shard> {
        let bytes = std::fs::read(path).map_err(io(path))?;
        let bad = |reason: String| Error::Malformed {
            path: path.to_path_buf(),
            line: None,
            reason,
        };
        let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|source| Error::Tensors {
            path: path.to_path_buf(),
            what: "not a safetensors file",
            source,
        })?;
        let json = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get(ENTRIES_KEY))
            .ok_or_else(|| {
                bad(format!(
                    "no '{ENTRIES_KEY}' in the metadata; not a vita shard"
                ))
            })?;
        let entries: Vec<ManifestEntry> =
            serde_json::from_str(json).map_err(|source| Error::Json {
                path: path.to_path_buf(),
                line: None,
                source,
            })?;
        SafeTensors::deserialize(&bytes).map_err(|source| Error::Tensors {
            path: path.to_path_buf(),
            what: "corrupt tensors",
            source,
        })?;
        Ok(Shard { bytes, entries })
    }

    /// The features of `entry`, checked against `dim` and the entry's frame count.
    pub(crate) fn features(
        &self,
        path: &Path,
        entry: &ManifestEntry,
        dim: usize,
    ) -> Result<TrajectoryFeatures> {
        let tensors = SafeTensors::deserialize(&self.bytes).map_err(|source| Error::Tensors {
            path: path.to_path_buf(),
            what: "corrupt tensors",
            source,
        })?;
        let read = |key: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let view = tensors.tensor(key).map_err(|_| Error::Malformed {
                path: path.to_path_buf(),
                line: None,
                reason: format!("missing tensor '{key}'"),
            })?;
            if view.dtype() != Dtype::F32 || view.shape() != shape {
                return Err(Error::Malformed {
                    path: path.to_path_buf(),
                    line: None,
                    reason: format!(
                        "tensor '{key}' is {:?} {:?}, expected F32 {shape:?}",
                        view.dtype(),
                        view.shape()
                    ),
                });
            }
            Ok(view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect())
        };
        Ok(TrajectoryFeatures {
            image_embeds: read(&entry.image_key(), &[entry.frames, dim])?,
            text_embeds: read(&entry.text_key(), &[dim])?,
            frames: entry.frames,
            dim,
        })
    }
}
