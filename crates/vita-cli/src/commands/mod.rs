//! One file per subcommand.

pub mod demo;
pub mod encode;
pub mod eval;
pub mod info;
pub mod metrics_iqm;
pub mod metrics_voc;
pub mod score;
pub mod store_check;
pub mod store_merge;
pub mod synth;
pub mod train;

use anyhow::{bail, Result};

/// Parses `--device`: `cpu`, `cuda` or `cuda:N`; CUDA must be available.
pub fn device_arg(text: &str) -> Result<tch::Device> {
    let device = match text {
        "cpu" => return Ok(tch::Device::Cpu),
        "cuda" => tch::Device::Cuda(0),
        other => match other.strip_prefix("cuda:").and_then(|n| n.parse().ok()) {
            Some(n) => tch::Device::Cuda(n),
            None => bail!("--device {text}: expected cpu, cuda or cuda:N"),
        },
    };
    if !tch::Cuda::is_available() {
        bail!("--device {text}: CUDA is not available on this machine (see `vita info`); use --device cpu");
    }
    Ok(device)
}
