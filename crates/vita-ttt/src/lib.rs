//! VITA's value head (Ziakas & Russo, ICLR 2026, sec. 3.1.2–3.2; docs/METHOD.md "The value head",
//! "Meta-training"): projections `P_K, P_V, P_Q`, a residual MLP `f_adapt` whose weights are
//! fast weights updated by one gradient step per frame on the self-supervised loss
//! `‖f(P_K z) − P_V z‖²`, and a regression head giving progress in (0, 1).
//!
//! - [`ValueHead::score`]: the five inference modes ([`Mode`]) batched over trajectories,
//!   with a closed-form inner gradient (no autograd graph).
//! - [`PlainHead`]: the causal modes frame by frame ([`PlainHead::start`],
//!   [`PlainHead::step`]) for streaming, bit for bit equal to scoring the trajectory whole.
//! - [`ValueHead::meta_loss`]: the meta-training objective through every inner step
//!   (second-order), for autograd; [`ValueHead::meta_gradient`]: the same loss with its
//!   gradient written out by hand (no graph; the default of [`train`] on the CPU).
//!
//! Features in, values out: the head never sees images or the encoder.
//!
//! ```
//! use tch::{Device, Kind};
//! use vita_ttt::{HeadConfig, InnerConfig, Mode, ValueHead};
//!
//! // An untrained head on 8-wide embeddings (the paper's encoder has D = 512).
//! let config = HeadConfig { embed_dim: 8, ..HeadConfig::default() };
//! let head = ValueHead::new(config, Device::Cpu, Kind::Float, 0)?;
//! // Five frames `[T, D]` and the task's text embedding `[D]`.
//! let image: Vec<f32> = (0..5 * 8).map(|i| (i as f32 * 0.37).sin()).collect();
//! let text = vec![0.25f32; 8];
//! let values = head.score_features(&image, &text, Mode::Vita, &InnerConfig::default())?;
//! assert_eq!(values.len(), 5);
//! assert!(values.iter().all(|v| *v > 0.0 && *v < 1.0));
//! # Ok::<(), vita_ttt::Error>(())
//! ```

mod checkpoint;
mod config;
mod error;
mod fast;
mod fused;
pub use fused::InnerStep;
mod inner;
mod meta;
mod model;
mod optim;
mod score;
mod sequence;
mod train;

pub use checkpoint::{
    load_checkpoint, load_checkpoint_from, load_optimizer, load_variables, read_checkpoint_meta,
    read_meta, read_method, save_checkpoint, save_variables, CheckpointHeader, CheckpointMeta,
};
pub use config::{HeadConfig, InnerConfig, Mode, SelfLossReduction, MAX_PARAMETERS, MAX_WIDTH};
pub use error::{check_embedding_width, Error, Result};
pub use fast::{dot, gelu, sigmoid, HeadStream, PlainHead};
pub use meta::{Gradients, MetaLoss};
pub use model::{FastWeights, LinearInit, ValueHead};
pub use optim::AdamW;
pub use sequence::{batch_values, Sequence, Trajectories};
pub use train::{
    scheduled_lr, train, train_with, warmup_steps, BatchTexts, Batching, MetaGradient, Objective,
    OrderAugment, StepReport, TrainConfig, WindowBatch,
};
