"""The examples of examples/python at a tiny size, and `vita.lerobot` on LeRobot datasets of
both layouts (made by scripts/lerobot/make_dataset.py, as the Rust tests make them)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ENCODER, ROOT, csv_values, run_vita
from test_metrics_relabel import offline_dataset

EXAMPLES = ROOT / "examples" / "python"


def run_example(name, *args, cwd=None):
    out = subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)],
                         capture_output=True, text=True, cwd=cwd)
    assert out.returncode == 0, f"{name} failed:\n{out.stderr}"
    return out.stdout


def test_score_folder_prints_what_vita_score_prints(world):
    task = world.expert["task"]
    out = run_example("score_folder.py", "--checkpoint", world.checkpoint, "--encoder", ENCODER,
                      "--frames", world.frames_dir, "--task", task)
    lines = out.splitlines()
    assert lines[-1].startswith("# VOC ")
    got = csv_values("\n".join(lines[:-1]))
    want = csv_values(run_vita("score", "--checkpoint", world.checkpoint, "--frames",
                               world.frames_dir, "--task", task, "--encoder", ENCODER,
                               "--format", "csv"))
    assert np.abs(got - want).max() <= 1e-5


def test_the_gym_wrapper_rewards_are_the_episode_values(world, method):
    out = run_example("gym_reward.py", "--checkpoint", world.checkpoint, "--encoder", ENCODER,
                      "--steps", 6, "--reward", "delta")
    steps = [json.loads(line) for line in out.splitlines()]
    assert steps[0]["t"] == 0 and len(steps) >= 3
    for before, after in zip(steps, steps[1:]):
        assert after["reward"] == pytest.approx(after["value"] - before["value"], abs=1e-12)
        assert 0.0 < after["value"] < 1.0
    # The same values as one episode scored at once on the frames the environment rendered.
    sys.path.insert(0, str(ROOT / "scripts" / "serve"))
    from gym_vita_reward import SlidingBlock

    env = SlidingBlock()
    env.reset(seed=0)
    frames = [env.render()]
    for _ in steps[1:]:
        env.step(1)
        frames.append(env.render())
    values = method.score(np.stack(frames), task="slide the red block into the blue bowl", batch=1)
    assert np.abs(values - np.array([s["value"] for s in steps])).max() <= 1e-5


def test_d3rlpy_relabel_builds_the_mdp_dataset(world, tmp_path):
    data = offline_dataset(world)
    path = tmp_path / "data.npz"
    np.savez(path, **data)
    out = run_example("d3rlpy_relabel.py", "--input", path, "--checkpoint", world.checkpoint,
                      "--encoder", ENCODER, "--reward", "delta", "--iql-steps", 2, cwd=tmp_path)
    assert not (tmp_path / "d3rlpy_logs").exists()
    # d3rlpy logs to stdout too: the example's lines are the JSON ones.
    lines = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    summary = lines[0]
    assert summary["episodes"] == 3 and summary["steps"] == len(data["rewards"])
    assert summary["vita_relabel"] == "vita-relabel"
    assert lines[-1] == {"iql_steps": 2}


def make_lerobot(tmp_path, version, *extra):
    out = tmp_path / f"lerobot-{version}"
    subprocess.run([sys.executable, str(ROOT / "scripts" / "lerobot" / "make_dataset.py"),
                    "--out", out, "--version", version, "--lengths", "5,1,4", "--size", "32x32",
                    "--codec", "libx264", *extra], check=True, capture_output=True)
    return out


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_lerobot_rewards_and_their_statistics_go_into_a_copy(world, tmp_path, version):
    import pyarrow.parquet as pq

    dataset = make_lerobot(tmp_path, version, "--episodes-per-file", "2")
    store = tmp_path / "store"
    run_vita("encode", "--encoder", ENCODER, "--lerobot", dataset, "--camera", "top", "--out", store)
    rewards = tmp_path / "rewards.parquet"
    run_vita("relabel", "--format", "lerobot", "--checkpoint", world.checkpoint, "--store", store,
             "--reward", "delta", "--out", rewards)
    out = run_example("lerobot_progress.py", "--dataset", dataset, "--rewards", rewards,
                      "--out", tmp_path / "copy")
    copy = tmp_path / "copy"
    assert json.loads(out)["column"] == "next.reward"
    table = pq.read_table(rewards).to_pandas()
    got = []
    for path in sorted(copy.glob("data/*/*.parquet")):
        got.append(pq.read_table(path).to_pandas()[["episode_index", "frame_index", "next.reward"]])
    import pandas as pd

    got = pd.concat(got).merge(table, on=["episode_index", "frame_index"])
    assert len(got) == len(table) == 10
    assert np.array_equal(got["next.reward"].to_numpy(np.float32), got["reward"].to_numpy(np.float32))
    stats = json.loads((copy / "meta" / "stats.json").read_text())["next.reward"]
    r = table["reward"].to_numpy(np.float64)
    assert stats["count"] == [10] and stats["min"] == [float(r.astype(np.float32).min())]
    assert stats["mean"][0] == pytest.approx(r.astype(np.float32).mean(), abs=1e-7)
    info = json.loads((copy / "meta" / "info.json").read_text())
    assert info["features"]["next.reward"]["dtype"] == "float32"
    if version == "v2.1":
        lines = [json.loads(l) for l in (copy / "meta" / "episodes_stats.jsonl").read_text().splitlines()]
        counts = {l["episode_index"]: l["stats"]["next.reward"]["count"] for l in lines}
    else:
        episodes = pd.concat(pq.read_table(p).to_pandas() for p in sorted(copy.glob("meta/episodes/*/*.parquet")))
        counts = dict(zip(episodes.episode_index, (list(c) for c in episodes["stats/next.reward/count"])))
    assert counts == {0: [5], 1: [1], 2: [4]}
    # The source dataset is untouched, the copy is still a dataset vita reads.
    assert "next.reward" not in json.loads((dataset / "meta" / "info.json").read_text())["features"]
    run_vita("encode", "--encoder", ENCODER, "--lerobot", copy, "--camera", "top",
             "--out", tmp_path / "store-copy")
    import vita.lerobot

    with pytest.raises(ValueError, match="already exists"):
        vita.lerobot.write_rewards(dataset, rewards, copy)
    with pytest.raises(ValueError, match="no column 'progress'"):
        vita.lerobot.write_rewards(dataset, rewards, tmp_path / "copy2", source="progress")
    with pytest.raises(FileNotFoundError, match="no such rewards table.*vita relabel"):
        vita.lerobot.write_rewards(dataset, tmp_path / "missing.parquet", tmp_path / "copy3")
    assert not (tmp_path / "copy3").exists()


def test_the_readme_example_runs(world, tmp_path):
    readme = (ROOT / "README.md").read_text()
    code = readme[readme.index("<!-- python-example -->"):]
    code = code[code.index("```python\n") + 10:]
    code = code[:code.index("```")]
    assert '"runs/vita"' in code and '"encoders/vita-synth-clip"' in code
    code = code.replace('"runs/vita"', repr(str(world.checkpoint))).replace(
        '"encoders/vita-synth-clip"', repr(str(ENCODER)))
    prelude = f"""
import numpy as np, vita
from test_metrics_relabel import offline_dataset
from types import SimpleNamespace
import json, pathlib
world = SimpleNamespace(dir=pathlib.Path({str(world.dir)!r}), entries={world.entries!r})
dataset = offline_dataset(world)
frames = dataset["frames"][:6]
frame = frames[0]
enc = vita.Encoder.load({str(ENCODER)!r})
image, text = enc.encode_images(frames), enc.encode_text("put the red block in the bowl")
scores_per_task = np.random.default_rng(0).normal(size=(3, 4))
"""
    out = subprocess.run([sys.executable, "-c", prelude + code], capture_output=True, text=True,
                         cwd=ROOT / "python" / "tests")
    assert out.returncode == 0, out.stderr
