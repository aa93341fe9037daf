//! What the workspace's tests share (not published): test encoders exported once per target
//! folder with the project's own `scripts/export_openclip.py` (deterministic for a seed),
//! fixtures, ffmpeg and test videos, synthetic embeddings whose progress is in the frames,
//! and the `vita` binary and examples built on demand for the end-to-end tests in `e2e/`.
//!
//! ```
//! let (image, text) = vita_tests::progress_embeddings(0, 10, 4);
//! assert_eq!((image.len(), text.len()), (40, 4));
//! ```

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, OnceLock};

static EXPORT: Mutex<()> = Mutex::new(());

/// The workspace root.
pub fn root() -> PathBuf {
    // At run time first: cargo sets it for the test process, and a build of this crate
    // reused from another checkout with the same target folder (cargo's hashes of workspace
    // members do not depend on where the checkout is) would otherwise point there.
    // The running test's package may be any member: the root is the folder above it that
    // holds Cargo.lock.
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    let manifest = manifest.canonicalize().unwrap();
    manifest
        .ancestors()
        .find(|d| d.join("Cargo.lock").is_file())
        .unwrap_or(&manifest)
        .to_path_buf()
}

/// cargo's target folder of the running test (`<target>/<profile>/deps/<test>` is the test
/// binary).
pub fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test binary's path");
    exe.ancestors()
        .nth(3)
        .expect("<target>/<profile>/deps/<test>")
        .to_path_buf()
}

/// A folder for files the tests keep between runs (`<target>/tmp`).
pub fn target_tmp() -> PathBuf {
    target_dir().join("tmp")
}

/// The Python of the project's venv (`VITA_VENV`, else `.venv`), which has open_clip after
/// `scripts/bootstrap.sh --export` (done by `scripts/test.sh`).
pub fn python() -> PathBuf {
    let venv = std::env::var_os("VITA_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv"));
    venv.join("bin/python")
}

/// The venv's Python run with `args`, after asserting that it succeeded (a failure shows
/// what it wrote to stderr).
pub fn python_ok<S: AsRef<std::ffi::OsStr>>(args: impl IntoIterator<Item = S>) -> Output {
    let out = Command::new(python())
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", python().display()));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Whether the venv's Python runs `code`; else the last line it wrote (why a test that needs
/// those packages skips).
pub fn python_probe(code: &str) -> Result<(), String> {
    let out = match Command::new(python()).args(["-c", code]).output() {
        Ok(out) => out,
        Err(e) => return Err(format!("{}: {e}", python().display())),
    };
    if out.status.success() {
        return Ok(());
    }
    let err = String::from_utf8_lossy(&out.stderr);
    let last = err.lines().rev().find(|l| !l.trim().is_empty());
    Err(last.unwrap_or("no message").to_string())
}

/// The export arguments of the fixtures' encoders (as in scripts/make_encoder_fixtures.py).
pub fn export_args(name: &str) -> &'static [&'static str] {
    match name {
        "tiny" => &["--preset", "tiny", "--seed", "0"],
        "vit-b-32-random" => &[
            "--model",
            "ViT-B-32-quickgelu",
            "--random-init",
            "--seed",
            "0",
        ],
        // The same models with their image towers also in bf16 and int8.
        "tiny-precisions" => &[
            "--preset",
            "tiny",
            "--seed",
            "0",
            "--precision",
            "bf16,int8",
        ],
        "vit-b-32-random-precisions" => &[
            "--model",
            "ViT-B-32-quickgelu",
            "--random-init",
            "--seed",
            "0",
            "--precision",
            "bf16,int8",
        ],
        other => panic!("no test encoder {other}"),
    }
}

