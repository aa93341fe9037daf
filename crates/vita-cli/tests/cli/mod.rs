//! Helpers shared by the CLI's integration tests: run the binary, check its exit.

use std::path::Path;
use std::process::{Command, Output};

/// Runs `vita args`.
pub fn vita(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vita"))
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

/// A path as `&str`.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}
