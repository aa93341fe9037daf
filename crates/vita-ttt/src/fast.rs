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

/// `y = b + Σ_i x_i · wt[i, :]` for a weight matrix stored transposed, `wt [x.len(), y.len()]`
/// row-major: every output summed over `i` in order (fused multiply-adds with AVX2 and FMA,
/// the outputs held in vector registers, no horizontal sums), so its bits depend only on the
/// inputs.
fn affine_t(wt: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    let n = y.len();
    assert!(
        wt.len() >= x.len() * n && b.len() >= n,
        "affine_t: inconsistent sizes"
    );
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the features are present (checked above), the sizes checked.
        unsafe { affine_t_avx2(wt, b, x, y) };
        return;
    }
    y.copy_from_slice(&b[..n]);
    for (i, &xi) in x.iter().enumerate() {
        for (y, &w) in y.iter_mut().zip(&wt[i * n..(i + 1) * n]) {
            *y += xi * w;
        }
    }
}

/// # Safety
/// AVX2 and FMA; sizes as [`affine_t`] checks them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn affine_t_avx2(wt: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    let n = y.len();
    let mut o = 0;
    while o + 64 <= n {
        affine_t_block::<8>(wt, b, x, o, y);
        o += 64;
    }
    while o + 8 <= n {
        affine_t_block::<1>(wt, b, x, o, y);
        o += 8;
    }
    for j in o..n {
        let mut acc = b[j];
        for (i, &xi) in x.iter().enumerate() {
            acc = xi.mul_add(wt[i * n + j], acc);
        }
        y[j] = acc;
    }
}

/// Outputs `o..o + 8·B` of [`affine_t`].
///
/// # Safety
/// AVX2 and FMA; `o + 8·B <= y.len()`, sizes as [`affine_t`] checks them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn affine_t_block<const B: usize>(
    wt: &[f32],
    b: &[f32],
    x: &[f32],
    o: usize,
    y: &mut [f32],
) {
    use std::arch::x86_64::*;
    let n = y.len();
    let mut acc = [_mm256_setzero_ps(); B];
    for (k, a) in acc.iter_mut().enumerate() {
        *a = _mm256_loadu_ps(b.as_ptr().add(o + 8 * k));
    }
    for (i, &xi) in x.iter().enumerate() {
        let xv = _mm256_set1_ps(xi);
        let row = wt.as_ptr().add(i * n + o);
        for (k, a) in acc.iter_mut().enumerate() {
            *a = _mm256_fmadd_ps(xv, _mm256_loadu_ps(row.add(8 * k)), *a);
        }
    }
    for (k, a) in acc.iter().enumerate() {
        _mm256_storeu_ps(y.as_mut_ptr().add(o + 8 * k), *a);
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

/// `act = gelu(x)` elementwise, and `slope = gelu'(x)` when asked. With AVX2 and FMA eight
/// at a time, erf by Abramowitz & Stegun 7.1.26 (absolute error ≤ 1.5e-7, the formula of
/// libtorch's own vectorized CPU erf) and a Cephes-style `exp`; every element, the last ones
/// too, through the same vector code. Elsewhere [`gelu`]'s libm erf.
fn gelu_rows(x: &[f32], act: &mut [f32], slope: Option<&mut [f32]>) {
    assert!(
        act.len() == x.len() && slope.as_ref().is_none_or(|s| s.len() == x.len()),
        "gelu_rows: inconsistent sizes"
    );
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the features are present (checked above), the sizes checked.
        unsafe { gelu_rows_avx2(x, act, slope) };
        return;
    }
    match slope {
        Some(slope) => {
            for ((a, s), &x) in act.iter_mut().zip(slope.iter_mut()).zip(x) {
                (*a, *s) = gelu_and_grad(x);
            }
        }
        None => {
            for (a, &x) in act.iter_mut().zip(x) {
                *a = gelu(x);
            }
        }
    }
}

/// # Safety
/// AVX2 and FMA; sizes as [`gelu_rows`] checks them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gelu_rows_avx2(x: &[f32], act: &mut [f32], mut slope: Option<&mut [f32]>) {
    use std::arch::x86_64::*;
    let mut i = 0;
    while i < x.len() {
        let m = (x.len() - i).min(8);
        let mut lane = [0f32; 8];
        lane[..m].copy_from_slice(&x[i..i + m]);
        let (g, d) = gelu8(_mm256_loadu_ps(lane.as_ptr()));
        _mm256_storeu_ps(lane.as_mut_ptr(), g);
        act[i..i + m].copy_from_slice(&lane[..m]);
        if let Some(slope) = slope.as_deref_mut() {
            _mm256_storeu_ps(lane.as_mut_ptr(), d);
            slope[i..i + m].copy_from_slice(&lane[..m]);
        }
        i += m;
    }
}

