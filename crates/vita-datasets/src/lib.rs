//! Dataset tools over [`vita_core`]: a dataset into a feature store, offline-RL data
//! relabelled with a method's values as rewards, LeRobot progress tables, and the resume
//! journal the last two share.
//!
//! - [`encode_dataset`] ([`EncodePlan`]): BridgeData V2, a LeRobot dataset or a JSONL
//!   manifest into a feature store, resumable and crash-safe.
//! - [`relabel`]: an `.npz` dataset with per-step values or their deltas as rewards.
//! - [`in_memory`]: the same relabelling for arrays already in memory (the Python
//!   package's `vita.relabel`).
//! - [`lerobot`]: a LeRobot dataset's values and rewards as a Parquet table beside it.
//!
//! Long work reports through an `on_event` callback ([`vita_core::Event`]); the library never
//! prints. Every error is a [`vita_core::Error`].

mod encode;
pub mod in_memory;
mod journal;
pub mod lerobot;
pub mod relabel;

pub use encode::{encode_dataset, EncodePlan, EncodeSummary, Overlap};
