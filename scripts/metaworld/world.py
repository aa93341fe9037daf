"""Meta-World for the offline-RL experiment: the tasks and their instructions, headless
rendering, and episodes of the scripted experts (`metaworld.policies`), written as the `.npz`
datasets `vita relabel` reads and as frame folders with a manifest for `vita encode`.

Rendering: MUJOCO_GL=egl (Mesa's EGL on Debian: libegl-mesa0, libgl1-mesa-dri), the `corner`
camera (its image is upside down: rotated 180 degrees here), multisampling, shadows and
reflections off (about 50 frames/s at 224 x 224 on one core instead of 8).
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # scripts/
from provenance import project_version, write_json  # noqa: E402,F401  (world.project_version, world.write_json)

os.environ.setdefault("MUJOCO_GL", "egl")

# The ten tasks of MT10, as metaworld.env_dict.MT10_V3 lists them.
MT10 = ["reach-v3", "push-v3", "pick-place-v3", "door-open-v3", "drawer-open-v3", "drawer-close-v3",
        "button-press-topdown-v3", "peg-insert-side-v3", "window-open-v3", "window-close-v3"]

# One instruction per task (Meta-World has none of its own), in the words of BridgeData-style
# task texts.
INSTRUCTIONS = {
    "assembly-v3": "put the ring on the peg",
    "basketball-v3": "put the ball in the basket",
    "bin-picking-v3": "move the block from one bin to the other",
    "box-close-v3": "put the lid on the box",
    "button-press-topdown-v3": "press the button from the top",
    "button-press-topdown-wall-v3": "press the button from the top behind the wall",
    "button-press-v3": "press the button from the front",
    "button-press-wall-v3": "press the button behind the wall",
    "coffee-button-v3": "press the button on the coffee machine",
    "coffee-pull-v3": "pull the mug away from the coffee machine",
    "coffee-push-v3": "push the mug under the coffee machine",
    "dial-turn-v3": "turn the dial",
    "disassemble-v3": "take the ring off the peg",
    "door-close-v3": "close the door",
    "door-lock-v3": "lock the door by turning the lock",
    "door-open-v3": "open the door",
    "door-unlock-v3": "unlock the door by turning the lock",
    "drawer-close-v3": "close the drawer",
    "drawer-open-v3": "open the drawer",
    "faucet-close-v3": "turn the faucet off",
    "faucet-open-v3": "turn the faucet on",
    "hammer-v3": "hammer the nail into the wall",
    "hand-insert-v3": "put the block into the hole",
    "handle-press-side-v3": "press the handle down from the side",
    "handle-press-v3": "press the handle down",
    "handle-pull-side-v3": "pull the handle up from the side",
    "handle-pull-v3": "pull the handle up",
    "lever-pull-v3": "pull the lever up",
    "peg-insert-side-v3": "insert the peg into the hole from the side",
    "peg-unplug-side-v3": "unplug the peg from the side",
    "pick-out-of-hole-v3": "pick the peg out of the hole",
    "pick-place-v3": "pick up the puck and place it at the goal",
    "pick-place-wall-v3": "pick up the puck and place it behind the wall",
    "plate-slide-back-side-v3": "slide the plate back into the cabinet from the side",
    "plate-slide-back-v3": "slide the plate back into the cabinet",
    "plate-slide-side-v3": "slide the plate into the cabinet from the side",
    "plate-slide-v3": "slide the plate into the cabinet",
    "push-back-v3": "push the puck back to the goal",
    "push-v3": "push the puck to the goal",
    "push-wall-v3": "push the puck around the wall to the goal",
    "reach-v3": "reach the goal with the gripper",
    "reach-wall-v3": "reach over the wall to the goal",
    "shelf-place-v3": "put the block on the shelf",
    "soccer-v3": "kick the ball into the goal",
    "stick-pull-v3": "pull the container with the stick",
    "stick-push-v3": "push the container with the stick",
    "sweep-into-v3": "sweep the puck into the hole",
    "sweep-v3": "sweep the puck off the table",
    "window-close-v3": "close the window",
    "window-open-v3": "open the window",
}


def outside_mt10():
    """The 40 tasks that are not in MT10 (the value models' training tasks)."""
    return sorted(t for t in INSTRUCTIONS if t not in MT10)


def rendering_problem():
    """None if Meta-World renders headless here (checked in a subprocess: an EGL context
    does not survive into the worker processes), else what is wrong and what to do."""
    import subprocess
    import sys
    probe = ("import warnings; warnings.filterwarnings('ignore'); import sys; sys.path.insert(0, %r); import world; "
             "env, _ = world.make_env('reach-v3', 32, 0); env.reset(seed=0); "
             "assert world.render(env).shape == (32, 32, 3); env.close()" % os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, "-c", probe], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if r.returncode == 0:
        return None
    last = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
    if "No module named" in last:
        return f"{last}: install Meta-World, MuJoCo and d3rlpy with `scripts/bootstrap.sh --metaworld`"
    return (f"MuJoCo could not render headless with MUJOCO_GL={os.environ.get('MUJOCO_GL')} ({last}); it needs Mesa's "
            "EGL: on Debian or Ubuntu `apt-get install libegl-mesa0 libgl1-mesa-dri` (scripts/bootstrap.sh "
            "--metaworld does it as root), or MUJOCO_GL=osmesa with libosmesa6")


def make_env(task, size, seed):
    """A rendering environment of `task` (frames `size` x `size`) and its scripted expert."""
    import gymnasium as gym
    import metaworld  # noqa: F401  (registers the Meta-World environments)
    from metaworld.policies import ENV_POLICY_MAP
    env = gym.make("Meta-World/MT1", env_name=task, seed=seed, render_mode="rgb_array",
                   camera_name="corner", width=size, height=size, disable_env_checker=True)
    env.unwrapped.model.vis.quality.offsamples = 0
    return env, ENV_POLICY_MAP[task]()


def render(env):
    """The current frame, upright, with shadows and reflections off."""
    import mujoco
    renderer = env.unwrapped.mujoco_renderer
    frame = env.render()
    viewer = renderer._get_viewer("rgb_array")
    if viewer.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW]:
        viewer.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        viewer.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        frame = env.render()
    return frame[::-1, ::-1].copy()