/// `(gelu(x), gelu'(x))` of eight lanes: `z = x/√2`, `e = exp(-z²)`, `erf z = 1 − poly(t)·e`
/// with `t = 1/(1 + p|z|)` (Abramowitz & Stegun 7.1.26), `gelu' = Φ(x) + x·e/√(2π)`.
///
/// # Safety
/// AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn gelu8(
    x: std::arch::x86_64::__m256,
) -> (std::arch::x86_64::__m256, std::arch::x86_64::__m256) {
    use std::arch::x86_64::*;
    let c = _mm256_set1_ps;
    let z = _mm256_mul_ps(x, c(std::f32::consts::FRAC_1_SQRT_2));
    let sign = _mm256_and_ps(z, c(-0.0));
    let az = _mm256_andnot_ps(c(-0.0), z);
    let t = _mm256_div_ps(c(1.0), _mm256_fmadd_ps(c(0.327_591_1), az, c(1.0)));
    let mut poly = c(1.061_405_4);
    for a in [-1.453_152_1, 1.421_413_8, -0.284_496_73, 0.254_829_6] {
        poly = _mm256_fmadd_ps(poly, t, c(a));
    }
    poly = _mm256_mul_ps(poly, t);
    let e = exp8(_mm256_mul_ps(_mm256_xor_ps(z, c(-0.0)), z));
    let erf = _mm256_or_ps(_mm256_fnmadd_ps(poly, e, c(1.0)), sign);
    let cdf = _mm256_mul_ps(c(0.5), _mm256_add_ps(c(1.0), erf));
    let pdf = _mm256_mul_ps(e, c(0.398_942_3)); // exp(-x²/2) / sqrt(2 pi)
    (_mm256_mul_ps(x, cdf), _mm256_fmadd_ps(x, pdf, cdf))
}

/// `exp(x)` of eight lanes for `x <= 0` (0 below −87.3, where f32's normal numbers end):
/// `2ⁿ · exp(r)`, `r = x − n ln 2` in two parts, `exp(r)` by Cephes' degree-6 polynomial
/// (≈ 1 ulp).
///
/// # Safety
/// AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn exp8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let c = _mm256_set1_ps;
    let underflow = _mm256_cmp_ps::<_CMP_LT_OQ>(x, c(-87.3));
    let x = _mm256_max_ps(x, c(-87.3));
    let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(
        x,
        c(std::f32::consts::LOG2_E),
    ));
    let r = _mm256_fnmadd_ps(n, c(0.693_359_4), x);
    let r = _mm256_fnmadd_ps(n, c(-2.121_944_4e-4), r);
    let mut y = c(1.987_569_1e-4);
    for a in [1.398_2e-3, 8.333_452e-3, 4.166_579_6e-2, 0.166_666_65, 0.5] {
        y = _mm256_fmadd_ps(y, r, c(a));
    }
    let y = _mm256_fmadd_ps(y, _mm256_mul_ps(r, r), _mm256_add_ps(r, c(1.0)));
    let pow2 = _mm256_slli_epi32::<23>(_mm256_add_epi32(
        _mm256_cvtps_epi32(n),
        _mm256_set1_epi32(127),
    ));
    _mm256_andnot_ps(underflow, _mm256_mul_ps(y, _mm256_castsi256_ps(pow2)))
}

/// `y += α x` elementwise, so the compiler vectorizes it without reordering a sum.
fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += alpha * *x;
    }
}

