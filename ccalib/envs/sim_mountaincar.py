"""MountainCar-v0 in numpy: B episodes stepped at once, bit-identical to gymnasium's env."""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding

from ccalib.envs.sim_numpy import NumpySim


class BatchedMountainCar(NumpySim):
    """MountainCar-v0 (Moore 1990; gymnasium ``MountainCarEnv``): reward -1 per step."""

    env_id = "MountainCar-v0"
    obs_dim = 2
    n_actions = 3
    state_dim = 2
    min_position, max_position, max_speed, goal_position = -1.2, 0.6, 0.07, 0.5

    def _initial_states(self, seeds: np.ndarray) -> np.ndarray:
        out = np.zeros((seeds.shape[0], 2), dtype=np.float64)
        for j, s in enumerate(seeds):  # once per episode start
            rng, _ = seeding.np_random(int(s))
            out[j, 0] = rng.uniform(low=-0.6, high=-0.4)
        return out

    def _dynamics(
        self, state: np.ndarray, actions: np.ndarray, p: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        position, velocity = state[:, 0], state[:, 1]
        velocity = velocity + ((actions - 1) * p["force"] + np.cos(3 * position) * (-p["gravity"]))
        velocity = np.clip(velocity, -self.max_speed, self.max_speed)
        position = np.clip(position + velocity, self.min_position, self.max_position)
        # an inelastic wall at the left end
        velocity = np.where((position == self.min_position) & (velocity < 0), 0.0, velocity)
        terminated = (position >= self.goal_position) & (velocity >= 0)
        return np.stack([position, velocity], axis=1), terminated

    def _observe(self, state: np.ndarray) -> np.ndarray:
        return state.astype(np.float32)

    def _rewards(self, terminated: np.ndarray) -> np.ndarray:
        return np.full(terminated.shape[0], -1.0)
