//! The outer loop of meta-training (sec. 3.2; docs/METHOD.md "Meta-training"): windows chosen by the
//! sampler, batches of trajectories, AdamW with a cosine schedule and linear warm-up.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};
use vita_sampling::{select_windows, SamplerConfig};

use crate::error::{Error, Result};
use crate::meta::{Gradients, MetaLoss};
use crate::model::ValueHead;
use crate::optim::AdamW;
use crate::sequence::Trajectories;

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
    /// The loss of one batch of windows with its gradients already computed (named as the
    /// variables), for a model that computes them itself; `None` (the default): the loop
    /// back-propagates [`Objective::window_loss`].
    fn window_gradients(
        &self,
        _batch: &WindowBatch,
        _config: &TrainConfig,
    ) -> Option<Result<(MetaLoss, Gradients)>> {
        None
    }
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

    fn window_gradients(
        &self,
        batch: &WindowBatch,
        config: &TrainConfig,
    ) -> Option<Result<(MetaLoss, Gradients)>> {
        let (device, kind) = self.device_kind();
        let fused = config.meta_gradient == MetaGradient::Fused
            && device == Device::Cpu
            && matches!(kind, Kind::Float | Kind::Double);
        fused.then(|| {
            let inner = crate::InnerStep {
                lr: config.inner_lr,
                steps: config.inner_steps,
                self_weight: config.self_weight,
                threads: tch::get_num_threads().max(1) as usize,
            };
            self.meta_gradient(&batch.z, &batch.mask, &batch.labels, inner)
        })
    }
}

/// An option beside the paper's method (which plays every window forward): meta-training
/// windows played out of order, each frame labelled with its true progress `t / T`, so the
/// fast weights' drift over a window no longer comes with rising labels and cannot stand in
/// for reading progress from the frames (the "video rewinding" of ReWiND, the frame shuffling
/// GVL uses against the same monotonic bias).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OrderAugment {
    /// Every window forward in time (the paper's).
    #[default]
    None,
    /// A fraction of the windows backwards.
    Reverse,
    /// A fraction of the windows in a random order.
    Shuffle,
    /// A fraction of the windows, half backwards and half shuffled.
    Mixed,
}

vita_artifacts::names!(OrderAugment, "order augmentation", {
    None => "none",
    Reverse => "reverse",
    Shuffle => "shuffle",
    Mixed => "mixed",
});

/// How the VITA head's meta-gradient is computed: the same gradient either way, up to
/// rounding (the tests hold them within 1e-6 of each other in f64).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MetaGradient {
    /// Written out by hand ([`ValueHead::meta_gradient`]): no autograd graph, the windows'
    /// inner steps in plain Rust across libtorch's threads. On the CPU; a head on another
    /// device uses autograd.
    #[default]
    Fused,
    /// Autograd through [`ValueHead::meta_loss`] with the inner gradients' graph kept (the
    /// reference).
    Autograd,
}

