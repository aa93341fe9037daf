//! The value head in plain Rust on the CPU, one frame at a time: per frame the projections,
//! the closed-form inner step and the prediction are a few hundred kflop, far less than the
//! cost of dispatching the ~30 small libtorch ops they would take. Same math as
//! [`crate::inner::self_loss_grad`] and [`ValueHead::score`]'s libtorch path.
//!
//! Every number is computed in a fixed order that does not depend on how many frames or
//! trajectories are scored together (libtorch's matrix products do: a frame's projection
//! differs in the last bits between a batch of one and a batch of many). So a trajectory
//! scored whole ([`PlainHead::score`]) and the same frames streamed one by one
//! ([`PlainHead::start`], [`PlainHead::step`]) give the same values bit for bit.

// Index loops read as the formulas they compute (g_i, dpre_j over W2[i, j]).
#![allow(clippy::needless_range_loop)]

use std::collections::VecDeque;

use crate::config::{InnerConfig, Mode, SelfLossReduction};
use crate::error::{Error, Result};
use crate::model::ValueHead;

/// `Σ a_i b_i` in a fixed order that depends only on the length: with AVX2 and FMA (checked
/// once at run time) four 8-wide fused multiply-add accumulators, else sixteen running sums
/// (which the compiler turns into vector instructions); then the lanes added pairwise, then
/// the tail. The same inputs give the same bits on the same machine, whatever the caller
/// batches; machines without AVX2 round differently (as libtorch does).
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the features are present (checked above).
        return unsafe { dot_avx2(&a[..n], &b[..n]) };
    }
    dot_portable(&a[..n], &b[..n])
}

fn dot_portable(a: &[f32], b: &[f32]) -> f32 {
    const LANES: usize = 16;
    let mut acc = [0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ta, tb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..LANES {
            acc[i] += x[i] * y[i];
        }
    }
    let mut width = LANES;
    while width > 1 {
        width /= 2;
        for i in 0..width {
            acc[i] += acc[i + width];
        }
    }
    acc[0] + ta.iter().zip(tb).map(|(x, y)| x * y).sum::<f32>()
}

/// # Safety
/// The CPU must have AVX2 and FMA; `a` and `b` of the same length.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len();
    let (pa, pb) = (a.as_ptr(), b.as_ptr());
    // Four independent chains in registers (an array here would go through memory).
    let (mut s0, mut s1, mut s2, mut s3) = (
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
    );
    let mut i = 0;
    while i + 32 <= n {
        s0 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i)), s0);
        s1 = _mm256_fmadd_ps(
            _mm256_loadu_ps(pa.add(i + 8)),
            _mm256_loadu_ps(pb.add(i + 8)),
            s1,
        );
        s2 = _mm256_fmadd_ps(
            _mm256_loadu_ps(pa.add(i + 16)),
            _mm256_loadu_ps(pb.add(i + 16)),
            s2,
        );
        s3 = _mm256_fmadd_ps(
            _mm256_loadu_ps(pa.add(i + 24)),
            _mm256_loadu_ps(pb.add(i + 24)),
            s3,
        );
        i += 32;
    }
    while i + 8 <= n {
        s0 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i)), s0);
        i += 8;
    }
    let sum = _mm256_add_ps(_mm256_add_ps(s0, s1), _mm256_add_ps(s2, s3));
    let mut lanes = [0f32; 8];
    _mm256_storeu_ps(lanes.as_mut_ptr(), sum);
    let mut width = 8;
    while width > 1 {
        width /= 2;
        for j in 0..width {
            lanes[j] += lanes[j + width];
        }
    }
    lanes[0] + a[i..].iter().zip(&b[i..]).map(|(x, y)| x * y).sum::<f32>()
}

/// Row-major dense matrix-vector product `y = W x + b`, `W [rows, cols]`.
fn affine(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    let cols = x.len();
    for (r, yr) in y.iter_mut().enumerate() {
        *yr = b[r] + dot(&w[r * cols..(r + 1) * cols], x);
    }
}

/// Exact (erf) GELU.
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + libm::erff(x * std::f32::consts::FRAC_1_SQRT_2))
}

fn gelu_grad(x: f32) -> f32 {
    let cdf = 0.5 * (1.0 + libm::erff(x * std::f32::consts::FRAC_1_SQRT_2));
    let pdf = (-0.5 * x * x).exp() * 0.398_942_3; // 1/sqrt(2 pi)
    cdf + x * pdf
}

