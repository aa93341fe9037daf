// Shared by the build scripts of every crate whose binaries or tests link libtorch:
// `include!("../../build-support/link_libtorch.rs");` then call `link_libtorch()` from `main`.
//
// tch sets no rpath, so without this a binary fails at start with "libtorch_cpu.so: cannot open
// shared object file" unless LD_LIBRARY_PATH is set. torch-sys (`links = "tch"`) tells its direct
// dependents where libtorch lives as DEP_TCH_LIBTORCH_LIB; we bake that folder in as an rpath.
// `--no-as-needed -ltorch` keeps libtorch.so (and through it libtorch_cuda.so) as a dependency
// even though no symbol of it is referenced directly, so that CUDA is found on GPU machines.

/// Emits the rpath and link arguments for this package's binaries, tests, benches and examples.
fn link_libtorch() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    let Ok(lib_dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        // torch-sys built with its doc-only feature: nothing is linked.
        return;
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
    if cfg!(target_os = "linux") {
        let has = |name: &str| std::path::Path::new(&lib_dir).join(name).exists();
        if has("libtorch.so") {
            println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
            println!("cargo:rustc-link-arg=-ltorch");
            if has("libtorch_cuda.so") {
                println!("cargo:rustc-link-arg=-ltorch_cuda");
            }
            println!("cargo:rustc-link-arg=-Wl,--as-needed");
        }
    }
    // The folder linked against, for `vita info`.
    println!("cargo:rustc-env=VITA_LIBTORCH_LIB={lib_dir}");
}
