"""Batched episode simulators: B episodes stepped at once, each with its own parameters.

CartPole, MountainCar and Acrobot are re-implemented in numpy so that one call steps every
running episode; they reproduce gymnasium's single envs exactly (same float64 operations in
the same order, same float32 observations, same reward / termination / TimeLimit rules, and
the same initial states for the same reset seeds). LunarLander (Box2D) has no numpy dynamics
and runs through gymnasium's ``SyncVectorEnv``.

Every simulator implements :class:`EpisodeSim`: a *queue* of N episodes (reset seed and
parameter values per episode) of which at most ``capacity`` run at a time. Rows of ``obs`` /
``ids`` are the running episodes; finished episodes leave the active set in :meth:`retire`,
which starts queued ones in their place.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from ccalib.envs.single import apply_shift, make_env
from ccalib.envs.specs import (
    PARAMETERS,
    TIME_LIMITS,
    check_env_id,
    check_physics,
    full_params,
)

ParamValues = Mapping[str, float | np.ndarray]


class EpisodeSim(ABC):
    """A batch of episodes of one env id, run in lock step (see module docstring)."""

    env_id: str
    obs_dim: int
    n_actions: int

    def __init__(self, physics: str = "consistent") -> None:
        check_physics(physics)
        self.physics = physics
        self.max_steps = TIME_LIMITS[self.env_id]

    @abstractmethod
    def begin(
        self, seeds: np.ndarray, params: ParamValues | None = None, capacity: int | None = None
    ) -> None:
        """Queue N episodes: ``seeds`` (N,) reset seeds, ``params`` scalars or (N,) arrays
        (unspecified parameters nominal), at most ``capacity`` running at once (None: all)."""

    @property
    @abstractmethod
    def ids(self) -> np.ndarray:
        """(B,) int64 queue index of each running episode, in row order."""

    @property
    @abstractmethod
    def obs(self) -> np.ndarray:
        """(B, obs_dim) float32 current observations of the running episodes."""

    @abstractmethod
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every running episode with ``actions`` (B,) int.

        Returns ``next_obs`` (B, obs_dim) float32, ``rewards`` (B,) float64,
        ``terminated`` (B,) bool, ``truncated`` (B,) bool (time limit reached).
        """

    @abstractmethod
    def retire(self, done: np.ndarray) -> None:
        """Drop the rows where ``done`` (B,) is True and start queued episodes."""

    @property
    @abstractmethod
    def finished(self) -> bool:
        """True when no episode is running or queued."""

    def reset(self, seeds: np.ndarray, **params: float | np.ndarray) -> np.ndarray:
        """Start len(seeds) episodes at once; returns their (B, obs_dim) initial observations."""
        self.begin(np.asarray(seeds), params)
        return self.obs

    def _check_actions(self, actions: np.ndarray, n_rows: int) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (n_rows,) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(
                f"actions must be a ({n_rows},) integer array, got shape {a.shape} dtype {a.dtype}"
            )
        if n_rows and (a.min() < 0 or a.max() >= self.n_actions):
            raise ValueError(
                f"actions must lie in [0, {self.n_actions - 1}] for {self.env_id}, "
                f"got values in [{a.min()}, {a.max()}]"
            )
        return a.astype(np.int64, copy=False)


def _check_seeds(seeds: np.ndarray) -> np.ndarray:
    s = np.asarray(seeds)
    if s.ndim != 1 or not np.issubdtype(s.dtype, np.integer) or (s.size and s.min() < 0):
        raise ValueError(f"seeds must be a 1-D array of non-negative ints, got {seeds!r}")
    return s.astype(np.int64)


def _check_capacity(capacity: int | None, n: int) -> int:
    if capacity is None:
        return n
    if int(capacity) < 1:
        raise ValueError(f"capacity={capacity!r} must be a positive int")
    return min(int(capacity), n)


class _NumpySim(EpisodeSim):
    """Shared book-keeping of the numpy simulators (queue, active rows, time limit)."""

    state_dim: int

    def begin(
        self, seeds: np.ndarray, params: ParamValues | None = None, capacity: int | None = None
    ) -> None:
        seeds = _check_seeds(seeds)
        n = seeds.shape[0]
        self._q_seeds = seeds
        self._q_params = self._derive(full_params(self.env_id, n, dict(params or {})))
        self._capacity = _check_capacity(capacity, max(n, 1))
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


def _uniform_per_seed(seeds: np.ndarray, low: float, high: float, size: int) -> np.ndarray:
    """(k,) seeds -> (k, size): ``seeding.np_random(s)[0].uniform(low, high, size)`` per seed,
    i.e. exactly the draws of gymnasium's ``Env.reset(seed=s)``."""
    out = np.empty((seeds.shape[0], size), dtype=np.float64)
    for j, s in enumerate(seeds):  # once per episode start, not per step
        rng, _ = seeding.np_random(int(s))
        out[j] = rng.uniform(low=low, high=high, size=(size,))
    return out


