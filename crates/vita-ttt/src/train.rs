//! The outer loop of meta-training (sec. 3.2; docs/METHOD.md "Meta-training"): windows chosen by the
//! sampler, batches of trajectories, AdamW with a cosine schedule and linear warm-up.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};
use vita_sampling::{select_windows, SamplerConfig};

use crate::error::{Error, Result};
use crate::meta::MetaLoss;
use crate::model::ValueHead;
use crate::optim::AdamW;
use crate::sequence::Sequence;

/// A model the outer loop can train on batches of windows: the VITA head, or a learned
/// baseline (vita-baselines' CLIP-FT and CLIP-GRU) trained on the same windows.
pub trait Objective {
    /// The trainable variables.
    fn var_store(&self) -> &nn::VarStore;
    /// Device and float kind of the parameters (batches are built there).
    fn device_kind(&self) -> (Device, Kind);
    /// The encoder embedding width `D` (the joint input is `2D` wide).
    fn embed_dim(&self) -> usize;
    /// The loss of one batch of windows, differentiable w.r.t. the variables.
    fn window_loss(&self, batch: &WindowBatch, config: &TrainConfig) -> Result<MetaLoss>;
}

impl Objective for ValueHead {
    fn var_store(&self) -> &nn::VarStore {
        ValueHead::var_store(self)
    }

    fn device_kind(&self) -> (Device, Kind) {
        ValueHead::device_kind(self)
    }

    fn embed_dim(&self) -> usize {
        self.config().embed_dim
    }

    fn window_loss(&self, batch: &WindowBatch, config: &TrainConfig) -> Result<MetaLoss> {
        self.meta_loss(
            &batch.z,
            &batch.mask,
            &batch.labels,
            config.inner_lr,
            config.inner_steps,
            config.self_weight,
        )
    }
}

/// Meta-training settings; the defaults are the paper's (appendix D).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Passes over the training trajectories (5).
    pub epochs: usize,
    /// Trajectories per mini-batch (32), each giving `k` windows.
    pub batch_trajectories: usize,
    /// AdamW learning rate (1e-4).
    pub lr: f64,
    /// AdamW weight decay (1e-4).
    pub weight_decay: f64,
    /// Fraction of the steps of linear warm-up before the cosine decay (0.1).
    pub warmup_frac: f64,
    /// λ, the weight of ℓ_self in the outer loss (0.5).
    pub self_weight: f64,
    /// Train-time inner learning rate η (0.1).
    pub inner_lr: f64,
    /// Train-time inner steps per frame (1).
    pub inner_steps: usize,
    /// The window sampler.
    pub sampler: SamplerConfig,
    /// Seed of the shuffles and the random sampler (the head's init has its own).
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 5,
            batch_trajectories: 32,
            lr: 1e-4,
            weight_decay: 1e-4,
            warmup_frac: 0.1,
            self_weight: 0.5,
            inner_lr: 0.1,
            inner_steps: 1,
            sampler: SamplerConfig::default(),
            seed: 0,
        }
    }
}

impl TrainConfig {
    /// Rejects values outside their domain, naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, reason: &str| {
            Err(Error::InvalidConfig {
                field,
                reason: reason.into(),
            })
        };
        if self.epochs == 0 {
            return bad("epochs", "must be at least 1");
        }
        if self.batch_trajectories == 0 {
            return bad("batch_trajectories", "must be at least 1");
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("lr", "must be a positive number");
        }
        if !(0.0..1.0).contains(&self.warmup_frac) {
            return bad("warmup_frac", "must be in [0, 1)");
        }
        if self.inner_steps == 0 {
            return bad("inner_steps", "must be at least 1");
        }
        self.sampler
            .validate()
            .map_err(|reason| Error::InvalidConfig {
                field: "sampler",
                reason,
            })
    }
}

/// What one optimizer step reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// 0-based epoch.
    pub epoch: usize,
    /// Global step, 1-based.
    pub step: usize,
    /// Steps in the whole run.
    pub total_steps: usize,
    /// The outer loss.
    pub loss: f64,
    /// ℓ_pred.
    pub pred: f64,
    /// ℓ_self.
    pub self_loss: f64,
    /// The learning rate used.
    pub lr: f64,
    /// Windows in the batch.
    pub windows: usize,
}

