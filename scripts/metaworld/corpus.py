#!/usr/bin/env python3
"""A caption corpus of Meta-World frames for `scripts/pretrain_clip.py`, from the 40 tasks
outside MT10 only (no MT10 task, layout or instruction: `--mt10` makes the zero-shot check
set of MT10 frames instead, never to train on):

    .venv/bin/python scripts/metaworld/corpus.py --out corpora/mw-train --episodes 12 --seed 0
    .venv/bin/python scripts/metaworld/corpus.py --out corpora/mw-heldout --episodes 2 --seed 1
    .venv/bin/python scripts/metaworld/corpus.py --out corpora/mw-mt10 --mt10 --episodes 2 --seed 2

Each task's episodes cycle through the scripted expert, the expert with action noise (sigma
0.3) and the failing behaviours of `world.FAILING`, so that frames show the task done and not
done, objects held and dropped, near and far. Every `--every`-th frame is kept, with captions
of the simulator's state at that frame and nothing else — never the time, the step or a
progress label (`captions`):

- the gripper: open or closed (its opening, `obs[3]`), and holding the object (closed, at
  the object, the object lifted above where it started);
- the gripper and the object: at, near or far (their distance);
- the object and its goal: at, near or far (their distance; for the reach tasks the gripper
  is the object);
- the task's own fact, done or not (`DONE`: "the door is closed" / "the door is open"; the
  simulator's success).

The last caption of a record joins them all (the full description `pretrain_clip.py` uses
for retrieval); `tasks` holds the task's instruction with whether the frame shows it done
(the done-frame check). Writes `corpus.json` (kind `vita-metaworld-corpus`, the resolved
config, versions) and `captions.jsonl` beside the frames (`frames/<task>/<episode>_<t>.jpg`),
the frames at `--image` pixels square.
"""
import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import world  # noqa: E402

