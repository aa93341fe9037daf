// Shared by the build scripts of every crate whose binaries or tests link libtorch:
// `include!("../../build-support/link_libtorch.rs");` then call `link_libtorch()` from `main`.
//
// tch sets no rpath, so without this a binary fails at start with "libtorch_cpu.so: cannot open
// shared object file" unless LD_LIBRARY_PATH is set. torch-sys (`links = "tch"`) tells its direct
// dependents where libtorch lives as DEP_TCH_LIBTORCH_LIB; we bake that folder in as an rpath.
//
// libtorch_cuda.so is not linked: the linker drops it (--as-needed) since nothing references
// it directly, so a binary starts with libtorch_cpu alone (0.27 s and 120 MB here, against
// 0.45 s and 510 MB with the CUDA libraries). `vita::load_cuda` opens it at run time, from this
// folder, when a CUDA device is asked for.

/// Emits the rpath for this package's binaries, tests, benches and examples.
fn link_libtorch() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    // This file is include!d: name it, or a change here would not rerun the build scripts.
    let manifest = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    if let Some(me) = manifest
        .ancestors()
        .map(|d| d.join("build-support/link_libtorch.rs"))
        .find(|f| f.is_file())
    {
        println!("cargo:rerun-if-changed={}", me.display());
    }
    println!("cargo:rerun-if-changed=build.rs");
    let Ok(lib_dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        // torch-sys built with its doc-only feature: nothing is linked.
        return;
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
    // The folder linked against, for `vita info` and for `vita::load_cuda`.
    println!("cargo:rustc-env=VITA_LIBTORCH_LIB={lib_dir}");
}
