//! The learned baselines (docs/METHOD.md "Baselines"; paper appendix D.3), trained with VITA's
//! optimizer and schedule through [`vita_ttt::train_with`]:
//!
//! - CLIP-FT: frozen `z_t` → Linear(2D, 8·d) → GELU → Linear(8·d, h) → GELU → Linear(h, 1)
//!   → sigmoid, per frame (no memory, no adaptation), "standard supervised regression": MSE on
//!   `y_t` over shuffled batches of every training frame, for [`LearnedMethod::step_factor`]
//!   = 10 times VITA's optimizer steps ([`LearnedMethod::batching`]).
//! - CLIP-GRU: Linear(2D, d) → a one-layer GRU (hidden 64) over time → VITA's regression
//!   head (Linear(64, h) → GELU → Linear(h, 1) → sigmoid), MSE on `y_t` over the windows;
//!   scored over the whole trajectory from a zero hidden state.
//!
//! Checkpoints have VITA's layout (`model.safetensors`, `optimizer.safetensors`,
//! `config.json` with `method` = `clip-ft` | `clip-gru`).

use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};
use vita_artifacts::TrainingData;
use vita_ttt::{
    batch_values, AdamW, BatchTexts, Batching, Error, MetaLoss, Objective, Result, Sequence,
    TrainConfig, WindowBatch,
};

/// Which learned baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LearnedMethod {
    /// Per-frame MLP on the frozen joint embedding.
    #[serde(rename = "clip-ft")]
    ClipFt,
    /// Projection, GRU over time, VITA's head.
    #[serde(rename = "clip-gru")]
    ClipGru,
}

vita_artifacts::names!(LearnedMethod, "learned baseline", {
    ClipFt => vita_artifacts::method_names::CLIP_FT,
    ClipGru => vita_artifacts::method_names::CLIP_GRU,
});

impl LearnedMethod {
    /// Parses [`LearnedMethod::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        name.parse().ok()
    }

    /// Optimizer steps relative to VITA's for the same data (docs/METHOD.md: CLIP-FT gets 10×).
    pub fn step_factor(self) -> usize {
        match self {
            LearnedMethod::ClipFt => 10,
            LearnedMethod::ClipGru => 1,
        }
    }

    /// How the method trains: CLIP-FT by standard supervised regression on shuffled frames
    /// ([`Batching::Frames`], [`LearnedMethod::step_factor`] × VITA's steps), CLIP-GRU on
    /// the sampler's windows, as VITA.
    pub fn batching(self) -> Batching {
        match self {
            LearnedMethod::ClipFt => Batching::Frames {
                step_factor: self.step_factor(),
            },
            LearnedMethod::ClipGru => Batching::Windows,
        }
    }
}

/// Widths of a learned baseline; the defaults are the paper's (d = 64, h = 64, GRU hidden 64).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnedConfig {
    /// Encoder embedding width `D` (the input is `2D` wide).
    pub embed_dim: usize,
    /// `d`: CLIP-FT's first layer is `8·d` wide; CLIP-GRU projects to `d`.
    pub adapt_dim: usize,
    /// `h`: hidden width of the regression head.
    pub head_hidden: usize,
    /// CLIP-GRU's hidden state (64).
    pub gru_hidden: usize,
}

impl Default for LearnedConfig {
    fn default() -> Self {
        LearnedConfig {
            embed_dim: 512,
            adapt_dim: 64,
            head_hidden: 64,
            gru_hidden: 64,
        }
    }
}

impl LearnedConfig {
    /// The number of learned values of `method` with these widths.
    pub fn parameters(&self, method: LearnedMethod) -> u128 {
        let (two_d, d, h, g) = (
            2 * self.embed_dim as u128,
            self.adapt_dim as u128,
            self.head_hidden as u128,
            self.gru_hidden as u128,
        );
        match method {
            LearnedMethod::ClipFt => 8 * d * two_d + 8 * d + h * 8 * d + h + h + 1,
            LearnedMethod::ClipGru => {
                d * two_d + d + 3 * g * d + 3 * g * g + 6 * g + h * g + h + h + 1
            }
        }
    }
}