vita_artifacts::names!(MetaGradient, "meta-gradient", {
    Fused => "fused",
    Autograd => "autograd",
});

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
    /// Frames per optimizer step when a model trains on shuffled frames ([`Batching::Frames`],
    /// CLIP-FT): 2048, the frames of one default VITA batch (32 trajectories × k = 8 windows
    /// × w_tr = 8).
    pub frame_batch: usize,
    /// Windows played out of order ([`OrderAugment`]; `none`, the paper's, by default).
    pub order_augment: OrderAugment,
    /// The fraction of the windows [`Self::order_augment`] changes (0.5).
    pub order_augment_frac: f64,
    /// How the VITA head's meta-gradient is computed ([`MetaGradient`]; `fused` by default).
    pub meta_gradient: MetaGradient,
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
            frame_batch: 2048,
            order_augment: OrderAugment::None,
            order_augment_frac: 0.5,
            meta_gradient: MetaGradient::Fused,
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
        if self.frame_batch == 0 {
            return bad("frame_batch", "must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.order_augment_frac) {
            return bad("order_augment_frac", "must be in [0, 1]");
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

/// Warm-up steps of a run of `total` optimizer steps: `ceil(total · warmup_frac)` of the same
/// f64 product, as the Hugging Face `Trainer` derives them from a warm-up ratio (33 × 0.1 gives
/// 4, 30 × 0.1 gives 3). A run of one step with warm-up runs it at lr 0, as there.
pub fn warmup_steps(total: usize, warmup_frac: f64) -> usize {
    (total as f64 * warmup_frac).ceil() as usize
}

/// Learning rate of optimizer step `step` (0-based) of `total`: the 0-based form of
/// transformers' `get_cosine_schedule_with_warmup` (one cosine half-cycle, `num_cycles` 0.5)
/// with [`warmup_steps`] of linear warm-up. Step `k` runs at `base · λ(k)`, where
/// `λ(k) = k / max(1, w)` for `k < w`, else `max(0, ½(1 + cos(π · (k − w) / max(1, total − w))))`;
/// so the first step of a run with warm-up runs at 0 and the last at a small positive rate, as
/// a `LambdaLR` stepped after every optimizer step gives.
pub fn scheduled_lr(base: f64, step: usize, total: usize, warmup_frac: f64) -> f64 {
    let warmup = warmup_steps(total, warmup_frac);
    let factor = if step < warmup {
        step as f64 / warmup.max(1) as f64
    } else {
        let progress = (step - warmup) as f64 / total.saturating_sub(warmup).max(1) as f64;
        (0.5 * (1.0 + (std::f64::consts::PI * 0.5 * 2.0 * progress).cos())).max(0.0)
    };
    base * factor
}

/// How the outer loop cuts the training data into mini-batches (default: windows).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Batching {
    /// The sampler's windows of `batch_trajectories` trajectories per step (VITA, CLIP-GRU):
    /// `ceil(N / batch_trajectories)` steps per epoch.
    #[default]
    Windows,
    /// Standard supervised regression on single frames (CLIP-FT): every frame of every
    /// trajectory, shuffled, [`TrainConfig::frame_batch`] per step, for `step_factor` times
    /// the steps the windows would take (`step_factor · ceil(N / batch_trajectories)` per
    /// epoch). A pass over the frames ends wherever it ends; the next pass is a new shuffle.
    Frames {
        /// Optimizer steps relative to [`Batching::Windows`] (CLIP-FT: 10).
        step_factor: usize,
    },
}

impl Batching {
    /// Optimizer steps per epoch on `trajectories` training trajectories.
    pub fn steps_per_epoch(&self, trajectories: usize, config: &TrainConfig) -> usize {
        let windows = trajectories.div_ceil(config.batch_trajectories.max(1));
        match self {
            Batching::Windows => windows,
            Batching::Frames { step_factor } => windows * step_factor,
        }
    }
}

/// Trains `head` (the VITA head, meta-training; or any [`Objective`]) on the sampler's
/// windows of `train` for the epochs `start_epoch..config.epochs`, calling `on_step` after
/// every optimizer step and `on_epoch` after every epoch (which may save a checkpoint with
/// the optimizer's state). Deterministic for `config.seed` on the CPU.
pub fn train<M: Objective, D: Trajectories + ?Sized>(
    head: &M,
    optimizer: &mut AdamW,
    train: &D,
    config: &TrainConfig,
    start_epoch: usize,
    on_step: impl FnMut(&StepReport),
    on_epoch: impl FnMut(usize, &M, &AdamW) -> Result<()>,
) -> Result<()> {
    train_with(
        head,
        optimizer,
        train,
        config,
        Batching::Windows,
        start_epoch,
        on_step,
        on_epoch,
    )
}

/// [`train`] with the data cut by `batching`. Every step's batch depends only on the seed
/// and the step's index, so a run resumed after epoch e equals an uninterrupted one.
#[allow(clippy::too_many_arguments)] // the run's parts and its two callbacks
pub fn train_with<M: Objective, D: Trajectories + ?Sized>(
    head: &M,
    optimizer: &mut AdamW,
    train: &D,
    config: &TrainConfig,
    batching: Batching,
    start_epoch: usize,
    mut on_step: impl FnMut(&StepReport),
    mut on_epoch: impl FnMut(usize, &M, &AdamW) -> Result<()>,
) -> Result<()> {
    config.validate()?;
    let seed = config.seed;
    check_batching(train.is_empty(), batching)?;
    let two_d = 2 * head.embed_dim();
    let per_epoch = batching.steps_per_epoch(train.len(), config);
    let total_steps = per_epoch * config.epochs;
    // Every frame's position, for frame batching only (16 bytes a frame).
    let mut frames = match batching {
        Batching::Frames { .. } => FrameStream::new(train, seed),
        Batching::Windows => FrameStream::empty(seed),
    };
    if matches!(batching, Batching::Frames { .. }) && frames.frames.is_empty() {
        return Err(Error::InvalidConfig {
            field: "train",
            reason: "the training trajectories hold no frames".into(),
        });
    }
    for epoch in start_epoch..config.epochs {
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(
            seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ));
        for b in 0..per_epoch {
            let step = epoch * per_epoch + b + 1;
            let batch = match batching {
                Batching::Windows => {
                    let n = config.batch_trajectories;
                    let chunk = &order[b * n..((b + 1) * n).min(order.len())];
                    window_batch(train, chunk, config, two_d, seed, epoch, head.device_kind())?
                }
                Batching::Frames { .. } => frames.batch(
                    train,
                    step - 1,
                    config.frame_batch,
                    two_d,
                    head.device_kind(),
                )?,
            };
            let at = StepAt {
                epoch,
                step,
                total_steps,
            };
            on_step(&optimizer_step(head, optimizer, &batch, config, at)?);
        }
        if let Some(name) = non_finite_weight(head.var_store()) {
            let last = (epoch + 1) * per_epoch;
            return Err(diverged(
                epoch,
                last,
                format!("weight '{name}' is not finite"),
            ));
        }
        on_epoch(epoch, head, optimizer)?;
    }
    Ok(())
}