/// The logistic function.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// A trained head's parameters as plain f32 on the CPU (copied once from wherever the head
/// lives), for scoring frame by frame: see the module docs.
#[derive(Debug, Clone)]
pub struct PlainHead {
    /// `P_K, P_V, P_Q`, each `[d, 2D]` row-major.
    proj: [Vec<f32>; 3],
    /// θ₀: `w1 [h, d]`, `b1 [h]`, `w2 [d, h]`, `b2 [d]`.
    theta0: Theta,
    h_w1: Vec<f32>,
    h_b1: Vec<f32>,
    h_w2: Vec<f32>,
    h_b2: f32,
    embed: usize,
    d: usize,
    h: usize,
    hh: usize,
    reduction: SelfLossReduction,
}

#[derive(Debug, Clone)]
struct Theta {
    w1: Vec<f32>,
    b1: Vec<f32>,
    w2: Vec<f32>,
    b2: Vec<f32>,
}

/// One trajectory being scored frame by frame: its fast weights θ_t (or, in `window` mode,
/// its last frames), the task's share of the projections, and the frame count.
#[derive(Debug, Clone)]
pub struct HeadStream {
    mode: Mode,
    inner: InnerConfig,
    theta: Theta,
    /// `P_· [0; txt]` for K, V, Q: the text's share, computed once.
    text_terms: [Vec<f32>; 3],
    /// `window` mode: `(k, v)` of the last `window` frames.
    recent: VecDeque<(Vec<f32>, Vec<f32>)>,
    frames: usize,
}

impl HeadStream {
    /// Frames scored so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The mode it scores in.
    pub fn mode(&self) -> Mode {
        self.mode
    }
}

impl PlainHead {
    /// Copies `head`'s parameters (any device or kind) to the CPU as f32.
    pub fn new(head: &ValueHead) -> Result<PlainHead> {
        let vec = |t: &tch::Tensor| -> Result<Vec<f32>> {
            Ok(Vec::<f32>::try_from(
                t.detach()
                    .to_device(tch::Device::Cpu)
                    .to_kind(tch::Kind::Float)
                    .flatten(0, -1),
            )?)
        };
        let c = head.config();
        let [hw1, hb1, hw2, hb2] = &head.head;
        Ok(PlainHead {
            proj: [vec(&head.p_k)?, vec(&head.p_v)?, vec(&head.p_q)?],
            theta0: Theta {
                w1: vec(&head.adapt.w1)?,
                b1: vec(&head.adapt.b1)?,
                w2: vec(&head.adapt.w2)?,
                b2: vec(&head.adapt.b2)?,
            },
            h_w1: vec(hw1)?,
            h_b1: vec(hb1)?,
            h_w2: vec(hw2)?,
            h_b2: vec(hb2)?[0],
            embed: c.embed_dim,
            d: c.adapt_dim,
            h: c.adapt_hidden,
            hh: c.head_hidden,
            reduction: c.self_loss,
        })
    }

    /// The embedding width `D` it needs.
    pub fn embed_dim(&self) -> usize {
        self.embed
    }

    /// One share of `P_K, P_V, P_Q [img; txt]` (the image's at `offset` 0, the text's at
    /// `D`) for many inputs, `[N, d]` row-major per projection: the same dot product for
    /// every (output, input) pair, so every value is bit for bit the one input's alone, but
    /// each weight row is read once for all inputs instead of once per input (a
    /// matrix-vector product per frame is bound by memory, not arithmetic).
    fn halves(&self, xs: &[&[f32]], offset: usize) -> [Vec<f32>; 3] {
        let (two_d, d) = (2 * self.embed, self.d);
        let mut out = [
            vec![0f32; xs.len() * d],
            vec![0f32; xs.len() * d],
            vec![0f32; xs.len() * d],
        ];
        for (which, o) in out.iter_mut().enumerate() {
            let w = &self.proj[which];
            for r in 0..d {
                let row = &w[r * two_d + offset..r * two_d + offset + self.embed];
                for (n, x) in xs.iter().enumerate() {
                    o[n * d + r] = dot(row, x);
                }
            }
        }
        out
    }

    /// `k, v, q` of input `i` of `a` plus input `j` of `b` (two shares from
    /// [`PlainHead::halves`]).
    fn add_shares(
        &self,
        a: &[Vec<f32>; 3],
        i: usize,
        b: &[Vec<f32>; 3],
        j: usize,
    ) -> [Vec<f32>; 3] {
        let d = self.d;
        [0, 1, 2].map(|w| {
            let (x, y) = (&a[w][i * d..(i + 1) * d], &b[w][j * d..(j + 1) * d]);
            x.iter().zip(y).map(|(x, y)| x + y).collect()
        })
    }

