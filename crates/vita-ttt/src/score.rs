//! Scoring trajectories in the five inference modes, batched, without autograd.

use tch::Tensor;

use crate::config::{InnerConfig, Mode};
use crate::error::{Error, Result};
use crate::inner::self_loss_grad;
use crate::model::{FastWeights, ValueHead};

impl ValueHead {
    /// Per-frame values of a batch of trajectories (docs/METHOD.md "Test-time modes"), with the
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
        let (device, kind) = self.device_kind();
        if device == tch::Device::Cpu && kind == tch::Kind::Float && mode != Mode::Trajectory {
            return self.score_plain(z, mask, mode, inner);
        }
        self.score_tensor(z, mask, mode, inner, b, t)
    }

    /// The libtorch path of [`ValueHead::score`] (every mode, any device and kind).
    pub(crate) fn score_tensor(
        &self,
        z: &Tensor,
        mask: &Tensor,
        mode: Mode,
        inner: &InnerConfig,
        b: i64,
        t: i64,
    ) -> Result<Tensor> {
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

    /// The causal modes on the CPU in f32: everything in plain Rust ([`crate::fast`]), one
    /// sequence after another, in an order that does not depend on the batch.
    fn score_plain(
        &self,
        z: &Tensor,
        mask: &Tensor,
        mode: Mode,
        inner: &InnerConfig,
    ) -> Result<Tensor> {
        let size = z.size();
        let (b, t) = (size[0], size[1]);
        if b == 0 || t == 0 {
            return Ok(Tensor::zeros([b, t], (tch::Kind::Float, tch::Device::Cpu)));
        }
        let joint = Vec::<f32>::try_from(z.detach().to_kind(tch::Kind::Float).flatten(0, -1))?;
        let mask = Vec::<f32>::try_from(mask.to_kind(tch::Kind::Float).flatten(0, -1))?;
        let valid: Vec<usize> = mask
            .chunks(t as usize)
            .map(|m| m.iter().take_while(|&&m| m > 0.0).count())
            .collect();
        let plain = crate::fast::PlainHead::new(self)?;
        let values = plain.score_joint(&joint, &valid, t as usize, mode, inner)?;
        Ok(Tensor::from_slice(&values).view([b, t]))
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

#[cfg(test)]
mod tests {
    use tch::{Device, Kind, Tensor};

    use crate::{HeadConfig, InnerConfig, Mode, ValueHead};

    #[test]
    fn plain_rust_path_equals_the_libtorch_path() {
        let head = ValueHead::new(
            HeadConfig {
                embed_dim: 16,
                ..Default::default()
            },
            Device::Cpu,
            Kind::Float,
            3,
        )
        .unwrap();
        let z = Tensor::randn([3, 20, 32], (Kind::Float, Device::Cpu)) * 0.2;
        let mask = Tensor::arange(20, (Kind::Int64, Device::Cpu))
            .lt(15)
            .to_kind(Kind::Float)
            .unsqueeze(0)
            .repeat([3, 1]);
        for mode in [Mode::Vita, Mode::Reset, Mode::Window, Mode::Frozen] {
            let inner = InnerConfig {
                lr: 0.2,
                steps: 2,
                window: 8,
            };
            let plain = head.score_plain(&z, &mask, mode, &inner).unwrap();
            let tensor = head.score_tensor(&z, &mask, mode, &inner, 3, 20).unwrap();
            let diff = (plain - tensor).abs().max().double_value(&[]);
            assert!(diff < 1e-5, "{mode:?}: {diff}");
        }
    }
}
