""":class:`NumpySim`: the queue and active-row book-keeping shared by the numpy simulators.

Subclasses supply the dynamics (initial states, one step, observations, rewards) as
vectorised float64 numpy code that reproduces gymnasium's scalar env exactly.
"""

from __future__ import annotations

from abc import abstractmethod

import numpy as np
from gymnasium.utils import seeding

from ccalib.envs.sim_base import EpisodeSim, ParamValues, check_capacity, check_seeds
from ccalib.envs.specs import full_params


class NumpySim(EpisodeSim):
    """Shared book-keeping of the numpy simulators (queue, active rows, time limit)."""

    state_dim: int

    def begin(
        self, seeds: np.ndarray, params: ParamValues | None = None, capacity: int | None = None
    ) -> None:
        seeds = check_seeds(seeds)
        n = seeds.shape[0]
        self._q_seeds = seeds
        self._q_params = self._derive(full_params(self.env_id, n, dict(params or {})))
        self._capacity = check_capacity(capacity, max(n, 1))
        self._next = 0
        self._state = np.empty((0, self.state_dim), dtype=np.float64)
        self._params = {k: v[:0] for k, v in self._q_params.items()}
        self._ids = np.empty(0, dtype=np.int64)
        self._elapsed = np.empty(0, dtype=np.int64)
        self._obs = np.empty((0, self.obs_dim), dtype=np.float32)
        self._start(min(self._capacity, n))

    def _derive(self, params: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Add derived per-episode quantities (e.g. CartPole's total mass); default none."""
        return params

    def _start(self, k: int) -> None:
        if k <= 0:
            return
        idx = np.arange(self._next, self._next + k)
        self._next += k
        init = self._initial_states(self._q_seeds[idx])
        self._state = np.concatenate([self._state, init])
        self._params = {
            name: np.concatenate([self._params[name], q[idx]]) for name, q in self._q_params.items()
        }
        self._ids = np.concatenate([self._ids, idx])
        self._elapsed = np.concatenate([self._elapsed, np.zeros(k, dtype=np.int64)])
        self._obs = np.concatenate([self._obs, self._observe_initial(init)])

    @property
    def ids(self) -> np.ndarray:
        return self._ids

    @property
    def obs(self) -> np.ndarray:
        return self._obs

    @property
    def finished(self) -> bool:
        return self._ids.size == 0 and self._next >= self._q_seeds.shape[0]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        a = self._check_actions(actions, self._ids.shape[0])
        self._state, terminated = self._dynamics(self._state, a, self._params)
        self._elapsed += 1
        # gymnasium's TimeLimit: truncated once elapsed >= max_episode_steps (even if terminated)
        truncated = self._elapsed >= self.max_steps
        self._obs = self._observe(self._state)
        return self._obs, self._rewards(terminated), terminated, truncated

    def close(self) -> None:
        """Nothing to release: a numpy simulator holds only arrays."""

    def retire(self, done: np.ndarray) -> None:
        done = np.asarray(done, dtype=bool)
        if done.shape != self._ids.shape:
            raise ValueError(f"done has shape {done.shape}, expected {self._ids.shape}")
        if done.any():
            keep = ~done
            self._state = self._state[keep]
            self._params = {k: v[keep] for k, v in self._params.items()}
            self._ids = self._ids[keep]
            self._elapsed = self._elapsed[keep]
            self._obs = self._obs[keep]
        free = self._capacity - self._ids.shape[0]
        self._start(min(free, self._q_seeds.shape[0] - self._next))

    @abstractmethod
    def _initial_states(self, seeds: np.ndarray) -> np.ndarray:
        """(k,) seeds -> (k, state_dim) float64 states, as gymnasium's reset(seed=s)."""

    @abstractmethod
    def _dynamics(
        self, state: np.ndarray, actions: np.ndarray, p: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """(B, state_dim), (B,) -> next (B, state_dim) float64 state, (B,) terminated."""

    @abstractmethod
    def _observe(self, state: np.ndarray) -> np.ndarray:
        """(B, state_dim) -> (B, obs_dim) float32 observations."""

    def _observe_initial(self, state: np.ndarray) -> np.ndarray:
        """The observations right after reset (an env may compute them differently)."""
        return self._observe(state)

    @abstractmethod
    def _rewards(self, terminated: np.ndarray) -> np.ndarray:
        """(B,) terminated -> (B,) float64 rewards."""


def uniform_per_seed(seeds: np.ndarray, low: float, high: float, size: int) -> np.ndarray:
    """(k,) seeds -> (k, size): ``seeding.np_random(s)[0].uniform(low, high, size)`` per seed,
    i.e. exactly the draws of gymnasium's ``Env.reset(seed=s)``."""
    out = np.empty((seeds.shape[0], size), dtype=np.float64)
    for j, s in enumerate(seeds):  # once per episode start, not per step
        rng, _ = seeding.np_random(int(s))
        out[j] = rng.uniform(low=low, high=high, size=(size,))
    return out
