//! One safetensors shard: several trajectories' embeddings plus their manifest entries.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::atomic::write_atomic;
use crate::error::{io, Error, Result};
use crate::format::ManifestEntry;

/// The largest header a shard may have (the safetensors crate's limit).
const MAX_HEADER_BYTES: u64 = 100_000_000;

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

/// How far a row's L2 norm may be from 1 for it to count as a unit vector (the encoder's
/// rows are within 1e-6; a hand-made or damaged row is not).
pub const NORM_TOLERANCE: f64 = 1e-3;

/// Why an embedding `row` breaks the rule every embedding that enters a model follows
/// (every value finite, L2 norm 1 within [`NORM_TOLERANCE`], as the encoder writes them):
/// "value 3 is NaN or infinite", "has norm 5.0000, not 1"; `None` when it holds.
pub fn embedding_problem(row: &[f32]) -> Option<String> {
    if let Some(i) = row.iter().position(|v| !v.is_finite()) {
        return Some(format!("value {i} is NaN or infinite"));
    }
    let norm = row
        .iter()
        .map(|&x| f64::from(x).powi(2))
        .sum::<f64>()
        .sqrt();
    ((norm - 1.0).abs() > NORM_TOLERANCE).then(|| {
        format!(
            "has norm {norm:.4}, not 1: not an L2-normalized embedding as the encoder writes it"
        )
    })
}

/// The first row of a trajectory's features (`image [T, D]` row-major, `text [D]`) that breaks
/// [`embedding_problem`]'s rule, as "text_embeds has norm …" or "image_embeds row 3 value 0
/// is NaN or infinite"; `None` when every row holds.
pub fn features_problem(image: &[f32], text: &[f32]) -> Option<String> {
    if let Some(p) = embedding_problem(text) {
        return Some(format!("text_embeds {p}"));
    }
    image
        .chunks(text.len().max(1))
        .enumerate()
        .find_map(|(t, row)| embedding_problem(row).map(|p| format!("image_embeds row {t} {p}")))
}

impl TrajectoryFeatures {
    /// [`features_problem`] of these features.
    pub fn embedding_problem(&self) -> Option<String> {
        features_problem(&self.image_embeds, &self.text_embeds)
    }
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

/// Where one tensor of a shard lies, as its header says.
#[derive(Debug, serde::Deserialize)]
struct TensorInfo {
    dtype: String,
    shape: Vec<usize>,
    data_offsets: (u64, u64),
}

/// A shard's header, parsed once: where each tensor lies and the shard's manifest entries.
pub(crate) struct Header {
    /// Byte offset of the data section in the file.
    data_start: u64,
    tensors: HashMap<String, TensorInfo>,
    pub(crate) entries: Vec<ManifestEntry>,
}

/// Bytes `start..end` of a shard file.
pub(crate) type Span = std::ops::Range<u64>;

impl Header {
    /// Parses `header` (the JSON after the 8-byte length) of a shard whose data section is
    /// `data_len` bytes long and starts at `data_start`; every tensor must lie inside it.
    fn parse(path: &Path, header: &[u8], data_start: u64, data_len: u64) -> Result<Header> {
        let bad = |reason: String| Error::Malformed {
            path: path.to_path_buf(),
            line: None,
            reason,
        };
        let json = |source| Error::Json {
            path: path.to_path_buf(),
            line: None,
            source,
        };
        let mut map: serde_json::Map<String, serde_json::Value> =
            serde_json::from_slice(header).map_err(json)?;
        let meta = map.remove("__metadata__");
        let entries_json = meta
            .as_ref()
            .and_then(|m| m.get(ENTRIES_KEY))
            .and_then(|v| v.as_str())
            .ok_or_else(|| {
                bad(format!(
                    "no '{ENTRIES_KEY}' in the metadata; not a vita shard"
                ))
            })?;
        let entries: Vec<ManifestEntry> = serde_json::from_str(entries_json).map_err(json)?;
        let mut tensors = HashMap::with_capacity(map.len());
        for (name, value) in map {
            let info: TensorInfo = serde_json::from_value(value).map_err(json)?;
            let (start, end) = info.data_offsets;
            // F32 tensors (the only kind a vita shard holds) must fill their bytes exactly;
            // checked arithmetic, the shape being the file's word.
            let f32_bytes = info
                .shape
                .iter()
                .try_fold(4u64, |acc, &d| acc.checked_mul(d as u64));
            if info.dtype == "F32" && f32_bytes != end.checked_sub(start) {
                return Err(bad(format!(
                    "tensor '{name}' of shape {:?} does not fill its bytes {start}..{end}; \
                     the file is corrupt",
                    info.shape
                )));
            }
            if start > end || end > data_len {
                return Err(bad(format!(
                    "tensor '{name}' lies at bytes {start}..{end} of a {data_len}-byte data \
                     section; the file is cut short or corrupt"
                )));
            }
            tensors.insert(name, info);
        }
        Ok(Header {
            data_start,
            tensors,
            entries,
        })
    }

