#!/usr/bin/env python3
"""Cross-checks a dataset of scripts/lerobot/make_dataset.py against the real `lerobot` library.

    python scripts/lerobot/check_with_lerobot.py DIR

Loads DIR with `lerobot.datasets.lerobot_dataset.LeRobotDataset(root=DIR, video_backend="pyav")`
and compares what lerobot returns with what the fixture script wrote in DIR/expected/: the frame
count, episodes and their index ranges, tasks, each item's episode_index / frame_index / index /
task / timestamp, and each camera's picture against the source PNGs (mean absolute difference to
its own PNG, the smallest to any other, and whether its nearest PNG is its own). Exits 1 on any
mismatch.

Not part of the test suite: lerobot pulls in torch and more (run it from a venv of its own, e.g.
`pip install lerobot` plus `av` for the pyav backend, with HF_HUB_OFFLINE=1). Checked with
lerobot 0.4.4 on 2026-12-17 (v3.0 datasets, AV1 and H.264, and an image camera: all items
matched, own-PNG difference at most 2.4 of 255 against at least 19 to any other frame).
"""
import json
import sys

import numpy as np
from PIL import Image
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root = sys.argv[1]
exp = json.load(open(f"{root}/expected/expected.json"))
cams = exp["cameras"] + exp.get("image_cameras", [])
ds = LeRobotDataset(repo_id="local/test", root=root, video_backend="pyav")
print("loaded", root, "len", len(ds), "num_episodes", ds.num_episodes)
pngs = {c: {} for c in cams}
for ep in exp["episodes"]:
    for c in cams:
        for k, p in enumerate(ep["frames"][c]):
            img = Image.open(f"{root}/expected/{p}").convert("RGB")
            pngs[c][(ep["episode_index"], k)] = np.asarray(img).astype(np.int16)
problems = []
if len(ds) != exp["total_frames"]:
    problems.append(f"len {len(ds)} != {exp['total_frames']}")
if ds.num_episodes != len(exp["episodes"]):
    problems.append(f"num_episodes {ds.num_episodes}")
if list(ds.meta.tasks.index) != exp["tasks"]:
    problems.append(f"tasks {list(ds.meta.tasks.index)}")
for ep in exp["episodes"]:
    e, row = ep["episode_index"], ds.meta.episodes[ep["episode_index"]]
    bounds = int(row["dataset_from_index"]), int(row["dataset_to_index"])
    if bounds != (ep["from_index"], ep["from_index"] + ep["length"]):
        problems.append(f"episode {e}: index range {bounds}")
    if row["tasks"] != [ep["task"]]:
        problems.append(f"episode {e}: tasks {row['tasks']}")
own_max = {c: 0.0 for c in cams}
other_min = {c: 1e9 for c in cams}
misses = {c: 0 for c in cams}
seen = []
for i in range(len(ds)):
    item = ds[i]
    e, k, index = int(item["episode_index"]), int(item["frame_index"]), int(item["index"])
    seen.append((e, k, index))
    ep = exp["episodes"][e]
    if item["task"] != ep["task"]:
        problems.append(f"item {i}: task {item['task']!r}")
    if abs(float(item["timestamp"]) - k / exp["fps"]) > 1e-5:
        problems.append(f"item {i}: timestamp {float(item['timestamp'])}")
    for c in cams:
        x = item[f"observation.images.{c}"]
        img = (x.permute(1, 2, 0).numpy() * 255).round().astype(np.int16)
        d = {key: float(np.abs(img - p).mean()) for key, p in pngs[c].items()}
        own_max[c] = max(own_max[c], d[(e, k)])
        other_min[c] = min(other_min[c], min(v for key, v in d.items() if key != (e, k)))
        misses[c] += min(d, key=d.get) != (e, k)
want = [(ep["episode_index"], k, ep["from_index"] + k) for ep in exp["episodes"] for k in range(ep["length"])]
if seen != want:
    problems.append(f"items in the order {seen}, expected {want}")
for c in cams:
    print(f"  camera {c}: own-PNG difference at most {own_max[c]:.3f}, other PNGs at least "
          f"{other_min[c]:.3f}, nearest PNG not its own: {misses[c]}")
    if misses[c]:
        problems.append(f"camera {c}: {misses[c]} items nearest another frame")
print("  problems:", problems or "none")
sys.exit(1 if problems else 0)
