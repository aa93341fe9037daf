//! Test encoders: exported once per target folder with the project's own
//! `scripts/export_openclip.py` (deterministic for a seed), then reused.
#![allow(dead_code)] // each test binary uses a part of it

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

static EXPORT: Mutex<()> = Mutex::new(());

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .unwrap()
}

/// The Python of the project's venv (`VITA_VENV`, else `.venv`), which has open_clip after
/// `scripts/bootstrap.sh --export` (done by `scripts/test.sh`).
pub fn python() -> PathBuf {
    let venv = std::env::var_os("VITA_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv"));
    venv.join("bin/python")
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
        other => panic!("no test encoder {other}"),
    }
}

/// An exported encoder folder, made on first use.
pub fn encoder_dir(name: &str) -> PathBuf {
    let _guard = EXPORT.lock().unwrap_or_else(|e| e.into_inner());
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("encoders")
        .join(name);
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
