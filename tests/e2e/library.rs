//! The `vita` library as downstream code uses it: a crate outside the workspace with a path
//! dependency on `crates/vita` scores a stored trajectory with every method in a few lines
//! and gets exactly `vita score`'s values; the crate's examples run.

use std::path::Path;
use std::process::Command;

use vita_tests::{self as common, ok, s, vita};

/// The downstream crate's `main`: at most 10 lines, every method through `vita::Method`.
const MAIN: &str = r#"fn main() -> Result<(), vita::Error> {
    let args: Vec<String> = std::env::args().collect(); // STORE ID ENCODER METHOD...
    let store = vita::Store::open(args[1].as_ref())?;
    let features = store.features(store.entry(&args[2]).expect("a stored trajectory"))?;
    let options = vita::MethodOptions { encoder: Some(args[3].clone().into()), ..Default::default() };
    for spec in &args[4..] {
        println!("{spec}\t{:?}", vita::Method::open(spec, &options)?.score(&features)?);
    }
    Ok(())
}
"#;

/// The workspace's crates and their opt-level in its dev profile (the root Cargo.toml).
const VITA_CRATES: [(&str, u8); 12] = [
    ("vita", 0),
    ("vita-artifacts", 0),
    ("vita-baselines", 0),
    ("vita-core", 0),
    ("vita-datasets", 0),
    ("vita-encoder", 3),
    ("vita-metrics", 0),
    ("vita-protocol", 0),
    ("vita-sampling", 0),
    ("vita-store", 0),
    ("vita-synth", 3),
    ("vita-ttt", 0),
];

/// Writes the downstream crate: its own workspace, the workspace's lock file (the same
/// dependency versions) and profiles (the same builds, shared in the target folder).
fn downstream_crate(dir: &Path) {
    let root = common::root();
    // The dependency goes through a link at a fixed place that names this checkout: cargo
    // identifies a path dependency by its path, so a fresh clone with the same sources
    // reuses the downstream build instead of compiling the vita crates again.
    let checkout = common::target_tmp().join("checkout");
    let _ = std::fs::remove_file(&checkout);
    std::os::unix::fs::symlink(&root, &checkout).unwrap();
    let manifest = format!(
        r#"[package]
name = "downstream"
version = "0.0.0"
edition = "2021"
publish = false

[dependencies]
vita = {{ path = "{}" }}

[workspace]

# The workspace's test profile: dependencies optimized, the vita crates as they are there.
[profile.dev]
debug = "line-tables-only"

[profile.dev.package."*"]
opt-level = 2
debug = false
{}
"#,
        checkout.join("crates/vita").display(),
        VITA_CRATES
            .iter()
            .map(|(name, level)| format!("\n[profile.dev.package.{name}]\nopt-level = {level}\n"))
            .collect::<String>()
    );
    std::fs::create_dir_all(dir.join("src")).unwrap();
    std::fs::write(dir.join("Cargo.toml"), manifest).unwrap();
    std::fs::write(dir.join("src/main.rs"), MAIN).unwrap();
    std::fs::copy(root.join("Cargo.lock"), dir.join("Cargo.lock")).unwrap();
}

/// Builds the downstream crate into the workspace's target folder; returns its binary.
fn build_downstream(dir: &Path) -> std::path::PathBuf {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| env!("CARGO").into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(dir)
        .args(["build", "--quiet"])
        .env("CARGO_TARGET_DIR", common::target_dir().join("downstream"));
    if !cfg!(debug_assertions) {
        cmd.arg("--release");
    }
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let profile = if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    };
    common::target_dir()
        .join("downstream")
        .join(profile)
        .join("downstream")
}

/// `vita score` values of trajectory `id` of `store`, exactly: the CSV prints each f64 in
/// its shortest form that reads back as the same number (serde_json's default float
/// parsing may be one ulp off, so the JSON output is not used here).
fn cli_values(store: &Path, id: &str, method: &[&str]) -> Vec<f64> {
    let mut args = vec!["score", "--store", s(store), "--id", id, "--format", "csv"];
    args.extend_from_slice(method);
    let out = String::from_utf8(ok(vita(&args)).stdout).unwrap();
    out.lines()
        .skip(1)
        .map(|l| l.split_once(',').unwrap().1.parse().unwrap())
        .collect()
}

