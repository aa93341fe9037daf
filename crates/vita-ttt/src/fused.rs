//! The meta-gradient written out by hand (docs/METHOD.md "Meta-training", "The fused
//! meta-gradient"): the same outer loss and gradient as [`ValueHead::meta_loss`] followed by
//! autograd, without building a graph.
//!
//! The projections of every frame (and their gradients `P̄ = k̄ᵀ z`) are single large matrix
//! products through libtorch; the sequential part — each window's inner steps forward and
//! then backward — runs in plain Rust, one window at a time, while its fast weights (≈ 8 k
//! numbers) stay in the core's cache. Windows are independent, so they are spread over the
//! threads libtorch may use; every sum runs in a fixed order (windows in fixed chunks, the
//! chunks added in order), so the result does not depend on the thread count.
//!
//! For one inner step `θ' = θ − η G(θ, k, v)` with `G = ∇_θ (m ℓ_self)` the reverse pass
//! needs `Uᵀ ∂G/∂(θ, k, v)` for the adjoint `U = ∂L/∂θ'`: the gradient of
//! `φ = ⟨U, G⟩ = ⟨g, ṙ⟩`, the derivative of `m ℓ_self` in the direction `U` (a
//! Hessian-vector product of the small MLP, computed in closed form with gelu'').

// Index loops read as the formulas they compute.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use std::ops::{Add, AddAssign, Mul, Neg, Sub};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use tch::{Device, Kind, Tensor};

use crate::config::SelfLossReduction;
use crate::error::{Error, Result};
use crate::meta::{Gradients, MetaLoss};
use crate::model::ValueHead;

/// f32 or f64: the arithmetic the kernel needs.
pub(crate) trait Real:
    Copy
    + Send
    + Sync
    + Default
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + 'static
{
    fn of(x: f64) -> Self;
    fn f64(self) -> f64;
    fn exp(self) -> Self;
    fn erf(self) -> Self;
    fn recip(self) -> Self;
    fn read(t: &Tensor) -> Result<Vec<Self>>;
    fn tensor(v: &[Self]) -> Tensor;
}

/// [`Real`] for a float type: its `erf` (from libm) and its tensor kind.
macro_rules! real {
    ($t:ty, $erf:path, $kind:expr) => {
        impl Real for $t {
            fn of(x: f64) -> Self {
                x as $t
            }
            fn f64(self) -> f64 {
                self as f64
            }
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            fn erf(self) -> Self {
                $erf(self)
            }
            fn recip(self) -> Self {
                1.0 / self
            }
            fn read(t: &Tensor) -> Result<Vec<Self>> {
                Ok(Vec::<$t>::try_from(
                    t.detach().to_kind($kind).contiguous().view([-1]),
                )?)
            }
            fn tensor(v: &[Self]) -> Tensor {
                Tensor::from_slice(v)
            }
        }
    };
}

real!(f32, libm::erff, Kind::Float);
real!(f64, libm::erf, Kind::Double);

// The small kernels. Every one is `inline(always)` so that the whole window kernel compiles
// inside the AVX2 entry point below; none reorders a sum (no FMA either), so the AVX2 and the
// portable builds give the same bits.

/// `Σ a_i b_i` with sixteen running sums (vectorized by the compiler), then added pairwise,
/// then the tail: an order that depends only on the length.
#[inline(always)]
pub(crate) fn dot<T: Real>(a: &[T], b: &[T]) -> T {
    const LANES: usize = 16;
    let n = a.len().min(b.len());
    let (ca, ta) = a[..n].as_chunks::<LANES>();
    let (cb, tb) = b[..n].as_chunks::<LANES>();
    let mut acc = [T::default(); LANES];
    for (x, y) in ca.iter().zip(cb) {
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
    let mut sum = acc[0];
    for (x, y) in ta.iter().zip(tb) {
        sum += *x * *y;
    }
    sum
}

/// `y += α x`.
#[inline(always)]
fn axpy<T: Real>(alpha: T, x: &[T], y: &mut [T]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += alpha * *x;
    }
}

/// `y = W x (+ b)`, `W [y.len(), x.len()]` row-major.
#[inline(always)]
fn matvec<T: Real>(w: &[T], b: Option<&[T]>, x: &[T], y: &mut [T]) {
    let cols = x.len();
    for (r, yr) in y.iter_mut().enumerate() {
        let s = dot(&w[r * cols..(r + 1) * cols], x);
        *yr = match b {
            Some(b) => b[r] + s,
            None => s,
        };
    }
}