class BatchedCartPole(_NumpySim):
    """CartPole-v1 (Barto, Sutton & Anderson 1983; gymnasium ``CartPoleEnv``), Euler steps.

    ``physics="reference"`` keeps ``polemass_length`` = 0.05 and ``total_mass`` = 1.1 at their
    nominal values whatever the shift (as ``setattr`` in the thesis code did); ``"consistent"``
    recomputes them from the shifted masses and length (DESIGN §5).
    """

    env_id = "CartPole-v1"
    obs_dim = 4
    n_actions = 2
    state_dim = 4
    theta_threshold = 12 * 2 * math.pi / 360
    x_threshold = 2.4

    def _derive(self, params: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.physics == "consistent":
            total = params["masspole"] + params["masscart"]
            pml = params["masspole"] * params["length"]
        else:
            nom = {k: s.nominal for k, s in PARAMETERS[self.env_id].items()}
            n = params["length"].shape[0]
            total = np.full(n, nom["masspole"] + nom["masscart"])
            pml = np.full(n, nom["masspole"] * nom["length"])
        return {**params, "total_mass": total, "polemass_length": pml}

    def _initial_states(self, seeds: np.ndarray) -> np.ndarray:
        return _uniform_per_seed(seeds, -0.05, 0.05, 4)

    def _dynamics(
        self, state: np.ndarray, actions: np.ndarray, p: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        x, x_dot, theta, theta_dot = state.T
        force = np.where(actions == 1, p["force_mag"], -p["force_mag"])
        cos, sin = np.cos(theta), np.sin(theta)
        tm, pml = p["total_mass"], p["polemass_length"]
        # the operation order matches gymnasium's scalar code, so results are bit-identical
        temp = (force + pml * np.square(theta_dot) * sin) / tm
        thetaacc = (p["gravity"] * sin - cos * temp) / (
            p["length"] * (4.0 / 3.0 - p["masspole"] * np.square(cos) / tm)
        )
        xacc = temp - pml * thetaacc * cos / tm
        tau = p["tau"]
        new = np.stack(
            [
                x + tau * x_dot,
                x_dot + tau * xacc,
                theta + tau * theta_dot,
                theta_dot + tau * thetaacc,
            ],
            axis=1,
        )
        terminated = (
            (new[:, 0] < -self.x_threshold)
            | (new[:, 0] > self.x_threshold)
            | (new[:, 2] < -self.theta_threshold)
            | (new[:, 2] > self.theta_threshold)
        )
        return new, terminated

    def _observe(self, state: np.ndarray) -> np.ndarray:
        return state.astype(np.float32)

    def _rewards(self, terminated: np.ndarray) -> np.ndarray:
        return np.ones(terminated.shape[0], dtype=np.float64)


class BatchedMountainCar(_NumpySim):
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


def _wrap(x: np.ndarray, m: float, big_m: float) -> np.ndarray:
    """Vectorised gymnasium ``acrobot.wrap``: repeated +-(M - m) until m <= x <= M."""
    diff = big_m - m
    while True:
        above = x > big_m
        if not above.any():
            break
        x = np.where(above, x - diff, x)
    while True:
        below = x < m
        if not below.any():
            break
        x = np.where(below, x + diff, x)
    return x


def _sq(x: np.ndarray) -> np.ndarray:
    """x**2 as C ``pow(x, 2)``, which gymnasium's scalar ``x**2`` calls; ``np.square`` (x*x)
    differs in the last bit for ~0.1 % of inputs."""
    return np.float_power(x, 2)


class BatchedAcrobot(_NumpySim):
    """Acrobot-v1 (Sutton 1996; gymnasium ``AcrobotEnv``, "book" dynamics, one RK4 step of
    dt = 0.2, angle wrapping, velocity bounds). Reward -1 per step, 0 on reaching the goal."""

    env_id = "Acrobot-v1"
    obs_dim = 6
    n_actions = 3
    state_dim = 4
    dt = 0.2
    link_moi = 1.0
    max_vel_1 = 4 * np.pi
    max_vel_2 = 9 * np.pi
    torques = np.array([-1.0, 0.0, 1.0])

    def _initial_states(self, seeds: np.ndarray) -> np.ndarray:
        # gymnasium stores the initial state as float32
        return _uniform_per_seed(seeds, -0.1, 0.1, 4).astype(np.float32).astype(np.float64)

    @staticmethod
    def _dsdt(s: np.ndarray, a: np.ndarray, p: dict[str, np.ndarray], moi: float) -> np.ndarray:
        """Time derivative of (theta1, theta2, dtheta1, dtheta2): (B, 4) -> (B, 4)."""
        m1, m2 = p["LINK_MASS_1"], p["LINK_MASS_2"]
        l1, lc1, lc2 = p["LINK_LENGTH_1"], p["LINK_COM_POS_1"], p["LINK_COM_POS_2"]
        i1 = i2 = moi
        g = 9.8
        theta1, theta2, dtheta1, dtheta2 = s.T
        pi = np.pi
        d1 = m1 * _sq(lc1) + m2 * (_sq(l1) + _sq(lc2) + 2 * l1 * lc2 * np.cos(theta2)) + i1 + i2
        d2 = m2 * (_sq(lc2) + l1 * lc2 * np.cos(theta2)) + i2
        phi2 = m2 * lc2 * g * np.cos(theta1 + theta2 - pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * _sq(dtheta2) * np.sin(theta2)
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * np.sin(theta2)
            + (m1 * lc1 + m2 * l1) * g * np.cos(theta1 - pi / 2)
            + phi2
        )
        ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * _sq(dtheta1) * np.sin(theta2) - phi2) / (
            m2 * _sq(lc2) + i2 - _sq(d2) / d1
        )
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        return np.stack([dtheta1, dtheta2, ddtheta1, ddtheta2], axis=1)

    def _dynamics(
        self, state: np.ndarray, actions: np.ndarray, p: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        torque = self.torques[actions]
        dt = self.dt
        dt2 = dt / 2.0
        k1 = self._dsdt(state, torque, p, self.link_moi)
        k2 = self._dsdt(state + dt2 * k1, torque, p, self.link_moi)
        k3 = self._dsdt(state + dt2 * k2, torque, p, self.link_moi)
        k4 = self._dsdt(state + dt * k3, torque, p, self.link_moi)
        ns = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        ns[:, 0] = _wrap(ns[:, 0], -np.pi, np.pi)
        ns[:, 1] = _wrap(ns[:, 1], -np.pi, np.pi)
        ns[:, 2] = np.minimum(np.maximum(ns[:, 2], -self.max_vel_1), self.max_vel_1)
        ns[:, 3] = np.minimum(np.maximum(ns[:, 3], -self.max_vel_2), self.max_vel_2)
        terminated = -np.cos(ns[:, 0]) - np.cos(ns[:, 1] + ns[:, 0]) > 1.0
        return ns, terminated

    def _observe(self, state: np.ndarray) -> np.ndarray:
        s0, s1 = state[:, 0], state[:, 1]
        cols = [np.cos(s0), np.sin(s0), np.cos(s1), np.sin(s1), state[:, 2], state[:, 3]]
        return np.stack(cols, axis=1).astype(np.float32)

    def _observe_initial(self, state: np.ndarray) -> np.ndarray:
        # gymnasium's reset state is float32, so its first cos / sin are float32 operations,
        # which round differently from float64-then-cast in about 1 of 10^4 draws
        return self._observe(state.astype(np.float32))

    def _rewards(self, terminated: np.ndarray) -> np.ndarray:
        return np.where(terminated, 0.0, -1.0)


class VectorLunarLander(EpisodeSim):
    """LunarLander-v3 episodes through gymnasium's ``SyncVectorEnv`` (autoreset disabled).

    A pool of ``capacity`` sub-envs (default 64) works through the queue: when an episode
    ends its sub-env is given the next queued episode's parameters and reset with that
    episode's seed (``reset_mask``). Sub-envs with no work left are reset with seed 0 and
    stepped with action 0; their results are discarded.
    """

    env_id = "LunarLander-v3"
    obs_dim = 8
    n_actions = 4
    default_capacity = 64
    _vec: SyncVectorEnv | None = None

    def begin(
        self, seeds: np.ndarray, params: ParamValues | None = None, capacity: int | None = None
    ) -> None:
        seeds = _check_seeds(seeds)
        n = seeds.shape[0]
        self._q_seeds = seeds
        self._q_params = full_params(self.env_id, n, dict(params or {}))
        width = _check_capacity(self.default_capacity if capacity is None else capacity, max(n, 1))
        physics = self.physics
        if self._vec is None or self._vec.num_envs != width:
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
        """Close the sub-envs."""
        if self._vec is not None:
            self._vec.close()
            self._vec = None


_SIMS: dict[str, type[EpisodeSim]] = {
    "CartPole-v1": BatchedCartPole,
    "MountainCar-v0": BatchedMountainCar,
    "Acrobot-v1": BatchedAcrobot,
    "LunarLander-v3": VectorLunarLander,
}


def make_sim(env_id: str, physics: str = "consistent") -> EpisodeSim:
    """The batched simulator of ``env_id`` (numpy dynamics, or a vector env for LunarLander)."""
    check_env_id(env_id)
    return _SIMS[env_id](physics)