/// An exported encoder folder, made on first use.
pub fn encoder_dir(name: &str) -> PathBuf {
    let _guard = EXPORT.lock().unwrap_or_else(|e| e.into_inner());
    let dir = target_tmp().join("encoders").join(name);
    if dir.join("encoder.json").is_file() {
        return dir;
    }
    let script = root().join("scripts/export_openclip.py");
    let out = Command::new(python())
        .arg(&script)
        .args(export_args(name))
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("run scripts/export_openclip.py (scripts/bootstrap.sh --export installs it)");
    assert!(
        out.status.success(),
        "export of {name} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir
}

/// A fixture file's path.
pub fn fixture(name: &str) -> PathBuf {
    root().join("crates/vita-encoder/tests/fixtures").join(name)
}

/// An ffmpeg: `$VITA_FFMPEG`, else the static binary of the venv's imageio-ffmpeg (installed
/// by `scripts/bootstrap.sh --export`).
pub fn ffmpeg() -> PathBuf {
    if let Some(f) = std::env::var_os("VITA_FFMPEG") {
        return f.into();
    }
    let out = Command::new(python())
        .args([
            "-c",
            "import imageio_ffmpeg; print(imageio_ffmpeg.get_ffmpeg_exe())",
        ])
        .output()
        .expect("python with imageio-ffmpeg (scripts/bootstrap.sh --export)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8(out.stdout).unwrap().trim())
}

/// Writes a 160×120 test-pattern video of `frames` frames (MPEG-4) with `ffmpeg`.
pub fn make_video(ffmpeg: &Path, path: &Path, frames: usize) {
    let status = Command::new(ffmpeg)
        .args([
            "-v",
            "error",
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=160x120:rate=10",
        ])
        .args(["-frames:v", &frames.to_string(), "-c:v", "mpeg4", "-y"])
        .arg(path)
        .status()
        .expect("run ffmpeg");
    assert!(
        status.success(),
        "ffmpeg could not write {}",
        path.display()
    );
}

/// A trajectory of `dim`-wide embeddings whose frames rotate from one direction to another
/// as the task progresses, with noise, and a task text of its own: progress is in the
/// frames, not in their index. Deterministic for `seed`. Returns `image [T, D]` row-major
/// and `text [D]`.
pub fn progress_embeddings(seed: u64, frames: usize, dim: usize) -> (Vec<f32>, Vec<f32>) {
    let mut state = seed
        .wrapping_mul(2862933555777941757)
        .wrapping_add(3037000493);
    let mut noise = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) as f32
    };
    let text: Vec<f32> = (0..dim).map(|_| noise()).collect();
    let mut image = Vec::with_capacity(frames * dim);
    for t in 0..frames {
        let angle = std::f32::consts::FRAC_PI_2 * t as f32 / (frames - 1) as f32;
        let mut row: Vec<f32> = (0..dim).map(|_| 0.15 * noise()).collect();
        row[0] += angle.cos();
        row[1] += angle.sin();
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        image.extend(row.iter().map(|v| v / norm));
    }
    (image, text)
}

/// The executables of the workspace (`vita` and the examples), as `cargo build` reports
/// them: built when missing or stale. The build asks for what `cargo test --workspace
/// --all-features` (the test command) has just built, so there it is a no-op; run under
/// other flags it builds once more.
fn executables() -> &'static HashMap<String, PathBuf> {
    static EXES: OnceLock<HashMap<String, PathBuf>> = OnceLock::new();
    EXES.get_or_init(|| {
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| env!("CARGO").into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(root())
            .args(["build", "--workspace", "--all-features"])
            .args(["--lib", "--bins", "--tests", "--examples"])
            .arg("--message-format=json-render-diagnostics")
            .env("CARGO_TARGET_DIR", target_dir());
        if !cfg!(debug_assertions) {
            cmd.arg("--release");
        }
        let out = cmd.output().expect("run cargo build");
        assert!(
            out.status.success(),
            "cargo build failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(artifact_executable)
            .collect()
    })
}

/// The target name and `"executable"` of a cargo `compiler-artifact` message of a binary or
/// an example (not of a test harness).
fn artifact_executable(line: &str) -> Option<(String, PathBuf)> {
    let msg: serde_json::Value = serde_json::from_str(line).ok()?;
    let kind = msg["target"]["kind"][0].as_str()?;
    let runnable = msg["reason"] == "compiler-artifact" && (kind == "bin" || kind == "example");
    if !runnable || msg["profile"]["test"] == true {
        return None;
    }
    let name = msg["target"]["name"].as_str()?.to_string();
    Some((name, PathBuf::from(msg["executable"].as_str()?)))
}

/// The binary or example `name` of this checkout, current: built by the same `cargo build`
/// as the test command, so a no-op under it.
pub fn built(name: &str) -> PathBuf {
    executables()
        .get(name)
        .unwrap_or_else(|| panic!("cargo build made no executable {name}"))
        .clone()
}

/// The `vita` binary of this checkout.
pub fn vita_exe() -> PathBuf {
    built("vita")
}

/// Runs `vita args`.
pub fn vita(args: &[&str]) -> Output {
    Command::new(vita_exe())
        .args(args)
        .output()
        .expect("run vita")
}

/// Asserts success, showing stderr otherwise.
pub fn ok(out: Output) -> Output {
    assert!(
        out.status.success(),
        "vita failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Asserts a failure with exit code 1 whose message holds `what` and is no panic.
pub fn fails(out: Output, what: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains(what), "expected '{what}' in: {err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// A path as `&str`.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}
