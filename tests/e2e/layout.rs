//! The shape the project keeps: the `vita` binary is a thin layer over the `vita` library
//! ([`CLI_BUDGET`] lines of non-test code besides doc comments, its demo application aside,
//! no command file over 250 lines), every crate within its recorded size with functions of
//! at most [`FN_MAX`] lines (but the numeric kernels named in [`KERNELS`]), the facade only
//! re-exports, `vita-serve` on the core alone, and only the binary knows clap. Doc comments are not counted: a flag's doc comment
//! is its `--help` text, which should not have to compete with code for room. (The CLI's
//! total was 1,600 until `vita serve`, whose fourteen flags and their mapping onto
//! `vita_serve::ServeConfig` took it to ~1,650; 1,700 until the LeRobot formats.)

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

/// Lines of non-test code besides doc comments the `vita` binary may hold, its demo
/// application (`src/demo.rs`) aside. It grows only with flags and output columns; logic
/// belongs in the libraries. (1,750 until `metrics iqm --versus` and `--world-version`; 1,775
/// until `--max-pixels` of `score` and `relabel`; 1,790 until the commands' plan functions,
/// through which the demo runs every command it records; 1,850 until the mapping of the
/// libraries' setting names onto flags in messages.)
const CLI_BUDGET: usize = 1900;

/// The same for the demo application, `crates/vita-cli/src/demo.rs`.
const DEMO_BUDGET: usize = 1100;

/// The same for each library crate: its size once the orchestration over [`FN_MAX`] was split
/// (issue 36), and a little room, so that growth is a decision made here rather than a drift.
/// (vita-protocol: 5,100 → 5,250 for the report tables as typed rows, `eval/rows.rs`;
/// vita-datasets: 1,950 → 2,100 for the in-memory relabelling of the Python package,
/// `in_memory.rs`.)
const CRATE_BUDGETS: &[(&str, usize)] = &[
    ("vita", 100),
    ("vita-artifacts", 700),
    ("vita-baselines", 650),
    ("vita-core", 1300),
    ("vita-datasets", 2100),
    ("vita-encoder", 1850),
    ("vita-metrics", 650),
    ("vita-protocol", 5250),
    ("vita-python", 950),
    ("vita-sampling", 250),
    ("vita-serve", 1500),
    ("vita-store", 3200),
    ("vita-synth", 1950),
    ("vita-ttt", 3650),
];

/// The longest a source file may be (non-test lines), but for the ones named here.
const FILE_MAX: usize = 1100;
const LONG_FILES: &[(&str, usize)] = &[
    ("crates/vita-synth/src/world.rs", 1450),
    ("crates/vita-cli/src/demo.rs", 1200),
];

/// The longest a function may be, in lines.
const FN_MAX: usize = 80;

/// Numeric kernels allowed over [`FN_MAX`]: one pass over arrays whose steps read best in
/// order (the fused meta-gradient's forward and backward of a window and its driver, the
/// synthetic world's scene layout, state sampling and renderer).
const KERNELS: &[(&str, &str)] = &[
    ("crates/vita-ttt/src/fused.rs", "window"),
    ("crates/vita-ttt/src/fused.rs", "fused"),
    ("crates/vita-synth/src/world.rs", "setup"),
    ("crates/vita-synth/src/world.rs", "random_state"),
    ("crates/vita-synth/src/world.rs", "draw_v3"),
];

/// Lines of `lines` that count: all but doc comments.
fn counted(lines: &[&str]) -> usize {
    lines
        .iter()
        .filter(|l| !l.trim_start().starts_with("///") && !l.trim_start().starts_with("//!"))
        .count()
}

/// Thousands with a comma, as the README writes them.
fn thousands(n: usize) -> String {
    match n {
        0..1000 => n.to_string(),
        _ => format!("{},{:03}", n / 1000, n % 1000),
    }
}

