//! Bakes the libtorch folder into the module as an rpath (see build-support/link_libtorch.rs),
//! and records the torch version it was built against for `vita.__init__`'s check.

include!("../../build-support/link_libtorch.rs");

fn main() {
    link_libtorch();
    // torch's own version file (pip's torch: `torch/version.py`), beside `lib/`.
    let version = std::env::var("DEP_TCH_LIBTORCH_LIB")
        .ok()
        .map(std::path::PathBuf::from)
        .and_then(|lib| lib.parent().map(|p| p.join("version.py")))
        .and_then(|file| {
            println!("cargo:rerun-if-changed={}", file.display());
            std::fs::read_to_string(file).ok()
        })
        .and_then(|text| {
            text.lines()
                .find_map(|l| l.strip_prefix("__version__ = "))
                .map(|v| v.trim().trim_matches(|c| c == '\'' || c == '"').to_string())
        })
        .unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=VITA_TORCH_VERSION={version}");
}
