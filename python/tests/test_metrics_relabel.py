"""`vita.metrics` and `vita.relabel` against `vita metrics` / `vita relabel` and SciPy."""

import csv
import json

import numpy as np
import pytest

from conftest import ENCODER, read_png, run_vita


def test_voc_is_the_spearman_correlation_with_time(vita_module):
    from scipy.stats import kendalltau, pearsonr, spearmanr

    rng = np.random.default_rng(0)
    values = rng.random(17) + np.linspace(0, 1, 17)
    t = np.arange(17)
    m = vita_module.metrics
    assert m.voc(values) == pytest.approx(spearmanr(values, t).statistic, abs=1e-12)
    assert m.voc(values, variant="pearson") == pytest.approx(pearsonr(values, t).statistic, abs=1e-12)
    assert m.voc(values, variant="kendall") == pytest.approx(kendalltau(values, t).statistic, abs=1e-12)
    assert m.voc(np.ones(5)) == 0.0
    with pytest.raises(ValueError, match="values"):
        m.voc([0.5])
    with pytest.raises(ValueError, match="variant"):
        m.voc(values, variant="cosine")


def test_binvoc_compares_the_dataset_means(vita_module):
    m = vita_module.metrics
    assert m.binvoc(0.8, 0.3) == 1.0 and m.binvoc(0.3, 0.8) == 0.0 and m.binvoc(0.5, 0.5) == 0.0
    assert m.binvoc(np.array([0.9, 0.1]), [0.4, 0.4]) == 1.0  # 0.5 > 0.4
    with pytest.raises(ValueError, match="expert"):
        m.binvoc([], 0.1)


def test_iqm_and_its_interval_equal_vita_metrics_iqm(vita_module, tmp_path):
    from scipy.stats import trim_mean

    rng = np.random.default_rng(1)
    scores = rng.normal(size=(3, 5))  # 3 tasks x 5 seeds
    path = tmp_path / "scores.csv"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["task", "seed", "score"])
        for task in range(3):
            for seed in range(5):
                w.writerow([f"task{task}", seed, repr(float(scores[task, seed]))])
    cli = json.loads(run_vita("metrics", "iqm", "--input", path, "--reps", 2000, "--seed", 7,
                              "--format", "json"))
    row = cli["methods"][0]
    estimate, lower, upper = vita_module.metrics.iqm(scores, reps=2000, seed=7)
    assert estimate == pytest.approx(trim_mean(scores.reshape(-1), 0.25), abs=1e-12)
    assert (estimate, lower, upper) == (row["iqm"], row["ci_lower"], row["ci_upper"])
    assert lower <= estimate <= upper
    # A list of per-task arrays is the same strata.
    assert vita_module.metrics.iqm(list(scores), reps=2000, seed=7) == (estimate, lower, upper)
    with pytest.raises(ValueError, match="confidence"):
        vita_module.metrics.iqm(scores, confidence=1.5)


def offline_dataset(world):
    """Three episodes of the world's test frames in the D4RL layout, the last unfinished."""
    test = [e for e in world.entries if e.get("split") == "test"][:3]
    frames, terminals, timeouts, tasks = [], [], [], []
    for k, entry in enumerate(test):
        import vita

        files = vita.frame_files(world.dir / "world" / entry["frames"])
        frames += [read_png(f) for f in files]
        ends = [False] * len(files)
        if k == 0:
            ends[-1] = True
        terminals += ends
        timeouts += [k == 1 and i == len(files) - 1 for i in range(len(files))]
        tasks += [entry["task"]] * len(files)
    n = len(frames)
    rng = np.random.default_rng(2)
    return {
        "observations": rng.normal(size=(n, 4)).astype(np.float32),
        "actions": rng.normal(size=(n, 2)).astype(np.float32),
        "rewards": rng.random(n).astype(np.float32),
        "terminals": np.array(terminals),
        "timeouts": np.array(timeouts),
        "frames": np.stack(frames),
        "tasks": np.array(tasks),
    }


@pytest.mark.parametrize("reward", ["value", "delta"])
def test_relabel_in_memory_equals_vita_relabel(world, method, vita_module, tmp_path, reward):
    data = offline_dataset(world)
    path = tmp_path / "data.npz"
    np.savez(path, **data)
    out = tmp_path / "relabelled.npz"
    run_vita("relabel", "--checkpoint", world.checkpoint, "--encoder", ENCODER, "--input", path,
             "--out", out, "--reward", reward)
    want = np.load(out)
    got = vita_module.relabel(data, method, reward=reward)
    for key in ("rewards", "values", "rewards_env", "observations", "actions", "terminals"):
        assert got[key].dtype == want[key].dtype, key
        assert np.array_equal(got[key], want[key]), key
    record = vita_module.provenance(got)
    assert record["kind"] == "vita-relabel" and record["reward"] == reward
    assert record["episodes"] == 3 and record["steps"] == len(data["rewards"])
    assert vita_module.provenance(want)["settings"]["method"] == record["settings"]["method"]
    assert "rewards_env" not in data  # the input is left as it was
    # The same from embeddings and one task for all.
    embeds = vita_module.Encoder.load(ENCODER).encode_images(data["frames"])
    task = data["tasks"][0]
    a = vita_module.relabel(data, method, task=str(task), reward=reward)
    b = vita_module.relabel({**data, "embeds": embeds}, method, task=str(task), reward=reward,
                            embeddings_key="embeds")
    assert np.abs(a["values"] - b["values"]).max() <= 1e-5


def test_relabel_refuses_what_vita_relabel_refuses(world, method, vita_module):
    data = offline_dataset(world)
    with pytest.raises(ValueError, match="terminals"):
        vita_module.relabel({k: v for k, v in data.items() if k not in ("terminals", "timeouts")},
                            method)
    blank = dict(data, tasks=np.array([""] * len(data["tasks"])))
    with pytest.raises(ValueError, match="has no task"):
        vita_module.relabel(blank, method)
    with pytest.raises(ValueError, match="reward"):
        vita_module.relabel(data, method, reward="bonus")
    with pytest.raises(ValueError, match="frames for"):
        vita_module.relabel(dict(data, frames=data["frames"][:-1]), method)
