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
//! - [`run_demo`] ([`DemoPlan`]): the whole protocol offline on a synthetic world.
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

mod cuda;
mod demo;
mod encode;
mod error;
mod eval;
mod event;
mod experiment;
mod features;
mod journal;
pub mod lerobot;
mod memory;
mod method;
#[cfg(feature = "plot")]
pub mod overlay;
pub mod relabel;
mod scores;
mod selection;
mod stream;
mod training;

pub use cuda::load_cuda;
pub use demo::{date_utc, disclaimer, run_demo, DemoEncoder, DemoPlan, DemoReport, DemoStep};
pub use encode::{encode_dataset, EncodePlan, EncodeSummary, Overlap};
pub use error::{Error, Result};
#[cfg(feature = "plot")]
pub use eval::plot;
pub use eval::{
    evaluate, opposite_instruction, write_report, Ablation, BinVocRow, Cell, DataRole,
    DatasetRecord, EvalPlan, EvalReport, InstructionSwap, MethodRecord, MethodSpec, ProbeCells,
    Probes, ReportFiles, StoreRecord, StoreSpec, Sweep, SweepPoint, SweepTable, TunedAblation,
    TunedMode, ValidationData, ABLATION_MODES,
};
pub use event::{quiet, Event};
pub use experiment::{
    run_sampler_experiment, variant_config, SamplerExperiment, SamplerReport, SamplerVariant,
    SAMPLER_VARIANTS,
};
pub use features::{
    encode_frames, encode_video, read_features, score_store, score_trajectory, FeatureSource,
    LoadedFeatures, ScoredTrajectory,
};
pub use memory::keep_freed_memory;
pub use method::{Method, MethodKind, MethodOptions, ScoreOptions};
pub use scores::{
    iqm_of_scores, read_json, voc_of_values, DatasetRow, IqmDifference, MethodIqm, TrajectoryRow,
    DEFAULT_GROUP,
};
pub use selection::{check_one_split, Selection, SplitCounts};
pub use stream::{Episode, StepValue};
pub use training::{
    load_sequences, run_training, select_trajectories, validation_voc, StoreTrajectories,
    TrainPlan, TrainSummary, TrainingConfig,
};

pub use tch::Device;
pub use vita_artifacts::{encoder_dir_hash, write_atomic, EncoderConfig, TrainingData, Weights};
pub use vita_baselines::learned::{LearnedConfig, LearnedMethod};
pub use vita_baselines::VlmRmConfig;
pub use vita_encoder::{Encoder, Precision, PrecisionChoice, DEFAULT_MAX_PIXELS};
pub use vita_metrics::{BootstrapConfig, DatasetVoc, TrajectoryVoc};
pub use vita_sampling::{SamplerConfig, SamplerKind};
pub use vita_store::{
    merge_stores, FlushPolicy, ManifestEntry, ShardSpec, SourceSpec, Store, TrajectoryFeatures,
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
    pub use vita_encoder as encoder;
    pub use vita_metrics as metrics;
    pub use vita_sampling as sampling;
    pub use vita_store as store;
    pub use vita_synth as synth;
    pub use vita_ttt as ttt;
}

/// Writes the procedural benchmark world into `out` (or finds it there already), reporting
/// progress (trajectories) and a summary through `on_event`.
pub fn synthesize(
    out: &std::path::Path,
    config: &SynthConfig,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<vita_synth::Summary> {
    let total = vita_synth::total_trajectories(config) as u64;
    on_event(Event::Begin {
        total,
        unit: "trajectories",
    });
    let started = std::time::Instant::now();
    let summary = vita_synth::generate(out, config, |_, _| {
        on_event(Event::Advance { n: 1, message: "" })
    })?;
    on_event(Event::End);
    let line = if summary.trajectories == 0 {
        format!("{}: already holds this world", out.display())
    } else {
        let secs = started.elapsed().as_secs_f64();
        format!(
            "{}: {} trajectories, {} frames in {secs:.1} s ({:.0} trajectories/s)",
            out.display(),
            summary.trajectories,
            summary.frames,
            summary.trajectories as f64 / secs.max(1e-9)
        )
    };
    on_event(Event::Log(&line));
    Ok(summary)
}

/// Writes the pretraining corpus into `out` (or finds it there already), reporting progress
/// (frames) and a summary through `on_event`.
pub fn synthesize_corpus(
    out: &std::path::Path,
    config: &CorpusConfig,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<vita_synth::CorpusSummary> {
    on_event(Event::Begin {
        total: config.pairs as u64,
        unit: "frames",
    });
    let started = std::time::Instant::now();
    let summary = vita_synth::generate_corpus(out, config, |_, _| {
        on_event(Event::Advance { n: 1, message: "" })
    })?;
    on_event(Event::End);
    let line = if summary.pairs == 0 {
        format!("{}: already holds this corpus", out.display())
    } else {
        format!(
            "{}: {} frames, {} captions in {:.1} s (seed {})",
            out.display(),
            summary.pairs,
            summary.captions,
            started.elapsed().as_secs_f64(),
            config.seed
        )
    };
    on_event(Event::Log(&line));
    Ok(summary)
}

/// An error and its sources as one line: `what: cause: cause`.
pub fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(e) = source {
        let shown = e.to_string();
        if !shown.is_empty() {
            text.push_str(": ");
            text.push_str(&shown);
        }
        source = e.source();
    }
    text
}