/// Refuses an empty training set and a frame batching of no steps.
fn check_batching(empty: bool, batching: Batching) -> Result<()> {
    if empty {
        return Err(Error::InvalidConfig {
            field: "train",
            reason: "no training trajectories".into(),
        });
    }
    if let Batching::Frames { step_factor: 0 } = batching {
        return Err(Error::InvalidConfig {
            field: "step_factor",
            reason: "must be at least 1".into(),
        });
    }
    Ok(())
}

/// Where an optimizer step falls in the run.
#[derive(Debug, Clone, Copy)]
struct StepAt {
    epoch: usize,
    /// 1-based.
    step: usize,
    total_steps: usize,
}

/// One optimizer step on `batch` (the fused meta-gradient where it applies, else autograd),
/// at the scheduled lr; a non-finite loss is an error naming the step.
fn optimizer_step<M: Objective>(
    head: &M,
    optimizer: &mut AdamW,
    batch: &WindowBatch,
    config: &TrainConfig,
    at: StepAt,
) -> Result<StepReport> {
    let StepAt {
        epoch,
        step,
        total_steps,
    } = at;
    let (out, grads) = match head.window_gradients(batch, config) {
        Some(fused) => {
            let (out, grads) = fused?;
            (out, Some(grads))
        }
        None => (head.window_loss(batch, config)?, None),
    };
    let loss = out.loss.double_value(&[]);
    if !loss.is_finite() {
        return Err(diverged(epoch, step, format!("the loss is {loss}")));
    }
    let lr = scheduled_lr(config.lr, step - 1, total_steps, config.warmup_frac);
    match grads {
        Some(grads) => optimizer.step_with(head.var_store(), &grads, lr)?,
        None => optimizer.step(head.var_store(), &out.loss, lr)?,
    }
    Ok(StepReport {
        epoch,
        step,
        total_steps,
        loss,
        pred: out.pred.double_value(&[]),
        self_loss: out.self_loss.double_value(&[]),
        lr,
        windows: batch.windows,
    })
}

/// [`Error::Diverged`] at `epoch` (0-based here) and `step`.
fn diverged(epoch: usize, step: usize, what: String) -> Error {
    Error::Diverged {
        epoch: epoch + 1,
        step,
        what,
        hint: "the learning rate (train.lr) or the inner step size (train.inner_lr) is \
               likely too high for these features; lower it and train into a new `out` (the checkpoint \
               of the last epoch that finished is kept)",
    }
}

/// The name of the first weight of `vs` (by name) that holds a NaN or an infinity.
fn non_finite_weight(vs: &nn::VarStore) -> Option<String> {
    let mut named: Vec<(String, tch::Tensor)> = vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    first_non_finite(&named).map(str::to_string)
}