/// A CLIP-FT or CLIP-GRU model. Tensor names (weights `[out, in]` like `torch.nn.Linear`;
/// the GRU's like `torch.nn.GRU`, gates in the order r, z, n):
/// CLIP-FT `l1.weight, l1.bias, l2.weight, l2.bias, l3.weight, l3.bias`;
/// CLIP-GRU `proj.weight, proj.bias, gru.weight_ih, gru.weight_hh, gru.bias_ih, gru.bias_hh,
/// head.w1, head.b1, head.w2, head.b2`.
#[derive(Debug)]
pub struct LearnedModel {
    vs: nn::VarStore,
    method: LearnedMethod,
    config: LearnedConfig,
    params: Vec<Tensor>,
}

impl LearnedModel {
    /// A freshly initialized model: every tensor U(−1/√fan_in, 1/√fan_in) as torch's
    /// defaults (the GRU's fan_in is its hidden width), drawn by [`vita_ttt::LinearInit`] from `seed`.
    pub fn new(
        method: LearnedMethod,
        config: LearnedConfig,
        device: Device,
        kind: Kind,
        seed: u64,
    ) -> Result<Self> {
        for (field, v) in [
            ("embed_dim", config.embed_dim),
            ("adapt_dim", config.adapt_dim),
            ("head_hidden", config.head_hidden),
            ("gru_hidden", config.gru_hidden),
        ] {
            if v == 0 || v > vita_ttt::MAX_WIDTH {
                return Err(Error::InvalidConfig {
                    field,
                    reason: format!("{v} is not in 1..={}", vita_ttt::MAX_WIDTH),
                });
            }
        }
        let n = config.parameters(method);
        if n > vita_ttt::MAX_PARAMETERS {
            return Err(Error::InvalidConfig {
                field: "baseline",
                reason: format!(
                    "{n} parameters, above the limit of {}",
                    vita_ttt::MAX_PARAMETERS
                ),
            });
        }
        let mut init = vita_ttt::LinearInit::new(seed);
        let mut vs = nn::VarStore::new(device);
        let root = vs.root();
        let (two_d, d, h, g) = (
            2 * config.embed_dim as i64,
            config.adapt_dim as i64,
            config.head_hidden as i64,
            config.gru_hidden as i64,
        );
        let mut var = |name: &str, shape: &[i64], fan_in: i64| -> Tensor {
            let (module, leaf) = name.split_once('.').expect("names are module.leaf");
            root.sub(module).var_copy(leaf, &init.draw(shape, fan_in))
        };
        let params = match method {
            LearnedMethod::ClipFt => vec![
                var("l1.weight", &[8 * d, two_d], two_d),
                var("l1.bias", &[8 * d], two_d),
                var("l2.weight", &[h, 8 * d], 8 * d),
                var("l2.bias", &[h], 8 * d),
                var("l3.weight", &[1, h], h),
                var("l3.bias", &[1], h),
            ],
            LearnedMethod::ClipGru => vec![
                var("proj.weight", &[d, two_d], two_d),
                var("proj.bias", &[d], two_d),
                var("gru.weight_ih", &[3 * g, d], g),
                var("gru.weight_hh", &[3 * g, g], g),
                var("gru.bias_ih", &[3 * g], g),
                var("gru.bias_hh", &[3 * g], g),
                var("head.w1", &[h, g], g),
                var("head.b1", &[h], g),
                var("head.w2", &[1, h], h),
                var("head.b2", &[1], h),
            ],
        };
        if kind == Kind::Double {
            vs.double();
        }
        Ok(LearnedModel {
            vs,
            method,
            config,
            params,
        })
    }

    /// Which baseline.
    pub fn method(&self) -> LearnedMethod {
        self.method
    }

    /// The widths.
    pub fn config(&self) -> &LearnedConfig {
        &self.config
    }

    /// The variables (names as documented on the type).
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// Mutable variables (loading a checkpoint).
    pub fn var_store_mut(&mut self) -> &mut nn::VarStore {
        &mut self.vs
    }

