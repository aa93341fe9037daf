//! The API that scores (the core of VITA, Ziakas & Russo, ICLR 2026): every method behind one
//! scoring path, the features it scores, frame-at-a-time episodes for closed-loop control,
//! one error type, progress events and device setup. What `vita serve` and downstream
//! crates need, with no plotting, Parquet or synthetic-world dependencies; the protocol
//! (`vita-protocol`) and the dataset tools (`vita-datasets`) build on it, and the facade
//! crate `vita` re-exports all three.
//!
//! - [`Method`]: a checkpoint of VITA, CLIP-FT or CLIP-GRU (from `config.json`'s method), or
//!   VLM-CL / VLM-RM / the clock by name; [`Method::score`] gives one value per frame of a
//!   [`TrajectoryFeatures`].
//! - [`FeatureSource`] / [`score_trajectory`]: a trajectory from a store, a safetensors
//!   file, a folder of frames or a video, checked against the method's encoder and scored;
//!   [`score_store`] scores many trajectories of a store at once.
//! - [`Episode`] ([`Method::start_episode`], [`Method::step_episode`]): frame-at-a-time
//!   scoring, equal to [`Method::score`] on the same frames bit for bit on the CPU.
//!
//! ```
//! use vita_core::{Method, MethodKind, MethodOptions, TrajectoryFeatures};
//!
//! // Three frames of 2-wide (already L2-normalized) embeddings and the task's embedding.
//! let features = TrajectoryFeatures {
//!     image_embeds: vec![0.0, 1.0, 0.6, 0.8, 1.0, 0.0],
//!     text_embeds: vec![1.0, 0.0],
//!     frames: 3,
//!     dim: 2,
//! };
//! let method = Method::training_free(MethodKind::VlmCl, &MethodOptions::default())?;
//! let values = method.score(&features)?; // cosine of each frame with the task
//! assert!((values[1] - 0.6).abs() < 1e-6 && values[2] == 1.0);
//! # Ok::<(), vita_core::Error>(())
//! ```

mod cuda;
mod error;
mod event;
mod features;
mod memory;
mod method;
mod stream;

pub use cuda::{load_cuda, require_device};
pub use error::{error_chain, io, Error, Result};
pub use event::{log, quiet, Event, OnEvent};
pub use features::{
    check_normalized, check_task, encode_frames, encode_video, read_features, score_features,
    score_store, score_trajectory, FeatureSource, FrameInput, LoadedFeatures, ScoredTrajectory,
};
pub use memory::keep_freed_memory;
pub use method::{Method, MethodKind, MethodOptions, ScoreOptions};
pub use stream::{Episode, StepValue};

pub use tch::Device;
pub use vita_artifacts::{EncoderConfig, Precision, TrainingData, Weights};
pub use vita_encoder::{Encoder, PrecisionChoice, DEFAULT_MAX_PIXELS};
pub use vita_store::{ManifestEntry, Store, TrajectoryFeatures};
pub use vita_ttt::{CheckpointMeta, InnerConfig, Mode, ValueHead};

/// The crates this one builds on, for what the list above leaves out.
pub mod crates {
    pub use vita_artifacts as artifacts;
    pub use vita_baselines as baselines;
    pub use vita_encoder as encoder;
    pub use vita_metrics as metrics;
    pub use vita_store as store;
    pub use vita_ttt as ttt;
}
