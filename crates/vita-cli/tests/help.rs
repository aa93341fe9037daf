//! `vita --help` lists every command. (With this test in the package, `cargo test` builds
//! the `vita` binary itself, which the end-to-end tests under `tests/` then run.)

use std::process::Command;

#[test]
fn help_lists_every_command() {
    let out = Command::new(env!("CARGO_BIN_EXE_vita"))
        .arg("--help")
        .output()
        .expect("run vita");
    assert!(out.status.success());
    let help = String::from_utf8(out.stdout).unwrap();
    for command in [
        "demo", "metrics", "encode", "train", "score", "eval", "synth", "store", "info",
    ] {
        assert!(
            help.lines().any(|l| l.trim_start().starts_with(command)),
            "{command} in: {help}"
        );
    }
}
