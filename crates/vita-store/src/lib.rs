//! VITA's feature store: researchers encode their robot videos once and train and evaluate on
//! the cached CLIP embeddings many times.
//!
//! - [`list_trajectories`]: the dataset readers (BridgeData V2 raw layout, JSONL manifest).
//! - [`StoreWriter`]: writes a store folder, resumably and crash-safely (atomic shards that
//!   carry their own manifest entries).
//! - [`Store`]: reads it ([`Store::features`], [`Store::load_all`]), validates it
//!   ([`Store::check`]); [`merge_stores`] joins the parts of a job array.
//!
//! Formats in [`format`](StoreMeta): `store.json`, `manifest.jsonl`, `errors.jsonl`,
//! `shards/*.safetensors` (`"<id>.image_embeds"` `[T, D]` and `"<id>.text_embeds"` `[D]`,
//! f32), readable from Python with the `safetensors` package. No libtorch here.

mod atomic;
mod error;
mod format;
mod shard;
mod sources;
mod store;
mod writer;

pub use atomic::write_atomic;
pub use error::{Error, Result};
pub use format::{
    encoder_hash, ErrorRecord, ManifestEntry, ShardSpec, SourceSpec, StoreMeta,
    STORE_SCHEMA_VERSION,
};
pub use shard::TrajectoryFeatures;
pub use sources::{
    image_files, list_trajectories, select_frames, FrameSource, Listed, TrajectorySource,
};
pub use store::{merge_stores, CheckReport, Store};
pub use writer::{FlushPolicy, StoreWriter, WriteSummary};
