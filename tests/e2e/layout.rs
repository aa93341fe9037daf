//! The shape the project keeps: the `vita` binary is a thin layer over the `vita` library
//! (at most 1,790 lines of non-test code besides doc comments, no command file over 250
//! lines, no function over 80 lines), and only the binary knows clap. Doc comments are not
//! counted in the total: a flag's doc comment is its `--help` text, which should not have to
//! compete with code for room. (The total was 1,600 until `vita serve`, whose fourteen flags
//! and their mapping onto `vita_serve::ServeConfig` took the CLI from ~1,560 to ~1,650; 1,700
//! until the LeRobot formats, `encode --lerobot` and `score` / `relabel --format lerobot`,
//! took it to ~1,705.)

use std::path::{Path, PathBuf};

/// The `.rs` files under `dir`, recursively, sorted.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            files.extend(rust_files(&path));
        } else if path.extension().is_some_and(|e| e == "rs") {
            files.push(path);
        }
    }
    files.sort();
    files
}

/// The lines of `text` without its `#[cfg(test)] mod … { … }` blocks.
fn non_test_lines(text: &str) -> Vec<&str> {
    let lines: Vec<&str> = text.lines().collect();
    let mut kept = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let test_mod = lines[i].trim() == "#[cfg(test)]"
            && lines
                .get(i + 1)
                .is_some_and(|l| l.trim_start().starts_with("mod "));
        if !test_mod {
            kept.push(lines[i]);
            i += 1;
            continue;
        }
        let end = block_end(&lines, i + 1).unwrap_or(lines.len() - 1);
        i = end + 1;
    }
    kept
}

/// The index of the line that closes the `{` block opened on or after line `start`
/// (`None` for an item without a body).
fn block_end(lines: &[&str], start: usize) -> Option<usize> {
    let mut depth = 0i64;
    let mut opened = false;
    for (j, line) in lines.iter().enumerate().skip(start) {
        depth += line.matches('{').count() as i64 - line.matches('}').count() as i64;
        opened |= line.contains('{');
        if opened && depth <= 0 {
            return Some(j);
        }
        if !opened && line.trim_end().ends_with(';') {
            return None;
        }
    }
    None
}

/// Every `fn` of `lines` with its length in lines.
fn functions<'a>(lines: &[&'a str]) -> Vec<(&'a str, usize)> {
    let mut found = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let t = line.trim_start();
        let t = t
            .strip_prefix("pub(crate) ")
            .or_else(|| t.strip_prefix("pub "))
            .unwrap_or(t);
        if let Some(rest) = t.strip_prefix("fn ") {
            let name = rest.split(['(', '<']).next().unwrap_or(rest);
            if let Some(end) = block_end(lines, i) {
                found.push((name, end - i + 1));
            }
        }
    }
    found
}

#[test]
fn the_cli_is_a_thin_layer() {
    let src = vita_tests::root().join("crates/vita-cli/src");
    let mut total = 0;
    for file in rust_files(&src) {
        let text = std::fs::read_to_string(&file).unwrap();
        let lines = non_test_lines(&text);
        total += lines
            .iter()
            .filter(|l| !l.trim_start().starts_with("///") && !l.trim_start().starts_with("//!"))
            .count();
        if file.parent().unwrap().ends_with("commands") {
            assert!(
                lines.len() <= 250,
                "{}: {} lines",
                file.display(),
                lines.len()
            );
        }
        for (name, n) in functions(&lines) {
            assert!(n <= 80, "{}: fn {name} has {n} lines", file.display());
        }
    }
    // The budget grows only with flags and output columns (1750 until `metrics iqm --versus`
    // and `--world-version` of `synth` and `demo`; 1775 until `--max-pixels` of `score` and
    // `relabel`); logic belongs in the library.
    assert!(
        total <= 1790,
        "crates/vita-cli has {total} lines of non-test code besides doc comments"
    );
}

#[test]
fn only_the_binary_knows_clap() {
    let root = vita_tests::root();
    let mut manifests: Vec<PathBuf> = std::fs::read_dir(root.join("crates"))
        .unwrap()
        .map(|e| e.unwrap().path().join("Cargo.toml"))
        .collect();
    manifests.push(root.join("tests/Cargo.toml"));
    for manifest in manifests {
        let text = std::fs::read_to_string(&manifest).unwrap();
        let has = |dep: &str| text.lines().any(|l| l.trim_start().starts_with(dep));
        if manifest.parent().unwrap().ends_with("vita-cli") {
            assert!(has("clap"), "{}", manifest.display());
            continue;
        }
        // Libraries take plans and report through callbacks: no flags, bars or anyhow.
        for dep in ["clap", "indicatif", "anyhow"] {
            assert!(!has(dep), "{} depends on {dep}", manifest.display());
        }
    }
}

#[test]
fn the_counter_sees_functions_and_skips_tests() {
    let text = "fn a() {\n    1\n}\n#[cfg(test)]\nmod tests {\n    fn b() {}\n}\n";
    let lines = non_test_lines(text);
    assert_eq!(lines.len(), 3);
    assert_eq!(functions(&lines), [("a", 3)]);
}