/// Learning rate at `step` (1-based) of `total`: linear warm-up over the first
/// `warmup_frac`, then cosine decay to 0.
pub fn scheduled_lr(base: f64, step: usize, total: usize, warmup_frac: f64) -> f64 {
    let warmup = (warmup_frac * total as f64).round() as usize;
    if step <= warmup && warmup > 0 {
        return base * step as f64 / warmup as f64;
    }
    let progress = (step - warmup) as f64 / (total - warmup).max(1) as f64;
    base * 0.5 * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos())
}

/// Trains `head` (the VITA head, meta-training; or any [`Objective`]) on `train` for the
/// epochs `start_epoch..config.epochs`, calling `on_step` after every optimizer step and
/// `on_epoch` after every epoch (which may save a checkpoint with the optimizer's state).
/// Deterministic for `config.seed` on the CPU.
pub fn train<M: Objective>(
    head: &M,
    optimizer: &mut AdamW,
    train: &[Sequence],
    config: &TrainConfig,
    start_epoch: usize,
    mut on_step: impl FnMut(&StepReport),
    mut on_epoch: impl FnMut(usize, &M, &AdamW) -> Result<()>,
) -> Result<()> {
    config.validate()?;
    let seed = config.seed;
    if train.is_empty() {
        return Err(Error::InvalidConfig {
            field: "train",
            reason: "no training trajectories".into(),
        });
    }
    let two_d = 2 * head.embed_dim();
    let per_epoch = train.len().div_ceil(config.batch_trajectories);
    let total_steps = per_epoch * config.epochs;
    for epoch in start_epoch..config.epochs {
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(
            seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ));
        for (b, chunk) in order.chunks(config.batch_trajectories).enumerate() {
            let step = epoch * per_epoch + b + 1;
            let batch = window_batch(train, chunk, config, two_d, seed, epoch, head.device_kind())?;
            let out = head.window_loss(&batch, config)?;
            let lr = scheduled_lr(config.lr, step, total_steps, config.warmup_frac);
            optimizer.step(head.var_store(), &out.loss, lr)?;
            on_step(&StepReport {
                epoch,
                step,
                total_steps,
                loss: out.loss.double_value(&[]),
                pred: out.pred.double_value(&[]),
                self_loss: out.self_loss.double_value(&[]),
                lr,
                windows: batch.windows,
            });
        }
        on_epoch(epoch, head, optimizer)?;
    }
    Ok(())
}

/// A mini-batch of training windows.
#[derive(Debug)]
pub struct WindowBatch {
    /// Joint features `[N, w_tr, 2D]` (zeros on padding).
    pub z: Tensor,
    /// `[N, w_tr]`: 1 on frames, 0 on padding (a trajectory shorter than `w_tr`).
    pub mask: Tensor,
    /// `[N, w_tr]`: progress `y_t = t / T` of each frame in its whole trajectory.
    pub labels: Tensor,
    /// `N`.
    pub windows: usize,
}

/// The windows of a batch of trajectories as `[N, w_tr, 2D]` with masks and progress labels
/// `y_t = t / T` of each frame's position in its whole trajectory.
fn window_batch(
    train: &[Sequence],
    chunk: &[usize],
    config: &TrainConfig,
    two_d: usize,
    seed: u64,
    epoch: usize,
    (device, kind): (Device, Kind),
) -> Result<WindowBatch> {
    let w = config.sampler.window_len;
    let (mut z, mut mask, mut labels) = (Vec::new(), Vec::new(), Vec::new());
    let mut n = 0;
    for &i in chunk {
        let s = &train[i];
        let sampler_seed = seed ^ ((epoch as u64) << 32) ^ i as u64;
        for win in select_windows(&config.sampler, &s.joint, two_d, sampler_seed) {
            for j in 0..w {
                if j < win.len {
                    let t = win.start + j;
                    z.extend_from_slice(&s.joint[t * two_d..(t + 1) * two_d]);
                    mask.push(1f32);
                    labels.push((t + 1) as f32 / s.frames as f32);
                } else {
                    z.extend(std::iter::repeat_n(0f32, two_d));
                    mask.push(0.0);
                    labels.push(0.0);
                }
            }
            n += 1;
        }
    }
    let to = |v: &[f32], shape: &[i64]| {
        Tensor::from_slice(v)
            .view(shape)
            .to_device(device)
            .to_kind(kind)
    };
    Ok(WindowBatch {
        z: to(&z, &[n, w as i64, two_d as i64]),
        mask: to(&mask, &[n, w as i64]),
        labels: to(&labels, &[n, w as i64]),
        windows: n as usize,
    })
}
