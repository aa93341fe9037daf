//! VITA's value head (Ziakas & Russo, ICLR 2026, sec. 3.1.2–3.2; SPEC "Value head",
//! "Meta-training"): projections `P_K, P_V, P_Q`, a residual MLP `f_adapt` whose weights are
//! fast weights updated by one gradient step per frame on the self-supervised loss
//! `‖f(P_K z) − P_V z‖²`, and a regression head giving progress in (0, 1).
//!
//! - [`ValueHead::score`]: the five inference modes ([`Mode`]) batched over trajectories,
//!   with a closed-form inner gradient (no autograd graph).
//! - [`ValueHead::meta_loss`]: the meta-training objective through every inner step
//!   (second-order).
//!
//! Features in, values out: the head never sees images or the encoder.

mod checkpoint;
mod config;
mod error;
mod fast;
mod inner;
mod meta;
mod model;
mod optim;
mod score;
mod train;

pub use checkpoint::{
    load_checkpoint, load_optimizer, load_variables, read_checkpoint_meta, read_method,
    save_checkpoint, save_variables, CheckpointMeta,
};
pub use config::{HeadConfig, InnerConfig, Mode, SelfLossReduction, MAX_PARAMETERS, MAX_WIDTH};
pub use error::{Error, Result};
pub use meta::MetaLoss;
pub use model::{FastWeights, LinearInit, ValueHead};
pub use optim::AdamW;
pub use train::{scheduled_lr, train, Objective, Sequence, StepReport, TrainConfig, WindowBatch};
