"""A gymnasium wrapper that adds VITA's value of the rendered frames as the reward, with the
model in the same process (no `vita serve`, no HTTP hop): one `Episode` per environment
episode, stepped with every new frame.

    env = VitaReward(gymnasium.make(..., render_mode="rgb_array"), method, task, reward="delta")

`reward="delta"` gives V(s_{t+1}) - V(s_t) (the potential difference, as `vita relabel
--reward delta` does offline); `reward="value"` gives V(s_{t+1}). The environment's own reward
is kept in `info["env_reward"]`, the value in `info["vita_value"]`.

Run as a script it drives the small sliding-block environment of
scripts/serve/gym_vita_reward.py and prints one JSON line per step:

    python examples/python/gym_reward.py --checkpoint runs/vita --encoder encoders/vita-synth-clip --steps 8
"""

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym

import vita


class VitaReward(gym.Wrapper):
    """Rewards from VITA in-process: see the module docs. `frame(env, obs)` gives the image to
    score (default: `env.render()`, so make the env with render_mode="rgb_array")."""

    def __init__(self, env, method, task, reward="delta", frame=None):
        super().__init__(env)
        if reward not in ("delta", "value"):
            raise ValueError(f"reward must be 'delta' or 'value', not {reward!r}")
        self.method, self.task, self.reward = method, task, reward
        self.frame = frame or (lambda env, obs: env.render())
        self.episode = None
        self.last = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if self.episode is None:
            self.episode = self.method.start_episode(self.task)
        else:
            self.episode.reset()
        self.last = self.episode.step(self.frame(self.env, obs))
        info["vita_value"] = self.last
        return obs, info

    def step(self, action):
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        value = self.episode.step(self.frame(self.env, obs))
        reward = value - self.last if self.reward == "delta" else value
        self.last = value
        info["env_reward"], info["vita_value"] = env_reward, value
        return obs, reward, terminated, truncated, info


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--encoder", required=True)
    parser.add_argument("--task", default="slide the red block into the blue bowl")
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--reward", choices=["delta", "value"], default="delta")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts" / "serve"))
    from gym_vita_reward import SlidingBlock

    method = vita.Method.load(args.checkpoint, encoder=args.encoder)
    env = VitaReward(SlidingBlock(), method, args.task, args.reward)
    obs, info = env.reset(seed=0)
    print(json.dumps({"t": 0, "value": info["vita_value"]}), flush=True)
    for t in range(1, args.steps + 1):
        obs, reward, terminated, truncated, info = env.step(1)
        print(json.dumps({"t": t, "reward": reward, "value": info["vita_value"],
                          "env_reward": info["env_reward"]}), flush=True)
        if terminated or truncated:
            break
    env.close()


if __name__ == "__main__":
    main()
