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
    if has_avx2_fma() {
        // SAFETY: the features are present (checked above).
        return unsafe { dot_avx2(&a[..n], &b[..n]) };
    }
    dot_portable(&a[..n], &b[..n])
}

fn dot_portable(a: &[f32], b: &[f32]) -> f32 {
    crate::fused::dot(a, b)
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
    let tail: f32 = a[i..].iter().zip(&b[i..]).map(|(x, y)| x * y).sum();
    reduce_chains([s0, s1, s2, s3], tail)
}

/// `dot_avx2`'s last steps: the four chains added, their lanes added pairwise, then `tail`.
///
/// # Safety
/// AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn reduce_chains(c: [std::arch::x86_64::__m256; 4], tail: f32) -> f32 {
    use std::arch::x86_64::*;
    let sum = _mm256_add_ps(_mm256_add_ps(c[0], c[1]), _mm256_add_ps(c[2], c[3]));
    let mut lanes = [0f32; 8];
    _mm256_storeu_ps(lanes.as_mut_ptr(), sum);
    let mut width = 8;
    while width > 1 {
        width /= 2;
        for j in 0..width {
            lanes[j] += lanes[j + width];
        }
    }
    lanes[0] + tail
}

#[cfg(target_arch = "x86_64")]
fn has_avx2_fma() -> bool {
    std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
}

/// `out[n, :] = xs[n] · Wᵀ` for `wt = Wᵀ [len, cols]` row-major (`xs` all of one length
/// `len`): every output is the sum over the input's elements in their order, one multiply-add
/// at a time (fused on CPUs with AVX2 and FMA, checked at run time), so an output's bits do not
/// depend on how many inputs are projected together. With AVX2 the work goes in tiles of 5
/// inputs × 16 outputs (one input: 1 × 64), each weight row loaded once per tile (the
/// accumulators, weights and broadcast input fit the 16 vector registers).
pub(crate) fn project_rows(xs: &[&[f32]], wt: &[f32], cols: usize, out: &mut [f32]) {
    let len = xs.first().map_or(0, |x| x.len());
    assert!(
        xs.iter().all(|x| x.len() == len) && wt.len() >= len * cols && out.len() >= xs.len() * cols,
        "project_rows: inconsistent sizes"
    );
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the features are present (checked above), the sizes checked.
        unsafe { project_rows_avx2(xs, wt, cols, out) };
        return;
    }
    for (n, x) in xs.iter().enumerate() {
        let o = &mut out[n * cols..(n + 1) * cols];
        o.fill(0.0);
        for (c, &xc) in x.iter().enumerate() {
            for (o, &w) in o.iter_mut().zip(&wt[c * cols..(c + 1) * cols]) {
                *o += xc * w;
            }
        }
    }
}

/// # Safety
/// AVX2 and FMA; sizes as [`project_rows`] checks them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn project_rows_avx2(xs: &[&[f32]], wt: &[f32], cols: usize, out: &mut [f32]) {
    if xs.len() == 1 {
        let mut o = 0;
        while o + 64 <= cols {
            tile_t::<1, 8>(&xs[0..1], wt, cols, o, &mut out[..cols]);
            o += 64;
        }
        while o + 16 <= cols {
            tile_t::<1, 2>(&xs[0..1], wt, cols, o, &mut out[..cols]);
            o += 16;
        }
        tail_t(&xs[0..1], wt, cols, o, &mut out[..cols]);
        return;
    }
    // Column blocks outside, inputs inside: a block of weights (`len × 16`) stays in the
    // cache while every input passes it.
    let mut o = 0;
    while o + 16 <= cols {
        column_block::<2>(xs, wt, cols, o, out);
        o += 16;
    }
    while o + 8 <= cols {
        column_block::<1>(xs, wt, cols, o, out);
        o += 8;
    }
    tail_t(xs, wt, cols, o, out);
}

