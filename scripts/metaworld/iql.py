"""IQL on a relabelled MT10 dataset (d3rlpy 2.8), one multi-task policy per reward source and
seed, evaluated in the simulator on every task. run.py starts one process per policy:

    python scripts/metaworld/iql.py --dataset R.npz --tasks reach-v3,push-v3 --steps 3000 \
        --seed 0 --rollouts 5 --horizon 150 --out result.json

(a process of its own also because libtorch crashed in a process that had rendered with
MuJoCo's EGL context before).

The policy sees the state with the task's one-hot id appended (MT10's ten tasks). IQL has the
paper's settings (docs/METHOD.md, "Reward shaping"): expectile 0.7, weight temperature 3.0, max weight
100, actor lr 1e-4, critic lr 3e-4, batch 256; the number of updates and rollouts are the
run's size.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

import world

IQL = {"expectile": 0.7, "weight_temp": 3.0, "max_weight": 100.0, "actor_learning_rate": 1e-4,
       "critic_learning_rate": 3e-4, "batch_size": 256}
# Behaviour cloning (`--algo bc`), the baseline that ignores rewards: IQL's actor learning rate
# and batch, d3rlpy's deterministic BC policy otherwise.
BC = {"learning_rate": 1e-4, "batch_size": 256}


def with_task_ids(observations, task_index, n_tasks):
    """Observations with the one-hot task id appended."""
    onehot = np.zeros((len(observations), n_tasks), dtype=np.float32)
    onehot[np.arange(len(observations)), task_index] = 1.0
    return np.concatenate([observations.astype(np.float32), onehot], axis=1)


def train(npz_path, tasks, steps, seed, threads=1, algo="iql"):
    """An IQL policy fitted on the dataset at `npz_path` (its `rewards`), or with `algo` "bc"
    a behaviour-cloning one (its actions only)."""
    import d3rlpy
    import torch
    torch.set_num_threads(threads)
    d = np.load(npz_path)
    obs = with_task_ids(d["observations"], d["task_index"], len(tasks))
    dataset = d3rlpy.dataset.MDPDataset(obs, d["actions"].astype(np.float32), d["rewards"].astype(np.float32),
                                        d["terminals"], d["timeouts"])
    d3rlpy.seed(seed)
    if algo == "bc":
        iql = d3rlpy.algos.BCConfig(**BC).create(device="cpu")
    else:
        iql = d3rlpy.algos.IQLConfig(**IQL).create(device="cpu")
    iql.fit(dataset, n_steps=steps, n_steps_per_epoch=steps, show_progress=False, save_interval=10**9,
            experiment_name=f"iql-{seed}", with_timestamp=False, logger_adapter=d3rlpy.logging.NoopAdapterFactory())
    return iql


def evaluate(policy, tasks, rollouts, horizon, seed):
    """Per task: mean return (the simulator's reward) and success rate over `rollouts`."""
    import gymnasium as gym
    import metaworld  # noqa: F401
    out = {}
    for k, task in enumerate(tasks):
        env = gym.make("Meta-World/MT1", env_name=task, seed=seed, disable_env_checker=True)
        returns, successes = [], []
        for r in range(rollouts):
            obs, _ = env.reset(seed=seed * 1000 + r)
            total, success = 0.0, False
            for _ in range(horizon):
                x = with_task_ids(obs[None], np.array([k]), len(tasks))
                action = policy.predict(x)[0]
                obs, reward, _, truncated, info = env.step(np.clip(action, -1, 1))
                total += float(reward)
                success = success or bool(info["success"])
                if truncated:
                    break
            returns.append(total)
            successes.append(float(success))
        env.close()
        out[task] = {"return": float(np.mean(returns)), "success": float(np.mean(successes)),
                     "instruction": world.INSTRUCTIONS[task]}
    return out


def main(argv):
    p = argparse.ArgumentParser(description="one IQL policy on a relabelled dataset, evaluated per task")
    p.add_argument("--dataset", required=True)
    p.add_argument("--tasks", required=True, help="comma-separated, in task_index order")
    p.add_argument("--steps", type=int, required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--rollouts", type=int, required=True)
    p.add_argument("--horizon", type=int, required=True)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--source", default="", help="recorded in the result")
    p.add_argument("--algo", choices=["iql", "bc"], default="iql", help="IQL on the rewards (default) or behaviour cloning")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    import logging
    import warnings
    warnings.filterwarnings("ignore")
    import structlog
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))
    tasks = a.tasks.split(",")
    t = time.time()
    policy = train(a.dataset, tasks, a.steps, a.seed, a.threads, a.algo)
    per_task = evaluate(policy, tasks, a.rollouts, a.horizon, a.seed)
    world.write_json(a.out, {"source": a.source, "seed": a.seed, "dataset": os.path.abspath(a.dataset),
                             "algo": a.algo, "iql": IQL if a.algo == "iql" else None,
                             "bc": BC if a.algo == "bc" else None, "iql_steps": a.steps, "rollouts": a.rollouts, "horizon": a.horizon,
                             "seconds": round(time.time() - t, 1), "per_task": per_task})


if __name__ == "__main__":
    main(sys.argv[1:])
