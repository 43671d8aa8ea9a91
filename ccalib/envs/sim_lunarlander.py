"""LunarLander-v3 (Box2D, no numpy dynamics) as an :class:`EpisodeSim` over a pool of
*unwrapped* gymnasium envs; :meth:`VectorLunarLander.close` closes them.

Only sub-envs with a live episode are stepped. The engine does, once per batch, what
``gymnasium.make``'s wrapper stack does per env and step: the time limit (``TimeLimit``:
truncated once ``elapsed >= max_steps``, also when terminated), the action check
(``EpisodeSim._check_actions``, in place of ``LunarLander.step``'s per-step assert) and the per-env engine powers (``EnginePowerWrapper``: the
module globals gymnasium reads inside ``step``). ``OrderEnforcing`` and the passive env
checker change no value. Each episode is therefore float-exact the episode of
``make_env(env_id, **params)`` reset with the same seed (tests/envs/test_sim_lunarlander.py).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d import lunar_lander as _ll

from ccalib.envs.sim_base import EpisodeSim, ParamValues, check_capacity, check_seeds
from ccalib.envs.single import apply_shift, make_env
from ccalib.envs.specs import full_params

_ENGINE_PARAMS = ("main_engine_power", "side_engine_power")


class CheckedActions(gym.spaces.Discrete):
    """The pool envs' action space: the engine checks every batch of actions once
    (``EpisodeSim._check_actions``), so the assert in ``LunarLander.step`` need not."""

    def contains(self, x: object) -> bool:
        return True


class LanderPool:
    """``width`` unwrapped LunarLander-v3 envs built as :func:`make_env` builds them."""

    def __init__(self, width: int, physics: str) -> None:
        self.envs: list[gym.Env] = [
            make_env("LunarLander-v3", physics).unwrapped for _ in range(width)
        ]
        for env in self.envs:
            env.action_space = CheckedActions(4)
        self.closed = False

    @property
    def num_envs(self) -> int:
        return len(self.envs)

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.closed = True


class VectorLunarLander(EpisodeSim):
    """LunarLander-v3 episodes on a pool of ``capacity`` unwrapped envs (default 64).

    When an episode ends its sub-env is given the next queued episode's parameters and reset
    with that episode's seed; sub-envs with no work left are not stepped.

    The pool lives from the first :meth:`begin` until :meth:`close` (or the end of a ``with``
    block); a later ``begin`` after ``close`` builds a new one.
    """

    env_id = "LunarLander-v3"
    obs_dim = 8
    n_actions = 4
    default_capacity = 64
    _pool_envs: LanderPool | None = None

    def begin(
        self, seeds: np.ndarray, params: ParamValues | None = None, capacity: int | None = None
    ) -> None:
        seeds = check_seeds(seeds)
        n = seeds.shape[0]
        self._q_seeds = seeds
        q_params = full_params(self.env_id, n, dict(params or {}))
        self._q_engine = {k: q_params.pop(k).tolist() for k in _ENGINE_PARAMS}
        self._q_world = q_params  # parameters set on the env before its reset
        width = check_capacity(self.default_capacity if capacity is None else capacity, max(n, 1))
        if self._pool_envs is not None and self._pool_envs.num_envs != width:
            self.close()  # a pool of another width: release it before building the new one
        if self._pool_envs is None:
            self._pool_envs = LanderPool(width, self.physics)
        self._slot_ids = np.full(width, -1, dtype=np.int64)
        self._elapsed = np.zeros(width, dtype=np.int64)
        self._all_obs = np.zeros((width, self.obs_dim), dtype=np.float32)
        self._main = [_ll.MAIN_ENGINE_POWER] * width  # per-slot engine powers
        self._side = [_ll.SIDE_ENGINE_POWER] * width
        self._next = 0
        self._fill(np.arange(width))

    def _pool(self) -> LanderPool:
        if self._pool_envs is None:
            raise ValueError("VectorLunarLander: call begin() (or reset()) before stepping")
        return self._pool_envs

    def _fill(self, free_slots: np.ndarray) -> None:
        """Start the next queued episodes on ``free_slots`` (slot order); the rest stay idle."""
        envs = self._pool().envs
        for slot in free_slots.tolist():
            if self._next >= self._q_seeds.shape[0]:
                break
            j = self._next
            self._next += 1
            env = envs[slot]
            apply_shift(
                env,
                self.env_id,
                self.physics,
                **{k: float(v[j]) for k, v in self._q_world.items()},
            )
            self._main[slot] = self._q_engine["main_engine_power"][j]
            self._side[slot] = self._q_engine["side_engine_power"][j]
            obs, _ = env.reset(seed=int(self._q_seeds[j]))
            self._all_obs[slot] = obs
            self._slot_ids[slot] = j
            self._elapsed[slot] = 0
        self._rows = np.flatnonzero(self._slot_ids >= 0)

    @property
    def ids(self) -> np.ndarray:
        return self._slot_ids[self._rows]

    @property
    def obs(self) -> np.ndarray:
        return self._all_obs[self._rows]

    @property
    def finished(self) -> bool:
        return self._rows.size == 0 and self._next >= self._q_seeds.shape[0]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        rows = self._rows
        a = self._check_actions(actions, rows.shape[0])
        rewards = np.empty(rows.shape[0], dtype=np.float64)
        terminated = np.empty(rows.shape[0], dtype=bool)
        envs, all_obs, main, side = self._pool().envs, self._all_obs, self._main, self._side
        saved = (_ll.MAIN_ENGINE_POWER, _ll.SIDE_ENGINE_POWER)
        try:
            for k, (slot, action) in enumerate(zip(rows.tolist(), a.tolist(), strict=True)):
                # what EnginePowerWrapper does around each step (single-threaded use)
                _ll.MAIN_ENGINE_POWER, _ll.SIDE_ENGINE_POWER = main[slot], side[slot]
                all_obs[slot], rewards[k], terminated[k], _, _ = envs[slot].step(action)
        finally:
            _ll.MAIN_ENGINE_POWER, _ll.SIDE_ENGINE_POWER = saved
        self._elapsed[rows] += 1
        # gymnasium's TimeLimit: truncated once elapsed >= max_episode_steps (even if terminated)
        truncated = self._elapsed[rows] >= self.max_steps
        return all_obs[rows], rewards, terminated, truncated

    def retire(self, done: np.ndarray) -> None:
        rows = self._rows
        done = np.asarray(done, dtype=bool)
        if done.shape != rows.shape:
            raise ValueError(f"done has shape {done.shape}, expected {rows.shape}")
        free = rows[done]
        self._slot_ids[free] = -1
        self._fill(free)

    def close(self) -> None:
        """Close the sub-envs (idempotent)."""
        if self._pool_envs is not None:
            self._pool_envs.close()
            self._pool_envs = None
