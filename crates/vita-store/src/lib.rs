//! VITA's feature store: researchers encode their robot videos once and train and evaluate on
//! the cached CLIP embeddings many times.
//!
//! - [`list_trajectories`]: the dataset readers (BridgeData V2 raw layout, JSONL manifest,
//!   [LeRobot](lerobot) v2 / v3).
//! - [`StoreWriter`]: writes a store folder, resumably and crash-safely (atomic shards that
//!   carry their own manifest entries).
//! - [`Store`]: reads it ([`Store::features`], [`Store::load_all`], or a trajectory at a
//!   time through [`Store::index`] for data larger than memory), validates it
//!   ([`Store::check`]); [`merge_stores`] joins the parts of a job array.
//!
//! Formats in [`format`](StoreMeta): `store.json`, `manifest.jsonl`, `errors.jsonl`,
//! `shards/*.safetensors` (`"<id>.image_embeds"` `[T, D]` and `"<id>.text_embeds"` `[D]`,
//! f32), readable from Python with the `safetensors` package. No libtorch here.
//!
//! ```no_run
//! use vita_store::Store;
//!
//! let store = Store::open("stores/bridge".as_ref())?;
//! for (entry, features) in store.load_all()? {
//!     // features.image_embeds: [T, D] row-major; features.text_embeds: [D].
//!     println!("{} ({}, {} frames): {}", entry.id, entry.dataset, entry.frames, entry.task);
//!     assert_eq!(features.image_embeds.len(), entry.frames * features.dim);
//! }
//! # Ok::<(), vita_store::Error>(())
//! ```
//!
//! Which frames a reader keeps, every `stride`-th up to `max_frames`:
//!
//! ```
//! let frames = vita_store::select_frames((0..10).collect(), 3, Some(3));
//! assert_eq!(frames, [0, 3, 6]);
//! ```

mod atomic;
mod error;
mod format;
#[cfg(feature = "lerobot")]
pub mod lerobot;
pub mod npz;
mod shard;
mod sources;
mod store;
mod writer;

pub use error::{Error, Result};
pub use format::{
    Compute, ErrorRecord, LeRobotFrames, ManifestEntry, ShardSpec, SourceKind, SourceSpec,
    StoreMeta, STORE_SCHEMA_VERSION,
};
pub use shard::{embedding_problem, features_problem, TrajectoryFeatures, NORM_TOLERANCE};
pub use sources::{
    image_files, list_trajectories, select_frames, FrameSource, Listed, TrajectorySource,
};
pub use store::{merge_stores, CheckReport, FeatureIndex, Store, OPEN_SHARDS};
pub use vita_artifacts::{encoder_hash, EncoderConfig, Precision};
pub use writer::{read_meta, FlushPolicy, StoreWriter, WriteSummary};