/// `y += Wᵀ s`, `W [s.len(), y.len()]` row-major.
#[inline(always)]
fn matvec_t_acc<T: Real>(w: &[T], s: &[T], y: &mut [T]) {
    let cols = y.len();
    for (r, &sr) in s.iter().enumerate() {
        axpy(sr, &w[r * cols..(r + 1) * cols], y);
    }
}

/// `M += a bᵀ`, `M [a.len(), b.len()]` row-major.
#[inline(always)]
fn outer_acc<T: Real>(a: &[T], b: &[T], m: &mut [T]) {
    let cols = b.len();
    for (r, &ar) in a.iter().enumerate() {
        axpy(ar, b, &mut m[r * cols..(r + 1) * cols]);
    }
}

const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// Exact (erf) GELU and its first two derivatives: `Φ(x) + x φ(x)` and `φ(x) (2 − x²)`.
#[inline(always)]
fn gelu3<T: Real>(x: T) -> (T, T, T) {
    let cdf = T::of(0.5) * (T::of(1.0) + (x * T::of(std::f64::consts::FRAC_1_SQRT_2)).erf());
    let pdf = (T::of(-0.5) * x * x).exp() * T::of(FRAC_1_SQRT_2PI);
    (x * cdf, cdf + x * pdf, pdf * (T::of(2.0) - x * x))
}

#[inline(always)]
fn sigmoid<T: Real>(x: T) -> T {
    (T::of(1.0) + (-x).exp()).recip()
}

/// Sizes and constants shared by every window of a batch.
struct Plan<'a, T> {
    d: usize,
    h: usize,
    hh: usize,
    frames: usize,
    steps: usize,
    /// θ₀: `w1 [h, d]`, `b1 [h]`, `w2 [d, h]`, `b2 [d]`.
    theta0: [&'a [T]; 4],
    /// The head: `w1 [hh, d]`, `b1 [hh]`, `w2 [hh]`, `b2`.
    hw1: &'a [T],
    hb1: &'a [T],
    hw2: &'a [T],
    hb2: T,
    /// η.
    lr: T,
    /// `s` of `ℓ = s ‖r‖²` (1, or 1/d) and `c = 2s`.
    s: T,
    c: T,
    /// `λ / (valid · steps)`: the weight of each inner loss in the outer loss.
    alpha: T,
    /// `1 / valid`: the weight of each squared prediction error.
    beta: T,
}

/// What one window hands back: per-frame adjoints of `k, v, q` and its values.
struct WindowOut<'a, T> {
    kbar: &'a mut [T],
    vbar: &'a mut [T],
    qbar: &'a mut [T],
    values: &'a mut [T],
}

/// Sums over windows: gradients of θ₀ and the head, the two loss totals.
struct Totals<T> {
    theta: [Vec<T>; 4],
    head: [Vec<T>; 4],
    pred: f64,
    inner: f64,
}

impl<T: Real> Totals<T> {
    fn zeros(d: usize, h: usize, hh: usize) -> Totals<T> {
        let z = |n| vec![T::default(); n];
        Totals {
            theta: [z(h * d), z(h), z(d * h), z(d)],
            head: [z(hh * d), z(hh), z(hh), z(1)],
            pred: 0.0,
            inner: 0.0,
        }
    }

    fn add(&mut self, other: &Totals<T>) {
        for (a, b) in self
            .theta
            .iter_mut()
            .chain(self.head.iter_mut())
            .zip(other.theta.iter().chain(other.head.iter()))
        {
            for (x, y) in a.iter_mut().zip(b) {
                *x += *y;
            }
        }
        self.pred += other.pred;
        self.inner += other.inner;
    }
}