    fn check(&self, z: &Tensor, mask: &Tensor) -> Result<()> {
        let two_d = 2 * self.config.embed_dim as i64;
        let zs = z.size();
        if zs.len() != 3 || zs[2] != two_d {
            return Err(Error::Shape {
                what: "z",
                expected: format!("[B, T, {two_d}]"),
                got: zs,
            });
        }
        if mask.size() != zs[..2] {
            return Err(Error::Shape {
                what: "mask",
                expected: format!("[{}, {}]", zs[0], zs[1]),
                got: mask.size(),
            });
        }
        Ok(())
    }

    fn check_texts(&self, texts: &BatchTexts, windows: i64) -> Result<()> {
        let (rows, of) = (texts.rows.size(), texts.of_window.size());
        let d = self.config.embed_dim as i64;
        if rows.len() != 2 || rows[1] != d {
            return Err(Error::Shape {
                what: "texts.rows",
                expected: format!("[U, {d}]"),
                got: rows,
            });
        }
        let in_range = of == [windows]
            && texts.of_window.kind() == Kind::Int64
            && (windows == 0
                || (texts.of_window.min().int64_value(&[]) >= 0
                    && texts.of_window.max().int64_value(&[]) < rows[0]));
        if !in_range {
            return Err(Error::Shape {
                what: "texts.of_window",
                expected: format!("[{windows}] int64 rows of texts.rows (< {})", rows[0]),
                got: of,
            });
        }
        Ok(())
    }

    /// The values with autograd.
    ///
    /// # Shapes
    /// `z: [B, T, 2D]` → `[B, T]` in (0, 1). CLIP-GRU reads the frames in order from a zero
    /// state, so padding after the valid frames does not change their values.
    pub fn forward(&self, z: &Tensor) -> Tensor {
        self.forward_with(z, None)
    }

    /// [`LearnedModel::forward`], the first layer's text half applied once per row of
    /// `texts` (a training batch's; the same values up to rounding, for half that layer's
    /// work: it is most of CLIP-FT's). Values of padded frames then differ (they are masked).
    pub fn forward_with(&self, z: &Tensor, texts: Option<&BatchTexts>) -> Tensor {
        let kind = self.params[0].kind();
        let z = z.to_kind(kind);
        let linear = |x: &Tensor, w: &Tensor, b: &Tensor| x.matmul(&w.tr()) + b;
        // `w [img; txt] + b` over `z`'s last axis.
        let first = |w: &Tensor, b: &Tensor| match texts {
            None => linear(&z, w, b),
            Some(t) => {
                let d = self.config.embed_dim as i64;
                let image = z.narrow(2, 0, d).matmul(&w.narrow(1, 0, d).tr());
                let text = linear(&t.rows.to_kind(kind), &w.narrow(1, d, d), b);
                image + text.index_select(0, &t.of_window).unsqueeze(1)
            }
        };
        let p = &self.params;
        match self.method {
            LearnedMethod::ClipFt => {
                let a = first(&p[0], &p[1]).gelu("none");
                let b = linear(&a, &p[2], &p[3]).gelu("none");
                linear(&b, &p[4], &p[5]).squeeze_dim(-1).sigmoid()
            }
            LearnedMethod::ClipGru => {
                let (b, t) = (z.size()[0], z.size()[1]);
                let g = self.config.gru_hidden as i64;
                let x = first(&p[0], &p[1]);
                // The input half of the gates for every frame at once.
                let gi = linear(&x, &p[2], &p[4]);
                let mut hidden = Tensor::zeros([b, g], (kind, z.device()));
                let mut outputs = Vec::with_capacity(t as usize);
                for step in 0..t {
                    let gi_t = gi.select(1, step);
                    let gh = linear(&hidden, &p[3], &p[5]);
                    let (ir, iz, inn) = (
                        gi_t.narrow(1, 0, g),
                        gi_t.narrow(1, g, g),
                        gi_t.narrow(1, 2 * g, g),
                    );
                    let (hr, hz, hn) = (
                        gh.narrow(1, 0, g),
                        gh.narrow(1, g, g),
                        gh.narrow(1, 2 * g, g),
                    );
                    let r = (ir + hr).sigmoid();
                    let zg = (iz + hz).sigmoid();
                    let n = (inn + r * hn).tanh();
                    hidden = (1.0 - &zg) * n + zg * &hidden;
                    outputs.push(hidden.shallow_clone());
                }
                let hs = Tensor::stack(&outputs, 1);
                let u = linear(&hs, &p[6], &p[7]).gelu("none");
                linear(&u, &p[8], &p[9]).squeeze_dim(-1).sigmoid()
            }
        }
    }

