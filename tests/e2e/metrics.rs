//! End-to-end tests of `vita metrics` and `vita info`: the real binary on files made here.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;
use vita_tests as common;

fn vita(args: &[&str]) -> Output {
    Command::new(common::vita_exe())
        .args(args)
        // Built binaries must find libtorch through their rpath alone.
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .expect("run vita")
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn stdout_json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "vita failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

/// A failed run: exit code 1 and a one-line message on stderr, returned.
fn one_line_error(out: &Output) -> String {
    assert_eq!(
        out.status.code(),
        Some(1),
        "stdout: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    let err = String::from_utf8(out.stderr.clone()).unwrap();
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(out.stdout.is_empty());
    err
}

#[test]
fn info_runs_without_ld_library_path() {
    let out = stdout_json(&vita(&["info", "--format", "json"]));
    assert_eq!(out["vita_version"], env!("CARGO_PKG_VERSION"));
    assert!(out["libtorch_lib"].as_str().unwrap().ends_with("lib"));
    assert!(out["cuda_available"].is_boolean());
}

#[test]
fn voc_per_trajectory_and_per_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let input = write(
        dir.path(),
        "values.json",
        r#"{"trajectories": [
            {"id": "a", "dataset": "tk_pnp", "values": [0.1, 0.2, 0.15, 0.9]},
            {"id": "b", "dataset": "tk_pnp", "values": [0.9, 0.5, 0.1]},
            {"id": "c", "values": [0.4, 0.4, 0.4]}
        ]}"#,
    );
    let out = stdout_json(&vita(&[
        "metrics",
        "voc",
        "--input",
        input.to_str().unwrap(),
        "--format",
        "json",
    ]));
    assert_eq!(out["command"], "metrics voc");
    let t = out["trajectories"].as_array().unwrap();
    assert_eq!(t.len(), 3);
    // ranks (1,3,2,4) against (1,2,3,4): 1 - 6·2/(4·15) = 0.8; Kendall (5-1)/6.
    assert!((t[0]["spearman"].as_f64().unwrap() - 0.8).abs() < 1e-12);
    assert!((t[0]["kendall"].as_f64().unwrap() - 4.0 / 6.0).abs() < 1e-12);
    assert_eq!(t[1]["spearman"], -1.0);
    assert_eq!(t[2]["dataset"], "default");
    assert_eq!(t[2]["constant"], true);
    assert_eq!(t[2]["spearman"], 0.0);
    let d = out["datasets"].as_array().unwrap();
    assert_eq!(d[0]["dataset"], "tk_pnp");
    assert_eq!(d[0]["trajectories"], 2);
    assert!((d[0]["spearman"].as_f64().unwrap() - (-0.1)).abs() < 1e-12);
    assert_eq!(d[1]["constant"], 1);

    let text = vita(&["metrics", "voc", "--input", input.to_str().unwrap()]);
    let text = String::from_utf8(text.stdout).unwrap();
    assert!(
        text.contains("tk_pnp") && text.contains("-0.1000") && text.contains("constant"),
        "{text}"
    );
}

#[test]
fn voc_bad_input_names_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "type.json",
            "{\"trajectories\": [\n {\"id\": \"a\", \"values\": [0.1, \"x\"]}]}",
            "type.json:2:",
            "trajectories[0].values[1]",
        ),
        (
            "nan.json",
            "{\"trajectories\": [\n {\"id\": \"a\", \"values\": [0.1, NaN]}]}",
            "nan.json:2:",
            "NaN and Infinity are not JSON",
        ),
        (
            "short.json",
            r#"{"trajectories": [{"id": "ep3", "values": [0.5]}]}"#,
            "short.json",
            "'ep3' has 1 frame(s)",
        ),
        (
            "dup.json",
            r#"{"trajectories": [{"id": "a", "values": [1, 2]}, {"id": "a", "values": [1, 2]}]}"#,
            "trajectories[1]",
            "appears twice",
        ),
        (
            "field.json",
            r#"{"trajectories": [{"id": "a", "valuez": [1, 2]}]}"#,
            "field.json:1:",
            "unknown field `valuez`",
        ),
        (
            "empty.json",
            r#"{"trajectories": []}"#,
            "empty.json",
            "is empty",
        ),
    ];
    for (name, text, where_, what) in cases {
        let path = write(dir.path(), name, text);
        let err = one_line_error(&vita(&[
            "metrics",
            "voc",
            "--input",
            path.to_str().unwrap(),
        ]));
        assert!(err.contains(where_) && err.contains(what), "{name}: {err}");
    }
    let err = one_line_error(&vita(&["metrics", "voc", "--input", "/no/such/file.json"]));
    assert!(err.contains("/no/such/file.json"), "{err}");
}

const SCORES: &str = "method,task,seed,score\n\
    vita,reach,0,0.9\nvita,reach,1,0.8\nvita,reach,2,0.85\n\
    vita,door,0,0.6\nvita,door,1,0.7\n\
    base,reach,0,0.5\nbase,reach,1,0.4\nbase,door,0,0.3\n";