    fn check_width(&self, what: &'static str, x: &[f32]) -> Result<()> {
        crate::check_embedding_width(what, x.len(), self.embed, "head")
    }

    /// A new trajectory for the task `text` (`[D]`): θ = θ₀. `trajectory` mode needs every
    /// frame before it can score the first, so it cannot be streamed.
    pub fn start(&self, text: &[f32], mode: Mode, inner: &InnerConfig) -> Result<HeadStream> {
        inner.validate()?;
        self.check_width("text embedding", text)?;
        if mode == Mode::Trajectory {
            return Err(Error::InvalidConfig {
                field: "mode",
                reason: "trajectory mode adapts on the whole trajectory before scoring its \
                         first frame, so it cannot score frame by frame"
                    .to_string(),
            });
        }
        Ok(HeadStream {
            mode,
            inner: *inner,
            theta: self.theta0.clone(),
            text_terms: self.halves(&[text], self.embed),
            recent: VecDeque::new(),
            frames: 0,
        })
    }

    /// The value of the next frame `image` (`[D]`) given every frame before it.
    pub fn step(&self, stream: &mut HeadStream, image: &[f32]) -> Result<f32> {
        self.check_width("image embedding", image)?;
        let [k, v, q] = self.add_shares(&self.halves(&[image], 0), 0, &stream.text_terms, 0);
        Ok(self.step_projected(stream, k, v, &q))
    }

    /// Per-frame values of a whole trajectory, `image [T, D]` row-major: [`PlainHead::step`]
    /// on every frame.
    pub fn score(
        &self,
        image: &[f32],
        text: &[f32],
        mode: Mode,
        inner: &InnerConfig,
    ) -> Result<Vec<f64>> {
        let mut stream = self.start(text, mode, inner)?;
        let rows: Vec<&[f32]> = image.chunks(self.embed).collect();
        if let Some(row) = rows.iter().find(|r| r.len() != self.embed) {
            self.check_width("image embedding", row)?;
        }
        // What `step` computes frame by frame, all frames' projections first.
        let img = self.halves(&rows, 0);
        let values = (0..rows.len()).map(|t| {
            let [k, v, q] = self.add_shares(&img, t, &stream.text_terms, 0);
            f64::from(self.step_projected(&mut stream, k, v, &q))
        });
        Ok(values.collect())
    }

    /// The step from projections `k, v, q: [d]`.
    fn step_projected(&self, s: &mut HeadStream, k: Vec<f32>, v: Vec<f32>, q: &[f32]) -> f32 {
        let scale = match self.reduction {
            SelfLossReduction::Sum => 2.0,
            SelfLossReduction::Mean => 2.0 / self.d as f32,
        };
        let lr = s.inner.lr as f32;
        match s.mode {
            Mode::Vita => {
                for _ in 0..s.inner.steps {
                    self.frame_step(&mut s.theta, &k, &v, lr, scale);
                }
            }
            Mode::Reset => {
                s.theta.clone_from(&self.theta0);
                for _ in 0..s.inner.steps {
                    self.frame_step(&mut s.theta, &k, &v, lr, scale);
                }
            }
            Mode::Window => {
                if s.recent.len() == s.inner.window {
                    s.recent.pop_front();
                }
                s.recent.push_back((k, v));
                s.theta.clone_from(&self.theta0);
                let weight = 1.0 / s.recent.len() as f32;
                for _ in 0..s.inner.steps {
                    self.window_step(&mut s.theta, &s.recent, weight * scale, lr);
                }
            }
            Mode::Frozen | Mode::Trajectory => {}
        }
        s.frames += 1;
        self.value(&s.theta, q)
    }