    /// Per-frame values of a batch of trajectories, without autograd; padded frames
    /// (`mask` 0, after the valid ones) get 0.
    ///
    /// # Shapes
    /// `z: [B, T, 2D]`, `mask: [B, T]` → `[B, T]`.
    pub fn score(&self, z: &Tensor, mask: &Tensor) -> Result<Tensor> {
        self.check(z, mask)?;
        Ok(tch::no_grad(|| {
            self.forward(z) * mask.to_kind(self.params[0].kind())
        }))
    }
}

impl LearnedModel {
    /// Per-frame values of one trajectory ([`LearnedModel::score`] on a batch of one).
    pub fn score_sequence(&self, sequence: &Sequence) -> Result<Vec<f64>> {
        let (z, mask) = sequence.to_batch(self.vs.device());
        batch_values(&self.score(&z, &mask)?)
    }

    /// Per-frame values of one trajectory from its embeddings.
    ///
    /// # Shapes
    /// `image: [T, D]` row-major and `text: [D]` → `T` values in (0, 1).
    pub fn score_features(&self, image: &[f32], text: &[f32]) -> Result<Vec<f64>> {
        self.score_sequence(&Sequence::checked(image, text)?)
    }
}

impl Objective for LearnedModel {
    fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    fn device_kind(&self) -> (Device, Kind) {
        (self.vs.device(), self.params[0].kind())
    }

    fn embed_dim(&self) -> usize {
        self.config.embed_dim
    }

    /// Mean squared error of the values against `y_t` over the valid window frames.
    fn window_loss(&self, batch: &WindowBatch, _config: &TrainConfig) -> Result<MetaLoss> {
        self.check(&batch.z, &batch.mask)?;
        self.check_texts(&batch.texts, batch.z.size()[0])?;
        let kind = self.params[0].kind();
        let values = self.forward_with(&batch.z, Some(&batch.texts));
        let mask = batch.mask.to_kind(kind);
        let err = (&values - batch.labels.to_kind(kind)) * &mask;
        let valid = mask.sum(kind).clamp_min(1.0);
        let pred = (&err * &err).sum(kind) / valid;
        Ok(MetaLoss {
            loss: pred.shallow_clone(),
            self_loss: Tensor::zeros([], (kind, batch.z.device())),
            pred,
            values,
        })
    }
}

/// `config.json` of a learned baseline's checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnedMeta {
    /// Version of vita that wrote it.
    pub vita_version: String,
    /// `clip-ft` or `clip-gru`.
    pub method: LearnedMethod,
    /// The architecture.
    pub model: LearnedConfig,
    /// The training settings.
    pub train: TrainConfig,
    /// How the data was batched: CLIP-FT on shuffled frames for 10× VITA's steps, CLIP-GRU
    /// on the windows (checkpoints before vita 0.2 trained both on windows, CLIP-FT with its
    /// epochs multiplied by 10).
    #[serde(default)]
    pub batching: Batching,
    /// Seed of the initialization.
    pub init_seed: u64,
    /// Epochs completed.
    pub epochs_done: usize,
    /// Where the training data came from.
    pub data: Vec<TrainingData>,
}

/// Writes a learned baseline's checkpoint into `dir` (VITA's format and atomicity).
pub fn save_learned(
    dir: &Path,
    model: &LearnedModel,
    optimizer: &AdamW,
    meta: &LearnedMeta,
) -> Result<()> {
    vita_ttt::save_variables(dir, model.var_store(), optimizer, meta)
}

/// Reads a learned baseline's `config.json` (a VITA checkpoint is an error naming it).
pub fn read_learned_meta(dir: &Path) -> Result<LearnedMeta> {
    learned_meta(&vita_ttt::CheckpointHeader::read(dir)?)
}