# What each task moves, for the captions (the reach tasks move the gripper itself).
NOUN = {
    "assembly-v3": "ring", "basketball-v3": "ball", "bin-picking-v3": "block", "box-close-v3": "lid",
    "button-press-topdown-wall-v3": "button", "button-press-v3": "button", "button-press-wall-v3": "button",
    "coffee-button-v3": "button", "coffee-pull-v3": "mug", "coffee-push-v3": "mug", "dial-turn-v3": "dial",
    "disassemble-v3": "ring", "door-close-v3": "door", "door-lock-v3": "lock", "door-unlock-v3": "lock",
    "faucet-close-v3": "faucet", "faucet-open-v3": "faucet", "hammer-v3": "hammer", "hand-insert-v3": "block",
    "handle-press-side-v3": "handle", "handle-press-v3": "handle", "handle-pull-side-v3": "handle",
    "handle-pull-v3": "handle", "lever-pull-v3": "lever", "peg-unplug-side-v3": "peg",
    "pick-out-of-hole-v3": "peg", "pick-place-wall-v3": "puck", "plate-slide-back-side-v3": "plate",
    "plate-slide-back-v3": "plate", "plate-slide-side-v3": "plate", "plate-slide-v3": "plate",
    "push-back-v3": "puck", "push-wall-v3": "puck", "reach-wall-v3": "gripper", "shelf-place-v3": "block",
    "soccer-v3": "ball", "stick-pull-v3": "stick", "stick-push-v3": "stick", "sweep-into-v3": "puck",
    "sweep-v3": "puck",
    # MT10, for the zero-shot check set only (--mt10).
    "reach-v3": "gripper", "push-v3": "puck", "pick-place-v3": "puck", "door-open-v3": "door",
    "drawer-open-v3": "drawer", "drawer-close-v3": "drawer", "button-press-topdown-v3": "button",
    "peg-insert-side-v3": "peg", "window-open-v3": "window", "window-close-v3": "window",
}
# Each task's own fact: (when the simulator says success, when it does not).
DONE = {
    "assembly-v3": ("the ring is on the peg", "the ring is not on the peg"),
    "basketball-v3": ("the ball is in the basket", "the ball is not in the basket"),
    "bin-picking-v3": ("the block is in the target bin", "the block is not in the target bin"),
    "box-close-v3": ("the lid is on the box", "the lid is off the box"),
    "button-press-topdown-wall-v3": ("the button is pressed", "the button is not pressed"),
    "button-press-v3": ("the button is pressed", "the button is not pressed"),
    "button-press-wall-v3": ("the button is pressed", "the button is not pressed"),
    "coffee-button-v3": ("the coffee button is pressed", "the coffee button is not pressed"),
    "coffee-pull-v3": ("the mug is away from the coffee machine", "the mug is at the coffee machine"),
    "coffee-push-v3": ("the mug is under the coffee machine", "the mug is not under the coffee machine"),
    "dial-turn-v3": ("the dial is turned", "the dial is not turned"),
    "disassemble-v3": ("the ring is off the peg", "the ring is on the peg"),
    "door-close-v3": ("the door is closed", "the door is open"),
    "door-lock-v3": ("the door is locked", "the door is unlocked"),
    "door-unlock-v3": ("the door is unlocked", "the door is locked"),
    "faucet-close-v3": ("the faucet is off", "the faucet is on"),
    "faucet-open-v3": ("the faucet is on", "the faucet is off"),
    "hammer-v3": ("the nail is in the wall", "the nail sticks out of the wall"),
    "hand-insert-v3": ("the block is in the hole", "the block is not in the hole"),
    "handle-press-side-v3": ("the handle is down", "the handle is up"),
    "handle-press-v3": ("the handle is down", "the handle is up"),
    "handle-pull-side-v3": ("the handle is up", "the handle is down"),
    "handle-pull-v3": ("the handle is up", "the handle is down"),
    "lever-pull-v3": ("the lever is up", "the lever is down"),
    "peg-unplug-side-v3": ("the peg is unplugged", "the peg is plugged in"),
    "pick-out-of-hole-v3": ("the peg is out of the hole", "the peg is in the hole"),
    "pick-place-wall-v3": ("the puck is at the goal behind the wall", "the puck is not at the goal"),
    "plate-slide-back-side-v3": ("the plate is in the cabinet", "the plate is out of the cabinet"),
    "plate-slide-back-v3": ("the plate is in the cabinet", "the plate is out of the cabinet"),
    "plate-slide-side-v3": ("the plate is in the cabinet", "the plate is out of the cabinet"),
    "plate-slide-v3": ("the plate is in the cabinet", "the plate is out of the cabinet"),
    "push-back-v3": ("the puck is at the goal", "the puck is not at the goal"),
    "push-wall-v3": ("the puck is at the goal", "the puck is not at the goal"),
    "reach-wall-v3": ("the gripper is at the goal", "the gripper is not at the goal"),
    "shelf-place-v3": ("the block is on the shelf", "the block is not on the shelf"),
    "soccer-v3": ("the ball is in the goal", "the ball is not in the goal"),
    "stick-pull-v3": ("the container is pulled to the goal", "the container is not at the goal"),
    "stick-push-v3": ("the container is pushed to the goal", "the container is not at the goal"),
    "sweep-into-v3": ("the puck is in the hole", "the puck is not in the hole"),
    "sweep-v3": ("the puck is off the table", "the puck is on the table"),
    "reach-v3": ("the gripper is at the goal", "the gripper is not at the goal"),
    "push-v3": ("the puck is at the goal", "the puck is not at the goal"),
    "pick-place-v3": ("the puck is at the goal", "the puck is not at the goal"),
    "door-open-v3": ("the door is open", "the door is closed"),
    "drawer-open-v3": ("the drawer is open", "the drawer is closed"),
    "drawer-close-v3": ("the drawer is closed", "the drawer is open"),
    "button-press-topdown-v3": ("the button is pressed", "the button is not pressed"),
    "peg-insert-side-v3": ("the peg is in the hole", "the peg is not in the hole"),
    "window-open-v3": ("the window is open", "the window is closed"),
    "window-close-v3": ("the window is closed", "the window is open"),
}
# The behaviours an episode cycles through: the expert, the expert with noise, the failures.
BEHAVIOURS = ["expert", "noisy", *world.FAILING]
# The gripper's opening (obs[3]) reads 1 open, about 0.6 closed on an object, 0.3 closed empty.
OPEN_ABOVE = 0.8


def bins(distance, at, near):
    return "at" if distance < at else "near" if distance < near else "far from"


def captions(task, obs, info, start):
    """The state facts of one frame: the gripper's opening and grasp, gripper to object,
    object to goal, the task's own fact. `start` is the object's position at reset."""
    import numpy as np
    noun = NOUN[task]
    hand, opening, obj = obs[0:3], float(obs[3]), obs[4:7]
    facts = ["the gripper is open" if opening > OPEN_ABOVE else "the gripper is closed"]
    if noun != "gripper":
        to_obj = float(np.linalg.norm(hand - obj))
        lifted = float(obj[2] - start[2]) > 0.02
        if opening <= OPEN_ABOVE and to_obj < 0.06 and lifted:
            facts.append(f"the gripper is holding the {noun}")
        else:
            facts.append(f"the gripper is {bins(to_obj, 0.05, 0.15)} the {noun}")
    moved = hand if noun == "gripper" else obj
    facts.append(f"the {noun} is {bins(float(np.linalg.norm(moved - obs[36:39])), 0.07, 0.2)} the goal")
    facts.append(DONE[task][0] if info["success"] else DONE[task][1])
    return facts