/// One thread's scratch space, reused window after window.
struct Scratch<T> {
    /// `W1, W2` after each of the `frames · steps` inner steps (index 0: θ₀).
    snap_w1: Vec<T>,
    snap_w2: Vec<T>,
    b1: Vec<T>,
    b2: Vec<T>,
    /// Per inner step: `a = gelu(p), gelu'(p), gelu''(p), e = W2ᵀ g, δ = e ⊙ gelu'(p)` (`h`
    /// each), `g` (`d`).
    p: Vec<T>,
    a: Vec<T>,
    s1: Vec<T>,
    s2: Vec<T>,
    e: Vec<T>,
    delta: Vec<T>,
    g: Vec<T>,
    /// Per frame: `gelu'(p_q), a_q` (`h`), `u` (`d`), the head's hidden activation and its
    /// slope (`hh`).
    pq: Vec<T>,
    aq: Vec<T>,
    u: Vec<T>,
    hq: Vec<T>,
    hq_slope: Vec<T>,
    /// The adjoint of the fast weights.
    adj: [Vec<T>; 4],
    /// Vectors of one frame.
    t_d: [Vec<T>; 3],
    t_h: [Vec<T>; 5],
    t_hh: Vec<T>,
}

impl<T: Real> Scratch<T> {
    fn new(plan: &Plan<T>) -> Scratch<T> {
        let (d, h, hh) = (plan.d, plan.h, plan.hh);
        let n = plan.frames * plan.steps;
        let z = |len| vec![T::default(); len];
        Scratch {
            snap_w1: z((n + 1) * h * d),
            snap_w2: z((n + 1) * d * h),
            b1: z(h),
            b2: z(d),
            p: z(n * h),
            a: z(n * h),
            s1: z(n * h),
            s2: z(n * h),
            e: z(n * h),
            delta: z(n * h),
            g: z(n * d),
            pq: z(plan.frames * h),
            aq: z(plan.frames * h),
            u: z(plan.frames * d),
            hq: z(plan.frames * hh),
            hq_slope: z(plan.frames * hh),
            adj: [z(h * d), z(h), z(d * h), z(d)],
            t_d: [z(d), z(d), z(d)],
            t_h: [z(h), z(h), z(h), z(h), z(h)],
            t_hh: z(hh),
        }
    }
}