/// The name of the first of `named` that holds a NaN or an infinity.
pub(crate) fn first_non_finite(named: &[(String, Tensor)]) -> Option<&str> {
    named
        .iter()
        .find(|(_, t)| t.isfinite().all().int64_value(&[]) == 0)
        .map(|(name, _)| name.as_str())
}

/// Every frame of the training trajectories in an endless sequence of shuffled passes: pass
/// `p` is a permutation seeded by the run's seed and `p`, and step `g` (0-based) takes the
/// positions `g·B .. (g+1)·B` of the concatenated passes.
struct FrameStream {
    /// `(trajectory, frame)` of every frame, in trajectory order.
    frames: Vec<(usize, usize)>,
    seed: u64,
    pass: Option<(usize, Vec<usize>)>,
}

impl FrameStream {
    fn new<D: Trajectories + ?Sized>(train: &D, seed: u64) -> FrameStream {
        let frames = (0..train.len())
            .flat_map(|i| (0..train.frames(i)).map(move |t| (i, t)))
            .collect();
        FrameStream {
            frames,
            seed,
            pass: None,
        }
    }

    fn empty(seed: u64) -> FrameStream {
        FrameStream {
            frames: Vec::new(),
            seed,
            pass: None,
        }
    }

    /// The frame at position `k` of the stream.
    fn at(&mut self, k: usize) -> (usize, usize) {
        let n = self.frames.len();
        let p = k / n;
        if self.pass.as_ref().map(|(q, _)| *q) != Some(p) {
            let mut order: Vec<usize> = (0..n).collect();
            order.shuffle(&mut ChaCha8Rng::seed_from_u64(
                self.seed ^ 0xF4A3_E5B1_0000_0000 ^ (p as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            ));
            self.pass = Some((p, order));
        }
        let order = &self.pass.as_ref().expect("set above").1;
        self.frames[order[k % n]]
    }

    /// Step `g`'s batch: `[B, 1, 2D]` frames with their progress labels.
    fn batch<D: Trajectories + ?Sized>(
        &mut self,
        train: &D,
        g: usize,
        size: usize,
        two_d: usize,
        (device, kind): (Device, Kind),
    ) -> Result<WindowBatch> {
        let (mut z, mut labels) = (Vec::with_capacity(size * two_d), Vec::with_capacity(size));
        let mut texts = TextRows::new(two_d / 2);
        for k in g * size..(g + 1) * size {
            let (i, t) = self.at(k);
            let at = z.len();
            train.push_row(i, t, &mut z)?;
            texts.push(i, || &z[at + two_d / 2..at + two_d]);
            labels.push((t + 1) as f32 / train.frames(i) as f32);
        }
        let to = |v: &[f32], shape: &[i64]| {
            Tensor::from_slice(v)
                .view(shape)
                .to_device(device)
                .to_kind(kind)
        };
        let n = size as i64;
        Ok(WindowBatch {
            z: to(&z, &[n, 1, two_d as i64]),
            mask: to(&vec![1f32; size], &[n, 1]),
            labels: to(&labels, &[n, 1]),
            windows: size,
            texts: texts.into_tensors((device, kind)),
        })
    }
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
    /// The text half of `z`, once per trajectory of the batch.
    pub texts: BatchTexts,
}

/// The text embeddings of a batch, once per trajectory: every frame of window `n` carries
/// the same text (its trajectory's instruction) in `z[n, :, D..]`, so a layer applied to
/// `[img_t; txt]` can apply its text half to `rows` once and gather, `W [img; txt] =
/// W_img img + (W_txt rows)[of_window[n]]`: half the work of a first layer over the frames.
/// Padded frames carry zeros in `z` but their window's text here; they are masked out of
/// every loss.
#[derive(Debug)]
pub struct BatchTexts {
    /// `[U, D]`: one text embedding per trajectory of the batch (`U <= N`).
    pub rows: Tensor,
    /// `[N]` int64: the row of `rows` that window `n`'s frames carry.
    pub of_window: Tensor,
}

/// Collects the distinct trajectories' texts of a batch as it is built.
struct TextRows {
    d: usize,
    rows: Vec<f32>,
    of_window: Vec<i64>,
    row_of: std::collections::HashMap<usize, i64>,
}

impl TextRows {
    fn new(d: usize) -> TextRows {
        TextRows {
            d,
            rows: Vec::new(),
            of_window: Vec::new(),
            row_of: std::collections::HashMap::new(),
        }
    }

