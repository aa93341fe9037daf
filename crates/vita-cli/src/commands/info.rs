//! `vita info`: what this binary is and what it can run on.

use anyhow::Result;
use serde::Serialize;

use crate::output::{print_json, print_stdout, Format};

/// Flags of `vita info`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

#[derive(Debug, Serialize)]
struct Info {
    vita_version: &'static str,
    libtorch_lib: Option<&'static str>,
    cpu_threads: i32,
    cuda_available: bool,
    cudnn_available: bool,
    cuda_devices: i64,
}

/// Runs `vita info`.
pub fn run(args: Args) -> Result<()> {
    let info = Info {
        vita_version: env!("CARGO_PKG_VERSION"),
        libtorch_lib: option_env!("VITA_LIBTORCH_LIB"),
        cpu_threads: tch::get_num_threads(),
        // Opens libtorch's CUDA library first (binaries start without it).
        cuda_available: vita::load_cuda(),
        cudnn_available: tch::Cuda::cudnn_is_available(),
        cuda_devices: tch::Cuda::device_count(),
    };
    match args.format {
        Format::Json => print_json(&info),
        Format::Text => {
            let cuda = if info.cuda_available {
                format!("available, {} device(s)", info.cuda_devices)
            } else {
                "not available (running on CPU)".to_string()
            };
            print_stdout(&format!(
                "vita {}\nlibtorch: {}\ncpu threads: {}\ncuda: {cuda}\n",
                info.vita_version,
                info.libtorch_lib.unwrap_or("(not linked)"),
                info.cpu_threads,
            ))
        }
    }
}