    /// One inner step on one frame, in place: `θ ← θ − η ∇ℓ_self(k, v; θ)`.
    fn frame_step(&self, th: &mut Theta, k: &[f32], v: &[f32], lr: f32, scale: f32) {
        let (d, h) = (self.d, self.h);
        let (mut pre, mut act, mut out) = (vec![0f32; h], vec![0f32; h], vec![0f32; d]);
        affine(&th.w1, &th.b1, k, &mut pre);
        for (a, &x) in act.iter_mut().zip(&pre) {
            *a = gelu(x);
        }
        affine(&th.w2, &th.b2, &act, &mut out);
        let g: Vec<f32> = (0..d).map(|i| scale * (k[i] + out[i] - v[i])).collect();
        // dpre = (W2ᵀ g) ⊙ gelu'(pre), with W2 before its update.
        let dpre: Vec<f32> = (0..h)
            .map(|j| (0..d).map(|i| th.w2[i * h + j] * g[i]).sum::<f32>() * gelu_grad(pre[j]))
            .collect();
        for i in 0..d {
            let gi = lr * g[i];
            th.b2[i] -= gi;
            for (w, &a) in th.w2[i * h..(i + 1) * h].iter_mut().zip(&act) {
                *w -= gi * a;
            }
        }
        for j in 0..h {
            let dj = lr * dpre[j];
            th.b1[j] -= dj;
            for (w, &x) in th.w1[j * d..(j + 1) * d].iter_mut().zip(k) {
                *w -= dj * x;
            }
        }
    }

    /// One inner step on the mean loss of `frames` (each weighted `weight`, the loss's scale
    /// included), the gradients summed over the frames before θ moves.
    fn window_step(
        &self,
        th: &mut Theta,
        frames: &VecDeque<(Vec<f32>, Vec<f32>)>,
        weight: f32,
        lr: f32,
    ) {
        let (d, h) = (self.d, self.h);
        let mut grad = Theta {
            w1: vec![0f32; h * d],
            b1: vec![0f32; h],
            w2: vec![0f32; d * h],
            b2: vec![0f32; d],
        };
        let (mut pre, mut act, mut out) = (vec![0f32; h], vec![0f32; h], vec![0f32; d]);
        for (k, v) in frames {
            affine(&th.w1, &th.b1, k, &mut pre);
            for (a, &x) in act.iter_mut().zip(&pre) {
                *a = gelu(x);
            }
            affine(&th.w2, &th.b2, &act, &mut out);
            let g: Vec<f32> = (0..d).map(|i| weight * (k[i] + out[i] - v[i])).collect();
            for i in 0..d {
                grad.b2[i] += g[i];
                for (gw, &a) in grad.w2[i * h..(i + 1) * h].iter_mut().zip(&act) {
                    *gw += g[i] * a;
                }
            }
            for j in 0..h {
                let dj = (0..d).map(|i| th.w2[i * h + j] * g[i]).sum::<f32>() * gelu_grad(pre[j]);
                grad.b1[j] += dj;
                for (gw, &x) in grad.w1[j * d..(j + 1) * d].iter_mut().zip(k) {
                    *gw += dj * x;
                }
            }
        }
        for (w, g) in [
            (&mut th.w1, &grad.w1),
            (&mut th.b1, &grad.b1),
            (&mut th.w2, &grad.w2),
            (&mut th.b2, &grad.b2),
        ] {
            for (w, g) in w.iter_mut().zip(g) {
                *w -= lr * g;
            }
        }
    }

    /// `V = sigmoid(head(f(q; θ)))`.
    fn value(&self, th: &Theta, q: &[f32]) -> f32 {
        let (mut pre, mut act, mut out) =
            (vec![0f32; self.h], vec![0f32; self.h], vec![0f32; self.d]);
        affine(&th.w1, &th.b1, q, &mut pre);
        for (a, &x) in act.iter_mut().zip(&pre) {
            *a = gelu(x);
        }
        affine(&th.w2, &th.b2, &act, &mut out);
        let u: Vec<f32> = q.iter().zip(&out).map(|(a, b)| a + b).collect();
        let mut hid = vec![0f32; self.hh];
        affine(&self.h_w1, &self.h_b1, &u, &mut hid);
        let logit = self.h_b2
            + hid
                .iter()
                .zip(&self.h_w2)
                .map(|(&x, &w)| gelu(x) * w)
                .sum::<f32>();
        sigmoid(logit)
    }

