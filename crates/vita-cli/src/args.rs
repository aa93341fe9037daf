//! The clap adapters of the libraries' types: their `FromStr` behind value parsers that list
//! the possible values in `--help`, and flag groups several commands share.

use std::path::PathBuf;

use clap::builder::{PossibleValuesParser, TypedValueParser};
use vita::{MethodKind, Mode, SamplerKind, TrainingConfig, VlmRmConfig};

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

/// Parses `--precision`: `fp32`, `bf16`, `int8` or `auto`.
pub fn precision(text: &str) -> Result<vita::PrecisionChoice, String> {
    vita::PrecisionChoice::parse(text).ok_or_else(|| "expected fp32, bf16, int8 or auto".into())
}

/// Parses `--overlap`: `auto`, `on` or `off`.
pub fn overlap(text: &str) -> Result<vita::Overlap, String> {
    vita::Overlap::parse(text).ok_or_else(|| "expected auto, on or off".into())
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

/// The library's default pixel limit, as the default of every `--max-pixels`.
pub const DEFAULT_MAX_PIXELS: usize = vita::DEFAULT_MAX_PIXELS as usize;

/// Parses a count of at least one (`--batch`, `--threads`, `--epochs`, …).
pub fn count(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(_) => Err("expected a whole number of at least 1".into()),
    }
}

/// Parses a text that is not blank (`--task`).
pub fn text(text: &str) -> Result<String, String> {
    match text.trim().is_empty() {
        true => Err("must not be empty (give the task's instruction)".into()),
        false => Ok(text.to_string()),
    }
}

/// Parses a positive finite number (`--lr`, `--inner-lr`, `--overlay-fps`).
pub fn positive(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err("expected a positive finite number".into()),
    }
}

/// Parses a share in [0, 1] (`--vlm-rm-alpha`, `--order-augment-frac`).
pub fn share(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(x) if (0.0..=1.0).contains(&x) => Ok(x),
        _ => Err("expected a number between 0 and 1".into()),
    }
}

/// Parses a confidence level, strictly between 0 and 1 (`--confidence`).
pub fn confidence(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(x) if x > 0.0 && x < 1.0 => Ok(x),
        _ => Err("expected a level strictly between 0 and 1, e.g. 0.95".into()),
    }
}

/// The grid of the inner lr × steps sweep (the paper's Table 4), which also tunes the TTT
/// variants on validation data.
#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// Inner learning rates of the sweep and of the TTT variants' tuning.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "5.0,1.0,0.1,0.05,0.01,0.001",
        value_parser = positive,
        allow_negative_numbers = true
    )]
    pub sweep_lr: Vec<f64>,
    /// Inner steps of the sweep and of the TTT variants' tuning.
    #[arg(long, value_delimiter = ',', default_value = "1,5,10", value_parser = count, allow_negative_numbers = true)]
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

/// The flags of a training run's settings: the config file and the overrides every
/// training command has.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainingArgs {
    /// JSON config: {"head": {...}, "train": {...}, "inner": {...}, "baseline": {...}} (any
    /// part may be left out; "baseline" holds CLIP-FT/CLIP-GRU widths).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Epochs (overrides the config; CLIP-FT runs 10x VITA's steps in each).
    #[arg(long, value_parser = count, allow_negative_numbers = true)]
    pub epochs: Option<usize>,
    /// Seed of the initialization, shuffles and sampler (overrides the config).
    #[arg(long, allow_negative_numbers = true)]
    pub seed: Option<u64>,
}

impl TrainingArgs {
    /// The config file (or the defaults) with the overrides, and `sampler`'s.
    pub fn resolve(&self, sampler: Option<SamplerKind>) -> anyhow::Result<TrainingConfig> {
        let config: TrainingConfig = match &self.config {
            Some(path) => vita::read_json(path)?,
            None => TrainingConfig::default(),
        };
        Ok(config.with_overrides(self.epochs, self.seed, sampler))
    }
}

/// The flags that set VLM-RM (α configurable; the prompt should describe the scene).
#[derive(Debug, Clone, clap::Args)]
pub struct VlmRmArgs {
    /// VLM-RM's baseline prompt b.
    #[arg(long = "vlm-rm-prompt", value_name = "TEXT", default_value_t = VlmRmConfig::default().baseline_prompt)]
    pub prompt: String,
    /// VLM-RM's α, the weight of the projection onto g − b, in [0, 1].
    #[arg(long = "vlm-rm-alpha", value_name = "A", default_value_t = VlmRmConfig::default().alpha, value_parser = share, allow_negative_numbers = true)]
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

/// The flags that choose the method to score with and its test-time settings (`vita score`,
/// `vita relabel`).
#[derive(Debug, Clone, clap::Args)]
pub struct MethodArgs {
    /// Checkpoint folder (made by `vita train`, any --method).
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "method",
        conflicts_with = "method"
    )]
    pub checkpoint: Option<PathBuf>,
    /// A training-free baseline instead of a checkpoint: vlm-cl, vlm-rm (needs --encoder for
    /// its baseline prompt) or clock (the value t/T: what elapsed time alone scores).
    #[arg(long, value_name = "NAME", value_parser = method(true))]
    pub method: Option<MethodKind>,
    /// How the fast weights adapt: vita (sequential, never reset; the paper's), reset
    /// (TTT-RS), window (TTT-EX), trajectory (TTT-TR) or frozen (no update).
    #[arg(long, default_value = "vita", value_parser = mode())]
    pub mode: Mode,
    /// Inner learning rate η (default: the checkpoint's).
    #[arg(long, value_parser = positive, allow_negative_numbers = true)]
    pub inner_lr: Option<f64>,
    /// Inner steps per frame t_ep (default: the checkpoint's).
    #[arg(long, value_parser = count, allow_negative_numbers = true)]
    pub inner_steps: Option<usize>,
    /// Frames of window mode's update (default: the checkpoint's training window w_tr, as the
    /// paper's TTT-EX).
    #[arg(long, value_parser = count, allow_negative_numbers = true)]
    pub window: Option<usize>,
    #[command(flatten)]
    pub vlm_rm: VlmRmArgs,
}

impl MethodArgs {
    /// The checkpoint's method, or the training-free one (`encoder` embeds VLM-RM's prompt).
    pub fn open(
        &self,
        device: vita::Device,
        encoder: Option<PathBuf>,
    ) -> anyhow::Result<vita::Method> {
        let options = vita::MethodOptions {
            device,
            encoder,
            vlm_rm: self.vlm_rm.config(),
        };
        Ok(match (&self.checkpoint, self.method) {
            (Some(dir), _) => vita::Method::from_checkpoint(dir, device)?,
            (None, Some(kind)) => vita::Method::training_free(kind, &options)?,
            (None, None) => anyhow::bail!("give --checkpoint DIR or --method vlm-cl|vlm-rm"),
        })
    }

    /// The test-time settings.
    pub fn score_options(&self) -> vita::ScoreOptions {
        vita::ScoreOptions {
            mode: Some(self.mode),
            inner_lr: self.inner_lr,
            inner_steps: self.inner_steps,
            window: self.window,
        }
    }
}