/// `y_r = Σ_c w[r, c] x_c` for `w [y.len(), x.len()]` row-major (`W x` with `W` stored as it
/// is, where [`affine_t`] reads `Wᵀ`): with AVX2 and FMA eight rows at a time, each row's
/// products in eight lanes of fused multiply-adds over the columns in order, the lanes then
/// added pairwise (the same tree for every row), then the tail columns in order; else every
/// row summed in order. On one machine the bits depend only on the inputs (machines without
/// AVX2 round differently).
fn matvec_rows(w: &[f32], x: &[f32], y: &mut [f32]) {
    let m = x.len();
    assert!(
        y.len().checked_mul(m).is_some_and(|n| w.len() >= n),
        "matvec_rows: inconsistent sizes"
    );
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the features are present (checked above), the sizes checked.
        unsafe { matvec_rows_avx2(w, x, y) };
        return;
    }
    for (r, y) in y.iter_mut().enumerate() {
        *y = w[r * m..(r + 1) * m]
            .iter()
            .zip(x)
            .fold(0.0, |acc, (&w, &x)| w.mul_add(x, acc));
    }
}

/// # Safety
/// AVX2 and FMA; sizes as [`matvec_rows`] checks them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn matvec_rows_avx2(w: &[f32], x: &[f32], y: &mut [f32]) {
    use std::arch::x86_64::*;
    let (n, m) = (y.len(), x.len());
    let body = m - m % 8;
    // The lanes of one row's accumulator added as `hadd`, `hadd`, halves: the same order
    // for a row in a block of eight as alone.
    let tail = |r: usize, acc: f32| {
        let row = &w[r * m..(r + 1) * m];
        (body..m).fold(acc, |acc, c| row[c].mul_add(x[c], acc))
    };
    let mut r = 0;
    while r + 8 <= n {
        let mut acc = [_mm256_setzero_ps(); 8];
        let mut c = 0;
        while c < body {
            let xv = _mm256_loadu_ps(x.as_ptr().add(c));
            for (i, a) in acc.iter_mut().enumerate() {
                *a = _mm256_fmadd_ps(_mm256_loadu_ps(w.as_ptr().add((r + i) * m + c)), xv, *a);
            }
            c += 8;
        }
        let t0 = _mm256_hadd_ps(
            _mm256_hadd_ps(acc[0], acc[1]),
            _mm256_hadd_ps(acc[2], acc[3]),
        );
        let t1 = _mm256_hadd_ps(
            _mm256_hadd_ps(acc[4], acc[5]),
            _mm256_hadd_ps(acc[6], acc[7]),
        );
        let sums = _mm256_add_ps(
            _mm256_permute2f128_ps::<0x20>(t0, t1),
            _mm256_permute2f128_ps::<0x31>(t0, t1),
        );
        let mut out = [0f32; 8];
        _mm256_storeu_ps(out.as_mut_ptr(), sums);
        for (i, s) in out.into_iter().enumerate() {
            y[r + i] = tail(r + i, s);
        }
        r += 8;
    }
    for r in r..n {
        // One row: the same lanes and tree as in a block.
        let mut acc = _mm256_setzero_ps();
        let mut c = 0;
        while c < body {
            let xv = _mm256_loadu_ps(x.as_ptr().add(c));
            acc = _mm256_fmadd_ps(_mm256_loadu_ps(w.as_ptr().add(r * m + c)), xv, acc);
            c += 8;
        }
        let z = _mm256_setzero_ps();
        let t = _mm256_hadd_ps(_mm256_hadd_ps(acc, z), z);
        let sum = _mm256_add_ps(t, _mm256_permute2f128_ps::<0x31>(t, t));
        y[r] = tail(r, _mm256_cvtss_f32(sum));
    }
}

/// `W ← W − a xᵀ` for `w [a.len(), x.len()]` row-major: each element `w − a_r x_c` (one fused
/// multiply-add with AVX2 and FMA), all rows in one call (a rank-one update of a small matrix
/// is mostly stores; calling per row cost as much again).
fn sub_outer(w: &mut [f32], a: &[f32], x: &[f32]) {
    let cols = x.len();
    assert!(w.len() >= a.len() * cols, "sub_outer: inconsistent sizes");
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the features are present (checked above), the sizes checked.
        unsafe { sub_outer_avx2(w, a, x) };
        return;
    }
    for (r, &ar) in a.iter().enumerate() {
        axpy(-ar, x, &mut w[r * cols..(r + 1) * cols]);
    }
}