/// Runs an executable that links libtorch (it carries no rpath; libtorch is where the
/// build took it from).
fn run_linked(exe: &Path, args: &[&str]) -> String {
    let libtorch = std::env::var("LIBTORCH")
        .unwrap_or_else(|_| s(&common::root().join(".libtorch")).to_string());
    let out = Command::new(exe)
        .args(args)
        .env("LD_LIBRARY_PATH", Path::new(&libtorch).join("lib"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}: {}",
        exe.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn a_downstream_crate_scores_every_method_as_vita_score_does_and_the_examples_run() {
    let body = MAIN.lines().skip(1).take_while(|l| *l != "}").count();
    assert!(body <= 10, "main has {body} lines");
    let shared = crate::eval::shared();
    let (encoder, store) = (&shared.encoder, &shared.store);
    let mut specs = Vec::new();
    for m in ["vita", "clip-ft", "clip-gru"] {
        specs.push(s(&crate::eval::shared_checkpoint(m)).to_string());
    }
    specs.extend(["vlm-cl".to_string(), "vlm-rm".to_string()]);
    let opened = vita::Store::open(store).unwrap();
    let id = opened
        .entries()
        .iter()
        .find(|e| e.dataset == "synth_env_shift")
        .unwrap()
        .id
        .clone();

    let crate_dir = common::target_tmp().join("downstream");
    downstream_crate(&crate_dir);
    let exe = build_downstream(&crate_dir);
    let mut args = vec![s(store), id.as_str(), s(encoder)];
    args.extend(specs.iter().map(String::as_str));
    let printed = run_linked(&exe, &args);
    let lines: Vec<&str> = printed.lines().collect();
    assert_eq!(lines.len(), specs.len(), "{printed}");
    for (line, spec) in lines.iter().zip(&specs) {
        let (name, values) = line.split_once('\t').unwrap();
        assert_eq!(name, spec);
        let values: Vec<f64> = values
            .trim_matches(['[', ']'])
            .split(", ")
            .map(|v| v.parse().unwrap())
            .collect();
        let method: Vec<&str> = match spec.as_str() {
            "vlm-cl" => vec!["--method", "vlm-cl"],
            "vlm-rm" => vec!["--method", "vlm-rm", "--encoder", s(encoder)],
            dir => vec!["--checkpoint", dir],
        };
        assert_eq!(values, cli_values(store, &id, &method), "{spec}");
    }
    the_examples_run(
        &shared.dir,
        store,
        encoder,
        &crate::eval::shared_checkpoint("vita"),
    );
}

/// The examples on a stored trajectory and on its frames: `vita score`'s values.
fn the_examples_run(dir: &Path, store: &Path, encoder: &Path, ckpt: &Path) {
    let opened = vita::Store::open(store).unwrap();
    let entry = opened
        .entries()
        .iter()
        .find(|e| e.dataset == "synth_test_id")
        .unwrap();
    let want = cli_values(store, &entry.id, &["--checkpoint", s(ckpt)]);
    let shown: Vec<String> = want.iter().map(|v| format!("{v:.4}")).collect();

    let score = common::built("score");
    let printed = run_linked(&score, &[s(store), s(ckpt), &entry.id]);
    let values: Vec<&str> = printed
        .lines()
        .skip(1)
        .filter_map(|l| l.split_whitespace().nth(1))
        .collect();
    assert_eq!(values[..want.len()], shown[..], "{printed}");
    assert!(
        printed.lines().last().unwrap().starts_with("VOC "),
        "{printed}"
    );

    // The trajectory's frames, encoded again by the example: the same values as the store's
    // (the same encoder and pixels).
    let frames = dir.join("world").join(&entry.id).join("images0");
    let example = common::built("encode_and_score");
    let printed = run_linked(&example, &[s(&frames), &entry.task, s(encoder), s(ckpt)]);
    let values: Vec<&str> = printed
        .lines()
        .filter_map(|l| l.split_whitespace().last())
        .collect();
    assert_eq!(values, shown, "{printed}");
}

/// `names!` gives each enum its names, and serde's `rename`s beside it are a second list:
/// what a config file holds must be the name the command line and the tables use.
fn serde_name_is_name<T>(all: &[T], name: fn(T) -> &'static str)
where
    T: Copy + PartialEq + std::fmt::Debug + serde::Serialize + serde::de::DeserializeOwned,
{
    for &v in all {
        assert_eq!(serde_json::to_value(v).unwrap(), name(v), "{v:?}");
        let back: T = serde_json::from_value(serde_json::json!(name(v))).unwrap();
        assert_eq!(back, v, "{v:?}");
    }
}

#[test]
fn every_named_enum_serializes_under_its_name() {
    serde_name_is_name(&vita::Precision::ALL, vita::Precision::name);
    serde_name_is_name(&vita::LearnedMethod::ALL, vita::LearnedMethod::name);
    serde_name_is_name(&vita::MethodKind::ALL, vita::MethodKind::name);
    serde_name_is_name(&vita::SamplerKind::ALL, vita::SamplerKind::name);
    serde_name_is_name(&vita::SourceKind::ALL, vita::SourceKind::name);
    serde_name_is_name(&vita::OrderAugment::ALL, vita::OrderAugment::name);
    serde_name_is_name(&vita::MetaGradient::ALL, vita::MetaGradient::name);
    serde_name_is_name(&vita::Mode::ALL, vita::Mode::name);
}