#[test]
fn the_cli_is_a_thin_layer() {
    let root = vita_tests::root();
    let src = root.join("crates/vita-cli/src");
    let (mut total, mut demo) = (0, 0);
    for file in rust_files(&src) {
        let text = std::fs::read_to_string(&file).unwrap();
        let lines = non_test_lines(&text);
        if file.ends_with("demo.rs") && file.parent().unwrap() == src {
            demo = counted(&lines);
            continue;
        }
        total += counted(&lines);
        if file.parent().unwrap().ends_with("commands") {
            assert!(
                lines.len() <= 250,
                "{}: {} lines",
                file.display(),
                lines.len()
            );
        }
    }
    assert!(
        total <= CLI_BUDGET,
        "crates/vita-cli has {total} lines of non-test code besides doc comments (demo.rs aside)"
    );
    assert!(
        demo > 0 && demo <= DEMO_BUDGET,
        "crates/vita-cli/src/demo.rs: {demo} lines"
    );
    // The README states the budget this test keeps.
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let claim = format!("at most {} lines", thousands(CLI_BUDGET));
    assert!(readme.contains(&claim), "README.md should say '{claim}'");
}

#[test]
fn every_crate_keeps_its_size_and_short_functions() {
    let root = vita_tests::root();
    let mut crates: Vec<String> = std::fs::read_dir(root.join("crates"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|name| name != "vita-cli")
        .collect();
    crates.sort();
    let budgeted: Vec<&str> = CRATE_BUDGETS.iter().map(|(c, _)| *c).collect();
    assert_eq!(crates, budgeted, "every library crate has a budget here");
    for name in std::iter::once("vita-cli").chain(budgeted.iter().copied()) {
        let mut total = 0;
        for file in rust_files(&root.join("crates").join(name).join("src")) {
            let rel = file.strip_prefix(&root).unwrap().display().to_string();
            let text = std::fs::read_to_string(&file).unwrap();
            let lines = non_test_lines(&text);
            total += counted(&lines);
            let max = LONG_FILES
                .iter()
                .find(|(f, _)| *f == rel)
                .map_or(FILE_MAX, |(_, n)| *n);
            assert!(
                lines.len() <= max,
                "{rel}: {} lines (at most {max})",
                lines.len()
            );
            for (f, n) in functions(&lines) {
                assert!(
                    n <= FN_MAX || KERNELS.contains(&(rel.as_str(), f)),
                    "{rel}: fn {f} has {n} lines (at most {FN_MAX} outside the named kernels)"
                );
            }
        }
        if let Some((_, budget)) = CRATE_BUDGETS.iter().find(|(c, _)| *c == name) {
            assert!(
                total <= *budget,
                "crates/{name}: {total} lines (budget {budget})"
            );
        }
    }
}

/// The facade is only re-exports, and `vita-serve` needs the core alone: no plotting,
/// Parquet, CSV or synthetic world in its dependencies.
#[test]
fn the_facade_reexports_and_serve_needs_only_the_core() {
    let root = vita_tests::root();
    let lib = std::fs::read_to_string(root.join("crates/vita/src/lib.rs")).unwrap();
    for line in lib.lines().map(str::trim_start) {
        assert!(
            !(line.starts_with("fn ") || line.starts_with("pub fn ") || line.starts_with("impl ")),
            "crates/vita/src/lib.rs holds logic: {line}"
        );
    }
    let out = std::process::Command::new(env!("CARGO"))
        .args([
            "tree",
            "--offline",
            "--locked",
            "-p",
            "vita-serve",
            "-e",
            "normal",
        ])
        .args(["--prefix", "none", "--format", "{p}"])
        .current_dir(&root)
        .output()
        .expect("run cargo tree");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tree = String::from_utf8(out.stdout).unwrap();
    let names: Vec<&str> = tree
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert!(names.contains(&"vita-core"), "{tree}");
    for heavy in [
        "plotters",
        "parquet",
        "arrow-array",
        "csv",
        "vita-synth",
        "vita-protocol",
        "vita-datasets",
        "vita",
    ] {
        assert!(
            !names.contains(&heavy),
            "vita-serve depends on {heavy}:\n{tree}"
        );
    }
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
