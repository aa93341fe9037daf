#!/usr/bin/env python3
"""Cross-checks a LeRobot dataset that `vita.lerobot.write_rewards` wrote (the copy with
`next.reward`) against the real `lerobot` library.

    python scripts/lerobot/check_rewards_with_lerobot.py COPY REWARDS.parquet [COLUMN]

Loads COPY with `LeRobotDataset(root=COPY, video_backend="pyav")` and checks that every item's
COLUMN (default `next.reward`) is the table's reward for its (episode_index, frame_index), that
`meta.stats[COLUMN]` holds the column's min / max / mean / std / count over the whole dataset,
and (v3.0) that the episodes table holds the per-episode statistics. Exits 1 on any mismatch.

Not part of the test suite: lerobot 0.4.4 (the newest on PyPI when this was written) requires
torch < 2.11, so it cannot share an environment with the torch 2.13 that vita links; run it
from a venv of its own (`pip install lerobot==0.4.4`, HF_HUB_OFFLINE=1). Its result is in
docs/BENCHMARKS.md's section on Python and in the closing notes of issue 37.
"""
import sys

import numpy as np
import pyarrow.parquet as pq
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root, rewards = sys.argv[1], sys.argv[2]
column = sys.argv[3] if len(sys.argv) > 3 else "next.reward"
table = pq.read_table(rewards).to_pandas()
want = {(int(e), int(f)): float(np.float32(r))
        for e, f, r in zip(table.episode_index, table.frame_index, table.reward)}
ds = LeRobotDataset(repo_id="local/vita", root=root, video_backend="pyav")
print("loaded", root, "len", len(ds), "episodes", ds.num_episodes, "lerobot features:",
      column in ds.features)
problems = []
got = []
for i in range(len(ds)):
    item = ds[i]
    key = (int(item["episode_index"]), int(item["frame_index"]))
    value = float(item[column].reshape(-1)[0])
    got.append(value)
    if want.get(key) != value:
        problems.append(f"item {i} {key}: {column} {value}, the table {want.get(key)}")
stats = ds.meta.stats.get(column)
if stats is None:
    problems.append(f"meta.stats has no {column}")
else:
    x = np.array(got, dtype=np.float64)
    for name, expected in (("min", x.min()), ("max", x.max()), ("mean", x.mean()), ("std", x.std()),
                           ("count", len(x))):
        have = float(np.asarray(stats[name]).reshape(-1)[0])
        if abs(have - expected) > 1e-6 * max(1.0, abs(expected)):
            problems.append(f"meta.stats[{column}][{name}] {have}, the items give {expected}")
episodes = getattr(ds.meta, "episodes", None)
if episodes is not None and hasattr(episodes, "column_names"):
    if f"stats/{column}/mean" not in episodes.column_names:
        problems.append(f"the episodes table has no stats/{column}/mean")
print("\n".join(problems) if problems else f"ok: {len(got)} items, {column} and its statistics match")
sys.exit(1 if problems else 0)
