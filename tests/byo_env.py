"""A gymnasium env that is none of the four thesis envs, for the bring-your-own tests.

Importing this module registers ``ByoDrift-v0``: a point on a line, pushed left or right.
The obs is (position, velocity) float32, two actions, reward 1 per step while |x| < 1,
terminated when it leaves, 50 steps at most. ``force`` is a constructor keyword (a keyword
shift), ``drift`` an attribute of the env (an attribute shift).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

ENV_ID = "ByoDrift-v0"


class DriftEnv(gym.Env):
    """x' = x + v; v' = 0.9 v + force * (2a - 1) + drift."""

    def __init__(self, force: float = 0.05) -> None:
        if not force > 0:
            raise ValueError(f"force={force!r} must be > 0")
        self.force = float(force)
        self.drift = 0.0
        self.observation_space = gym.spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.state = np.zeros(2)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-0.05, 0.05, size=2)
        return self.state.astype(np.float32), {}

    def step(self, action: Any) -> Any:
        x, v = self.state
        v = 0.9 * v + self.force * (2.0 * float(action) - 1.0) + self.drift
        x = x + v
        self.state = np.array([x, v])
        terminated = bool(abs(x) >= 1.0)
        obs = np.clip(self.state, -2.0, 2.0).astype(np.float32)
        return obs, 1.0, terminated, False, {}


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point=f"{__name__}:DriftEnv", max_episode_steps=50)
