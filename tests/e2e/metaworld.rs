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
    let out = Command::new(common::python())
        .args(["-c", probe])
        .output()
        .ok()?;
    if out.status.success() {
        return None;
    }
    let err = String::from_utf8_lossy(&out.stderr);
    let last = err
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("");
    Some(last.to_string())
}

#[test]
fn the_mt10_experiment_runs_end_to_end_at_its_tiny_size() {
    if let Some(why) = missing() {
        eprintln!("SKIPPED the MT10 experiment: Meta-World, d3rlpy or MuJoCo's EGL rendering is not available ({why}); scripts/bootstrap.sh --metaworld installs the Python side");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mt10");
    let run = || {
        let r = Command::new(common::python())
            .arg(common::root().join("scripts/metaworld/run.py"))
            .args(["--out", s(&out), "--size", "tiny", "--threads", "2"])
            .args(["--encoder", s(&shared().encoder)])
            .args(["--vita", s(&common::vita_exe())])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&r.stderr).into_owned();
        assert!(r.status.success(), "{err}");
        err
    };
    run();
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
    let again = run();
    assert!(
        !again.contains("relabelling") && !again.contains("training "),
        "{again}"
    );
    let after = std::fs::metadata(out.join("relabelled/vita.npz"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after);
}
