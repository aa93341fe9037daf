//! The MT10 offline-RL experiment (`scripts/metaworld/run.py`) end to end at its tiny size:
//! two training tasks, one MT10 task with two episodes, every reward source, a few hundred
//! IQL steps. Needs `scripts/bootstrap.sh --metaworld` (the test command installs it) and
//! MuJoCo rendering through EGL; without them it says so and checks nothing.

use std::process::Command;

use vita::crates::store::npz::NpzReader;
use vita_tests as common;
use vita_tests::s;

use crate::eval::shared;

/// Why the experiment cannot run here, if it cannot.
fn missing() -> Option<String> {
    let probe = r#"
import os
os.environ.setdefault("MUJOCO_GL", "egl")
import warnings; warnings.filterwarnings("ignore")
import d3rlpy, metaworld, gymnasium as gym
env = gym.make("Meta-World/MT1", env_name="reach-v3", render_mode="rgb_array", camera_name="corner", width=32, height=32)
env.reset(seed=0)
assert env.render().shape == (32, 32, 3)
env.close()
"#;
    common::python_probe(probe).err()
}

/// Whether `what` cannot run here (then it says why: the test checks nothing).
fn cannot_run(what: &str) -> bool {
    let Some(why) = missing() else {
        return false;
    };
    eprintln!("SKIPPED {what}: Meta-World, d3rlpy or MuJoCo's EGL rendering is not available ({why}); scripts/bootstrap.sh --metaworld installs the Python side");
    true
}

/// Runs `scripts/metaworld/<script> --out out --size tiny --threads 2 --vita … extra`,
/// asserts that it succeeded and returns what it wrote to stderr.
fn tiny(script: &str, out: &std::path::Path, extra: &[&str]) -> String {
    let r = Command::new(common::python())
        .arg(common::root().join("scripts/metaworld").join(script))
        .args(["--out", s(out), "--size", "tiny", "--threads", "2"])
        .args(["--vita", s(&common::vita_exe())])
        .args(extra)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&r.stderr).into_owned();
    assert!(r.status.success(), "{script}: {err}");
    err
}

