#!/usr/bin/env python3
"""Order probes of a VITA checkpoint: mean VOC of trajectories played forward, reversed and
shuffled, per test-time setting. A value that reads progress from the frames flips sign when
time is reversed and falls to ~0 when shuffled; a drift that ignores the frames keeps its
sign under both (docs/METHOD.md, "A known property").

    .venv/bin/python scripts/probe_order.py runs/demo [--dataset synth_test_id] [-n 20]

Reads RUN/store and RUN/checkpoints/vita (a `vita demo` folder), runs the release `vita`
(`$CARGO_TARGET_DIR/release/vita`, else target/release/vita) on each variant.
"""
import argparse
import json
import os
import random
import subprocess
import tempfile

import numpy as np
from safetensors.numpy import load_file, save_file

SETTINGS = {
    "vita, eta 0.1": ["--mode", "vita"],
    "vita, eta 0.05": ["--mode", "vita", "--inner-lr", "0.05"],
    "window, eta 5": ["--mode", "window", "--inner-lr", "5"],
    "frozen": ["--mode", "frozen"],
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--dataset", default="synth_test_id")
    ap.add_argument("-n", type=int, default=20)
    args = ap.parse_args()
    root = os.path.join(os.path.dirname(__file__), "..")
    target = os.environ.get("CARGO_TARGET_DIR", os.path.join(root, "target"))
    vita = os.path.join(target, "release", "vita")
    store = os.path.join(args.run, "store")
    entries = [json.loads(line) for line in open(os.path.join(store, "manifest.jsonl"))]
    entries = [e for e in entries if e["dataset"] == args.dataset][: args.n]
    res = {k: {"forward": [], "reversed": [], "shuffled": []} for k in SETTINGS}
    rng = random.Random(0)
    with tempfile.TemporaryDirectory() as tmp:
        for e in entries:
            t = load_file(os.path.join(store, "shards", e["shard"]))
            img, txt = t[f"{e['id']}.image_embeds"], t[f"{e['id']}.text_embeds"]
            perm = list(range(len(img)))
            rng.shuffle(perm)
            for name, arr in [("forward", img), ("reversed", img[::-1]), ("shuffled", img[perm])]:
                path = os.path.join(tmp, f"{name}.safetensors")
                save_file({"image_embeds": np.ascontiguousarray(arr), "text_embeds": txt}, path)
                for k, extra in SETTINGS.items():
                    out = subprocess.run(
                        [vita, "score", "--checkpoint", os.path.join(args.run, "checkpoints", "vita"),
                         "--features", path, "--format", "json"] + extra,
                        capture_output=True, text=True, check=True)
                    res[k][name].append(json.loads(out.stdout)["voc"])
    print(f"{len(entries)} trajectories of {args.dataset}, mean VOC")
    for k, v in res.items():
        print(f"{k:15s} " + "  ".join(f"{n} {np.mean(x):+.3f}" for n, x in v.items()))


if __name__ == "__main__":
    main()
