"""A gymnasium wrapper that replaces an environment's reward with VITA's value of the frames
(or its per-step change), served by `vita serve`.

    env = VitaReward(gymnasium.make(..., render_mode="rgb_array"), VitaClient(url), task, reward="delta")

Each reset opens (or resets) the episode on the server and scores the first frame; each step
scores the new frame. `reward="delta"` gives V(s_{t+1}) - V(s_t), as `vita relabel --reward
delta` does offline; `reward="value"` gives V(s_{t+1}). The environment's own reward is kept in
`info["env_reward"]`, the value in `info["vita_value"]`.

Run as a script it drives a small built-in environment against a server and prints one JSON
line per step (the test suite runs it so):

    python scripts/serve/gym_vita_reward.py --url http://127.0.0.1:8080 --task "..." --steps 8
"""

import argparse
import json
import os
import sys

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from vita_client import VitaClient, VitaError  # noqa: E402


class VitaReward(gym.Wrapper):
    """Rewards from VITA: see the module docs. `frame(env, obs)` gives the image to score
    (default: `env.render()`, so make the env with render_mode="rgb_array")."""

    def __init__(self, env, client, task, reward="delta", frame=None):
        super().__init__(env)
        if reward not in ("delta", "value"):
            raise ValueError(f"reward must be 'delta' or 'value', not {reward!r}")
        self.client, self.task, self.reward = client, task, reward
        self.frame = frame or (lambda env, obs: env.render())
        self.episode = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if self.episode is not None:
            try:
                self.episode.reset()
            except VitaError as e:
                if e.status != 404:  # evicted after --idle-timeout: start a new one
                    raise
                self.episode = None
        if self.episode is None:
            self.episode = self.client.episode(self.task)
        out = self.episode.frame(self.frame(self.env, obs))
        info["vita_value"] = out["value"]
        return obs, info

    def step(self, action):
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        out = self.episode.frame(self.frame(self.env, obs))
        info["env_reward"], info["vita_value"] = env_reward, out["value"]
        return obs, out[self.reward], terminated, truncated, info

    def close(self):
        try:
            if self.episode is not None:
                self.episode.close()
        except VitaError:
            pass  # already gone (evicted, or the server stopped)
        finally:
            self.episode = None
            super().close()


class SlidingBlock(gym.Env):
    """A block slides toward a bowl along a table; the frame is a 64 x 64 RGB picture of it."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, render_mode="rgb_array", size=64):
        self.render_mode, self.size = render_mode, size
        self.action_space = gym.spaces.Discrete(2)
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        self.x = 0.1

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0.1
        return np.array([self.x], dtype=np.float32), {}

    def step(self, action):
        self.x = float(np.clip(self.x + (0.1 if action == 1 else -0.05), 0.0, 0.9))
        done = self.x >= 0.85
        return np.array([self.x], dtype=np.float32), float(done), done, False, {}

    def render(self):
        s = self.size
        image = np.full((s, s, 3), 200, dtype=np.uint8)
        image[s // 2:, :] = (120, 90, 60)  # the table
        bx = int(0.85 * s)
        image[s // 2 - 6:s // 2, bx - 6:bx + 6] = (40, 40, 220)  # the bowl
        x = int(self.x * s)
        image[s // 2 - 8:s // 2, max(x - 4, 0):x + 4] = (220, 30, 30)  # the block
        return image


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8080")
    parser.add_argument("--token", default=os.environ.get("VITA_SERVE_TOKEN"))
    parser.add_argument("--task", default="slide the red block into the blue bowl")
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--reward", choices=["delta", "value"], default="delta")
    args = parser.parse_args()
    env = VitaReward(SlidingBlock(), VitaClient(args.url, token=args.token), args.task, args.reward)
    obs, info = env.reset(seed=0)
    print(json.dumps({"t": 0, "value": info["vita_value"]}), flush=True)
    for t in range(1, args.steps + 1):
        obs, reward, terminated, truncated, info = env.step(1)
        print(json.dumps({"t": t, "reward": reward, "value": info["vita_value"], "env_reward": info["env_reward"]}), flush=True)
        if terminated or truncated:
            break
    env.close()


if __name__ == "__main__":
    main()
