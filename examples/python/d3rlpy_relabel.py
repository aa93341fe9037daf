"""Relabels an offline-RL dataset with VITA's values in memory and trains on it with d3rlpy:
the in-process form of `vita relabel` (same episodes, same values, same rewards).

    python examples/python/d3rlpy_relabel.py --input data.npz --checkpoint runs/vita \
        --encoder encoders/vita-synth-clip --reward delta [--task "..."] [--iql-steps 1000]

`--input` is an .npz in the D4RL layout with the frames of every step (`observations [N, ...]`,
`actions [N, A]`, `rewards`, `terminals` / `timeouts`, `frames [N, H, W, 3]` uint8, and `tasks
[N]` unless --task is given). The relabelled arrays become a d3rlpy `MDPDataset`; with
`--iql-steps` IQL trains on it for that many steps.
"""

import argparse
import json

import d3rlpy
import numpy as np

import vita


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--input", required=True)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--encoder", required=True)
    parser.add_argument("--task")
    parser.add_argument("--reward", choices=["value", "delta"], default="delta")
    parser.add_argument("--iql-steps", type=int, default=0)
    args = parser.parse_args()
    data = dict(np.load(args.input))
    method = vita.Method.load(args.checkpoint, encoder=args.encoder)
    relabelled = vita.relabel(data, method, task=args.task, reward=args.reward)
    terminals = relabelled["terminals"].astype(np.float32)
    timeouts = relabelled.get("timeouts", np.zeros_like(terminals)).astype(np.float32)
    if not (terminals[-1] or timeouts[-1]):
        # vita scores the steps after the last end as an episode cut where the data ends;
        # d3rlpy would drop them: mark that cut as a timeout, as D4RL's loaders do.
        timeouts[-1] = 1.0
    dataset = d3rlpy.dataset.MDPDataset(
        observations=relabelled["observations"],
        actions=relabelled["actions"],
        rewards=relabelled["rewards"],
        terminals=terminals,
        timeouts=timeouts,
    )
    rewards = relabelled["rewards"]
    print(json.dumps({"episodes": len(dataset.episodes), "steps": int(len(rewards)),
                      "reward": args.reward, "mean_reward": float(rewards.mean()),
                      "vita_relabel": vita.provenance(relabelled)["kind"]}))
    if args.iql_steps:
        iql = d3rlpy.algos.IQLConfig(batch_size=min(256, len(rewards))).create(device="cpu:0")
        iql.fit(dataset, n_steps=args.iql_steps, n_steps_per_epoch=args.iql_steps,
                show_progress=False, save_interval=args.iql_steps + 1,
                logger_adapter=d3rlpy.logging.NoopAdapterFactory())  # no d3rlpy_logs/ folder
        print(json.dumps({"iql_steps": args.iql_steps}))


if __name__ == "__main__":
    main()
