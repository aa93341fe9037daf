//! The store's files: `store.json`, `manifest.jsonl`, `errors.jsonl` and the shards.
//!
//! ```text
//! STORE/
//!   store.json          StoreMeta: schema, vita version, encoder.json copy + hash, what was
//!                       read and how
//!   manifest.jsonl      one ManifestEntry per trajectory
//!   errors.jsonl        one ErrorRecord per trajectory that was skipped
//!   shards/shard-00000.safetensors
//!                       "<id>.image_embeds" [T, D] f32 and "<id>.text_embeds" [D] f32 per
//!                       trajectory; the metadata key "entries" holds the shard's manifest
//!                       entries (JSON), so the shards alone can rebuild the manifest
//! ```

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use vita_artifacts::{encoder_hash, EncoderConfig, Precision};

/// The `store.json` schema this crate writes and reads.
pub const STORE_SCHEMA_VERSION: u32 = 1;

/// `store.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreMeta {
    /// [`STORE_SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Version of vita that made the store.
    pub vita_version: String,
    /// A copy of the encoder's `encoder.json`.
    pub encoder: EncoderConfig,
    /// sha256 of the encoder's `encoder.json` bytes.
    pub encoder_hash: String,
    /// Embedding width `D`.
    pub embed_dim: usize,
    /// What was read and how.
    pub source: SourceSpec,
    /// `Some` for one part of a job array (`--shard i/n`).
    pub shard: Option<ShardSpec>,
    /// For a merged store: the stores it was made of.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub merged_from: Vec<String>,
    /// How the first run computed the embeddings (`--batch`, `--device`): embeddings depend
    /// on them at the level of float rounding (up to ~1e-7), so a resume with others is told.
    /// `None` in stores of vita 0.2.0 and before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compute: Option<Compute>,
}

/// The compute settings a store was first encoded with ([`StoreMeta::compute`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Compute {
    /// Frames per forward pass.
    pub batch: usize,
    /// The device, as `cpu` or `cuda:N`.
    pub device: String,
    /// The image tower's precision (`vita encode --precision`; absent for fp32, and in
    /// stores of vita 0.2.0 and before).
    #[serde(default, skip_serializing_if = "vita_artifacts::is_fp32")]
    pub precision: Precision,
}

impl StoreMeta {
    /// The image tower's precision of the features (fp32 where the store recorded none).
    pub fn precision(&self) -> Precision {
        self.compute
            .as_ref()
            .map(|c| c.precision)
            .unwrap_or_default()
    }

    /// The metadata of a new store of embeddings from the encoder whose `encoder.json` is
    /// `encoder_json` (its bytes are hashed, its fields copied), reading `source`.
    pub fn new(
        encoder_json: &[u8],
        embed_dim: usize,
        source: SourceSpec,
        shard: Option<ShardSpec>,
    ) -> std::result::Result<StoreMeta, serde_json::Error> {
        Ok(StoreMeta {
            schema_version: STORE_SCHEMA_VERSION,
            vita_version: env!("CARGO_PKG_VERSION").to_string(),
            encoder: serde_json::from_slice(encoder_json)?,
            encoder_hash: encoder_hash(encoder_json),
            embed_dim,
            source,
            shard,
            merged_from: Vec::new(),
            compute: None,
        })
    }
}

/// What a store's input is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    /// A BridgeData V2 raw download.
    Bridge,
    /// A JSONL manifest, one trajectory per line.
    Manifest,
    /// A LeRobot dataset (v2.0, v2.1 or v3.0).
    Lerobot,
}

vita_artifacts::names!(SourceKind, "input kind", {
    Bridge => "bridge",
    Manifest => "manifest",
    Lerobot => "lerobot",
});

/// The input of `vita encode` and its options.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSpec {
    /// What the input is.
    pub kind: SourceKind,
    /// The folder or manifest file (absolute in a store's record).
    pub path: PathBuf,
    /// Camera folder of BridgeData (`images0`, ...), or a LeRobot dataset's video key
    /// (`observation.images.top`).
    pub camera: String,
    /// Every `stride`-th frame.
    pub stride: usize,
    /// At most this many frames per trajectory (after the stride).
    pub max_frames: Option<usize>,
    /// Dataset name given on the command line (overrides the derived one).
    pub dataset: Option<String>,
    /// Expert flag given on the command line (overrides the derived one).
    pub expert: Option<bool>,
    /// Split given on the command line (overrides the manifest's).
    pub split: Option<String>,
}

/// Part `index` of `count` (0-based), for job arrays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardSpec {
    /// 0-based part.
    pub index: usize,
    /// Number of parts.
    pub count: usize,
}

impl ShardSpec {
    /// Parses `i/n` with `0 <= i < n`.
    pub fn parse(text: &str) -> Option<ShardSpec> {
        let (i, n) = text.split_once('/')?;
        let (index, count) = (i.trim().parse().ok()?, n.trim().parse().ok()?);
        (count > 0 && index < count).then_some(ShardSpec { index, count })
    }

    /// Whether the `position`-th trajectory (in the reader's order) belongs to this part.
    pub fn owns(&self, position: usize) -> bool {
        position % self.count == self.index
    }
}

/// One trajectory of the store (a line of `manifest.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestEntry {
    /// Unique id (BridgeData: the trajectory folder relative to the input root).
    pub id: String,
    /// Dataset name.
    pub dataset: String,
    /// The task text.
    pub task: String,
    /// Expert demonstration (true) or scripted/non-expert (false).
    pub expert: bool,
    /// Split name, if any.
    pub split: Option<String>,
    /// Number of frames `T` stored.
    pub frames: usize,
    /// Where the frames came from (folder, video or manifest line).
    pub source: String,
    /// File name of the shard under `shards/`.
    pub shard: String,
    /// For an episode of a LeRobot dataset: its `episode_index`, `task_index`, the global
    /// `index` of its first frame and the frame stride (absent for other datasets).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lerobot: Option<LeRobotFrames>,
}

impl ManifestEntry {
    /// Name of the `[T, D]` image embeddings in the shard.
    pub fn image_key(&self) -> String {
        format!("{}.image_embeds", self.id)
    }

    /// Name of the `[D]` text embedding in the shard.
    pub fn text_key(&self) -> String {
        format!("{}.text_embeds", self.id)
    }
}

/// A trajectory that was skipped (a line of `errors.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorRecord {
    /// The trajectory's id (or its source path when no id could be made).
    pub id: String,
    /// The file that caused it.
    pub path: String,
    /// What went wrong.
    pub message: String,
}

/// Where a stored trajectory sits in the LeRobot dataset it was read from (kept in the store's
/// manifest, so that values can be written back keyed the dataset's way).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeRobotFrames {
    /// The episode's `episode_index`.
    pub episode_index: i64,
    /// The `task_index` of its first frame.
    pub task_index: i64,
    /// The global `index` of its first frame.
    pub index: i64,
    /// Stored frame `k` is the episode's frame `k · frame_stride` (`vita encode --stride`).
    pub frame_stride: usize,
    /// The episode's frames in the dataset (more than are stored with a stride or
    /// `--max-frames`).
    pub length: usize,
}

impl LeRobotFrames {
    /// `(frame_index, index)` of stored frame `k` (the reader checked that the episode's
    /// indices fit in an `i64`).
    pub fn frame(&self, k: usize) -> (i64, i64) {
        let f = (k * self.frame_stride) as i64;
        (f, self.index.saturating_add(f))
    }

    /// Whether every frame of the episode is stored (no stride, no cut).
    pub fn is_whole(&self, stored: usize) -> bool {
        self.frame_stride == 1 && stored == self.length
    }
}