/// Outputs `o..o + 8·CB` of every input, the inputs five at a time (the last tile shorter):
/// ten accumulators of 16 outputs hide the multiply-add's latency.
///
/// # Safety
/// AVX2 and FMA; `o + 8·CB <= cols`, sizes as [`project_rows`] checks them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn column_block<const CB: usize>(
    xs: &[&[f32]],
    wt: &[f32],
    cols: usize,
    o: usize,
    out: &mut [f32],
) {
    let mut i = 0;
    while i < xs.len() {
        let rows = (xs.len() - i).min(5);
        let (block, dst) = (&xs[i..i + rows], &mut out[i * cols..(i + rows) * cols]);
        match rows {
            5 => tile_t::<5, CB>(block, wt, cols, o, dst),
            4 => tile_t::<4, CB>(block, wt, cols, o, dst),
            3 => tile_t::<3, CB>(block, wt, cols, o, dst),
            2 => tile_t::<2, CB>(block, wt, cols, o, dst),
            _ => tile_t::<1, CB>(block, wt, cols, o, dst),
        }
        i += rows;
    }
}

/// Outputs `o..o + 8·CB` of `F` inputs: `F · CB` accumulators of 8, one FMA per input
/// element, in the element order.
///
/// # Safety
/// AVX2 and FMA; `xs.len() == F`, `o + 8·CB <= cols`, sizes as [`project_rows`] checks them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn tile_t<const F: usize, const CB: usize>(
    xs: &[&[f32]],
    wt: &[f32],
    cols: usize,
    o: usize,
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    let len = xs[0].len();
    let mut acc = [[_mm256_setzero_ps(); CB]; F];
    let w = wt.as_ptr();
    for c in 0..len {
        let row = w.add(c * cols + o);
        let mut ws = [_mm256_setzero_ps(); CB];
        for (b, wb) in ws.iter_mut().enumerate() {
            *wb = _mm256_loadu_ps(row.add(8 * b));
        }
        for f in 0..F {
            let x = _mm256_set1_ps(*xs[f].get_unchecked(c));
            for b in 0..CB {
                acc[f][b] = _mm256_fmadd_ps(x, ws[b], acc[f][b]);
            }
        }
    }
    for f in 0..F {
        for b in 0..CB {
            _mm256_storeu_ps(out.as_mut_ptr().add(f * cols + o + 8 * b), acc[f][b]);
        }
    }
}

/// Outputs `o..cols` (fewer than 16) one at a time, in the same order with the same fused
/// multiply-add as [`tile_t`].
///
/// # Safety
/// AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tail_t(xs: &[&[f32]], wt: &[f32], cols: usize, o: usize, out: &mut [f32]) {
    for (f, x) in xs.iter().enumerate() {
        for j in o..cols {
            let mut acc = 0f32;
            for (c, &xc) in x.iter().enumerate() {
                acc = xc.mul_add(wt[c * cols + j], acc);
            }
            out[f * cols + j] = acc;
        }
    }
}

/// Row-major dense matrix-vector product `y = W x + b`, `W [rows, cols]`.
fn affine(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    let cols = x.len();
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() && w.len() >= y.len() * cols && b.len() >= y.len() {
        // SAFETY: the features are present (checked above), the sizes checked.
        unsafe { affine_avx2(w, b, x, y) };
        return;
    }
    for (r, yr) in y.iter_mut().enumerate() {
        *yr = b[r] + dot(&w[r * cols..(r + 1) * cols], x);
    }
}