def run_episode(env, seed, length, act, stop_after_success=None):
    """Steps the environment from reset seed `seed` for up to `length` steps with the actions
    `act(t, obs)` (clipped to [-1, 1]), rendering every frame.

    Returns per-step observations, actions, simulator rewards and success flags, and the
    frames o_0 .. o_T (one more than actions: the last observation is kept as an extra row, as
    d3rlpy needs), `first_success` (the step, or None) and `success`. `stop_after_success`
    ends the episode that many steps after the first success; None runs all `length` steps.
    """
    import numpy as np
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards, successes, frames = [obs], [], [], [], [render(env)]
    first_success = None
    for t in range(length):
        a = np.clip(act(t, obs), -1.0, 1.0).astype(np.float32)
        obs, r, _, truncated, info = env.step(a)
        actions.append(a)
        rewards.append(float(r))
        successes.append(bool(info["success"]))
        observations.append(obs)
        frames.append(render(env))
        if info["success"] and first_success is None:
            first_success = t
        if stop_after_success is not None and first_success is not None and t >= first_success + stop_after_success:
            break
        if truncated:
            break
    return {"observations": np.asarray(observations, dtype=np.float32), "actions": np.asarray(actions),
            "rewards": np.asarray(rewards, dtype=np.float32), "successes": np.asarray(successes),
            "frames": np.asarray(frames, dtype=np.uint8), "first_success": first_success,
            "success": first_success is not None}


def episode(env, policy, rng, horizon, noise, seed, stop_after_success=None):
    """One episode of the expert (Gaussian action noise `noise`), as `run_episode` returns
    it; `stop_after_success` ends it that many steps after the first success (expert demos
    for the value model), None runs the whole horizon."""
    def act(t, obs):
        a = policy.get_action(obs)
        return a + rng.normal(0.0, noise, size=a.shape) if noise > 0 else a
    return run_episode(env, seed, horizon, act, stop_after_success)


