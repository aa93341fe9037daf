//! The clap adapters of the libraries' types: their `FromStr` behind value parsers that list
//! the possible values in `--help`, and flag groups several commands share.

use clap::builder::{PossibleValuesParser, TypedValueParser};
use vita::{MethodKind, Mode, SamplerKind, VlmRmConfig};

/// A value parser for `T` from its names (shown in `--help` and in usage errors).
fn names<T>(all: impl IntoIterator<Item = &'static str>) -> impl TypedValueParser<Value = T>
where
    T: std::str::FromStr + Clone + Send + Sync + 'static,
    T::Err: std::fmt::Debug,
{
    PossibleValuesParser::new(all).map(|s| s.parse::<T>().expect("a listed name parses"))
}

/// `--mode`.
pub fn mode() -> impl TypedValueParser<Value = Mode> {
    names(Mode::ALL.map(Mode::name))
}

/// `--sampler`.
pub fn sampler() -> impl TypedValueParser<Value = SamplerKind> {
    names(SamplerKind::ALL.map(SamplerKind::name))
}

/// `--method`: the trained methods (`training_free` false) or the training-free ones.
pub fn method(training_free: bool) -> impl TypedValueParser<Value = MethodKind> {
    let kinds = MethodKind::ALL
        .into_iter()
        .filter(move |m| m.is_training_free() == training_free);
    names(kinds.map(MethodKind::name))
}

/// Parses `--device`: `cpu`, `cuda` or `cuda:N`; CUDA must be available.
pub fn device(text: &str) -> Result<vita::Device, String> {
    let device = match text {
        "cpu" => return Ok(vita::Device::Cpu),
        "cuda" => vita::Device::Cuda(0),
        other => match other.strip_prefix("cuda:").and_then(|n| n.parse().ok()) {
            Some(n) => vita::Device::Cuda(n),
            None => return Err("expected cpu, cuda or cuda:N".into()),
        },
    };
    match vita::load_cuda() {
        true => Ok(device),
        false => {
            Err("CUDA is not available on this machine (see `vita info`); use --device cpu".into())
        }
    }
}

/// The grid of the inner lr × steps sweep (the paper's Table 4).
#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// Inner learning rates of the sweep.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "5.0,1.0,0.1,0.05,0.01,0.001"
    )]
    pub sweep_lr: Vec<f64>,
    /// Inner steps of the sweep.
    #[arg(long, value_delimiter = ',', default_value = "1,5,10")]
    pub sweep_steps: Vec<usize>,
}

impl SweepArgs {
    /// As the library's sweep.
    pub fn sweep(&self) -> vita::Sweep {
        vita::Sweep {
            inner_lrs: self.sweep_lr.clone(),
            inner_steps: self.sweep_steps.clone(),
        }
    }
}

/// The flags that set VLM-RM (α configurable; the prompt should describe the scene).
#[derive(Debug, Clone, clap::Args)]
pub struct VlmRmArgs {
    /// VLM-RM's baseline prompt b.
    #[arg(long = "vlm-rm-prompt", value_name = "TEXT", default_value_t = VlmRmConfig::default().baseline_prompt)]
    pub prompt: String,
    /// VLM-RM's α, the weight of the projection onto g − b, in [0, 1].
    #[arg(long = "vlm-rm-alpha", value_name = "A", default_value_t = VlmRmConfig::default().alpha)]
    pub alpha: f64,
}

impl VlmRmArgs {
    /// As the library's config.
    pub fn config(&self) -> VlmRmConfig {
        VlmRmConfig {
            baseline_prompt: self.prompt.clone(),
            alpha: self.alpha,
        }
    }
}