/// Forward and backward of one window (`k, v, q: [frames, d]`, `mask, labels: [frames]`),
/// adding its gradients to `totals`.
#[inline(always)]
fn window<T: Real>(
    plan: &Plan<T>,
    sc: &mut Scratch<T>,
    (k, v, q): (&[T], &[T], &[T]),
    (mask, labels): (&[T], &[T]),
    out: WindowOut<T>,
    totals: &mut Totals<T>,
) {
    let (d, h, hh, steps) = (plan.d, plan.h, plan.hh, plan.steps);
    let (hd, eta) = (h * d, plan.lr);
    let [w1_0, b1_0, w2_0, b2_0] = plan.theta0;
    sc.snap_w1[..hd].copy_from_slice(w1_0);
    sc.snap_w2[..hd].copy_from_slice(w2_0);
    sc.b1.copy_from_slice(b1_0);
    sc.b2.copy_from_slice(b2_0);

    // Forward.
    for t in 0..plan.frames {
        let (kt, vt, qt) = (
            &k[t * d..(t + 1) * d],
            &v[t * d..(t + 1) * d],
            &q[t * d..(t + 1) * d],
        );
        let m = mask[t];
        for s in 0..steps {
            let j = t * steps + s;
            let (before, after) = sc.snap_w1.split_at_mut((j + 1) * hd);
            let w1 = &before[j * hd..];
            let w1_next = &mut after[..hd];
            let (before2, after2) = sc.snap_w2.split_at_mut((j + 1) * hd);
            let w2 = &before2[j * hd..];
            let w2_next = &mut after2[..hd];
            let p = &mut sc.p[j * h..(j + 1) * h];
            let a = &mut sc.a[j * h..(j + 1) * h];
            let s1 = &mut sc.s1[j * h..(j + 1) * h];
            let s2 = &mut sc.s2[j * h..(j + 1) * h];
            let e = &mut sc.e[j * h..(j + 1) * h];
            let delta = &mut sc.delta[j * h..(j + 1) * h];
            let g = &mut sc.g[j * d..(j + 1) * d];
            matvec(w1, Some(sc.b1.as_slice()), kt, p);
            for i in 0..h {
                (a[i], s1[i], s2[i]) = gelu3(p[i]);
            }
            let r = &mut sc.t_d[0];
            matvec(w2, Some(sc.b2.as_slice()), a, r);
            let mut sq = T::default();
            for i in 0..d {
                r[i] = kt[i] + r[i] - vt[i];
                sq += r[i] * r[i];
                g[i] = plan.c * m * r[i];
            }
            totals.inner += (m * plan.s * sq).f64();
            e.fill(T::default());
            matvec_t_acc(w2, g, e);
            for i in 0..h {
                delta[i] = e[i] * s1[i];
            }
            // θ ← θ − η G, written as the next snapshot.
            w2_next.copy_from_slice(w2);
            for i in 0..d {
                axpy(-eta * g[i], a, &mut w2_next[i * h..(i + 1) * h]);
            }
            w1_next.copy_from_slice(w1);
            for r in 0..h {
                axpy(-eta * delta[r], kt, &mut w1_next[r * d..(r + 1) * d]);
            }
            axpy(-eta, g, &mut sc.b2);
            axpy(-eta, delta, &mut sc.b1);
        }
        // The value with θ_t.
        let j = (t + 1) * steps;
        let (w1, w2) = (
            &sc.snap_w1[j * hd..(j + 1) * hd],
            &sc.snap_w2[j * hd..(j + 1) * hd],
        );
        let pq = &mut sc.pq[t * h..(t + 1) * h];
        let aq = &mut sc.aq[t * h..(t + 1) * h];
        let u = &mut sc.u[t * d..(t + 1) * d];
        let hq = &mut sc.hq[t * hh..(t + 1) * hh];
        let hq_slope = &mut sc.hq_slope[t * hh..(t + 1) * hh];
        matvec(w1, Some(sc.b1.as_slice()), qt, pq);
        for i in 0..h {
            // `pq` keeps gelu'(p_q), all the backward pass needs of it.
            (aq[i], pq[i], _) = gelu3(pq[i]);
        }
        matvec(w2, Some(sc.b2.as_slice()), aq, u);
        for i in 0..d {
            u[i] += qt[i];
        }
        matvec(plan.hw1, Some(plan.hb1), u, hq);
        let mut logit = plan.hb2;
        for i in 0..hh {
            // `hq` keeps gelu(·) of the head's hidden layer, `hq_slope` gelu'(·).
            (hq[i], hq_slope[i], _) = gelu3(hq[i]);
            logit += plan.hw2[i] * hq[i];
        }
        let value = sigmoid(logit);
        out.values[t] = value;
        let err = (value - labels[t]) * m;
        totals.pred += (err * err).f64();
    }

    // Backward.
    for a in sc.adj.iter_mut() {
        a.fill(T::default());
    }
    let [hgw1, hgb1, hgw2, hgb2] = &mut totals.head;
    for t in (0..plan.frames).rev() {
        let (kt, qt) = (&k[t * d..(t + 1) * d], &q[t * d..(t + 1) * d]);
        let m = mask[t];
        // The value's share.
        let j = (t + 1) * steps;
        let (w1, w2) = (
            &sc.snap_w1[j * hd..(j + 1) * hd],
            &sc.snap_w2[j * hd..(j + 1) * hd],
        );
        let (pq, aq) = (&sc.pq[t * h..(t + 1) * h], &sc.aq[t * h..(t + 1) * h]);
        let (u, hq) = (&sc.u[t * d..(t + 1) * d], &sc.hq[t * hh..(t + 1) * hh]);
        let hq_slope = &sc.hq_slope[t * hh..(t + 1) * hh];
        let value = out.values[t];
        let dvalue = T::of(2.0) * plan.beta * m * m * (value - labels[t]);
        let dlogit = dvalue * value * (T::of(1.0) - value);
        let dhq = &mut sc.t_hh;
        for i in 0..hh {
            hgw2[i] += dlogit * hq[i];
            dhq[i] = dlogit * plan.hw2[i] * hq_slope[i];
        }
        hgb2[0] += dlogit;
        outer_acc(dhq, u, hgw1);
        axpy(T::of(1.0), dhq, hgb1);
        let [du, kbar, vbar] = &mut sc.t_d;
        du.fill(T::default());
        matvec_t_acc(plan.hw1, dhq, du);
        let [adj_w1, adj_b1, adj_w2, adj_b2] = &mut sc.adj;
        outer_acc(du, aq, adj_w2);
        axpy(T::of(1.0), du, adj_b2);
        let [dpq, pdot, adot, abar, cvec] = &mut sc.t_h;
        dpq.fill(T::default());
        matvec_t_acc(w2, du, dpq);
        for i in 0..h {
            dpq[i] = dpq[i] * pq[i];
        }
        outer_acc(dpq, qt, adj_w1);
        axpy(T::of(1.0), dpq, adj_b1);
        let qbar = &mut out.qbar[t * d..(t + 1) * d];
        qbar.copy_from_slice(du);
        matvec_t_acc(w1, dpq, qbar);

        // The inner steps on frame t, last first.
        kbar.fill(T::default());
        vbar.fill(T::default());
        let rdot = du; // reused: `du` is spent
        for s in (0..steps).rev() {
            let j = t * steps + s;
            let (w1, w2) = (
                &sc.snap_w1[j * hd..(j + 1) * hd],
                &sc.snap_w2[j * hd..(j + 1) * hd],
            );
            let (a, s1, s2) = (
                &sc.a[j * h..(j + 1) * h],
                &sc.s1[j * h..(j + 1) * h],
                &sc.s2[j * h..(j + 1) * h],
            );
            let (e, delta, g) = (
                &sc.e[j * h..(j + 1) * h],
                &sc.delta[j * h..(j + 1) * h],
                &sc.g[j * d..(j + 1) * d],
            );
            // ṗ = U_W1 k + U_b1, ȧ = gelu'(p) ⊙ ṗ, ṙ = U_W2 a + W2 ȧ + U_b2.
            matvec(adj_w1, Some(adj_b1.as_slice()), kt, pdot);
            for i in 0..h {
                adot[i] = s1[i] * pdot[i];
            }
            matvec(adj_w2, Some(adj_b2.as_slice()), a, rdot);
            for i in 0..d {
                rdot[i] += dot(&w2[i * h..(i + 1) * h], adot);
            }
            // r̄ = c m ṙ (in place), ā = U_W2ᵀ g + W2ᵀ r̄, p̄ = gelu'(p) ⊙ ā + gelu''(p) ⊙ e ⊙ ṗ.
            for i in 0..d {
                rdot[i] = plan.c * m * rdot[i];
            }
            let rbar = &*rdot;
            abar.fill(T::default());
            matvec_t_acc(adj_w2, g, abar);
            matvec_t_acc(w2, rbar, abar);
            // cvec = −η p̄ + α δ: what W1 and b1 see of the step and of its inner loss.
            for i in 0..h {
                let pbar = s1[i] * abar[i] + s2[i] * e[i] * pdot[i];
                cvec[i] = -eta * pbar + plan.alpha * delta[i];
            }
            // k̄ += −η (U_W1ᵀ δ + r̄ + W1ᵀ p̄) + α (g + W1ᵀ δ);  v̄ += η r̄ − α g.
            for r in 0..h {
                axpy(-eta * delta[r], &adj_w1[r * d..(r + 1) * d], kbar);
            }
            matvec_t_acc(w1, cvec, kbar);
            for i in 0..d {
                kbar[i] += -eta * rbar[i] + plan.alpha * g[i];
                vbar[i] += eta * rbar[i] - plan.alpha * g[i];
            }
            // U ← U − η ∇_θ φ + α G.
            outer_acc(cvec, kt, adj_w1);
            axpy(T::of(1.0), cvec, adj_b1);
            for i in 0..d {
                let row = &mut adj_w2[i * h..(i + 1) * h];
                let (ag, eg, er) = (plan.alpha * g[i], -eta * g[i], -eta * rbar[i]);
                let ar = ag + er;
                for ((w, &ac), &ad) in row.iter_mut().zip(a.iter()).zip(adot.iter()) {
                    *w += ar * ac + eg * ad;
                }
                adj_b2[i] += ar;
            }
        }
        out.kbar[t * d..(t + 1) * d].copy_from_slice(kbar);
        out.vbar[t * d..(t + 1) * d].copy_from_slice(vbar);
    }
    for (tot, adj) in totals.theta.iter_mut().zip(&sc.adj) {
        axpy(T::of(1.0), adj, tot);
    }
}

