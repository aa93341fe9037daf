#!/usr/bin/env python3
"""Writes a small LeRobot dataset with the real `lerobot` writer (`LeRobotDataset.create`,
`add_frame`, `save_episode`, `finalize`), for the by-hand checks against lerobot
(check_with_lerobot.py, check_rewards_with_lerobot.py).

    python scripts/lerobot/write_with_lerobot.py OUT [--lengths 5,1,4] [--cameras top,wrist]

Episode e has lengths[e] frames of 32 x 32 RGB per camera (a flat colour that walks with the
global index, a light square that moves with the frame), a 2-D state and action, and the task
"put the red block in the bowl" (odd episodes: "open the drawer"). Videos are lerobot's default
(AV1). lerobot 0.4.x writes v3.0, 0.3.x v2.1. Run it from a venv with lerobot (not vita's: lerobot 0.4.4 needs torch < 2.11).
"""
import argparse

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

NEW_API = hasattr(LeRobotDataset, "finalize")  # 0.4.x writes v3.0, 0.3.x v2.1
TASKS = ["put the red block in the bowl", "open the drawer"]


def frame(camera, index, k):
    base = (np.array([40 + 37 * index, 90 + 53 * index, 150 + 71 * index]) + 29 * camera) % 150 + 40
    img = np.tile(base.astype(np.uint8), (32, 32, 1))
    x = 2 + 3 * (k % 8)
    img[12:20, x:x + 6] = 230
    return img


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("--lengths", default="5,1,4")
    parser.add_argument("--cameras", default="top,wrist")
    parser.add_argument("--fps", type=int, default=10)
    args = parser.parse_args()
    cameras = args.cameras.split(",")
    features = {f"observation.images.{c}": {"dtype": "video", "shape": (32, 32, 3),
                                            "names": ["height", "width", "channels"]} for c in cameras}
    features["observation.state"] = {"dtype": "float32", "shape": (2,), "names": ["x", "y"]}
    features["action"] = {"dtype": "float32", "shape": (2,), "names": ["x", "y"]}
    ds = LeRobotDataset.create("local/vita-check", fps=args.fps, features=features, root=args.out,
                               use_videos=True)
    index = 0
    for e, length in enumerate(int(n) for n in args.lengths.split(",")):
        for k in range(length):
            item = {f"observation.images.{c}": frame(i, index, k) for i, c in enumerate(cameras)}
            item["observation.state"] = np.array([k, e], dtype=np.float32)
            item["action"] = np.array([1, 0], dtype=np.float32)
            if NEW_API:  # lerobot >= 0.4: the task is a field of the frame
                ds.add_frame({**item, "task": TASKS[e % 2]})
            else:  # lerobot 0.3.x (v2.1)
                ds.add_frame(item, task=TASKS[e % 2])
            index += 1
        ds.save_episode()
    if NEW_API:
        ds.finalize()
    print(f"wrote {args.out}: {ds.num_episodes} episodes, {ds.num_frames} frames, cameras {cameras}")


if __name__ == "__main__":
    main()
