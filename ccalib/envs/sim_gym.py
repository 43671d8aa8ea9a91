"""Any :class:`~ccalib.envs.custom.GymEnv` as an :class:`EpisodeSim` over gymnasium's
``SyncVectorEnv`` (no exact batched dynamics exist for it); :meth:`VectorGymEnv.close`
closes the sub-envs."""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from ccalib.envs.custom import GymEnv, set_attribute
from ccalib.envs.sim_base import EpisodeSim, ParamValues, check_capacity, check_seeds


class VectorGymEnv(EpisodeSim):
    """Episodes of ``env`` through ``SyncVectorEnv`` (autoreset disabled): a pool of
    ``capacity`` sub-envs (default 64) works through the queue; a free sub-env gets the next queued episode's shift
    value and is reset with that episode's seed. An attribute shift is set on the sub-env; a
    keyword shift rebuilds the sub-env when its value changes. Idle sub-envs are reset with
    seed 0 and stepped with action 0; their results are discarded. Episodes end when the env
    terminates or truncates (its registered ``TimeLimit``)."""

    default_capacity = 64
    _vec: SyncVectorEnv | None = None

    def __init__(self, env: GymEnv, physics: str = "consistent") -> None:
        if physics != "consistent":
            raise ValueError(f"physics={physics!r}: a gymnasium env has one physics: consistent")
        self.physics = physics
        self.env = env
        self.env_id = env.id
        probe = env.make()
        self.obs_dim = int(np.prod(probe.observation_space.shape or (1,)))
        self.n_actions = int(probe.action_space.n)  # type: ignore[attr-defined]
        probe.close()
        self.max_steps = 0  # the env's own TimeLimit truncates

    def begin(
        self, seeds: np.ndarray, params: ParamValues | None = None, capacity: int | None = None
    ) -> None:
        seeds = check_seeds(seeds)
        n = seeds.shape[0]
        params = dict(params or {})
        if len(params) > 1:
            raise ValueError(f"one shift parameter at a time, got {sorted(params)}")
        self._param = next(iter(params), None)
        self._q_seeds = seeds
        self._q_values = (
            None
            if self._param is None
            else np.broadcast_to(np.asarray(params[self._param], dtype=np.float64), (n,)).copy()
        )
        width = check_capacity(self.default_capacity if capacity is None else capacity, max(n, 1))
        if self._vec is not None and self._vec.num_envs != width:
            self.close()
        if self._vec is None:
            self._vec = SyncVectorEnv(
                [self.env.make for _ in range(width)], autoreset_mode=AutoresetMode.DISABLED
            )
            self._built_with: list[float | None] = [None] * width  # keyword value of each sub-env
        self._slot_ids = np.full(width, -1, dtype=np.int64)
        self._next = 0
        self._ended = np.zeros(width, dtype=bool)
        self._fill(np.ones(width, dtype=bool))

    def _shift(self, slot: int, value: float) -> None:
        """Give sub-env ``slot`` the shift ``value`` of its next episode."""
        assert self._param is not None
        envs = self._pool().envs
        if self.env.shift == "attribute":
            set_attribute(envs[slot], self._param, value)
        elif self._built_with[slot] != value:
            envs[slot].close()  # the vector env steps envs[i]: swap in one built with the value
            envs[slot] = self.env.make(**{self._param: value})
            self._built_with[slot] = value

    def _fill(self, free: np.ndarray) -> None:
        n = self._q_seeds.shape[0]
        seeds: list[int | None] = [None] * self._slot_ids.shape[0]
        for slot in np.flatnonzero(free):
            if self._next < n:
                j = self._next
                self._next += 1
                self._slot_ids[slot] = j
                seeds[slot] = int(self._q_seeds[j])
                if self._q_values is not None:
                    self._shift(int(slot), float(self._q_values[j]))
            else:
                self._slot_ids[slot] = -1
                seeds[slot] = 0
        obs, _ = self._pool().reset(seed=seeds, options={"reset_mask": free.copy()})
        self._all_obs = np.asarray(obs, dtype=np.float32).reshape(len(seeds), -1)

    def _pool(self) -> SyncVectorEnv:
        if self._vec is None:
            raise ValueError("VectorGymEnv: call begin() (or reset()) before stepping")
        return self._vec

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
        self._all_obs = np.asarray(obs, dtype=np.float32).reshape(full.shape[0], -1)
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