/// Windows per chunk: each chunk sums its own gradients, and the chunks are added in order.
const CHUNK: usize = 8;

/// Every window of the batch, on `threads` threads.
fn run<T: Real>(
    plan: &Plan<T>,
    (k, v, q): (&[T], &[T], &[T]),
    (mask, labels): (&[T], &[T]),
    (kbar, vbar, qbar, values): (&mut [T], &mut [T], &mut [T], &mut [T]),
    windows: usize,
    threads: usize,
) -> Totals<T> {
    let (d, f) = (plan.d, plan.frames);
    let chunks = windows.div_ceil(CHUNK);
    // Each chunk's outputs, handed out by index.
    type Slot<'a, T> = (&'a mut [T], &'a mut [T], &'a mut [T], &'a mut [T]);
    let slots: Vec<Mutex<Option<Slot<T>>>> = kbar
        .chunks_mut(CHUNK * f * d)
        .zip(vbar.chunks_mut(CHUNK * f * d))
        .zip(qbar.chunks_mut(CHUNK * f * d))
        .zip(values.chunks_mut(CHUNK * f))
        .map(|(((a, b), c), e)| Mutex::new(Some((a, b, c, e))))
        .collect();
    let sums: Vec<Mutex<Option<Totals<T>>>> = (0..chunks).map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let work = || {
        let mut sc = Scratch::new(plan);
        loop {
            let c = next.fetch_add(1, Ordering::Relaxed);
            if c >= chunks {
                break;
            }
            let (kb, vb, qb, vals) = slots[c]
                .lock()
                .expect("a chunk's slot")
                .take()
                .expect("each chunk taken once");
            let mut totals = Totals::zeros(d, plan.h, plan.hh);
            let first = c * CHUNK;
            for (i, b) in (first..(first + CHUNK).min(windows)).enumerate() {
                let fd = f * d;
                let span = b * fd..(b + 1) * fd;
                let out = WindowOut {
                    kbar: &mut kb[i * fd..(i + 1) * fd],
                    vbar: &mut vb[i * fd..(i + 1) * fd],
                    qbar: &mut qb[i * fd..(i + 1) * fd],
                    values: &mut vals[i * f..(i + 1) * f],
                };
                run_window(
                    plan,
                    &mut sc,
                    (&k[span.clone()], &v[span.clone()], &q[span]),
                    (&mask[b * f..(b + 1) * f], &labels[b * f..(b + 1) * f]),
                    out,
                    &mut totals,
                );
            }
            *sums[c].lock().expect("a chunk's sum") = Some(totals);
        }
    };
    std::thread::scope(|scope| {
        for _ in 1..threads.clamp(1, chunks.max(1)) {
            scope.spawn(work);
        }
        work();
    });
    let mut totals = Totals::zeros(d, plan.h, plan.hh);
    for s in sums {
        totals.add(
            s.into_inner()
                .expect("a chunk's sum")
                .as_ref()
                .expect("every chunk ran"),
        );
    }
    totals
}