/// The meta of a learned baseline's checkpoint from its header (a VITA checkpoint is an
/// error naming it).
pub fn learned_meta(header: &vita_ttt::CheckpointHeader) -> Result<LearnedMeta> {
    let method = header.method();
    if LearnedMethod::from_name(method).is_none() {
        return Err(Error::Checkpoint {
            path: header.path(),
            reason: format!("method '{method}' is not a learned baseline (clip-ft, clip-gru)"),
        });
    }
    header.meta()
}

/// Loads a learned baseline's checkpoint onto `device` in `kind`.
pub fn load_learned(dir: &Path, device: Device, kind: Kind) -> Result<(LearnedModel, LearnedMeta)> {
    load_learned_from(&vita_ttt::CheckpointHeader::read(dir)?, device, kind)
}

/// [`load_learned`] of a header already read.
pub fn load_learned_from(
    header: &vita_ttt::CheckpointHeader,
    device: Device,
    kind: Kind,
) -> Result<(LearnedModel, LearnedMeta)> {
    let meta = learned_meta(header)?;
    let mut model = LearnedModel::new(meta.method, meta.model, device, kind, meta.init_seed)
        .map_err(|e| Error::Checkpoint {
            path: header.path(),
            reason: e.to_string(),
        })?;
    vita_ttt::load_variables(header.dir(), model.var_store_mut(), device, kind)?;
    Ok((model, meta))
}

/// A learned baseline's parameters as plain f32 on the CPU, for scoring frame by frame in a
/// fixed order (see [`vita_ttt::PlainHead`]): a trajectory scored whole
/// ([`PlainLearned::score`]) and streamed ([`PlainLearned::start`], [`PlainLearned::step`])
/// give the same values bit for bit.
#[derive(Debug, Clone)]
pub struct PlainLearned {
    method: LearnedMethod,
    embed: usize,
    hidden: usize,
    /// The tensors of [`LearnedModel`], in its order, row-major.
    params: Vec<Vec<f32>>,
}

/// One trajectory being scored frame by frame: the text's share of the first layer and
/// CLIP-GRU's hidden state.
#[derive(Debug, Clone)]
pub struct LearnedStream {
    text_term: Vec<f32>,
    hidden: Vec<f32>,
    frames: usize,
}

impl LearnedStream {
    /// Frames scored so far.
    pub fn frames(&self) -> usize {
        self.frames
    }
}

/// `y = W x + b` with `W [rows, cols]` row-major and `x` the `offset..offset + x.len()`
/// columns of it.
fn affine_cols(w: &[f32], cols: usize, offset: usize, b: Option<&[f32]>, x: &[f32]) -> Vec<f32> {
    (0..w.len() / cols)
        .map(|r| {
            let s = vita_ttt::dot(&w[r * cols + offset..r * cols + offset + x.len()], x);
            b.map_or(s, |b| b[r] + s)
        })
        .collect()
}

impl PlainLearned {
    /// Copies `model`'s parameters to the CPU as f32.
    pub fn new(model: &LearnedModel) -> Result<PlainLearned> {
        let params = model
            .params
            .iter()
            .map(|t| {
                Vec::<f32>::try_from(
                    t.detach()
                        .to_device(Device::Cpu)
                        .to_kind(Kind::Float)
                        .flatten(0, -1),
                )
            })
            .collect::<std::result::Result<_, _>>()?;
        Ok(PlainLearned {
            method: model.method,
            embed: model.config.embed_dim,
            hidden: model.config.gru_hidden,
            params,
        })
    }

    /// Which baseline.
    pub fn method(&self) -> LearnedMethod {
        self.method
    }

    /// The embedding width `D` it needs.
    pub fn embed_dim(&self) -> usize {
        self.embed
    }

    fn check_width(&self, what: &'static str, x: &[f32]) -> Result<()> {
        vita_ttt::check_embedding_width(what, x.len(), self.embed, "model")
    }

