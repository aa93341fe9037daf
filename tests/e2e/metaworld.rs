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

#[test]
fn the_mt10_experiment_runs_end_to_end_at_its_tiny_size() {
    if let Some(why) = missing() {
        eprintln!("SKIPPED the MT10 experiment: Meta-World, d3rlpy or MuJoCo's EGL rendering is not available ({why}); scripts/bootstrap.sh --metaworld installs the Python side");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mt10");
    let run = |extra: &[&str]| {
        let r = Command::new(common::python())
            .arg(common::root().join("scripts/metaworld/run.py"))
            .args(["--out", s(&out), "--size", "tiny", "--threads", "2"])
            .args(extra)
            .args(["--encoder", s(&shared().encoder)])
            .args(["--vita", s(&common::vita_exe())])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&r.stderr).into_owned();
        assert!(r.status.success(), "{err}");
        err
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
}