/// [`window`] compiled for the CPU's vector units where it has AVX2 (checked at run time).
fn run_window<T: Real>(
    plan: &Plan<T>,
    sc: &mut Scratch<T>,
    kvq: (&[T], &[T], &[T]),
    ml: (&[T], &[T]),
    out: WindowOut<T>,
    totals: &mut Totals<T>,
) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked above).
        return unsafe { window_avx2(plan, sc, kvq, ml, out, totals) };
    }
    window(plan, sc, kvq, ml, out, totals)
}

/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn window_avx2<T: Real>(
    plan: &Plan<T>,
    sc: &mut Scratch<T>,
    kvq: (&[T], &[T], &[T]),
    ml: (&[T], &[T]),
    out: WindowOut<T>,
    totals: &mut Totals<T>,
) {
    window(plan, sc, kvq, ml, out, totals)
}

/// The joint inputs `z [B, W, 2D]` as the projections see them. Where every valid frame of a
/// window carries the same text (as the sampler's windows do), `P [img; txt] = P_img img +
/// P_txt txt` takes the text's share once per window (half the work of the projections and
/// of their gradients); otherwise every row is projected whole. The same numbers either way,
/// up to rounding.
enum Inputs {
    Shared {
        /// `[B·W, D]`.
        image: Tensor,
        /// `[B, D]`: each window's text (that of its first frame).
        text: Tensor,
        /// `[B, W, 1]`: padding frames (all zeros in `z`) get no text share.
        mask: Tensor,
        embed: i64,
    },
    Whole {
        /// `[B·W, 2D]`.
        flat: Tensor,
    },
}

impl Inputs {
    fn new(z: &Tensor, mask: &Tensor, embed: i64) -> Inputs {
        let (b, w) = (z.size()[0], z.size()[1]);
        let text_rows = z.narrow(2, embed, embed);
        let text = text_rows.select(1, 0);
        let first_valid = mask.select(1, 0).ne(0.0).all().int64_value(&[]) != 0;
        let mask = mask.unsqueeze(-1);
        let same = first_valid
            && ((&text_rows - text.unsqueeze(1)) * &mask)
                .abs()
                .max()
                .double_value(&[])
                == 0.0;
        if same && w > 1 {
            Inputs::Shared {
                image: z.narrow(2, 0, embed).reshape([b * w, embed]),
                text,
                mask,
                embed,
            }
        } else {
            Inputs::Whole {
                flat: z.view([b * w, 2 * embed]),
            }
        }
    }

