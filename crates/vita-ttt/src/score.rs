//! Scoring trajectories in the five inference modes, batched, without autograd.

use tch::Tensor;

use crate::config::{InnerConfig, Mode};
use crate::error::{Error, Result};
use crate::inner::self_loss_grad;
use crate::model::{FastWeights, ValueHead};

impl ValueHead {
    /// Per-frame values of a batch of trajectories (SPEC "Inference modes"), with the
    /// closed-form inner gradient (no autograd graph). Padded frames (`mask` 0) never update
    /// θ and get value 0.
    ///
    /// # Shapes
    /// `z: [B, T, 2D]` joint embeddings `[img_t ; txt]`, `mask: [B, T]` (1 = frame, 0 =
    /// padding; valid frames first) → `[B, T]` in (0, 1) on valid frames; same kind and
    /// device as the head.
    pub fn score(
        &self,
        z: &Tensor,
        mask: &Tensor,
        mode: Mode,
        inner: &InnerConfig,
    ) -> Result<Tensor> {
        inner.validate()?;
        let (b, t) = self.check_inputs(z, mask)?;
        tch::no_grad(|| {
            let kind = self.p_k.kind();
            let z = z.to_kind(kind);
            let mask = mask.to_kind(kind);
            let (k, v, q) = self.project(&z);
            let reduction = self.config().self_loss;
            let update = |theta: FastWeights, lo: i64, hi: i64, weight: &Tensor| -> FastWeights {
                let (kk, vv) = (k.narrow(1, lo, hi - lo), v.narrow(1, lo, hi - lo));
                (0..inner.steps).fold(theta, |th, _| {
                    th.step(&self_loss_grad(&kk, &vv, weight, &th, reduction), inner.lr)
                })
            };
            // The mean over the valid frames of a range, as per-frame weights.
            let mean_weights = |lo: i64, hi: i64| {
                let m = mask.narrow(1, lo, hi - lo);
                let n = m.sum_dim_intlist([1].as_slice(), true, kind).clamp_min(1.0);
                m / n
            };
            let values = match mode {
                Mode::Frozen => self.values(&q, &self.initial_fast_weights(b)),
                Mode::Trajectory => {
                    let theta = update(self.initial_fast_weights(b), 0, t, &mean_weights(0, t));
                    self.values(&q, &theta)
                }
                Mode::Vita | Mode::Reset | Mode::Window => {
                    let mut theta = self.initial_fast_weights(b);
                    let mut columns = Vec::with_capacity(t as usize);
                    for step in 0..t {
                        let (lo, weight) = match mode {
                            Mode::Window => {
                                let lo = (step + 1 - inner.window as i64).max(0);
                                (lo, mean_weights(lo, step + 1))
                            }
                            _ => (step, mask.narrow(1, step, 1)),
                        };
                        let start = if mode == Mode::Vita {
                            theta
                        } else {
                            self.initial_fast_weights(b)
                        };
                        theta = update(start, lo, step + 1, &weight);
                        columns.push(self.values(&q.narrow(1, step, 1), &theta));
                    }
                    Tensor::cat(&columns, 1)
                }
            };
            Ok(values * mask)
        })
    }

    /// Checks `z: [B, T, 2D]` and `mask: [B, T]`; returns (B, T).
    pub(crate) fn check_inputs(&self, z: &Tensor, mask: &Tensor) -> Result<(i64, i64)> {
        let two_d = 2 * self.config().embed_dim as i64;
        let size = z.size();
        if size.len() != 3 || size[2] != two_d {
            return Err(Error::Shape {
                what: "z",
                expected: format!("[B, T, {two_d}] (2D of the head)"),
                got: size,
            });
        }
        if mask.size() != size[..2] {
            return Err(Error::Shape {
                what: "mask",
                expected: format!("[{}, {}]", size[0], size[1]),
                got: mask.size(),
            });
        }
        Ok((size[0], size[1]))
    }
}
