//! `vita --help` lists every command. (With this test in the package, `cargo test` builds
//! the `vita` binary itself, which the end-to-end tests under `tests/` then run.)

use std::process::Command;

#[test]
fn help_lists_every_command() {
    let help = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_vita"))
            .args(args)
            .output()
            .expect("run vita");
        assert!(out.status.success(), "vita {args:?}");
        String::from_utf8(out.stdout).unwrap()
    };
    let top = help(&["--help"]);
    // The first word of every line of the "Commands:" section, in the order clap prints.
    let listed: Vec<&str> = top
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    let every = [
        "demo",
        "metrics",
        "encode",
        "train",
        "score",
        "serve",
        "relabel",
        "eval",
        "experiment",
        "synth",
        "store",
        "info",
        "help",
    ];
    assert_eq!(listed, every, "in: {top}");
    // Each one has its own help, with a usage line naming it.
    for command in &every[..every.len() - 1] {
        let text = help(&[command, "--help"]);
        assert!(
            text.contains(&format!("Usage: vita {command}")),
            "{command}: {text}"
        );
    }
}