def expert_steps(env, policy, seed, horizon):
    """How many steps the expert takes to its first success on the layout of reset seed
    `seed` (nothing rendered); `horizon` if it does not succeed."""
    import numpy as np
    obs, _ = env.reset(seed=seed)
    for t in range(horizon):
        obs, _, _, truncated, info = env.step(np.clip(policy.get_action(obs), -1.0, 1.0).astype(np.float32))
        if info["success"]:
            return t + 1
        if truncated:
            break
    return horizon


# The failing behaviours of `failing_episode`, each run for as many steps as the expert took
# on the same layout (so an episode's length says nothing about whether it succeeded).
FAILING = ["random", "stop-halfway", "turn-away", "noise-pauses"]


def failing_episode(env, policy, rng, kind, length, seed, expert_steps=None):
    """One episode of a failing behaviour on the layout of reset seed `seed`, `length` steps.
    `expert_steps` is how long the expert takes to succeed there (default `length`):

    - `random`: uniform random actions in [-1, 1];
    - `stop-halfway`: the expert for half of `expert_steps`, then still (a zero action);
    - `turn-away`: the expert for a third of `expert_steps`, then its hand motion reversed
      (away from where the expert goes), the gripper as the expert sets it;
    - `noise-pauses`: the expert with Gaussian noise of sigma 1 on every action, standing still
      for 8 of every 16 steps.

    Returns what `run_episode` does; `success` says whether the simulator said success at
    some step (a failing behaviour can succeed by accident, and is then counted as a success).
    """
    import numpy as np
    if kind not in FAILING:
        raise ValueError(f"unknown failing behaviour {kind!r} (known: {', '.join(FAILING)})")
    steps = length if expert_steps is None else expert_steps

    def act(t, obs):
        return behaviour_action(kind, t, np.asarray(policy.get_action(obs), dtype=np.float64), rng, steps)
    return run_episode(env, seed, length, act)


def behaviour_action(kind, t, expert, rng, expert_steps):
    """The action of failing behaviour `kind` (`FAILING`) at step `t`, from the expert's
    action there (a float array, changed in place) and its steps to success on the layout."""
    import numpy as np
    if kind == "random":
        return rng.uniform(-1.0, 1.0, size=expert.shape)
    if kind == "stop-halfway":
        return expert if t < expert_steps // 2 else np.zeros_like(expert)
    if kind == "turn-away":
        if t >= expert_steps // 3:
            expert[:3] = -expert[:3]
        return expert
    return np.zeros_like(expert) if (t // 8) % 2 == 1 else expert + rng.normal(0.0, 1.0, size=expert.shape)


def to_rows(episodes, task):
    """Episodes as the flat D4RL arrays of `vita relabel`: one row per observation (T + 1 per
    episode; the extra last row has a zero action and reward and is the episode's timeout)."""
    import numpy as np
    cols = {k: [] for k in ("observations", "actions", "rewards", "terminals", "timeouts", "frames", "successes")}
    for ep in episodes:
        n = len(ep["frames"])
        cols["observations"].append(ep["observations"])
        cols["actions"].append(np.concatenate([ep["actions"], np.zeros((1, ep["actions"].shape[1]), np.float32)]))
        cols["rewards"].append(np.concatenate([ep["rewards"], [0.0]]).astype(np.float32))
        cols["successes"].append(np.concatenate([ep["successes"], [ep["successes"][-1]]]))
        cols["terminals"].append(np.zeros(n, dtype=bool))
        cols["timeouts"].append(np.arange(n) == n - 1)
        cols["frames"].append(ep["frames"])
    out = {k: np.concatenate(v) for k, v in cols.items()}
    out["tasks"] = np.array([INSTRUCTIONS[task]] * len(out["rewards"]))
    return out


def save_npz(path, arrays):
    """np.savez to a temporary file beside `path`, then a rename (never half a file)."""
    import numpy as np
    tmp = f"{path}.tmp-{os.getpid()}.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def save_frames(folder, frames):
    """Frames as im_<t>.jpg (quality 95) in `folder`, for `vita encode --manifest`."""
    from PIL import Image
    os.makedirs(folder, exist_ok=True)
    for t, f in enumerate(frames):
        Image.fromarray(f).save(os.path.join(folder, f"im_{t}.jpg"), quality=95)


