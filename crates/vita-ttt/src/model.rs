//! The value head's parameters (docs/METHOD.md "The value head"; paper sec. 3.1.2, eq. (1)–(3)).

use tch::{nn, Device, Kind, Tensor};

use crate::config::HeadConfig;
use crate::error::Result;

/// The learned parameters, named as in the checkpoint; weights are `[out, in]`.
#[derive(Debug)]
pub struct ValueHead {
    vs: nn::VarStore,
    config: HeadConfig,
    /// `p_k, p_v, p_q: [d, 2D]`, no bias.
    pub(crate) p_k: Tensor,
    pub(crate) p_v: Tensor,
    pub(crate) p_q: Tensor,
    /// θ₀ = `adapt.w1 [h, d]`, `adapt.b1 [h]`, `adapt.w2 [d, h]`, `adapt.b2 [d]`.
    pub(crate) adapt: FastWeights,
    /// The regression head `head.w1 [h, d]`, `head.b1 [h]`, `head.w2 [1, h]`, `head.b2 [1]`.
    pub(crate) head: [Tensor; 4],
}

/// Weights of `f_adapt`; with a leading batch axis when they are a batch of fast weights
/// (`w1 [B, h, d]`, `b1 [B, h]`, `w2 [B, d, h]`, `b2 [B, d]`).
#[derive(Debug)]
pub struct FastWeights {
    /// First layer weight.
    pub w1: Tensor,
    /// First layer bias.
    pub b1: Tensor,
    /// Second layer weight.
    pub w2: Tensor,
    /// Second layer bias.
    pub b2: Tensor,
}

impl FastWeights {
    /// The four tensors, in checkpoint order.
    pub fn tensors(&self) -> [&Tensor; 4] {
        [&self.w1, &self.b1, &self.w2, &self.b2]
    }

    /// `θ − lr · g`.
    pub(crate) fn step(&self, grads: &FastWeights, lr: f64) -> FastWeights {
        FastWeights {
            w1: &self.w1 - &grads.w1 * lr,
            b1: &self.b1 - &grads.b1 * lr,
            w2: &self.w2 - &grads.w2 * lr,
            b2: &self.b2 - &grads.b2 * lr,
        }
    }
}

/// `torch.nn.Linear`'s default initialization, U(−1/√fan_in, 1/√fan_in), drawn from a
/// ChaCha8 stream of a seed rather than libtorch's global generator, so a seed gives the same
/// tensors whatever else runs. Shared by every model of the project.
#[derive(Debug)]
pub struct LinearInit(rand_chacha::ChaCha8Rng);

impl LinearInit {
    /// The stream of `seed`.
    pub fn new(seed: u64) -> Self {
        use rand::SeedableRng;
        LinearInit(rand_chacha::ChaCha8Rng::seed_from_u64(seed))
    }

    /// The next `shape`-sized f32 tensor (row-major draws) for a layer with `fan_in` inputs.
    pub fn draw(&mut self, shape: &[i64], fan_in: i64) -> Tensor {
        use rand::Rng;
        let bound = 1.0 / (fan_in as f64).sqrt();
        let n: i64 = shape.iter().product();
        let values: Vec<f32> = (0..n)
            .map(|_| self.0.random_range(-bound..bound) as f32)
            .collect();
        Tensor::from_slice(&values).view(shape)
    }
}

impl ValueHead {
    /// A freshly initialized head on `device` in `kind` (f32 for use, f64 for gradient
    /// checks). Every tensor is drawn like `torch.nn.Linear`'s default, U(−1/√in, 1/√in), from
    /// a ChaCha8 stream of `seed` (not libtorch's global generator), so a seed gives the same
    /// head whatever else runs.
    pub fn new(config: HeadConfig, device: Device, kind: Kind, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut init = LinearInit::new(seed);
        let mut vs = nn::VarStore::new(device);
        let root = vs.root();
        let (two_d, d, ha, hh) = (
            2 * config.embed_dim as i64,
            config.adapt_dim as i64,
            config.adapt_hidden as i64,
            config.head_hidden as i64,
        );
        let mut var = |path: &nn::Path, name: &str, shape: &[i64], fan_in: i64| -> Tensor {
            path.var_copy(name, &init.draw(shape, fan_in))
        };
        let p_k = var(&root, "p_k", &[d, two_d], two_d);
        let p_v = var(&root, "p_v", &[d, two_d], two_d);
        let p_q = var(&root, "p_q", &[d, two_d], two_d);
        let a = root.sub("adapt");
        let adapt = FastWeights {
            w1: var(&a, "w1", &[ha, d], d),
            b1: var(&a, "b1", &[ha], d),
            w2: var(&a, "w2", &[d, ha], ha),
            b2: var(&a, "b2", &[d], ha),
        };
        let h = root.sub("head");
        let head = [
            var(&h, "w1", &[hh, d], d),
            var(&h, "b1", &[hh], d),
            var(&h, "w2", &[1, hh], hh),
            var(&h, "b2", &[1], hh),
        ];
        if kind == Kind::Double {
            vs.double();
        }
        Ok(ValueHead {
            vs,
            config,
            p_k,
            p_v,
            p_q,
            adapt,
            head,
        })
    }

    /// Device and float kind of the parameters.
    pub fn device_kind(&self) -> (Device, Kind) {
        (self.vs.device(), self.p_k.kind())
    }

    /// The architecture.
    pub fn config(&self) -> &HeadConfig {
        &self.config
    }

    /// The variables, for optimizers and checkpoints (names as in docs/METHOD.md).
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// Mutable variables (loading a checkpoint).
    pub fn var_store_mut(&mut self) -> &mut nn::VarStore {
        &mut self.vs
    }

    /// θ₀ repeated for a batch of `b` sequences; still connected to the parameters, so
    /// meta-gradients reach `adapt.*`.
    pub(crate) fn initial_fast_weights(&self, b: i64) -> FastWeights {
        let rep = |t: &Tensor| {
            let mut size = vec![b];
            size.extend(t.size());
            t.unsqueeze(0).expand(size.as_slice(), false)
        };
        FastWeights {
            w1: rep(&self.adapt.w1),
            b1: rep(&self.adapt.b1),
            w2: rep(&self.adapt.w2),
            b2: rep(&self.adapt.b2),
        }
    }

    /// The three projections of the joint inputs.
    ///
    /// # Shapes
    /// `z: [B, N, 2D]` → `(k, v, q)`, each `[B, N, d]`.
    pub(crate) fn project(&self, z: &Tensor) -> (Tensor, Tensor, Tensor) {
        (
            z.matmul(&self.p_k.tr()),
            z.matmul(&self.p_v.tr()),
            z.matmul(&self.p_q.tr()),
        )
    }

    /// `V = sigmoid(head(f(q; θ)))`, eq. (3).
    ///
    /// # Shapes
    /// `q: [B, N, d]`, θ batched over B → `[B, N]` in (0, 1).
    pub(crate) fn values(&self, q: &Tensor, theta: &FastWeights) -> Tensor {
        let u = crate::inner::adapt(q, theta);
        let [w1, b1, w2, b2] = &self.head;
        let hidden = (u.matmul(&w1.tr()) + b1).gelu("none");
        (hidden.matmul(&w2.tr()) + b2).squeeze_dim(-1).sigmoid()
    }
}