/// # Safety
/// AVX2 and FMA; sizes as [`sub_outer`] checks them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn sub_outer_avx2(w: &mut [f32], a: &[f32], x: &[f32]) {
    use std::arch::x86_64::*;
    let cols = x.len();
    for (r, &ar) in a.iter().enumerate() {
        let row = w.as_mut_ptr().add(r * cols);
        let na = _mm256_set1_ps(-ar);
        let mut c = 0;
        while c + 8 <= cols {
            let v = _mm256_fmadd_ps(
                na,
                _mm256_loadu_ps(x.as_ptr().add(c)),
                _mm256_loadu_ps(row.add(c)),
            );
            _mm256_storeu_ps(row.add(c), v);
            c += 8;
        }
        for c in c..cols {
            *row.add(c) = (-ar).mul_add(x[c], *row.add(c));
        }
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
    /// θ₀, its matrices transposed (see [`Theta`]).
    theta0: Theta,
    /// The head's first layer transposed, `[d, hh]`.
    h_w1t: Vec<f32>,
    h_b1: Vec<f32>,
    h_w2: Vec<f32>,
    h_b2: f32,
    embed: usize,
    d: usize,
    h: usize,
    hh: usize,
    reduction: SelfLossReduction,
}

/// Fast weights with their matrices stored as [`affine_t`] reads them: `w1t = W1ᵀ [d, h]`,
/// `b1 [h]`, `w2t = W2ᵀ [h, d]` (the forward; the backward's `W2ᵀ g` reads its rows with
/// [`matvec_rows`]), `b2 [d]`.
#[derive(Debug, Clone)]
struct Theta {
    w1t: Vec<f32>,
    b1: Vec<f32>,
    w2t: Vec<f32>,
    b2: Vec<f32>,
}

/// A stream's working memory, so that a frame allocates nothing (after a `window`-mode
/// stream's first `window` frames).
#[derive(Debug, Clone)]
struct Work {
    /// The frame's image share of `[k; v; q]` ([`PlainHead::step`]), `3d`.
    img: Vec<f32>,
    /// `[k; v; q]` of the frame, `3d`.
    kvq: Vec<f32>,
    /// `window` mode: the summed gradient, once the first window step made it.
    grad: Option<Theta>,
    /// `h` each: the inner MLP's pre-activation, activation, `gelu'` and `∂ℓ/∂pre`.
    pre: Vec<f32>,
    /// `d`: `η g` (an inner step's output gradient times the inner learning rate).
    lr_g: Vec<f32>,
    act: Vec<f32>,
    slope: Vec<f32>,
    dpre: Vec<f32>,
    /// `d` each: the inner MLP's output, `∂ℓ/∂out`, `f(q; θ)`.
    out: Vec<f32>,
    g: Vec<f32>,
    u: Vec<f32>,
    /// `hh` each: the head's hidden layer before and after GELU.
    hid: Vec<f32>,
    hid_act: Vec<f32>,
}

impl Work {
    fn new(d: usize, h: usize, hh: usize) -> Work {
        let z = vec![0f32; h];
        Work {
            img: vec![0f32; 3 * d],
            kvq: vec![0f32; 3 * d],
            grad: None,
            pre: z.clone(),
            lr_g: vec![0f32; d],
            act: z.clone(),
            slope: z.clone(),
            dpre: z,
            out: vec![0f32; d],
            g: vec![0f32; d],
            u: vec![0f32; d],
            hid: vec![0f32; hh],
            hid_act: vec![0f32; hh],
        }
    }
}