#[test]
fn the_mt10_experiment_runs_end_to_end_at_its_tiny_size() {
    if cannot_run("the MT10 experiment") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mt10");
    let run = |extra: &[&str]| {
        let encoder = ["--encoder", s(&shared().encoder)];
        tiny("run.py", &out, &[extra, &encoder].concat())
    };
    run(&[]);
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let sources = ["vita", "vlm-cl", "vlm-rm", "clip-ft", "clip-gru", "meta-wl"];
    for key in ["iqm_success", "iqm_return"] {
        let methods: Vec<&str> = results[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["method"].as_str().unwrap())
            .collect();
        let mut want = sources.to_vec();
        want.sort();
        let mut got = methods.clone();
        got.sort();
        assert_eq!(got, want, "{key}");
    }
    assert_eq!(results["mt10_tasks"], serde_json::json!(["reach-v3"]));
    // How each source's signal orders the frames, beside its policies' scores.
    for source in sources {
        let voc = results["value_voc"][source].as_f64();
        assert!(
            voc.is_some_and(|v| (-1.0..=1.0).contains(&v)),
            "{source}: {voc:?}"
        );
    }
    // Each relabelled dataset keeps the simulator's reward and replaces the rewards.
    let data = out.join("mt10/data.npz");
    let env_rewards = NpzReader::open(&data).unwrap().read("rewards").unwrap();
    for source in &sources[..5] {
        let path = out.join(format!("relabelled/{source}.npz"));
        let mut npz = NpzReader::open(&path).unwrap();
        assert_eq!(npz.read("rewards_env").unwrap(), env_rewards, "{source}");
        assert_ne!(npz.read("rewards").unwrap(), env_rewards, "{source}");
        let episodes = npz.read("episode_ids").unwrap().to_strings().unwrap();
        assert_eq!(episodes.len(), env_rewards.rows());
        // The policies need no frames: they stay in mt10/data.npz only.
        assert!(!npz.contains("frames"), "{source}");
    }
    assert!(NpzReader::open(&data).unwrap().contains("frames"));
    let timings: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timings.json")).unwrap()).unwrap();
    for step in [
        "render train",
        "encode train",
        "train vita",
        "render mt10",
        "relabel vita",
    ] {
        assert!(
            timings[step].as_f64().is_some_and(|t| t >= 0.0),
            "{step}: {timings}"
        );
    }
    // One policy per source and seed, evaluated on the task; success rates are rates.
    for source in sources {
        let path = out.join(format!("rl/{source}/seed0.json"));
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let success = r["per_task"]["reach-v3"]["success"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&success), "{source}: {success}");
        assert_eq!(r["iql"]["expectile"], 0.7);
    }
    let table = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(table.contains("| meta-wl |"), "{table}");
    let png = std::fs::read(out.join("results.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // A rerun reuses every step: nothing is rendered, encoded, trained or relabelled again.
    let before = std::fs::metadata(out.join("relabelled/vita.npz"))
        .unwrap()
        .modified()
        .unwrap();
    let again = run(&[]);
    assert!(
        !again.contains("relabelling") && !again.contains("training ") && !again.contains("IQL"),
        "{again}"
    );
    let after = std::fs::metadata(out.join("relabelled/vita.npz"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after);
    // The scale control: the simulator's reward / 10, beside the data as collected; only its
    // policy is new.
    let control = run(&["--sources", "meta-wl,meta-wl-scaled"]);
    assert!(control.contains("IQL meta-wl-scaled seed 0"), "{control}");
    assert!(!control.contains("IQL meta-wl seed 0"), "{control}");
    let scaled = NpzReader::open(&out.join("relabelled/meta-wl-scaled.npz"))
        .unwrap()
        .read("rewards")
        .unwrap()
        .to_f64()
        .unwrap();
    let env = env_rewards.to_f64().unwrap();
    for (a, b) in scaled.iter().zip(&env) {
        assert!((a - b / 10.0).abs() < 1e-5, "{a} vs {b} / 10");
    }
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(
        results["sources"],
        serde_json::json!(["meta-wl", "meta-wl-scaled"])
    );
    // Mixed data (Table 2b where the reward matters): half the episodes expert, the rest
    // failing, in a folder of their own; behaviour cloning beside the rewards.
    let mixed = run(&[
        "--expert-share",
        "0.5",
        "--mix-episodes",
        "4",
        "--sources",
        "vita,meta-wl,bc",
    ]);
    assert!(mixed.contains("IQL bc seed 0"), "{mixed}");
    assert!(!mixed.contains("training "), "{mixed}");
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results-mix0.5x4.json")).unwrap())
            .unwrap();
    let kinds: Vec<&str> = results["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["kind"].as_str().unwrap())
        .collect();
    assert_eq!(kinds, ["expert", "expert", "random", "stop-halfway"]);
    let bc: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("rl-mix0.5x4/bc/seed0.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(bc["algo"], "bc");
    assert!(bc["iql"].is_null());
    // BC has no signal of its own: no VOC for it.
    assert!(results["value_voc"].get("bc").is_none(), "{results}");
    let table = std::fs::read_to_string(out.join("results-mix0.5x4.md")).unwrap();
    assert!(table.contains("| bc |"), "{table}");
    // The mix's manifest marks the failing episodes non-expert.
    let manifest = std::fs::read_to_string(out.join("mt10-mix0.5x4/manifest.jsonl")).unwrap();
    let experts: Vec<bool> = manifest
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["expert"] == true)
        .collect();
    assert_eq!(experts, [true, true, false, false]);
    // Another number of IQL updates keeps its own policies and results, on the same data.
    let longer = run(&[
        "--expert-share",
        "0.5",
        "--mix-episodes",
        "4",
        "--sources",
        "bc",
        "--iql-steps",
        "20",
    ]);
    assert!(longer.contains("IQL bc seed 0"), "{longer}");
    assert!(
        !longer.contains("mt10-mix0.5x4: "),
        "the data is reused: {longer}"
    );
    let results: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("results-mix0.5x4-iql20.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(results["config"]["iql_steps"], 20);
    let bc: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("rl-mix0.5x4-iql20/bc/seed0.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(bc["iql_steps"], 20);
}

/// The lines of a JSONL file.
fn jsonl(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn the_mt10_evidence_run_at_its_tiny_size() {
    if cannot_run("the MT10 evidence run") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("evidence");
    let run = || tiny("evidence.py", &out, &["--encoder", s(&shared().encoder)]);
    run();
    let mt10_tasks = ["reach-v3", "push-v3"];
    let instructions = [
        "reach the goal with the gripper",
        "push the puck to the goal",
    ];
    // The episodes: per MT10 task one expert and one of each failing behaviour, on the
    // expert's layout and as long as its episode; the simulator's success decides the dataset.
    let episodes = jsonl(&out.join("mt10/episodes.jsonl"));
    let kinds = ["random", "stop-halfway", "turn-away", "noise-pauses"];
    for task in mt10_tasks {
        let of: Vec<_> = episodes
            .iter()
            .filter(|e| e["metaworld_task"] == task)
            .collect();
        assert_eq!(of.len(), 1 + kinds.len(), "{task}");
        let expert = of.iter().find(|e| e["kind"] == "expert").unwrap();
        assert_eq!(expert["dataset"], "mt10_expert");
        for kind in kinds {
            let e = of.iter().find(|e| e["kind"] == kind).unwrap();
            assert_eq!(e["frames"], expert["frames"], "{task} {kind}");
            assert_eq!(e["reset_seed"], expert["reset_seed"], "{task} {kind}");
            let dataset = match e["success"].as_bool().unwrap() {
                true => "mt10_failing_succeeded",
                false => "mt10_failing",
            };
            assert_eq!(e["dataset"], dataset, "{task} {kind}");
            assert_eq!(e["split"], "test");
        }
    }
    // No MT10 task, instruction or layout in the value models' training data: not in the
    // training manifest, nor in the store every checkpoint was trained on.
    let train_lines = jsonl(&out.join("train/manifest.jsonl"));
    let train_store = out.join("train/store");
    let stored = jsonl(&train_store.join("manifest.jsonl"));
    assert_eq!(stored.len(), train_lines.len());
    for line in train_lines.iter().chain(&stored) {
        let id = line["id"].as_str().unwrap();
        assert!(
            !mt10_tasks.iter().any(|t| id.starts_with(t)),
            "{id} is MT10 data"
        );
        let text = line["task"].as_str().unwrap();
        assert!(
            !instructions.contains(&text) && !text.is_empty(),
            "{id}: {text}"
        );
    }
    for e in jsonl(&out.join("train/episodes.jsonl")) {
        assert!(e["reset_seed"].as_u64().unwrap() % 100_000 < 10_000, "{e}");
    }
    let labels = [
        "vita",
        "vita-s1",
        "vita-mixed",
        "vita-paper",
        "clip-ft",
        "clip-ft-s1",
        "clip-gru",
    ];
    for label in labels {
        let config: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("checkpoints").join(label).join("config.json"))
                .unwrap(),
        )
        .unwrap();
        let text = config.to_string();
        let store = std::fs::canonicalize(&train_store).unwrap();
        assert!(text.contains(s(&store)), "{label}: {text}");
        assert!(!text.contains("mt10/store"), "{label} saw MT10: {text}");
    }
    // The evaluation: every method in the VOC table and the probes, BinVOC of the experts
    // against the failures, the TTT variants, a filmstrip per task and the report.
    let voc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval/voc.json")).unwrap()).unwrap();
    let text = voc.to_string();
    for label in labels.iter().chain(&["vlm-cl", "vlm-rm", "clock"]) {
        assert!(text.contains(&format!("\"{label}\"")), "{label}: {text}");
    }
    for table in [
        "binvoc",
        "ablation",
        "ablation_tuned",
        "probes",
        "probes_order",
    ] {
        assert!(out.join(format!("eval/{table}.json")).is_file(), "{table}");
    }
    for task in mt10_tasks {
        let png = std::fs::read(out.join(format!("filmstrips/{task}.png"))).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for want in [
        "# VITA zero-shot on Meta-World MT10 (tiny)",
        "## The MT10 episodes",
        "| reach-v3 |",
        "## Time-order probes and the frozen head",
        "| vita-paper |",
        "BinVOC",
        "filmstrips/push-v3.png",
    ] {
        assert!(report.contains(want), "{want}: {report}");
    }
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(results["seed"], 0);
    assert!(results["vita_version"].as_str().is_some());
    assert_eq!(results["methods"]["vita-paper"]["lr"], 1e-4);
    // A rerun reuses every step.
    let again = run();
    assert!(
        !again.contains("training ")
            && !again.contains("vita eval")
            && !again.contains(" succeeded"),
        "{again}"
    );
    // Offline RL on mixed data with these very value models (`run.py --value-models`):
    // nothing is trained again, MT10 is rendered at the evidence run's image size.
    let rl = dir.path().join("rl");
    let err = tiny(
        "run.py",
        &rl,
        &[
            "--value-models",
            s(&out),
            "--expert-share",
            "0.5",
            "--mix-episodes",
            "2",
            "--sources",
            "vita,bc",
        ],
    );
    assert!(!err.contains("training "), "{err}");
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rl.join("results-mix0.5x2.json")).unwrap())
            .unwrap();
    assert_eq!(results["value_models"], s(&out));
    assert_eq!(results["config"]["image"], 64);
    let relabelled = NpzReader::open(&rl.join("relabelled-mix0.5x2/vita.npz"))
        .unwrap()
        .read("values")
        .unwrap();
    assert!(relabelled.rows() > 0);
    assert!(rl.join("rl-mix0.5x2/bc/seed0.json").is_file());
}

#[test]
fn the_evidence_run_refuses_mt10_data_in_training() {
    let dir = tempfile::tempdir().unwrap();
    let check = |line: &str| {
        let manifest = dir.path().join("manifest.jsonl");
        std::fs::write(&manifest, format!("{line}\n")).unwrap();
        let code = format!(
            "import sys; sys.path.insert(0, {:?}); import evidence; evidence.no_mt10_in({:?})",
            s(&common::root().join("scripts/metaworld")),
            s(&manifest)
        );
        Command::new(common::python())
            .args(["-c", &code])
            .output()
            .unwrap()
    };
    let fine = check(r#"{"id": "assembly-v3-train0", "task": "put the ring on the peg"}"#);
    assert!(
        fine.status.success(),
        "{}",
        String::from_utf8_lossy(&fine.stderr)
    );
    for bad in [
        r#"{"id": "reach-v3-train0", "task": "reach over the wall"}"#,
        r#"{"id": "assembly-v3-train0", "task": "open the drawer"}"#,
        r#"{"id": "assembly-v3-train0", "task": "put the ring on the peg", "reset_seed": 10003}"#,
    ] {
        let r = check(bad);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{bad}: {err}");
        assert!(
            err.contains("is MT10 data") && err.contains("line 1"),
            "{bad}: {err}"
        );
    }
}

#[test]
fn a_caption_corpus_of_the_forty_tasks_trains_the_in_house_clip() {
    if cannot_run("the Meta-World caption corpus") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let corpus = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let r = Command::new(common::python())
            .arg(common::root().join("scripts/metaworld/corpus.py"))
            .args(["--out", s(&out), "--episodes", "6", "--tasks", "2"])
            .args(["--every", "10", "--horizon", "60", "--image", "64"])
            .args(["--threads", "2"])
            .args(extra)
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        out
    };
    let train = corpus("train", &["--seed", "0"]);
    let heldout = corpus("heldout", &["--seed", "1"]);
    let mt10 = corpus("mt10", &["--seed", "2", "--mt10"]);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(train.join("corpus.json")).unwrap()).unwrap();
    assert_eq!(meta["kind"], "vita-metaworld-corpus");
    assert_eq!(meta["mt10"], false);
    let records = jsonl(&train.join("captions.jsonl"));
    // 2 tasks x 6 episodes x 6 kept frames, every behaviour once per task.
    assert_eq!(records.len(), 2 * 6 * 6);
    let mt10_instructions: Vec<String> = jsonl(&mt10.join("captions.jsonl"))
        .iter()
        .map(|r| r["tasks"][0]["text"].as_str().unwrap().to_string())
        .collect();
    assert!(mt10_instructions.contains(&"reach the goal with the gripper".to_string()));
    for r in &records {
        let task = r["metaworld_task"].as_str().unwrap();
        assert!(
            ["assembly-v3", "basketball-v3"].contains(&task),
            "{task} is not one of the first two tasks outside MT10"
        );
        assert!(r["reset_seed"].as_u64().unwrap() < 10_000);
        let text = r["tasks"][0]["text"].as_str().unwrap();
        assert!(!mt10_instructions.contains(&text.to_string()), "{text}");
        // State facts only: never a time, a step or a number.
        let captions: Vec<&str> = r["captions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap())
            .collect();
        assert_eq!(
            *captions.last().unwrap(),
            captions[..captions.len() - 1].join(", ")
        );
        for c in &captions {
            assert!(
                !c.chars().any(|ch| ch.is_ascii_digit())
                    && !["step", "time", "progress", "%"]
                        .iter()
                        .any(|w| c.contains(w)),
                "{c}"
            );
        }
        assert!(train.join(r["image"].as_str().unwrap()).is_file());
    }
    // A few steps of the in-house CLIP on it, checked on the held-out corpus.
    let enc = dir.path().join("encoder");
    let r = Command::new(common::python())
        .arg(common::root().join("scripts/pretrain_clip.py"))
        .args(["--preset", "tiny", "--steps", "3", "--batch", "16"])
        .args([
            "--threads",
            "2",
            "--corpus",
            s(&train),
            "--heldout",
            s(&heldout),
        ])
        .args(["--out", s(&enc)])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(enc.join("pretrain.json")).unwrap()).unwrap();
    assert_eq!(report["corpus"]["kind"], "vita-metaworld-corpus");
    assert!(enc.join("encoder.json").is_file());
}