    /// The next window is of trajectory `i`, whose text is `text()` (`D` values).
    fn push<'a>(&mut self, i: usize, text: impl FnOnce() -> &'a [f32]) {
        let next = self.row_of.len() as i64;
        let row = *self.row_of.entry(i).or_insert_with(|| {
            let text = text();
            debug_assert_eq!(text.len(), self.d);
            self.rows.extend_from_slice(text);
            next
        });
        self.of_window.push(row);
    }

    fn into_tensors(self, (device, kind): (Device, Kind)) -> BatchTexts {
        let u = (self.rows.len() / self.d.max(1)) as i64;
        BatchTexts {
            rows: Tensor::from_slice(&self.rows)
                .view([u, self.d as i64])
                .to_device(device)
                .to_kind(kind),
            of_window: Tensor::from_slice(&self.of_window).to_device(device),
        }
    }
}

/// The order a window of `len` frames is played in: forward, or with
/// [`TrainConfig::order_augment`] backwards or shuffled for a fraction of the windows.
fn window_order(config: &TrainConfig, len: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let mut order: Vec<usize> = (0..len).collect();
    if config.order_augment == OrderAugment::None || !rng.random_bool(config.order_augment_frac) {
        return order;
    }
    let reverse = match config.order_augment {
        OrderAugment::Reverse => true,
        OrderAugment::Shuffle => false,
        _ => rng.random_bool(0.5),
    };
    if reverse {
        order.reverse();
    } else {
        order.shuffle(rng);
    }
    order
}

