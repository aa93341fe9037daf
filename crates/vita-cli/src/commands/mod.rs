//! One file per subcommand: flags, a call into the `vita` library, printing.

pub mod demo;
pub mod encode;
pub mod eval;
pub mod experiment_samplers;
pub mod info;
pub mod lerobot;
pub mod metrics_iqm;
pub mod metrics_voc;
pub mod relabel;
pub mod score;
pub mod serve;
pub mod store_check;
pub mod store_merge;
pub mod synth;
pub mod train;