    /// `[k | v | q]` of every frame, `[B·W, 3d]`, for `p_all = [P_K; P_V; P_Q]` (`[3d, 2D]`).
    fn project(&self, p_all: &Tensor) -> Tensor {
        match self {
            Inputs::Shared {
                image,
                text,
                mask,
                embed,
            } => {
                let (b, w) = (text.size()[0], mask.size()[1]);
                let rows = image.matmul(&p_all.narrow(1, 0, *embed).tr());
                let per_window = text.matmul(&p_all.narrow(1, *embed, *embed).tr()); // [B, 3d]
                let shares = (per_window.unsqueeze(1) * mask).view([b * w, -1]);
                rows + shares
            }
            Inputs::Whole { flat } => flat.matmul(&p_all.tr()),
        }
    }

    /// The gradient of `p_all` from the adjoints `[k̄ | v̄ | q̄]` (`[B·W, 3d]`).
    fn gradient(&self, bars: &Tensor, b: i64, w: i64) -> Tensor {
        match self {
            Inputs::Shared { image, text, .. } => {
                let per_window =
                    bars.view([b, w, -1])
                        .sum_dim_intlist([1].as_slice(), false, bars.kind());
                Tensor::cat(&[bars.tr().matmul(image), per_window.tr().matmul(text)], 1)
            }
            Inputs::Whole { flat } => bars.tr().matmul(flat),
        }
    }
}

/// The names of the head's variables, in the order [`ValueHead::meta_gradient`] returns
/// their gradients.
const NAMES: [&str; 11] = [
    "p_k", "p_v", "p_q", "adapt.w1", "adapt.b1", "adapt.w2", "adapt.b2", "head.w1", "head.b1",
    "head.w2", "head.b2",
];

/// The inner loop's settings the fused meta-gradient runs with (a [`crate::TrainConfig`]'s
/// `inner_lr`, `inner_steps` and `self_weight`, and the threads it shares the windows among).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InnerStep {
    /// The inner (test-time) learning rate.
    pub lr: f64,
    /// Inner steps per frame.
    pub steps: usize,
    /// The weight of the self-supervised loss beside the value loss.
    pub self_weight: f64,
    /// Threads the windows are shared out among (the result does not depend on it).
    pub threads: usize,
}

impl ValueHead {
    /// [`ValueHead::meta_loss`] and the gradient of its loss with respect to every variable,
    /// computed by hand on the CPU (see the module docs) instead of by autograd: the same
    /// numbers up to rounding. Returns the losses (plain tensors, no graph) and the
    /// gradients named as [`ValueHead::var_store`]'s variables (for
    /// [`crate::AdamW::step_with`]). The head must live on the CPU in f32 or f64. The
    /// windows are shared out among `threads` threads; the result does not depend on how
    /// many.
    ///
    /// # Shapes
    /// `z: [B, W, 2D]`, `mask: [B, W]` (0 = padding), `labels: [B, W]`.
    pub fn meta_gradient(
        &self,
        z: &Tensor,
        mask: &Tensor,
        labels: &Tensor,
        inner: InnerStep,
    ) -> Result<(MetaLoss, Gradients)> {
        let (device, kind) = self.device_kind();
        if device != Device::Cpu {
            return Err(Error::InvalidConfig {
                field: "meta_gradient",
                reason: format!(
                    "the fused meta-gradient runs on the CPU; this head is on {device:?} \
                     (use the autograd meta-gradient there)"
                ),
            });
        }
        match kind {
            Kind::Float => self.fused::<f32>(z, mask, labels, inner),
            Kind::Double => self.fused::<f64>(z, mask, labels, inner),
            other => Err(Error::InvalidConfig {
                field: "meta_gradient",
                reason: format!("the fused meta-gradient needs f32 or f64 weights, not {other:?}"),
            }),
        }
    }

