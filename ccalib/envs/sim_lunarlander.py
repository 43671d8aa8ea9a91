"""LunarLander-v3 (Box2D, no numpy dynamics) as an :class:`EpisodeSim` over gymnasium's
``SyncVectorEnv``; :meth:`VectorLunarLander.close` closes the sub-envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from ccalib.envs.sim_base import EpisodeSim, ParamValues, check_capacity, check_seeds
from ccalib.envs.single import apply_shift, make_env
from ccalib.envs.specs import full_params


class VectorLunarLander(EpisodeSim):
    """LunarLander-v3 episodes through gymnasium's ``SyncVectorEnv`` (autoreset disabled).

    A pool of ``capacity`` sub-envs (default 64) works through the queue: when an episode
    ends its sub-env is given the next queued episode's parameters and reset with that
    episode's seed (``reset_mask``). Sub-envs with no work left are reset with seed 0 and
    stepped with action 0; their results are discarded.

    The pool lives from the first :meth:`begin` until :meth:`close` (or the end of a ``with``
    block); a later ``begin`` after ``close`` builds a new one.
    """

    env_id = "LunarLander-v3"
    obs_dim = 8
    n_actions = 4
    default_capacity = 64
    _vec: SyncVectorEnv | None = None

    def begin(
        self, seeds: np.ndarray, params: ParamValues | None = None, capacity: int | None = None
    ) -> None:
        seeds = check_seeds(seeds)
        n = seeds.shape[0]
        self._q_seeds = seeds
        self._q_params = full_params(self.env_id, n, dict(params or {}))
        width = check_capacity(self.default_capacity if capacity is None else capacity, max(n, 1))
        physics = self.physics
        if self._vec is not None and self._vec.num_envs != width:
            self.close()  # a pool of another width: release it before building the new one
        if self._vec is None:
            self._vec = SyncVectorEnv(
                [lambda: make_env(self.env_id, physics) for _ in range(width)],
                autoreset_mode=AutoresetMode.DISABLED,
            )
        self._slot_ids = np.full(width, -1, dtype=np.int64)
        self._next = 0
        self._ended = np.zeros(width, dtype=bool)
        self._fill(np.ones(width, dtype=bool))

    def _pool(self) -> SyncVectorEnv:
        if self._vec is None:
            raise ValueError("VectorLunarLander: call begin() (or reset()) before stepping")
        return self._vec

    def _fill(self, free: np.ndarray) -> None:
        """Give each free sub-env the next queued episode (or idle work) and reset it."""
        n = self._q_seeds.shape[0]
        seeds: list[int | None] = [None] * self._slot_ids.shape[0]
        for slot in np.flatnonzero(free):
            sub: gym.Env = self._pool().envs[slot]
            if self._next < n:
                j = self._next
                self._next += 1
                self._slot_ids[slot] = j
                seeds[slot] = int(self._q_seeds[j])
                apply_shift(
                    sub,
                    self.env_id,
                    self.physics,
                    **{k: float(v[j]) for k, v in self._q_params.items()},
                )
            else:
                self._slot_ids[slot] = -1
                seeds[slot] = 0
        obs, _ = self._pool().reset(seed=seeds, options={"reset_mask": free.copy()})
        self._all_obs = np.asarray(obs, dtype=np.float32)

    @property
    def _active(self) -> np.ndarray:
        return np.flatnonzero(self._slot_ids >= 0)

    @property
    def ids(self) -> np.ndarray:
        return self._slot_ids[self._active]

    @property
    def obs(self) -> np.ndarray:
        return self._all_obs[self._active]

    @property
    def finished(self) -> bool:
        return not (self._slot_ids >= 0).any() and self._next >= self._q_seeds.shape[0]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        active = self._active
        a = self._check_actions(actions, active.shape[0])
        full = np.zeros(self._slot_ids.shape[0], dtype=np.int64)
        full[active] = a
        obs, rewards, term, trunc, _ = self._pool().step(full)
        self._all_obs = np.asarray(obs, dtype=np.float32)
        self._ended = np.asarray(term) | np.asarray(trunc)
        return (
            self._all_obs[active],
            np.asarray(rewards, dtype=np.float64)[active],
            np.asarray(term, dtype=bool)[active],
            np.asarray(trunc, dtype=bool)[active],
        )

    def retire(self, done: np.ndarray) -> None:
        active = self._active
        done = np.asarray(done, dtype=bool)
        if done.shape != active.shape:
            raise ValueError(f"done has shape {done.shape}, expected {active.shape}")
        free = np.zeros(self._slot_ids.shape[0], dtype=bool)
        free[active[done]] = True
        self._slot_ids[free] = -1
        # idle sub-envs whose filler episode ended must be reset before the next step
        free |= self._ended & (self._slot_ids < 0)
        if free.any() and not self.finished:
            self._fill(free)

    def close(self) -> None:
        """Close the sub-envs (idempotent)."""
        if self._vec is not None:
            self._vec.close()
            self._vec = None
