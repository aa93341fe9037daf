//! The sequential part of `vita` and `reset` scoring in plain Rust on the CPU: per frame the
//! closed-form inner step and the prediction are ~80 kflop, far less than the cost of
//! dispatching the ~30 small libtorch ops they would take. The projections stay one libtorch
//! matrix product for all frames. Same math as [`crate::inner::self_loss_grad`].

use crate::config::{InnerConfig, Mode, SelfLossReduction};

/// Row-major dense matrix-vector product `y = W x + b`, `W [rows, cols]`.
fn affine(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    let cols = x.len();
    for (r, yr) in y.iter_mut().enumerate() {
        let row = &w[r * cols..(r + 1) * cols];
        *yr = b[r] + row.iter().zip(x).map(|(a, b)| a * b).sum::<f32>();
    }
}

fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + libm::erff(x * std::f32::consts::FRAC_1_SQRT_2))
}

fn gelu_grad(x: f32) -> f32 {
    let cdf = 0.5 * (1.0 + libm::erff(x * std::f32::consts::FRAC_1_SQRT_2));
    let pdf = (-0.5 * x * x).exp() * 0.398_942_3; // 1/sqrt(2 pi)
    cdf + x * pdf
}

/// The head's parameters as plain slices (θ₀ and the regression head).
pub(crate) struct Params<'a> {
    pub(crate) a_w1: &'a [f32],
    pub(crate) a_b1: &'a [f32],
    pub(crate) a_w2: &'a [f32],
    pub(crate) a_b2: &'a [f32],
    pub(crate) h_w1: &'a [f32],
    pub(crate) h_b1: &'a [f32],
    pub(crate) h_w2: &'a [f32],
    pub(crate) h_b2: f32,
    pub(crate) d: usize,
    pub(crate) h: usize,
    pub(crate) hh: usize,
    pub(crate) reduction: SelfLossReduction,
}

/// Values of one trajectory from its projections `k, v, q: [T, d]` (row-major) in `vita`
/// or `reset` mode; `valid` frames (a prefix) are scored, the rest get 0.
pub(crate) fn score_sequence(
    p: &Params,
    k: &[f32],
    v: &[f32],
    q: &[f32],
    valid: usize,
    mode: Mode,
    inner: &InnerConfig,
) -> Vec<f32> {
    let (d, h, hh) = (p.d, p.h, p.hh);
    let frames = k.len() / d;
    let scale = match p.reduction {
        SelfLossReduction::Sum => 2.0,
        SelfLossReduction::Mean => 2.0 / d as f32,
    };
    let lr = inner.lr as f32;
    let (mut w1, mut b1, mut w2, mut b2) = (
        p.a_w1.to_vec(),
        p.a_b1.to_vec(),
        p.a_w2.to_vec(),
        p.a_b2.to_vec(),
    );
    let (mut pre, mut act, mut out, mut g, mut dpre) = (
        vec![0f32; h],
        vec![0f32; h],
        vec![0f32; d],
        vec![0f32; d],
        vec![0f32; h],
    );
    let (mut u, mut hid) = (vec![0f32; d], vec![0f32; hh]);
    let mut values = vec![0f32; frames];
    for t in 0..valid.min(frames) {
        if mode == Mode::Reset {
            w1.copy_from_slice(p.a_w1);
            b1.copy_from_slice(p.a_b1);
            w2.copy_from_slice(p.a_w2);
            b2.copy_from_slice(p.a_b2);
        }
        let (kt, vt, qt) = (
            &k[t * d..(t + 1) * d],
            &v[t * d..(t + 1) * d],
            &q[t * d..(t + 1) * d],
        );
        for _ in 0..inner.steps {
            affine(&w1, &b1, kt, &mut pre);
            for (a, &x) in act.iter_mut().zip(&pre) {
                *a = gelu(x);
            }
            affine(&w2, &b2, &act, &mut out);
            for i in 0..d {
                g[i] = scale * (kt[i] + out[i] - vt[i]);
            }
            // dpre = (W2ᵀ g) ⊙ gelu'(pre), with W2 before its update.
            for (j, dp) in dpre.iter_mut().enumerate() {
                let mut s = 0.0;
                for i in 0..d {
                    s += w2[i * h + j] * g[i];
                }
                *dp = s * gelu_grad(pre[j]);
            }
            for i in 0..d {
                let gi = lr * g[i];
                b2[i] -= gi;
                for (w, &a) in w2[i * h..(i + 1) * h].iter_mut().zip(&act) {
                    *w -= gi * a;
                }
            }
            for j in 0..h {
                let dj = lr * dpre[j];
                b1[j] -= dj;
                for (w, &x) in w1[j * d..(j + 1) * d].iter_mut().zip(kt) {
                    *w -= dj * x;
                }
            }
        }
        // V_t = sigmoid(head(f(q_t; θ_t)))
        affine(&w1, &b1, qt, &mut pre);
        for (a, &x) in act.iter_mut().zip(&pre) {
            *a = gelu(x);
        }
        affine(&w2, &b2, &act, &mut out);
        for i in 0..d {
            u[i] = qt[i] + out[i];
        }
        affine(p.h_w1, p.h_b1, &u, &mut hid);
        let logit = p.h_b2
            + hid
                .iter()
                .zip(p.h_w2)
                .map(|(&x, &w)| gelu(x) * w)
                .sum::<f32>();
        values[t] = 1.0 / (1.0 + (-logit).exp());
    }
    values
}
