//! CUDA on demand. The project's binaries link libtorch_cpu only (they start in a third of
//! the time and memory); libtorch's CUDA kernels live in `libtorch_cuda.so`, which
//! [`load_cuda`] opens into the process when a CUDA device is wanted. Until it is loaded
//! `tch::Cuda::is_available()` is false even on a machine with a GPU (the same holds for
//! any tch program whose linker dropped the library). The library's functions that take a
//! [`tch::Device`] load it themselves when the device is a CUDA one.

use std::ffi::CString;
use std::sync::OnceLock;

use crate::error::{Error, Result};

/// Opens libtorch's CUDA library (once per process; from the libtorch folder this crate was
/// built against, else from the library path) and tells whether CUDA is usable. Call it
/// before creating any tensor or module on a CUDA device.
pub fn load_cuda() -> bool {
    static LOADED: OnceLock<bool> = OnceLock::new();
    let opened = *LOADED.get_or_init(|| {
        let dir = option_env!("VITA_LIBTORCH_LIB").map(std::path::PathBuf::from);
        let candidates = dir
            .map(|d| d.join("libtorch_cuda.so").display().to_string())
            .into_iter()
            .chain(["libtorch_cuda.so".to_string()]);
        candidates
            .filter_map(|path| CString::new(path).ok())
            .any(|path| {
                // SAFETY: dlopen with a valid C string; the handle is kept for the life of
                // the process (never closed), and the library's initializers only register
                // libtorch's CUDA kernels and allocators with the libtorch already loaded.
                let handle =
                    unsafe { libc::dlopen(path.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
                !handle.is_null()
            })
    });
    opened && tch::Cuda::is_available()
}

/// An error unless `device` is usable: the CPU always is, a CUDA device when
/// [`load_cuda`] finds CUDA.
pub fn require_device(device: tch::Device) -> Result<()> {
    match device {
        tch::Device::Cuda(_) if !load_cuda() => Err(Error::setting(
            "device",
            "cuda",
            "CUDA is not available on this machine (see `vita info`); use the CPU",
        )),
        _ => Ok(()),
    }
}