/// [`affine`] four rows at a time, each row's sum in [`dot`]'s order (so the same bits as
/// one row at a time), `x` loaded once per four rows.
///
/// # Safety
/// AVX2 and FMA; `w [y.len(), x.len()]`, `b [y.len()]`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn affine_avx2(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    use std::arch::x86_64::*;
    let (rows, cols) = (y.len(), x.len());
    let mut r = 0;
    while r + 4 <= rows {
        // Four chains of 8 per row over blocks of 32, as `dot_avx2`.
        let mut acc = [[_mm256_setzero_ps(); 4]; 4];
        let mut i = 0;
        while i + 32 <= cols {
            let xs = [0, 8, 16, 24].map(|o| _mm256_loadu_ps(x.as_ptr().add(i + o)));
            for (k, a) in acc.iter_mut().enumerate() {
                let row = w.as_ptr().add((r + k) * cols + i);
                for (c, xc) in xs.iter().enumerate() {
                    a[c] = _mm256_fmadd_ps(_mm256_loadu_ps(row.add(8 * c)), *xc, a[c]);
                }
            }
            i += 32;
        }
        while i + 8 <= cols {
            let xc = _mm256_loadu_ps(x.as_ptr().add(i));
            for (k, a) in acc.iter_mut().enumerate() {
                let row = w.as_ptr().add((r + k) * cols + i);
                a[0] = _mm256_fmadd_ps(_mm256_loadu_ps(row), xc, a[0]);
            }
            i += 8;
        }
        for (k, a) in acc.iter().enumerate() {
            let row = &w[(r + k) * cols..(r + k + 1) * cols];
            let tail: f32 = row[i..].iter().zip(&x[i..]).map(|(a, b)| a * b).sum();
            y[r + k] = b[r + k] + reduce_chains(*a, tail);
        }
        r += 4;
    }
    for r in r..rows {
        y[r] = b[r] + dot_avx2(&w[r * cols..(r + 1) * cols], x);
    }
}

/// Exact (erf) GELU.
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + libm::erff(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// GELU and its derivative `Φ(x) + x φ(x)` from one `erf`.
fn gelu_and_grad(x: f32) -> (f32, f32) {
    let cdf = 0.5 * (1.0 + libm::erff(x * std::f32::consts::FRAC_1_SQRT_2));
    let pdf = (-0.5 * x * x).exp() * 0.398_942_3; // 1/sqrt(2 pi)
    (x * cdf, cdf + x * pdf)
}

/// `y += α x`: elementwise, so the compiler vectorizes it without reordering a sum.
fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += alpha * *x;
    }
}

/// `y = Wᵀ s`, `W [s.len(), y.len()]` row-major, as a sum of scaled rows (vectorized; the
/// order of each element's sum is the rows' order).
fn matvec_t(w: &[f32], s: &[f32], y: &mut [f32]) {
    let cols = y.len();
    y.fill(0.0);
    for (r, &sr) in s.iter().enumerate() {
        axpy(sr, &w[r * cols..(r + 1) * cols], y);
    }
}