    /// Values of a batch of joint inputs `z [B, T, 2D]` (row-major; `valid[b]` frames of
    /// each, the rest get 0), each row projected as its image share plus its text share, as
    /// [`PlainHead::step`] does.
    pub(crate) fn score_joint(
        &self,
        z: &[f32],
        valid: &[usize],
        frames: usize,
        mode: Mode,
        inner: &InnerConfig,
    ) -> Result<Vec<f32>> {
        let two_d = 2 * self.embed;
        let mut values = vec![0f32; valid.len() * frames];
        for (b, &n) in valid.iter().enumerate() {
            let n = n.min(frames);
            let mut stream =
                self.start(&z[b * frames * two_d..][self.embed..two_d], mode, inner)?;
            let rows: Vec<&[f32]> = (0..n)
                .map(|t| &z[(b * frames + t) * two_d..(b * frames + t + 1) * two_d])
                .collect();
            let img = self.halves(
                &rows.iter().map(|r| &r[..self.embed]).collect::<Vec<_>>(),
                0,
            );
            let txt = self.halves(
                &rows.iter().map(|r| &r[self.embed..]).collect::<Vec<_>>(),
                self.embed,
            );
            for t in 0..n {
                let [k, v, q] = self.add_shares(&img, t, &txt, t);
                values[b * frames + t] = self.step_projected(&mut stream, k, v, &q);
            }
        }
        Ok(values)
    }
}

#[cfg(test)]
mod tests {
    use tch::{Device, Kind, Tensor};

    use super::*;
    use crate::{HeadConfig, LinearInit};

    fn head() -> ValueHead {
        let config = HeadConfig {
            embed_dim: 24,
            adapt_dim: 8,
            adapt_hidden: 6,
            head_hidden: 5,
            ..Default::default()
        };
        ValueHead::new(config, Device::Cpu, Kind::Float, 7).unwrap()
    }

    fn draws(n: i64, seed: u64) -> Vec<f32> {
        Vec::<f32>::try_from(LinearInit::new(seed).draw(&[n], 1) * 3f64.sqrt()).unwrap()
    }

    #[test]
    fn dot_is_the_sum_of_products() {
        for n in [0, 1, 15, 16, 17, 40, 1000] {
            let (a, b) = (draws(n, 1), draws(n, 2));
            let exact: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
            assert!((dot(&a, &b) as f64 - exact).abs() < 1e-4, "n = {n}");
        }
    }

    #[test]
    fn streaming_frame_by_frame_equals_scoring_whole_bit_for_bit() {
        let plain = PlainHead::new(&head()).unwrap();
        let (image, text) = (draws(30 * 24, 3), draws(24, 4));
        let inner = InnerConfig {
            lr: 0.3,
            steps: 2,
            window: 4,
        };
        for mode in [Mode::Vita, Mode::Reset, Mode::Window, Mode::Frozen] {
            let whole = plain.score(&image, &text, mode, &inner).unwrap();
            let mut stream = plain.start(&text, mode, &inner).unwrap();
            for (t, row) in image.chunks(24).enumerate() {
                let v = plain.step(&mut stream, row).unwrap();
                assert_eq!(
                    f64::from(v).to_bits(),
                    whole[t].to_bits(),
                    "{mode:?} frame {t}"
                );
            }
            assert_eq!(stream.frames(), 30);
        }
    }

    #[test]
    fn a_batch_scores_each_trajectory_as_if_alone_bit_for_bit() {
        let head = head();
        let plain = PlainHead::new(&head).unwrap();
        let text = draws(24, 5);
        let images: Vec<Vec<f32>> = (0..3).map(|s| draws(10 * 24, 10 + s)).collect();
        let joint: Vec<f32> = images
            .iter()
            .flat_map(|im| crate::Sequence::from_embeddings(im, &text).joint)
            .collect();
        let z = Tensor::from_slice(&joint).view([3, 10, 48]);
        let mask = Tensor::ones([3, 10], (Kind::Float, Device::Cpu));
        let inner = InnerConfig::default();
        let batch = head.score(&z, &mask, Mode::Vita, &inner).unwrap();
        for (s, image) in images.iter().enumerate() {
            let alone = plain.score(image, &text, Mode::Vita, &inner).unwrap();
            let row = Vec::<f32>::try_from(batch.get(s as i64)).unwrap();
            for t in 0..10 {
                assert_eq!(f64::from(row[t]).to_bits(), alone[t].to_bits(), "{s} {t}");
            }
        }
    }

    #[test]
    fn trajectory_mode_and_wrong_widths_are_refused() {
        let plain = PlainHead::new(&head()).unwrap();
        let inner = InnerConfig::default();
        assert!(plain.start(&[0.0; 24], Mode::Trajectory, &inner).is_err());
        assert!(plain.start(&[0.0; 23], Mode::Vita, &inner).is_err());
        let mut s = plain.start(&[0.0; 24], Mode::Vita, &inner).unwrap();
        assert!(plain.step(&mut s, &[0.0; 25]).is_err());
        assert_eq!(s.frames(), 0);
    }
}
