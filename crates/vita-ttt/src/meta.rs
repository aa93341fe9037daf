//! The meta-training forward pass (sec. 3.2.1, docs/METHOD.md "Meta-training"): `vita`-mode updates
//! over each window with the graph kept, so the outer loss differentiates through every
//! inner step (second order, not first-order MAML).

use tch::{Kind, Tensor};

use crate::error::Result;
use crate::inner::{self_loss, self_loss_grad_autograd};
use crate::model::ValueHead;

/// Gradients named as the model's variables ([`ValueHead::var_store`]'s names).
pub type Gradients = Vec<(String, Tensor)>;

/// The outer losses of a batch of windows.
#[derive(Debug)]
pub struct MetaLoss {
    /// `ℓ_pred + λ · ℓ_self`, the quantity to minimize.
    pub loss: Tensor,
    /// Mean squared error of V_t against y_t over the valid frames.
    pub pred: Tensor,
    /// Mean of the inner losses, each evaluated before its update, over valid frames/steps.
    pub self_loss: Tensor,
    /// The values, `[B, W]`.
    pub values: Tensor,
}

impl ValueHead {
    /// Runs `vita` mode over every window with autograd, `steps` updates of rate `lr` per
    /// frame, and returns the outer losses (differentiable w.r.t. every parameter).
    ///
    /// # Shapes
    /// `z: [B, W, 2D]`, `mask: [B, W]` (0 = padding), `labels: [B, W]` progress `t/T` → scalars.
    pub fn meta_loss(
        &self,
        z: &Tensor,
        mask: &Tensor,
        labels: &Tensor,
        lr: f64,
        steps: usize,
        self_weight: f64,
    ) -> Result<MetaLoss> {
        let (b, w) = self.check_inputs(z, mask)?;
        let kind = self.p_k.kind();
        let (z, mask, labels) = (z.to_kind(kind), mask.to_kind(kind), labels.to_kind(kind));
        let (k, v, q) = self.project(&z);
        let reduction = self.config().self_loss;
        let mut theta = self.initial_fast_weights(b);
        let mut values = Vec::with_capacity(w as usize);
        let mut inner_losses = Vec::with_capacity(w as usize * steps);
        for t in 0..w {
            let (kt, vt, mt) = (k.narrow(1, t, 1), v.narrow(1, t, 1), mask.narrow(1, t, 1));
            for _ in 0..steps {
                inner_losses.push((self_loss(&kt, &vt, &theta, reduction) * &mt).sum(kind));
                let g = self_loss_grad_autograd(&kt, &vt, &mt, &theta, reduction, true);
                theta = theta.step(&g, lr);
            }
            values.push(self.values(&q.narrow(1, t, 1), &theta));
        }
        let values = Tensor::cat(&values, 1);
        let valid = mask.sum(Kind::Double).clamp_min(1.0).to_kind(kind);
        let err = (&values - labels) * &mask;
        let pred = (&err * &err).sum(kind) / &valid;
        let inner_total = if inner_losses.is_empty() {
            Tensor::zeros([], (kind, z.device()))
        } else {
            Tensor::stack(&inner_losses, 0).sum(kind)
        };
        let self_loss = inner_total / (valid * steps.max(1) as f64);
        let loss = &pred + &self_loss * self_weight;
        Ok(MetaLoss {
            loss,
            pred,
            self_loss,
            values,
        })
    }
}