def render_task(job):
    """One task's episodes in a worker process: frames kept, their records returned."""
    os.environ.setdefault("LP_NUM_THREADS", "1")
    import warnings
    warnings.filterwarnings("ignore")
    import numpy as np
    from PIL import Image
    k, task, a = job
    env, policy = world.make_env(task, a["image"], a["seed"] * 1000 + k)
    rng = np.random.default_rng([a["seed"], k])
    folder = os.path.join(a["out"], "frames", task)
    os.makedirs(folder, exist_ok=True)
    records = []
    for e in range(a["episodes"]):
        kind = BEHAVIOURS[e % len(BEHAVIOURS)]
        reset = a["seed_base"] + a["seed"] * 100000 + e
        steps = world.expert_steps(env, policy, reset, a["horizon"]) if kind in world.FAILING else None
        obs, _ = env.reset(seed=reset)
        start = obs[4:7].copy()
        for t in range(a["horizon"]):
            expert = np.asarray(policy.get_action(obs), dtype=np.float64)
            action = world.behaviour_action(kind, t, expert, rng, steps) if kind in world.FAILING else (
                expert + (rng.normal(0.0, 0.3, size=expert.shape) if kind == "noisy" else 0.0))
            obs, _, _, truncated, info = env.step(np.clip(action, -1.0, 1.0).astype(np.float32))
            if t % a["every"] == 0:
                name = f"{e:03d}_{t:03d}.jpg"
                Image.fromarray(world.render(env)).save(os.path.join(folder, name), quality=95)
                facts = captions(task, obs, info, start)
                records.append({"image": f"frames/{task}/{name}", "captions": facts + [", ".join(facts)],
                                "tasks": [{"text": world.INSTRUCTIONS[task], "done": bool(info["success"])}],
                                "metaworld_task": task, "behaviour": kind, "reset_seed": reset})
            if truncated:
                break
    env.close()
    return records


def main(argv):
    import multiprocessing
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="corpus folder to write")
    p.add_argument("--episodes", type=int, default=12, help="episodes per task (default 12)")
    p.add_argument("--tasks", type=int, help="only the first N tasks (tests)")
    p.add_argument("--every", type=int, default=5, help="keep every N-th frame (default 5)")
    p.add_argument("--horizon", type=int, default=150, help="steps per episode (default 150)")
    p.add_argument("--image", type=int, default=224, help="frame size in pixels (default 224)")
    p.add_argument("--seed", type=int, default=0, help="seed of the layouts and the noise (default 0)")
    p.add_argument("--mt10", action="store_true", help="MT10's tasks instead (a zero-shot check set, never to train on)")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="worker processes (default: every CPU)")
    a = p.parse_args(argv)
    for flag in ("episodes", "every", "horizon", "image", "threads"):
        if getattr(a, flag) < 1:
            p.error(f"--{flag} {getattr(a, flag)}: at least 1")
    tasks = world.MT10 if a.mt10 else world.outside_mt10()
    tasks = tasks[: a.tasks] if a.tasks else tasks
    out = os.path.abspath(a.out)
    if os.path.exists(os.path.join(out, "corpus.json")):
        sys.exit(f"corpus: {out} holds a corpus already; remove it or give another --out")
    os.makedirs(out, exist_ok=True)
    problem = world.rendering_problem()
    if problem:
        sys.exit(f"corpus: cannot render Meta-World here: {problem}")
    # MT10 layouts come from a seed range of their own, as in evidence.py.
    config = {"out": out, "episodes": a.episodes, "every": a.every, "horizon": a.horizon, "image": a.image,
              "seed": a.seed, "seed_base": 10000 if a.mt10 else 0}
    started = time.time()
    records = []
    with multiprocessing.get_context("spawn").Pool(min(a.threads, len(tasks))) as pool:
        for i, rs in enumerate(pool.imap(render_task, [(k, t, config) for k, t in enumerate(tasks)])):
            records += rs
            done = sum(r["tasks"][0]["done"] for r in rs)
            print(f"corpus: {tasks[i]} ({i + 1}/{len(tasks)}): {len(rs)} frames, {done} show it done",
                  file=sys.stderr, flush=True)
    tmp = os.path.join(out, f"captions.jsonl.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
    os.replace(tmp, os.path.join(out, "captions.jsonl"))
    import metaworld
    import mujoco
    meta = {"kind": "vita-metaworld-corpus", "vita_version": world.project_version(), "config": {k: v for k, v in config.items() if k != "out"},
            "mt10": a.mt10, "tasks": tasks, "behaviours": BEHAVIOURS, "pairs": len(records),
            "versions": {"metaworld": getattr(metaworld, "__version__", "?"), "mujoco": mujoco.__version__},
            "seconds": round(time.time() - started, 1)}
    world.write_json(os.path.join(out, "corpus.json"), meta)
    print(f"corpus: wrote {out}: {len(records)} frames of {len(tasks)} tasks", file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv[1:])