    fn fused<T: Real>(
        &self,
        z: &Tensor,
        mask: &Tensor,
        labels: &Tensor,
        inner: InnerStep,
    ) -> Result<(MetaLoss, Gradients)> {
        let InnerStep {
            lr,
            steps,
            self_weight,
            threads,
        } = inner;
        let (b, w) = self.check_inputs(z, mask)?;
        let kind = self.p_k.kind();
        let c = self.config();
        let (d, h, hh) = (c.adapt_dim, c.adapt_hidden, c.head_hidden);
        let (n, frames) = (b as usize, w as usize);
        tch::no_grad(|| -> Result<(MetaLoss, Gradients)> {
            let z = z.to_kind(kind).contiguous();
            let mask_k = mask.to_kind(kind);
            let inputs = Inputs::new(&z, &mask_k, c.embed_dim as i64);
            let p_all = Tensor::cat(&[&self.p_k, &self.p_v, &self.p_q], 0);
            let kvq = inputs.project(&p_all);
            let di = d as i64;
            let (k, v, q) = (
                T::read(&kvq.narrow(1, 0, di))?,
                T::read(&kvq.narrow(1, di, di))?,
                T::read(&kvq.narrow(1, 2 * di, di))?,
            );
            let mask_v = T::read(mask)?;
            let labels_v = T::read(labels)?;
            let valid = mask_v.iter().map(|m| m.f64()).sum::<f64>().max(1.0);
            let per_step = valid * steps.max(1) as f64;
            let [aw1, ab1, aw2, ab2] = [
                T::read(&self.adapt.w1)?,
                T::read(&self.adapt.b1)?,
                T::read(&self.adapt.w2)?,
                T::read(&self.adapt.b2)?,
            ];
            let [hw1, hb1, hw2, hb2] = [
                T::read(&self.head[0])?,
                T::read(&self.head[1])?,
                T::read(&self.head[2])?,
                T::read(&self.head[3])?,
            ];
            let s = match c.self_loss {
                SelfLossReduction::Sum => 1.0,
                SelfLossReduction::Mean => 1.0 / d as f64,
            };
            let plan = Plan {
                d,
                h,
                hh,
                frames,
                steps,
                theta0: [&aw1, &ab1, &aw2, &ab2],
                hw1: &hw1,
                hb1: &hb1,
                hw2: &hw2,
                hb2: hb2[0],
                lr: T::of(lr),
                s: T::of(s),
                c: T::of(2.0 * s),
                alpha: T::of(self_weight / per_step),
                beta: T::of(1.0 / valid),
            };
            let len = n * frames * d;
            let (mut kbar, mut vbar, mut qbar) = (
                vec![T::default(); len],
                vec![T::default(); len],
                vec![T::default(); len],
            );
            let mut values = vec![T::default(); n * frames];
            let totals = run(
                &plan,
                (&k, &v, &q),
                (&mask_v, &labels_v),
                (&mut kbar, &mut vbar, &mut qbar, &mut values),
                n,
                threads,
            );
            let bars = Tensor::cat(
                &[&kbar, &vbar, &qbar].map(|bar| T::tensor(bar).view([b * w, di])),
                1,
            );
            let proj = inputs.gradient(&bars, b, w).chunk(3, 0);
            let shaped = |v: &[T], like: &Tensor| T::tensor(v).view(like.size().as_slice());
            let [tw1, tb1, tw2, tb2] = &totals.theta;
            let [gw1, gb1, gw2, gb2] = &totals.head;
            let grads = [
                proj[0].shallow_clone(),
                proj[1].shallow_clone(),
                proj[2].shallow_clone(),
                shaped(tw1, &self.adapt.w1),
                shaped(tb1, &self.adapt.b1),
                shaped(tw2, &self.adapt.w2),
                shaped(tb2, &self.adapt.b2),
                shaped(gw1, &self.head[0]),
                shaped(gb1, &self.head[1]),
                shaped(gw2, &self.head[2]),
                shaped(gb2, &self.head[3]),
            ];
            let pred = totals.pred / valid;
            let inner = totals.inner / per_step;
            let scalar = |x: f64| Tensor::from(x).to_kind(kind);
            let loss = MetaLoss {
                loss: scalar(pred + self_weight * inner),
                pred: scalar(pred),
                self_loss: scalar(inner),
                values: T::tensor(&values).view([b, w]),
            };
            let named = NAMES
                .iter()
                .zip(grads)
                .map(|(name, g)| (name.to_string(), g.to_kind(kind)))
                .collect();
            Ok((loss, named))
        })
    }
}
