#!/usr/bin/env python3
"""Cross-checks a LeRobot dataset that `vita.lerobot.write_rewards` wrote (the copy with
`next.reward`) against the real `lerobot` library.

    python scripts/lerobot/check_rewards_with_lerobot.py COPY TABLE.parquet [COLUMN] [SOURCE]

Loads COPY with `LeRobotDataset(root=COPY, video_backend="pyav")` and checks that every item's
COLUMN (default `next.reward`) is the table's SOURCE column (default `reward`; `value` for
`vita score --format lerobot`'s table written as progress) for its (episode_index, frame_index), that
`meta.stats[COLUMN]` holds the column's min / max / mean / std / count over the whole dataset,
and that each episode's statistics of COLUMN are its items' (v3.0: the `stats/` columns of
meta/episodes; v2.1: meta/episodes_stats.jsonl). Exits 1 on any mismatch.

Not part of the test suite: lerobot 0.4.4 (the newest on PyPI when this was written) requires
torch < 2.11, so it cannot share an environment with the torch 2.13 that vita links; run it
from a venv of its own (`pip install lerobot==0.4.4`, HF_HUB_OFFLINE=1). Its result is in
the README's §2b (checked 2026-12-24 with lerobot 0.4.4 on v3.0 and 0.3.3 on v2.1).
"""
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root, rewards = sys.argv[1], sys.argv[2]
column = sys.argv[3] if len(sys.argv) > 3 else "next.reward"
source = sys.argv[4] if len(sys.argv) > 4 else "reward"
table = pq.read_table(rewards).to_pandas()
want = {(int(e), int(f)): float(np.float32(r))
        for e, f, r in zip(table.episode_index, table.frame_index, table[source])}
ds = LeRobotDataset(repo_id="local/vita", root=root, video_backend="pyav")
print("loaded", root, "len", len(ds), "episodes", ds.num_episodes, "lerobot features:",
      column in ds.features)
problems = []
got = []
per_episode = {}  # episode_index -> its items' values
for i in range(len(ds)):
    item = ds[i]
    key = (int(item["episode_index"]), int(item["frame_index"]))
    value = float(item[column].reshape(-1)[0])
    got.append(value)
    per_episode.setdefault(key[0], []).append(value)
    if want.get(key) != value:
        problems.append(f"item {i} {key}: {column} {value}, the table {want.get(key)}")


def check_stats(values, stats_of, where):
    """A problem for each of min, max, mean, std, count where `stats_of(name)` is not that of `values`."""
    x = np.array(values, dtype=np.float64)
    for name, expected in (("min", x.min()), ("max", x.max()), ("mean", x.mean()), ("std", x.std()),
                           ("count", len(x))):
        have = float(np.asarray(stats_of(name)).reshape(-1)[0])
        if abs(have - expected) > 1e-6 * max(1.0, abs(expected)):
            problems.append(f"{where} {name} {have}, the items give {expected}")


stats = ds.meta.stats.get(column)
if stats is None:
    problems.append(f"meta.stats has no {column}")
else:
    check_stats(got, lambda name: stats[name], f"meta.stats[{column}]")
checked_episodes = []


def check_episode(e, stats_of, where):
    checked_episodes.append(e)
    check_stats(per_episode.get(e, []), stats_of, f"episode {e}: {where}")


episodes_stats = getattr(ds.meta, "episodes_stats", None)  # v2.1 (lerobot 0.3.x)
if isinstance(episodes_stats, dict):
    for e in per_episode:
        if column not in episodes_stats.get(e, {}):
            problems.append(f"episodes_stats.jsonl: episode {e} has no {column}")
        else:
            check_episode(e, lambda name: episodes_stats[e][column][name], f"episodes_stats {column}")
# lerobot 0.4.4 drops the `stats/` columns when it loads meta/episodes (datasets/utils.py,
# load_episodes), so the per-episode statistics are read from the files, as its writer reads them.
episode_files = sorted(Path(root, "meta", "episodes").glob("*/*.parquet"))
if episode_files:  # v3.0
    for path in episode_files:
        for row in pq.read_table(path).to_pylist():
            e = int(row["episode_index"])
            if f"stats/{column}/mean" not in row:
                problems.append(f"{path}: episode {e} has no stats/{column}/mean")
            else:
                check_episode(e, lambda name: row[f"stats/{column}/{name}"], f"stats/{column}")
print("\n".join(problems) if problems else f"ok: {len(got)} items, {column} and its statistics match (meta.stats and {len(checked_episodes)} episodes' own)")
sys.exit(1 if problems else 0)
