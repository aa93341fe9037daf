"""VITA's values and rewards in a LeRobot dataset (v2.1 or v3.0), with their statistics.

    vita encode --lerobot DATASET --camera top --encoder E --out stores/ds
    vita relabel --format lerobot --checkpoint runs/vita --store stores/ds --reward delta \\
        --out rewards.parquet

    import vita.lerobot
    vita.lerobot.write_rewards(DATASET, "rewards.parquet", "DATASET_vita")

``write_rewards`` copies the dataset and adds the column (``next.reward`` by default, float32,
shape [1]) to every data table, declares it in ``meta/info.json``, and writes its statistics
where LeRobot keeps them: ``meta/stats.json`` (the whole dataset) and the per-episode
statistics (v3.0: ``stats/<column>/*`` columns of ``meta/episodes/*.parquet``; v2.1:
``meta/episodes_stats.jsonl``), so a tool that normalizes rewards finds them. The table is
``vita relabel --format lerobot``'s (column ``reward``) or ``vita score --format lerobot``'s
(``value``, ``delta``): ``source`` picks the column, e.g. ``write_rewards(..., column="progress",
source="value")`` for per-frame progress. The dataset itself is never modified; the copy is
written to a temporary folder beside ``out`` and renamed when complete.

Needs pyarrow, pandas and numpy (not lerobot). ``dataset`` may be a ``LeRobotDataset`` (its
``root``) or the dataset's folder.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["write_rewards", "read_rewards"]

_STATS = ("min", "max", "mean", "std", "count")


def _root(dataset) -> Path:
    # A LeRobotDataset knows its folder as `root` (a Path's own `root` is "/": not that).
    root = Path(dataset if isinstance(dataset, (str, os.PathLike)) else dataset.root)
    if not (root / "meta" / "info.json").is_file():
        raise ValueError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    return root


def read_rewards(table, source="reward"):
    """The table's ``episode_index``, ``frame_index`` and ``source`` columns as a DataFrame
    (``table``: a Parquet file written by vita, or a DataFrame with those columns)."""
    import pandas as pd
    import pyarrow.parquet as pq

    if isinstance(table, (str, os.PathLike)):
        path = Path(table)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such rewards table; write it with `vita relabel "
                                    "--format lerobot` (or `vita score --format lerobot`) --out FILE")
        frame = pq.read_table(path).to_pandas()
        what = str(path)
    else:
        frame = pd.DataFrame(table)
        what = "the rewards table"
    missing = [c for c in ("episode_index", "frame_index", source) if c not in frame.columns]
    if missing:
        raise ValueError(f"{what}: no column {missing[0]!r} (it has {', '.join(frame.columns)}); "
                         "give the table of `vita relabel --format lerobot` (reward) or "
                         "`vita score --format lerobot` (value, delta) and the column as source=")
    return frame[["episode_index", "frame_index", source]]


def _stats(x, extra_quantiles=()):
    """LeRobot's statistics of a scalar feature: each a list of shape [1] (count too)."""
    x = np.asarray(x, dtype=np.float64)
    out = {"min": [float(x.min())], "max": [float(x.max())], "mean": [float(x.mean())],
           "std": [float(x.std())], "count": [int(x.size)]}
    for q in extra_quantiles:  # q01, q50, ... where the dataset's own statistics have them
        out[q] = [float(np.quantile(x, int(q[1:]) / 100))]
    return out


def _quantile_keys(stats):
    for feature in stats.values():
        if isinstance(feature, dict):
            return sorted(k for k in feature if len(k) == 3 and k[0] == "q" and k[1:].isdigit())
    return []


def write_rewards(dataset, rewards, out, *, column="next.reward", source="reward"):
    """Copies ``dataset`` to ``out`` with ``rewards[source]`` as the feature ``column`` and its
    statistics (see the module docs). Every frame of the dataset needs a row in the table
    (relabel every episode). Returns ``out`` as a Path."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = _root(dataset)
    out = Path(out)
    if out.exists():
        raise ValueError(f"{out}: already exists; give a new folder for the copy")
    table = read_rewards(rewards, source)
    info = json.loads((root / "meta" / "info.json").read_text())
    version = str(info.get("codebase_version", ""))
    if column in info.get("features", {}):
        raise ValueError(f"{root}: already has a feature {column!r}; give another column=")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        copy = tmp / "dataset"
        shutil.copytree(root, copy)
        per_episode = {}
        for path in sorted(copy.glob("data/*/*.parquet")):
            frames = pq.read_table(path)
            keys = frames.select(["episode_index", "frame_index"]).to_pandas()
            joined = keys.merge(table, on=["episode_index", "frame_index"], how="left")[source]
            if joined.isna().any():
                row = int(np.flatnonzero(joined.isna().to_numpy())[0])
                raise ValueError(f"{path.relative_to(copy)}: episode {keys.episode_index[row]} frame "
                                 f"{keys.frame_index[row]} has no {source} in the table "
                                 "(relabel every episode of the dataset)")
            values = joined.to_numpy(np.float32)
            frames = frames.append_column(column, pa.array(values, pa.float32()))
            pq.write_table(frames, path)
            for e, v in zip(keys.episode_index.to_numpy(), values):
                per_episode.setdefault(int(e), []).append(v)
        info.setdefault("features", {})[column] = {"dtype": "float32", "shape": [1], "names": None}
        (copy / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        _write_stats(copy, column, per_episode, version)
        os.replace(copy, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _write_stats(copy, column, per_episode, version):
    """The column's statistics in meta/stats.json and in the per-episode statistics."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    stats_path = copy / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    quantiles = _quantile_keys(stats)
    everything = np.concatenate([np.asarray(v) for v in per_episode.values()])
    stats[column] = _stats(everything, quantiles)
    stats_path.write_text(json.dumps(stats, indent=4))
    if version.startswith("v2"):
        path = copy / "meta" / "episodes_stats.jsonl"
        if not path.is_file():
            return
        lines = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        for line in lines:
            line.setdefault("stats", {})[column] = _stats(per_episode[int(line["episode_index"])],
                                                          quantiles)
        path.write_text("".join(json.dumps(line) + "\n" for line in lines))
        return
    for path in sorted(copy.glob("meta/episodes/*/*.parquet")):
        episodes = pq.read_table(path)
        index = episodes.column("episode_index").to_pylist()
        per = [_stats(per_episode[int(e)], quantiles) for e in index]
        for name in (*_STATS, *quantiles):
            kind = pa.int64() if name == "count" else pa.float64()
            values = pa.array([p[name] for p in per], pa.list_(kind))
            key = f"stats/{column}/{name}"
            if key in episodes.column_names:
                episodes = episodes.drop_columns([key])
            episodes = episodes.append_column(key, values)
        pq.write_table(episodes, path)