/// The logistic function.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// A trained head's parameters as plain f32 on the CPU (copied once from wherever the head
/// lives), for scoring frame by frame: see the module docs.
#[derive(Debug, Clone)]
pub struct PlainHead {
    /// `[P_K; P_V; P_Q]` transposed, per share: `proj_t[0]` the image's `[D, 3d]`, `proj_t[1]`
    /// the text's, row-major (column `w·d + r` is row `r` of projection `w`).
    proj_t: [Vec<f32>; 2],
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
            proj_t: {
                let all = tch::Tensor::cat(&[&head.p_k, &head.p_v, &head.p_q], 0); // [3d, 2D]
                let e = c.embed_dim as i64;
                [
                    vec(&all.narrow(1, 0, e).tr().contiguous())?,
                    vec(&all.narrow(1, e, e).tr().contiguous())?,
                ]
            },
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
    /// `D`) for many inputs, `[N, d]` row-major per projection, by [`project_rows`]: every
    /// value is bit for bit the one input's alone.
    fn halves(&self, xs: &[&[f32]], offset: usize) -> [Vec<f32>; 3] {
        let (d, n) = (self.d, xs.len());
        let wt = &self.proj_t[usize::from(offset > 0)];
        let mut all = vec![0f32; n * 3 * d];
        project_rows(xs, wt, 3 * d, &mut all);
        let mut out = [vec![0f32; n * d], vec![0f32; n * d], vec![0f32; n * d]];
        for (which, o) in out.iter_mut().enumerate() {
            for i in 0..n {
                o[i * d..(i + 1) * d]
                    .copy_from_slice(&all[i * 3 * d + which * d..i * 3 * d + (which + 1) * d]);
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
        let mut slope = vec![0f32; h];
        affine(&th.w1, &th.b1, k, &mut pre);
        for j in 0..h {
            (act[j], slope[j]) = gelu_and_grad(pre[j]);
        }
        affine(&th.w2, &th.b2, &act, &mut out);
        let g: Vec<f32> = (0..d).map(|i| scale * (k[i] + out[i] - v[i])).collect();
        // dpre = (W2ᵀ g) ⊙ gelu'(pre), with W2 before its update.
        let mut dpre = vec![0f32; h];
        matvec_t(&th.w2, &g, &mut dpre);
        for j in 0..h {
            dpre[j] *= slope[j];
        }
        for i in 0..d {
            let gi = lr * g[i];
            th.b2[i] -= gi;
            axpy(-gi, &act, &mut th.w2[i * h..(i + 1) * h]);
        }
        for j in 0..h {
            let dj = lr * dpre[j];
            th.b1[j] -= dj;
            axpy(-dj, k, &mut th.w1[j * d..(j + 1) * d]);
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
        let (mut slope, mut dpre) = (vec![0f32; h], vec![0f32; h]);
        for (k, v) in frames {
            affine(&th.w1, &th.b1, k, &mut pre);
            for j in 0..h {
                (act[j], slope[j]) = gelu_and_grad(pre[j]);
            }
            affine(&th.w2, &th.b2, &act, &mut out);
            let g: Vec<f32> = (0..d).map(|i| weight * (k[i] + out[i] - v[i])).collect();
            for i in 0..d {
                grad.b2[i] += g[i];
                axpy(g[i], &act, &mut grad.w2[i * h..(i + 1) * h]);
            }
            matvec_t(&th.w2, &g, &mut dpre);
            for j in 0..h {
                let dj = dpre[j] * slope[j];
                grad.b1[j] += dj;
                axpy(dj, k, &mut grad.w1[j * d..(j + 1) * d]);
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
            // One text per trajectory (as `[img_t; txt]` has it): its share once, from
            // `start`; else every row's own.
            let one_text = rows
                .iter()
                .all(|r| r[self.embed..] == rows[0][self.embed..]);
            let txt = if one_text {
                None
            } else {
                Some(self.halves(
                    &rows.iter().map(|r| &r[self.embed..]).collect::<Vec<_>>(),
                    self.embed,
                ))
            };
            for t in 0..n {
                let [k, v, q] = match &txt {
                    Some(txt) => self.add_shares(&img, t, txt, t),
                    None => self.add_shares(&img, t, &stream.text_terms, 0),
                };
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
    fn projecting_rows_together_gives_each_what_it_gets_alone_bit_for_bit() {
        for (len, cols) in [(0, 16), (7, 5), (24, 16), (40, 24), (512, 192), (33, 70)] {
            let wt = draws((len * cols) as i64, 1);
            let data: Vec<Vec<f32>> = (0..9).map(|s| draws(len as i64, 10 + s)).collect();
            let xs: Vec<&[f32]> = data.iter().map(Vec::as_slice).collect();
            let mut together = vec![0f32; xs.len() * cols];
            project_rows(&xs, &wt, cols, &mut together);
            for (n, x) in xs.iter().enumerate() {
                let mut alone = vec![0f32; cols];
                project_rows(&[x], &wt, cols, &mut alone);
                for j in 0..cols {
                    assert_eq!(
                        together[n * cols + j].to_bits(),
                        alone[j].to_bits(),
                        "{len} {cols}"
                    );
                    let exact: f64 = (0..len)
                        .map(|c| x[c] as f64 * wt[c * cols + j] as f64)
                        .sum();
                    assert!((alone[j] as f64 - exact).abs() < 1e-4, "{len} {cols}");
                }
            }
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