    /// A new trajectory for the task `text` (`[D]`), CLIP-GRU from a zero hidden state.
    pub fn start(&self, text: &[f32]) -> Result<LearnedStream> {
        self.check_width("text embedding", text)?;
        Ok(LearnedStream {
            text_term: affine_cols(&self.params[0], 2 * self.embed, self.embed, None, text),
            hidden: vec![0.0; self.hidden],
            frames: 0,
        })
    }

    /// The value of the next frame `image` (`[D]`).
    pub fn step(&self, stream: &mut LearnedStream, image: &[f32]) -> Result<f32> {
        use vita_ttt::{gelu, sigmoid};
        self.check_width("image embedding", image)?;
        let p = &self.params;
        let first: Vec<f32> = affine_cols(&p[0], 2 * self.embed, 0, None, image)
            .iter()
            .zip(&stream.text_term)
            .zip(&p[1])
            .map(|((x, t), b)| b + (x + t))
            .collect();
        let logit = match self.method {
            LearnedMethod::ClipFt => {
                let a: Vec<f32> = first.into_iter().map(gelu).collect();
                let b: Vec<f32> = affine_cols(&p[2], a.len(), 0, Some(&p[3]), &a)
                    .into_iter()
                    .map(gelu)
                    .collect();
                affine_cols(&p[4], b.len(), 0, Some(&p[5]), &b)[0]
            }
            LearnedMethod::ClipGru => {
                let g = self.hidden;
                let gi = affine_cols(&p[2], first.len(), 0, Some(&p[4]), &first);
                let gh = affine_cols(&p[3], g, 0, Some(&p[5]), &stream.hidden);
                for j in 0..g {
                    let r = sigmoid(gi[j] + gh[j]);
                    let z = sigmoid(gi[g + j] + gh[g + j]);
                    let n = (gi[2 * g + j] + r * gh[2 * g + j]).tanh();
                    stream.hidden[j] = (1.0 - z) * n + z * stream.hidden[j];
                }
                let u: Vec<f32> = affine_cols(&p[6], g, 0, Some(&p[7]), &stream.hidden)
                    .into_iter()
                    .map(gelu)
                    .collect();
                affine_cols(&p[8], u.len(), 0, Some(&p[9]), &u)[0]
            }
        };
        stream.frames += 1;
        Ok(sigmoid(logit))
    }

    /// Per-frame values of a whole trajectory, `image [T, D]` row-major: [`PlainLearned::step`]
    /// on every frame.
    pub fn score(&self, image: &[f32], text: &[f32]) -> Result<Vec<f64>> {
        let mut stream = self.start(text)?;
        image
            .chunks(self.embed)
            .map(|row| self.step(&mut stream, row).map(f64::from))
            .collect()
    }
}

#[cfg(test)]
mod plain_tests {
    use super::*;

    fn draws(n: i64, seed: u64) -> Vec<f32> {
        Vec::<f32>::try_from(vita_ttt::LinearInit::new(seed).draw(&[n], 1) * 3f64.sqrt()).unwrap()
    }

    #[test]
    fn plain_baselines_equal_libtorch_and_stream_bit_for_bit() {
        let config = LearnedConfig {
            embed_dim: 20,
            adapt_dim: 6,
            head_hidden: 5,
            gru_hidden: 7,
        };
        for method in [LearnedMethod::ClipFt, LearnedMethod::ClipGru] {
            let model = LearnedModel::new(method, config, Device::Cpu, Kind::Float, 3).unwrap();
            let plain = PlainLearned::new(&model).unwrap();
            let (image, text) = (draws(12 * 20, 1), draws(20, 2));
            let torch = model.score_features(&image, &text).unwrap();
            let whole = plain.score(&image, &text).unwrap();
            let mut stream = plain.start(&text).unwrap();
            for t in 0..12 {
                let v = plain
                    .step(&mut stream, &image[t * 20..(t + 1) * 20])
                    .unwrap();
                assert_eq!(f64::from(v).to_bits(), whole[t].to_bits(), "{method:?} {t}");
                assert!((whole[t] - torch[t]).abs() < 1e-5, "{method:?} {t}");
            }
            assert!(plain.step(&mut stream, &image[..19]).is_err());
        }
    }
}
