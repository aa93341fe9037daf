//! `f_adapt`, the self-supervised loss and its gradient (sec. 3.1.2, eq. (1)–(2)): by
//! autograd (meta-training, graph kept) and in closed form (inference, no graph).

use tch::Tensor;

use crate::config::SelfLossReduction;
use crate::model::FastWeights;

/// `f(x; θ) = x + W2 · gelu(W1 · x + b1) + b2`, exact erf GELU, batched per sequence.
///
/// # Shapes
/// `x: [B, N, d]`, θ batched over B → `[B, N, d]`.
pub(crate) fn adapt(x: &Tensor, theta: &FastWeights) -> Tensor {
    let hidden = (x.matmul(&theta.w1.transpose(1, 2)) + theta.b1.unsqueeze(1)).gelu("none"); // [B, N, h]
    x + hidden.matmul(&theta.w2.transpose(1, 2)) + theta.b2.unsqueeze(1)
}

/// `ℓ_self = ‖f(k; θ) − v‖²` (summed, or averaged, over d), eq. (1).
///
/// # Shapes
/// `k, v: [B, N, d]` → `[B, N]`.
pub(crate) fn self_loss(
    k: &Tensor,
    v: &Tensor,
    theta: &FastWeights,
    reduction: SelfLossReduction,
) -> Tensor {
    let r = adapt(k, theta) - v;
    let sq = (&r * &r).sum_dim_intlist([-1].as_slice(), false, r.kind());
    match reduction {
        SelfLossReduction::Sum => sq,
        SelfLossReduction::Mean => sq / k.size()[2] as f64,
    }
}

/// The gradient, per sequence b, of `Σ_n weight[b, n] · ℓ_self(k[b, n], v[b, n]; θ_b)` in
/// closed form (no autograd graph): the inference path of `vita`, `reset`, `window` and
/// `trajectory` modes. Weight 0 (padding) contributes nothing.
///
/// # Shapes
/// `k, v: [B, N, d]`, `weight: [B, N]`, θ batched over B → gradients shaped like θ.
pub(crate) fn self_loss_grad(
    k: &Tensor,
    v: &Tensor,
    weight: &Tensor,
    theta: &FastWeights,
    reduction: SelfLossReduction,
) -> FastWeights {
    let pre = k.matmul(&theta.w1.transpose(1, 2)) + theta.b1.unsqueeze(1); // [B, N, h]
    let a = pre.gelu("none");
    let r = k + a.matmul(&theta.w2.transpose(1, 2)) + theta.b2.unsqueeze(1) - v; // [B, N, d]
    let scale = match reduction {
        SelfLossReduction::Sum => 2.0,
        SelfLossReduction::Mean => 2.0 / k.size()[2] as f64,
    };
    let g = r * weight.unsqueeze(-1) * scale; // dℓ/d out, [B, N, d]
    let gw2 = g.transpose(1, 2).matmul(&a); // [B, d, h]
    let gb2 = g.sum_dim_intlist([1].as_slice(), false, g.kind()); // [B, d]
                                                                  // gelu'(x) = Φ(x) + x φ(x)
    let cdf = ((&pre * std::f64::consts::FRAC_1_SQRT_2).erf() + 1.0) * 0.5;
    let pdf = (&pre * &pre * -0.5).exp() * (1.0 / (2.0 * std::f64::consts::PI).sqrt());
    let dpre = g.matmul(&theta.w2) * (cdf + &pre * pdf); // [B, N, h]
    let gw1 = dpre.transpose(1, 2).matmul(k); // [B, h, d]
    let gb1 = dpre.sum_dim_intlist([1].as_slice(), false, dpre.kind()); // [B, h]
    FastWeights {
        w1: gw1,
        b1: gb1,
        w2: gw2,
        b2: gb2,
    }
}

/// The same gradient by autograd; with `create_graph` the result stays differentiable, so
/// the outer loss back-propagates through the inner step (second-order meta-learning).
pub(crate) fn self_loss_grad_autograd(
    k: &Tensor,
    v: &Tensor,
    weight: &Tensor,
    theta: &FastWeights,
    reduction: SelfLossReduction,
    create_graph: bool,
) -> FastWeights {
    let total = (self_loss(k, v, theta, reduction) * weight).sum(k.kind());
    if !total.requires_grad() {
        // Under no_grad (e.g. validation) there is no graph to differentiate, and libtorch
        // would crash on it: the closed form gives the same gradient.
        return self_loss_grad(k, v, weight, theta, reduction);
    }
    let inputs = theta.tensors();
    let grads = Tensor::run_backward(&[&total], &inputs, true, create_graph);
    let mut it = grads
        .into_iter()
        .zip(inputs)
        .map(|(g, t)| if g.defined() { g } else { t.zeros_like() });
    FastWeights {
        w1: it.next().expect("4 grads"),
        b1: it.next().expect("4 grads"),
        w2: it.next().expect("4 grads"),
        b2: it.next().expect("4 grads"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn random_theta(b: i64, d: i64, h: i64, kind: Kind) -> FastWeights {
        let r = |s: &[i64]| Tensor::randn(s, (kind, Device::Cpu)) * 0.5;
        FastWeights {
            w1: r(&[b, h, d]),
            b1: r(&[b, h]),
            w2: r(&[b, d, h]),
            b2: r(&[b, d]),
        }
    }

    #[test]
    fn closed_form_gradient_equals_autograd() {
        tch::manual_seed(0);
        for kind in [Kind::Float, Kind::Double] {
            for reduction in [SelfLossReduction::Sum, SelfLossReduction::Mean] {
                let (b, n, d, h) = (3, 4, 5, 6);
                let theta = random_theta(b, d, h, kind);
                let theta = FastWeights {
                    w1: theta.w1.set_requires_grad(true),
                    b1: theta.b1.set_requires_grad(true),
                    w2: theta.w2.set_requires_grad(true),
                    b2: theta.b2.set_requires_grad(true),
                };
                let k = Tensor::randn([b, n, d], (kind, Device::Cpu));
                let v = Tensor::randn([b, n, d], (kind, Device::Cpu));
                let weight = Tensor::from_slice(&[1.0, 0.5, 0.0, 1.0])
                    .to_kind(kind)
                    .unsqueeze(0)
                    .repeat([b, 1]);
                let closed = tch::no_grad(|| self_loss_grad(&k, &v, &weight, &theta, reduction));
                let auto = self_loss_grad_autograd(&k, &v, &weight, &theta, reduction, false);
                for (c, a) in closed.tensors().into_iter().zip(auto.tensors()) {
                    let diff = (c - a).abs().max().double_value(&[]);
                    assert!(diff < 1e-5, "{kind:?} {reduction:?}: {diff}");
                }
            }
        }
    }
}