/// One trajectory being scored frame by frame: its fast weights θ_t (or, in `window` mode,
/// its last frames), the task's share of the projections, and the frame count.
#[derive(Debug, Clone)]
pub struct HeadStream {
    mode: Mode,
    inner: InnerConfig,
    theta: Theta,
    /// `P_· [0; txt]` for K, V, Q (`[3d]`): the text's share, computed once.
    text_terms: Vec<f32>,
    /// `window` mode: `(k, v)` of the last `window` frames.
    recent: VecDeque<(Vec<f32>, Vec<f32>)>,
    /// Boxed: a stream is moved around whole (one per open episode of `vita serve`).
    work: Box<Work>,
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
                    .contiguous()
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
                    vec(&all.narrow(1, 0, e).tr())?,
                    vec(&all.narrow(1, e, e).tr())?,
                ]
            },
            theta0: Theta {
                w1t: vec(&head.adapt.w1.tr())?,
                b1: vec(&head.adapt.b1)?,
                w2t: vec(&head.adapt.w2.tr())?,
                b2: vec(&head.adapt.b2)?,
            },
            h_w1t: vec(&hw1.tr())?,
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
    /// `D`) for many inputs, `[N, 3d]` row-major (`[k; v; q]` per input), by
    /// [`project_rows`]: every value is bit for bit the one input's alone.
    fn halves(&self, xs: &[&[f32]], offset: usize) -> Vec<f32> {
        let wt = &self.proj_t[usize::from(offset > 0)];
        let mut all = vec![0f32; xs.len() * 3 * self.d];
        project_rows(xs, wt, 3 * self.d, &mut all);
        all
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
            work: Box::new(Work::new(self.d, self.h, self.hh)),
            frames: 0,
        })
    }

    /// The value of the next frame `image` (`[D]`) given every frame before it.
    pub fn step(&self, stream: &mut HeadStream, image: &[f32]) -> Result<f32> {
        self.check_width("image embedding", image)?;
        // As `halves` projects it, into the stream's own buffer.
        let mut img = std::mem::take(&mut stream.work.img);
        project_rows(&[image], &self.proj_t[0], 3 * self.d, &mut img);
        let value = self.step_shares(stream, &img, None);
        stream.work.img = img;
        Ok(value)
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
        let values = img
            .chunks(3 * self.d)
            .map(|share| f64::from(self.step_shares(&mut stream, share, None)));
        Ok(values.collect())
    }

    /// The step of a frame whose image share of the projections is `img` (`[3d]`), plus
    /// the text share `txt` (the stream's task when `None`).
    fn step_shares(&self, s: &mut HeadStream, img: &[f32], txt: Option<&[f32]>) -> f32 {
        let txt = txt.unwrap_or(&s.text_terms);
        for ((o, a), b) in s.work.kvq.iter_mut().zip(img).zip(txt) {
            *o = a + b;
        }
        self.step_projected(s)
    }

    /// The step from the projections in `s.work.kvq`.
    fn step_projected(&self, s: &mut HeadStream) -> f32 {
        let scale = match self.reduction {
            SelfLossReduction::Sum => 2.0,
            SelfLossReduction::Mean => 2.0 / self.d as f32,
        };
        let d = self.d;
        let HeadStream {
            mode,
            inner,
            theta,
            recent,
            work,
            frames,
            ..
        } = s;
        let lr = inner.lr as f32;
        let kvq = std::mem::take(&mut work.kvq);
        let (k, v, q) = (&kvq[..d], &kvq[d..2 * d], &kvq[2 * d..]);
        match mode {
            Mode::Vita => {
                for _ in 0..inner.steps {
                    self.frame_step(theta, k, v, lr, scale, work);
                }
            }
            Mode::Reset => {
                theta.clone_from(&self.theta0);
                for _ in 0..inner.steps {
                    self.frame_step(theta, k, v, lr, scale, work);
                }
            }
            Mode::Window => {
                let mut slot = match recent.len() == inner.window {
                    true => recent.pop_front().unwrap_or_default(),
                    false => Default::default(),
                };
                slot.0.clear();
                slot.0.extend_from_slice(k);
                slot.1.clear();
                slot.1.extend_from_slice(v);
                recent.push_back(slot);
                theta.clone_from(&self.theta0);
                let weight = 1.0 / recent.len() as f32;
                for _ in 0..inner.steps {
                    self.window_step(theta, recent, weight * scale, lr, work);
                }
            }
            Mode::Frozen | Mode::Trajectory => {}
        }
        *frames += 1;
        let value = self.value(theta, q, work);
        work.kvq = kvq;
        value
    }

    /// `f`'s forward at `k` into `w.pre`, `w.act`, `w.slope` and `w.out`, and the loss's
    /// gradient at the output `g = scale · (f(k; θ) − v)` into `w.g`.
    fn forward_grad(&self, th: &Theta, k: &[f32], v: &[f32], scale: f32, w: &mut Work) {
        affine_t(&th.w1t, &th.b1, k, &mut w.pre);
        gelu_rows(&w.pre, &mut w.act, Some(&mut w.slope));
        affine_t(&th.w2t, &th.b2, &w.act, &mut w.out);
        for (((g, &k), &o), &v) in w.g.iter_mut().zip(k).zip(&w.out).zip(v) {
            *g = scale * (k + o - v);
        }
    }

    /// `∂ℓ/∂pre = (W2ᵀ g) ⊙ gelu'(pre)` into `w.dpre`, after [`PlainHead::forward_grad`].
    fn backward(&self, th: &Theta, w: &mut Work) {
        matvec_rows(&th.w2t, &w.g, &mut w.dpre);
        for (p, &s) in w.dpre.iter_mut().zip(&w.slope) {
            *p *= s;
        }
    }

    /// `θ ← θ − (a ⊗ …)`: the rank-one updates of an inner step from the output gradient
    /// times the step size `lr_g [d]` and `lr_dpre [h]` at the input `k` and activation `act`.
    fn update(th: &mut Theta, k: &[f32], act: &[f32], lr_g: &[f32], lr_dpre: &[f32]) {
        sub_outer(&mut th.w2t, act, lr_g);
        sub_outer(&mut th.w1t, k, lr_dpre);
        axpy(-1.0, lr_g, &mut th.b2);
        axpy(-1.0, lr_dpre, &mut th.b1);
    }

    /// One inner step on one frame, in place: `θ ← θ − η ∇ℓ_self(k, v; θ)`.
    fn frame_step(&self, th: &mut Theta, k: &[f32], v: &[f32], lr: f32, scale: f32, w: &mut Work) {
        self.forward_grad(th, k, v, scale, w);
        self.backward(th, w);
        for (o, &g) in w.lr_g.iter_mut().zip(&w.g) {
            *o = lr * g;
        }
        for p in w.dpre.iter_mut() {
            *p *= lr;
        }
        Self::update(th, k, &w.act, &w.lr_g, &w.dpre);
    }

    /// One inner step on the mean loss of `frames` (each weighted `weight`, the loss's scale
    /// included), the gradients summed over the frames before θ moves.
    fn window_step(
        &self,
        th: &mut Theta,
        frames: &VecDeque<(Vec<f32>, Vec<f32>)>,
        weight: f32,
        lr: f32,
        w: &mut Work,
    ) {
        let (d, h) = (self.d, self.h);
        // The summed gradient, negated (`update` subtracts), in θ's layout.
        let mut grad = match w.grad.take() {
            Some(mut g) => {
                for v in [&mut g.w1t, &mut g.b1, &mut g.w2t, &mut g.b2] {
                    v.fill(0.0);
                }
                g
            }
            None => Theta {
                w1t: vec![0f32; d * h],
                b1: vec![0f32; h],
                w2t: vec![0f32; h * d],
                b2: vec![0f32; d],
            },
        };
        for (k, v) in frames {
            self.forward_grad(th, k, v, weight, w);
            self.backward(th, w);
            Self::update(&mut grad, k, &w.act, &w.g, &w.dpre);
        }
        for (theta, g) in [
            (&mut th.w1t, &grad.w1t),
            (&mut th.b1, &grad.b1),
            (&mut th.w2t, &grad.w2t),
            (&mut th.b2, &grad.b2),
        ] {
            axpy(lr, g, theta);
        }
        w.grad = Some(grad);
    }

    /// `V = sigmoid(head(f(q; θ)))`.
    fn value(&self, th: &Theta, q: &[f32], w: &mut Work) -> f32 {
        affine_t(&th.w1t, &th.b1, q, &mut w.pre);
        gelu_rows(&w.pre, &mut w.act, None);
        affine_t(&th.w2t, &th.b2, &w.act, &mut w.out);
        for ((u, &a), &b) in w.u.iter_mut().zip(q).zip(&w.out) {
            *u = a + b;
        }
        affine_t(&self.h_w1t, &self.h_b1, &w.u, &mut w.hid);
        gelu_rows(&w.hid, &mut w.hid_act, None);
        let logit = self.h_b2
            + w.hid_act
                .iter()
                .zip(&self.h_w2)
                .map(|(&x, &w)| x * w)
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
        let share = 3 * self.d;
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
                let text = txt.as_ref().map(|x| &x[t * share..(t + 1) * share]);
                values[b * frames + t] =
                    self.step_shares(&mut stream, &img[t * share..(t + 1) * share], text);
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
    fn vector_gelu_and_its_slope_match_libm_erf() {
        // Every lane position (lengths 1..=17), tiny, moderate and large inputs of both signs.
        let mut xs: Vec<f32> = (-400..=400).map(|i| i as f32 * 0.025).collect();
        xs.extend([
            0.0, -0.0, 1e-8, -1e-8, 1e-3, -1e-3, 20.0, -20.0, 90.0, -90.0, 1e30, -1e30,
        ]);
        for n in (1..=17).chain([xs.len()]) {
            let x = &xs[xs.len() - n..];
            let (mut act, mut slope, mut alone) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
            gelu_rows(x, &mut act, Some(&mut slope));
            gelu_rows(x, &mut alone, None);
            for i in 0..n {
                let (g, d) = gelu_and_grad(x[i]);
                assert_eq!(act[i].to_bits(), alone[i].to_bits(), "{}", x[i]);
                // Abramowitz & Stegun's erf is within 1.5e-7, so GELU within |x|/2 of that,
                // plus the rounding of the results (two ulps each side).
                let ulps = |v: f32| 4.0 * f32::EPSILON * v.abs();
                let bar = 1e-7 * x[i].abs().max(1.0) + ulps(g);
                assert!(
                    (act[i] - g).abs() <= bar,
                    "gelu({}) = {} vs {g}",
                    x[i],
                    act[i]
                );
                let bar = 3e-7 + ulps(d);
                assert!(
                    (slope[i] - d).abs() <= bar,
                    "gelu'({}) = {} vs {d}",
                    x[i],
                    slope[i]
                );
            }
        }
    }

    #[test]
    fn matvec_rows_is_the_matrix_product_and_a_row_gets_the_same_bits_in_any_block() {
        for (rows, cols) in [(0, 8), (3, 5), (8, 64), (64, 64), (13, 19), (9, 8), (1, 3)] {
            let w = draws((rows * cols) as i64, 1);
            let x = draws(cols as i64, 2);
            let mut y = vec![0f32; rows];
            matvec_rows(&w, &x, &mut y);
            for r in 0..rows {
                let row = &w[r * cols..(r + 1) * cols];
                let exact: f64 = row.iter().zip(&x).map(|(&w, &x)| w as f64 * x as f64).sum();
                assert!((y[r] as f64 - exact).abs() < 1e-5, "{rows}x{cols} row {r}");
                // The row alone (the tail path when `rows` is not a multiple of 8).
                let mut alone = [0f32];
                matvec_rows(row, &x, &mut alone);
                assert_eq!(alone[0].to_bits(), y[r].to_bits(), "{rows}x{cols} row {r}");
            }
        }
    }

    #[test]
    fn sub_outer_subtracts_the_outer_product() {
        for (rows, cols) in [(0, 8), (3, 5), (8, 64), (5, 19)] {
            let (w0, a, x) = (
                draws((rows * cols) as i64, 1),
                draws(rows as i64, 2),
                draws(cols as i64, 3),
            );
            let mut w = w0.clone();
            sub_outer(&mut w, &a, &x);
            for r in 0..rows {
                for c in 0..cols {
                    let exact = w0[r * cols + c] as f64 - a[r] as f64 * x[c] as f64;
                    assert!(
                        (w[r * cols + c] as f64 - exact).abs() < 1e-6,
                        "{rows} {cols}"
                    );
                }
            }
        }
    }

    #[test]
    fn affine_t_is_the_transposed_matrix_product() {
        for (rows, cols) in [(0, 8), (5, 3), (64, 64), (64, 72), (33, 9), (512, 64)] {
            let (wt, b, x) = (
                draws((rows * cols) as i64, 1),
                draws(cols as i64, 2),
                draws(rows as i64, 3),
            );
            let mut y = vec![0f32; cols];
            affine_t(&wt, &b, &x, &mut y);
            for j in 0..cols {
                let exact: f64 = b[j] as f64
                    + (0..rows)
                        .map(|i| x[i] as f64 * wt[i * cols + j] as f64)
                        .sum::<f64>();
                assert!((y[j] as f64 - exact).abs() < 1e-4, "{rows} {cols} {j}");
            }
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
