//! VITA (Ziakas & Russo, ICLR 2026) as a library: everything the `vita` command does, in a
//! few lines of Rust. A zero-shot, language-conditioned value function for robot videos: a
//! frozen CLIP encoder embeds every frame and the task text, a small adaptation module takes
//! one gradient step per frame on a meta-learned self-supervised loss, and a head turns that
//! into task progress in (0, 1).
//!
//! - [`Method`]: any method behind one scoring path: a checkpoint of VITA, CLIP-FT or
//!   CLIP-GRU (from `config.json`'s method), or VLM-CL / VLM-RM by name;
//!   [`Method::score`] gives one value per frame of a [`TrajectoryFeatures`].
//! - [`FeatureSource`] / [`score_trajectory`]: a trajectory from a store, a safetensors
//!   file, a folder of frames or a video, checked against the method's encoder and scored;
//!   [`score_store`] scores many trajectories of a store at once.
//! - [`Episode`] ([`Method::start_episode`], [`Method::step_episode`]): frame-at-a-time
//!   scoring for closed-loop control (what `vita serve` runs), equal to [`Method::score`]
//!   on the same frames bit for bit on the CPU.
//! - [`encode_dataset`] ([`EncodePlan`]): BridgeData V2 or a JSONL manifest into a feature
//!   store, resumable and crash-safe.
//! - [`run_training`] ([`TrainPlan`]): meta-training (or a learned baseline) on one split
//!   ([`Selection`]), checkpoints every epoch, validation VOC, bit-identical resume.
//! - [`evaluate`] ([`EvalPlan`] → [`EvalReport`], the tables as data) and [`write_report`]
//!   (markdown, CSV, JSON; PNG plots with the default `plot` feature): the tables on the
//!   test split, the sweep and the tuning of the TTT variants on validation data.
//! - [`run_sampler_experiment`] ([`SamplerExperiment`]): the sampler ablation, five training
//!   runs and their Disc@VOC table.
//!
//! Three crates behind this one facade, each usable alone: `vita-core` (the API that
//! scores: [`Method`], features, [`Episode`], [`Error`], [`Event`]; what `vita serve`
//! depends on), `vita-protocol` (training, evaluation, experiments, reports, plots, the
//! synthetic world) and `vita-datasets` (encode, relabel, LeRobot tables).
//!
//! Long work reports through an `on_event` callback ([`Event`]; [`quiet`] ignores it); the
//! library never prints. Every error is a [`vita::Error`](Error).
//!
//! ```
//! use vita::{Method, MethodKind, MethodOptions, TrajectoryFeatures};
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
//! # Ok::<(), vita::Error>(())
//! ```
//!
//! A trained checkpoint on a stored trajectory (`examples/score.rs` does this):
//!
//! ```no_run
//! let store = vita::Store::open("stores/bridge".as_ref())?;
//! let features = store.features(&store.entries()[0])?;
//! let method = vita::Method::open("runs/vita", &vita::MethodOptions::default())?;
//! method.check_encoder(&store.meta().encoder_hash)?;
//! println!("{:?}", method.score(&features)?);
//! # Ok::<(), vita::Error>(())
//! ```

pub use vita_core::{
    check_normalized, encode_frames, encode_video, error_chain, keep_freed_memory, load_cuda,
    quiet, read_features, require_device, score_store, score_trajectory, Episode, Error, Event,
    FeatureSource, FrameInput, LoadedFeatures, Method, MethodKind, MethodOptions, Result,
    ScoreOptions, ScoredTrajectory, StepValue,
};
pub use vita_datasets::{encode_dataset, lerobot, relabel, EncodePlan, EncodeSummary, Overlap};
pub use vita_protocol::{
    check_one_split, disclaimer, evaluate, iqm_of_scores, load_sequences, opposite_instruction,
    read_json, run_sampler_experiment, run_training, select_trajectories, synthesize,
    synthesize_corpus, validation_voc, variant_config, voc_of_values, write_report, Ablation,
    BinVocRow, Cell, DataRole, DatasetRecord, DatasetRow, EvalPlan, EvalReport, InstructionSwap,
    IqmDifference, MethodIqm, MethodRecord, MethodSpec, ProbeCells, Probes, ReportFiles,
    SamplerExperiment, SamplerReport, SamplerVariant, Selection, SplitCounts, StoreRecord,
    StoreSpec, StoreTrajectories, Sweep, SweepPoint, SweepTable, TrainPlan, TrainSummary,
    TrainingConfig, TrajectoryRow, TunedAblation, TunedMode, ValidationData, ABLATION_MODES,
    DEFAULT_GROUP, SAMPLER_VARIANTS,
};
#[cfg(feature = "plot")]
pub use vita_protocol::{overlay, plot};

pub use tch::Device;
pub use vita_artifacts::{
    date_utc, encoder_dir_hash, write_atomic, EncoderConfig, TrainingData, Weights,
};
pub use vita_baselines::learned::{LearnedConfig, LearnedMethod};
pub use vita_baselines::VlmRmConfig;
pub use vita_encoder::{Encoder, Precision, PrecisionChoice, DEFAULT_MAX_PIXELS};
pub use vita_metrics::{BootstrapConfig, DatasetVoc, TrajectoryVoc};
pub use vita_sampling::{SamplerConfig, SamplerKind};
pub use vita_store::{
    merge_stores, FlushPolicy, ManifestEntry, ShardSpec, SourceKind, SourceSpec, Store,
    TrajectoryFeatures,
};
pub use vita_synth::{CorpusConfig, SynthConfig};
pub use vita_ttt::{
    CheckpointMeta, HeadConfig, InnerConfig, MetaGradient, Mode, OrderAugment, TrainConfig,
    ValueHead,
};

/// The workspace's crates, for what the list above leaves out.
pub mod crates {
    pub use vita_artifacts as artifacts;
    pub use vita_baselines as baselines;
    pub use vita_core as core;
    pub use vita_datasets as datasets;
    pub use vita_encoder as encoder;
    pub use vita_metrics as metrics;
    pub use vita_protocol as protocol;
    pub use vita_sampling as sampling;
    pub use vita_store as store;
    pub use vita_synth as synth;
    pub use vita_ttt as ttt;
}