    /// Reads only the header of the shard file `path` (not its tensors).
    pub(crate) fn read(path: &Path) -> Result<Header> {
        let mut file = std::fs::File::open(path).map_err(io(path))?;
        let file_len = file.metadata().map_err(io(path))?.len();
        let mut n = [0u8; 8];
        let cut = || Error::Malformed {
            path: path.to_path_buf(),
            line: None,
            reason: "not a safetensors file (cut short?)".to_string(),
        };
        file.read_exact(&mut n).map_err(|_| cut())?;
        let n = u64::from_le_bytes(n);
        // safetensors' own bound on a header (100 MB), so a corrupt length allocates nothing.
        if n.saturating_add(8) > file_len || n > MAX_HEADER_BYTES {
            return Err(cut());
        }
        let mut header = vec![0u8; usize::try_from(n).map_err(|_| cut())?];
        file.read_exact(&mut header).map_err(io(path))?;
        Header::parse(path, &header, 8 + n, file_len - 8 - n)
    }

    /// Where the image and text tensors of `entry` lie in the file, checked against `dim`
    /// and the entry's frame count.
    pub(crate) fn locate(
        &self,
        path: &Path,
        entry: &ManifestEntry,
        dim: usize,
    ) -> Result<(Span, Span)> {
        let find = |key: &str, shape: &[usize]| -> Result<Span> {
            let info = self.tensors.get(key).ok_or_else(|| Error::Malformed {
                path: path.to_path_buf(),
                line: None,
                reason: format!("missing tensor '{key}'"),
            })?;
            // The shape first: `parse` checked that an F32 tensor's shape fills its bytes.
            let (start, end) = info.data_offsets;
            if info.dtype != "F32" || info.shape != shape {
                return Err(Error::Malformed {
                    path: path.to_path_buf(),
                    line: None,
                    reason: format!(
                        "tensor '{key}' is {} {:?}, expected F32 {shape:?}",
                        info.dtype, info.shape
                    ),
                });
            }
            Ok(self.data_start + start..self.data_start + end)
        };
        Ok((
            find(&entry.image_key(), &[entry.frames, dim])?,
            find(&entry.text_key(), &[dim])?,
        ))
    }
}

/// Little-endian f32 values of `bytes`.
pub(crate) fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// A shard read into memory and validated whole.
pub(crate) struct Shard {
    bytes: Vec<u8>,
    header: Header,
    pub(crate) entries: Vec<ManifestEntry>,
}

impl Shard {
    /// Reads and parses a shard; errors name the file.
    pub(crate) fn read(path: &Path) -> Result<Shard> {
        let bytes = std::fs::read(path).map_err(io(path))?;
        // The safetensors crate's own checks first (offsets cover the data exactly, no overlap).
        let (n, _) = SafeTensors::read_metadata(&bytes).map_err(|source| Error::Tensors {
            path: path.to_path_buf(),
            what: "not a safetensors file",
            source,
        })?;
        let data_start = 8 + n as u64;
        let mut header = Header::parse(
            path,
            &bytes[8..8 + n],
            data_start,
            bytes.len() as u64 - data_start,
        )?;
        let entries = std::mem::take(&mut header.entries);
        Ok(Shard {
            bytes,
            header,
            entries,
        })
    }

    /// The features of `entry`, checked against `dim` and the entry's frame count.
    pub(crate) fn features(
        &self,
        path: &Path,
        entry: &ManifestEntry,
        dim: usize,
    ) -> Result<TrajectoryFeatures> {
        let (image, text) = self.header.locate(path, entry, dim)?;
        let slice = |s: Span| &self.bytes[s.start as usize..s.end as usize];
        Ok(TrajectoryFeatures {
            image_embeds: f32s(slice(image)),
            text_embeds: f32s(slice(text)),
            frames: entry.frames,
            dim,
        })
    }
}
