//! The paper's protocol over [`vita_core`]: training runs, the evaluation and its reports,
//! the sampler experiment, and the synthetic world they run on offline.
//!
//! - [`run_training`] ([`TrainPlan`]): meta-training (or a learned baseline) on one split
//!   ([`Selection`]), checkpoints every epoch, validation VOC, bit-identical resume.
//! - [`evaluate`] ([`EvalPlan`] → [`EvalReport`], the tables as data) and [`write_report`]
//!   (markdown, CSV, JSON; PNG plots with the default `plot` feature): the tables on the
//!   test split, the sweep and the tuning of the TTT variants on validation data.
//! - [`run_sampler_experiment`] ([`SamplerExperiment`]): the sampler ablation, five training
//!   runs and their Disc@VOC table.
//! - [`synthesize`] / [`synthesize_corpus`]: the procedural benchmark world and the
//!   pretraining corpus of `vita-synth`, with progress events.
//!
//! Long work reports through an `on_event` callback ([`vita_core::Event`]); the library never
//! prints. Every error is a [`vita_core::Error`].

mod eval;
mod experiment;
#[cfg(feature = "plot")]
pub mod overlay;
mod scores;
mod selection;
mod synth;
mod training;

#[cfg(feature = "plot")]
pub use eval::plot;
pub use eval::{
    disclaimer, evaluate, opposite_instruction, write_report, Ablation, BinVocRow, Cell, DataRole,
    DatasetRecord, EvalPlan, EvalReport, InstructionSwap, MethodRecord, MethodSpec, ProbeCells,
    Probes, ReportFiles, StoreRecord, StoreSpec, Sweep, SweepPoint, SweepTable, TunedAblation,
    TunedMode, ValidationData, ABLATION_MODES,
};
pub use experiment::{
    run_sampler_experiment, variant_config, SamplerExperiment, SamplerReport, SamplerVariant,
    SAMPLER_VARIANTS,
};
pub use scores::{
    iqm_of_scores, read_json, voc_of_values, DatasetRow, IqmDifference, MethodIqm, TrajectoryRow,
    DEFAULT_GROUP,
};
pub use selection::{check_one_split, Selection, SplitCounts};
pub use synth::{synthesize, synthesize_corpus};
pub use training::{
    load_sequences, run_training, select_trajectories, validation_voc, StoreTrajectories,
    TrainPlan, TrainSummary, TrainingConfig,
};