/// The windows of a batch of trajectories as `[N, w_tr, 2D]` with masks and progress labels
/// `y_t = t / T` of each frame's position in its whole trajectory.
fn window_batch<D: Trajectories + ?Sized>(
    train: &D,
    chunk: &[usize],
    config: &TrainConfig,
    two_d: usize,
    seed: u64,
    epoch: usize,
    (device, kind): (Device, Kind),
) -> Result<WindowBatch> {
    let (mut z, mut mask, mut labels) = (Vec::new(), Vec::new(), Vec::new());
    let mut n = 0;
    let chosen = chunk
        .iter()
        .map(|&i| {
            let s = train.get(i)?;
            let sampler_seed = seed ^ ((epoch as u64) << 32) ^ i as u64;
            let windows = select_windows(&config.sampler, &s.joint, two_d, sampler_seed);
            Ok((s, sampler_seed, windows))
        })
        .collect::<Result<Vec<_>>>()?;
    // Padded to the batch's longest window, not to window_len: a window_len far above the
    // trajectories' lengths would otherwise cost padding for the same result.
    let w = chosen
        .iter()
        .flat_map(|(_, _, ws)| ws.iter().map(|win| win.len))
        .max()
        .unwrap_or(0)
        .min(config.sampler.window_len.max(1));
    let mut texts = TextRows::new(two_d / 2);
    for (&i, (s, sampler_seed, windows)) in chunk.iter().zip(chosen) {
        let mut rng = ChaCha8Rng::seed_from_u64(sampler_seed ^ 0x0DE5_0A06_2E17);
        for win in windows {
            texts.push(i, || &s.joint[two_d / 2..two_d]);
            let order = window_order(config, win.len, &mut rng);
            for &k in &order {
                let t = win.start + k;
                z.extend_from_slice(&s.joint[t * two_d..(t + 1) * two_d]);
                mask.push(1f32);
                labels.push((t + 1) as f32 / s.frames as f32);
            }
            // Padding after a short window.
            for _ in order.len()..w {
                z.extend(std::iter::repeat_n(0f32, two_d));
                mask.push(0.0);
                labels.push(0.0);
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
        texts: texts.into_tensors((device, kind)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::Sequence;

    /// One trajectory of 20 frames whose image embedding is the frame index.
    fn counting() -> Vec<Sequence> {
        let image: Vec<f32> = (0..20).map(|t| t as f32).collect();
        vec![Sequence::from_embeddings(&image, &[1.0])]
    }

    fn windows(augment: OrderAugment, frac: f64) -> Vec<(Vec<f32>, Vec<f32>)> {
        let config = TrainConfig {
            order_augment: augment,
            order_augment_frac: frac,
            ..TrainConfig::default()
        };
        let b = window_batch(
            &counting(),
            &[0],
            &config,
            2,
            7,
            0,
            (Device::Cpu, Kind::Float),
        )
        .unwrap();
        let z = Vec::<f32>::try_from(b.z.select(2, 0).flatten(0, -1)).unwrap();
        let y = Vec::<f32>::try_from(b.labels.flatten(0, -1)).unwrap();
        let w = config.sampler.window_len;
        z.chunks(w)
            .zip(y.chunks(w))
            .map(|(a, b)| (a.to_vec(), b.to_vec()))
            .collect()
    }

    /// Three trajectories of 5, 12 and 30 frames with their own texts `[10 + i, -i]`.
    fn three() -> Vec<Sequence> {
        [5usize, 12, 30]
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let image: Vec<f32> = (0..2 * t).map(|k| (100 * i + k) as f32).collect();
                Sequence::from_embeddings(&image, &[10.0 + i as f32, -(i as f32)])
            })
            .collect()
    }

    /// Every window's text in `b.texts` is the text half of its first frame in `b.z`, and
    /// the rows are distinct trajectories' texts, `want` of them.
    fn texts_match(b: &WindowBatch, want: i64) {
        let first = b.z.select(1, 0).narrow(1, 2, 2);
        let gathered = b.texts.rows.index_select(0, &b.texts.of_window);
        assert_eq!(gathered.size(), first.size());
        assert_eq!(
            Vec::<f32>::try_from(gathered.flatten(0, -1)).unwrap(),
            Vec::<f32>::try_from(first.flatten(0, -1)).unwrap()
        );
        assert_eq!(b.texts.rows.size(), [want, 2]);
    }

    #[test]
    fn batches_carry_each_trajectorys_text_once() {
        let train = three();
        let config = TrainConfig::default();
        let dk = (Device::Cpu, Kind::Float);
        let windows = window_batch(&train, &[2, 0, 1], &config, 4, 7, 0, dk).unwrap();
        assert!(windows.windows > 3);
        texts_match(&windows, 3);
        let only = window_batch(&train, &[1], &config, 4, 7, 0, dk).unwrap();
        texts_match(&only, 1);
        let mut frames = FrameStream::new(&train, 3);
        for g in 0..4 {
            let b = frames.batch(&train, g, 9, 4, dk).unwrap();
            let distinct: std::collections::HashSet<usize> =
                (g * 9..(g + 1) * 9).map(|k| frames.at(k).0).collect();
            texts_match(&b, distinct.len() as i64);
        }
    }

    #[test]
    fn augmented_windows_keep_each_frame_with_its_own_progress() {
        for (augment, frac) in [
            (OrderAugment::None, 1.0),
            (OrderAugment::Reverse, 0.0),
            (OrderAugment::Reverse, 1.0),
            (OrderAugment::Shuffle, 1.0),
            (OrderAugment::Mixed, 0.5),
        ] {
            let ws = windows(augment, frac);
            assert_eq!(ws.len(), 8);
            let (mut forward, mut backward) = (0, 0);
            for (frames, labels) in &ws {
                // Frame t (its embedding is t) carries the label (t + 1) / T wherever it plays.
                for (f, y) in frames.iter().zip(labels) {
                    assert_eq!(*y, (f + 1.0) / 20.0, "{augment}");
                }
                let mut sorted = frames.clone();
                sorted.sort_by(f32::total_cmp);
                assert!(
                    sorted.windows(2).all(|p| p[1] == p[0] + 1.0),
                    "one contiguous window"
                );
                forward += (sorted == *frames) as usize;
                backward += sorted.iter().rev().eq(frames.iter()) as usize;
            }
            match (augment, frac) {
                (OrderAugment::None, _) | (_, 0.0) => assert_eq!(forward, 8, "{augment}"),
                (OrderAugment::Reverse, _) => assert_eq!(backward, 8),
                (OrderAugment::Shuffle, _) => assert!(forward < 8 && backward < 8),
                _ => assert!(forward < 8 && forward > 0, "about half changed: {forward}"),
            }
        }
    }
}