#[test]
fn iqm_per_method_is_deterministic_per_seed() {
    let dir = tempfile::tempdir().unwrap();
    let input = write(dir.path(), "scores.csv", SCORES);
    let input = input.to_str().unwrap();
    let run = |seed: &str| {
        stdout_json(&vita(&[
            "metrics", "iqm", "--input", input, "--seed", seed, "--format", "json",
        ]))
    };
    let a = run("7");
    assert_eq!(a, run("7"));
    assert_eq!(a["config"]["reps"], 10_000);
    assert_eq!(a["config"]["seed"], 7);
    let m = a["methods"].as_array().unwrap();
    assert_eq!(
        (
            m[0]["method"].as_str(),
            m[0]["tasks"].as_u64(),
            m[0]["runs"].as_u64()
        ),
        (Some("vita"), Some(2), Some(5))
    );
    // IQM of {0.9, 0.8, 0.85, 0.6, 0.7}: drop one from each end -> mean(0.7, 0.8, 0.85).
    assert!((m[0]["iqm"].as_f64().unwrap() - 0.7833333333333333).abs() < 1e-12);
    // base has 3 runs: the plain mean.
    assert!((m[1]["iqm"].as_f64().unwrap() - 0.4).abs() < 1e-12);
    for row in m {
        assert!(
            row["ci_lower"].as_f64() <= row["iqm"].as_f64()
                && row["iqm"].as_f64() <= row["ci_upper"].as_f64()
        );
    }
}

/// `--versus base`: every other method's IQM minus base's, with an interval from both
/// resampled; base itself gets none; tasks that differ and an unknown method are errors.
#[test]
fn iqm_versus_a_baseline_gives_the_difference_with_its_interval() {
    let dir = tempfile::tempdir().unwrap();
    let input = write(dir.path(), "scores.csv", SCORES);
    let input = input.to_str().unwrap();
    let report = stdout_json(&vita(&[
        "metrics", "iqm", "--input", input, "--versus", "base", "--format", "json",
    ]));
    let m = report["methods"].as_array().unwrap();
    let d = &m[0]["versus"];
    assert_eq!(d["method"], "base");
    let want = m[0]["iqm"].as_f64().unwrap() - m[1]["iqm"].as_f64().unwrap();
    assert!(
        (d["difference"].as_f64().unwrap() - want).abs() < 1e-12,
        "{d}"
    );
    // Every vita run is above every base run: the interval lies above 0.
    assert!(d["ci_lower"].as_f64().unwrap() > 0.0, "{d}");
    assert!(d["ci_lower"].as_f64() <= d["difference"].as_f64());
    assert!(m[1].get("versus").is_none(), "base against itself");
    let text = String::from_utf8(
        vita(&[
            "metrics", "iqm", "--input", input, "--versus", "base", "--reps", "200",
        ])
        .stdout,
    )
    .unwrap();
    assert!(text.contains("minus base [CI]"), "{text}");

    let err = one_line_error(&vita(&[
        "metrics", "iqm", "--input", input, "--versus", "bc",
    ]));
    assert!(
        err.contains("--versus bc") && err.contains("vita, base"),
        "{err}"
    );
    let other = write(
        dir.path(),
        "other.csv",
        "method,task,seed,score\nvita,reach,0,0.9\nbase,door,0,0.3\n",
    );
    let err = one_line_error(&vita(&[
        "metrics",
        "iqm",
        "--input",
        other.to_str().unwrap(),
        "--versus",
        "base",
    ]));
    assert!(
        err.contains("task 'reach'") && err.contains("same tasks"),
        "{err}"
    );
}

#[test]
fn iqm_without_method_column_and_in_text() {
    let dir = tempfile::tempdir().unwrap();
    let input = write(
        dir.path(),
        "s.csv",
        "task,score,seed\nreach,0.5,0\nreach,0.7,1\n",
    );
    let out = vita(&[
        "metrics",
        "iqm",
        "--input",
        input.to_str().unwrap(),
        "--reps",
        "100",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("default") && text.contains("0.6000") && text.contains("95% CI"),
        "{text}"
    );
}

#[test]
fn iqm_bad_input_names_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "score.csv",
            "method,task,seed,score\nvita,reach,0,0.9\nvita,reach,1,abc\n",
            "score.csv:3:",
            "field `score`",
        ),
        (
            "cols.csv",
            "method,task,score\nvita,reach,0.9\n",
            "cols.csv:1:",
            "no column `seed`",
        ),
        (
            "dup.csv",
            "task,seed,score\nreach,0,0.9\nreach,0,0.8\n",
            "dup.csv:3:",
            "twice",
        ),
        ("empty.csv", "task,seed,score\n", "empty.csv", "no rows"),
        (
            "ragged.csv",
            "task,seed,score\nreach,0\n",
            "ragged.csv:2:",
            "field",
        ),
        (
            "nan.csv",
            "task,seed,score\nreach,0,NaN\n",
            "nan.csv:2:",
            "not a finite number",
        ),
    ];
    for (name, text, where_, what) in cases {
        let path = write(dir.path(), name, text);
        let err = one_line_error(&vita(&[
            "metrics",
            "iqm",
            "--input",
            path.to_str().unwrap(),
        ]));
        assert!(err.contains(where_) && err.contains(what), "{name}: {err}");
    }
    let path = write(dir.path(), "ok.csv", SCORES);
    let err = one_line_error(&vita(&[
        "metrics",
        "iqm",
        "--input",
        path.to_str().unwrap(),
        "--confidence",
        "1.5",
    ]));
    assert!(err.contains("--confidence"), "{err}");
}

#[test]
fn usage_errors_exit_one() {
    let out = vita(&["metrics", "voc"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--input"));
    assert!(vita(&["--version"]).status.success());
}
