"""LunarLander-v3 (Box2D, no numpy dynamics) as an :class:`EpisodeSim` over a pool of
*unwrapped* gymnasium envs; :meth:`VectorLunarLander.close` closes them.

Only sub-envs with a live episode are stepped, each by :func:`lander_step`: gymnasium's
``LunarLander.step`` in the same float operations, without its per-step overheads (16 % less
CPU per evaluation; the Box2D world step is what remains). The engine does, once per batch,
what ``gymnasium.make``'s wrapper stack does per env and step: the time limit (``TimeLimit``:
truncated once ``elapsed >= max_steps``, also when terminated), the action check
(``EpisodeSim._check_actions``, in place of ``LunarLander.step``'s per-step assert) and the
per-env engine powers (``EnginePowerWrapper``'s values, passed to :func:`lander_step`).
``OrderEnforcing`` and the passive env checker change no value. Each episode is therefore
float-exact the episode of ``make_env(env_id, **params)`` reset with the same seed
(tests/envs/test_sim_lunarlander.py).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d import lunar_lander as _ll

from ccalib.envs.sim_base import EpisodeSim, ParamValues, check_capacity, check_seeds
from ccalib.envs.single import apply_shift, make_env
from ccalib.envs.specs import full_params

_ENGINE_PARAMS = ("main_engine_power", "side_engine_power")


# the constants LunarLander.step computes from gymnasium's module globals, once
_SCALE = _ll.SCALE
_MAIN_Y = _ll.MAIN_ENGINE_Y_LOCATION / _ll.SCALE
_SIDE_AWAY = _ll.SIDE_ENGINE_AWAY
_SIDE_HEIGHT = _ll.SIDE_ENGINE_HEIGHT
_HALF_W = _ll.VIEWPORT_W / _ll.SCALE / 2
_HALF_H = _ll.VIEWPORT_H / _ll.SCALE / 2
_LEG_DOWN = _ll.LEG_DOWN / _ll.SCALE
_FPS = _ll.FPS
_DT = 1.0 / _ll.FPS


def lander_step(
    env: Any, action: int, main_power: float, side_power: float, obs_out: np.ndarray
) -> tuple[float, bool]:
    """``LunarLander.step(action)`` of a discrete, non-rendering LunarLander-v3 with engine
    powers ``main_power`` / ``side_power`` (``lunar_lander.py`` of gymnasium 1.4, the locked
    version): the same operations in the same order, so the same floats, without its overheads
    (numpy scalars, the action assert, the module-global engine powers). Writes the (8,)
    observation into ``obs_out`` (float32, as ``np.array(state, dtype=np.float32)``) and
    returns (reward, terminated). ``action`` must be 0-3 (the engine checks each batch).
    Bit-equal to the installed gymnasium's step: tests/envs/test_sim_lunarlander.py."""
    lander, legs = env.lander, env.legs
    if env.enable_wind and not (legs[0].ground_contact or legs[1].ground_contact):
        wind_mag = (
            math.tanh(math.sin(0.02 * env.wind_idx) + (math.sin(math.pi * 0.01 * env.wind_idx)))
            * env.wind_power
        )
        env.wind_idx += 1
        lander.ApplyForceToCenter((wind_mag, 0.0), True)
        torque_mag = (
            math.tanh(math.sin(0.02 * env.torque_idx) + (math.sin(math.pi * 0.01 * env.torque_idx)))
            * env.turbulence_power
        )
        env.torque_idx += 1
        lander.ApplyTorque(torque_mag, True)
    angle = lander.angle
    tip0, tip1 = math.sin(angle), math.cos(angle)
    side0, side1 = -tip1, tip0
    # the two dispersion draws of every step, fired or not: Generator.uniform(-1, 1) is
    # -1 + 2 * next_double (numpy's random_uniform), so the same doubles at a quarter the cost
    rng = env.np_random
    d0 = (-1.0 + 2.0 * rng.random()) / _SCALE
    d1 = (-1.0 + 2.0 * rng.random()) / _SCALE
    m_power = 0.0
    if action == 2:  # main engine
        m_power = 1.0  # a discrete engine fires at full power: gymnasium's "* m_power" is exact
        below = _MAIN_Y + 2 * d0
        ox = tip0 * below + side0 * d1
        oy = -tip1 * below - side1 * d1
        pos = lander.position
        impulse_pos = (pos[0] + ox, pos[1] + oy)
        lander.ApplyLinearImpulse((-ox * main_power, -oy * main_power), impulse_pos, True)
    s_power = 0.0
    if action == 1 or action == 3:  # side engines: 1 left, 3 right
        s_power = 1.0
        away = 3 * d1 + (action - 2) * _SIDE_AWAY / _SCALE
        ox = tip0 * d0 + side0 * away
        oy = -tip1 * d0 - side1 * away
        pos = lander.position
        impulse_pos = (pos[0] + ox - tip0 * 17 / _SCALE, pos[1] + oy + tip1 * _SIDE_HEIGHT / _SCALE)
        lander.ApplyLinearImpulse((-ox * side_power, -oy * side_power), impulse_pos, True)
    env.world.Step(_DT, 6 * 30, 2 * 30)
    pos = lander.position
    vel = lander.linearVelocity
    s0 = (pos.x - _HALF_W) / _HALF_W
    s1 = (pos.y - (env.helipad_y + _LEG_DOWN)) / _HALF_H
    s2 = vel.x * _HALF_W / _FPS
    s3 = vel.y * _HALF_H / _FPS
    s4 = lander.angle
    s5 = 20.0 * lander.angularVelocity / _FPS
    s6 = 1.0 if legs[0].ground_contact else 0.0
    s7 = 1.0 if legs[1].ground_contact else 0.0
    obs_out[:] = (s0, s1, s2, s3, s4, s5, s6, s7)
    # math.sqrt and np.sqrt are both correctly rounded: the same double
    shaping = (
        -100 * math.sqrt(s0 * s0 + s1 * s1)
        - 100 * math.sqrt(s2 * s2 + s3 * s3)
        - 100 * abs(s4)
        + 10 * s6
        + 10 * s7
    )
    reward = 0.0 if env.prev_shaping is None else shaping - env.prev_shaping
    env.prev_shaping = shaping
    reward -= m_power * 0.30
    reward -= s_power * 0.03
    terminated = False
    if env.game_over or abs(s0) >= 1.0:
        terminated, reward = True, -100.0
    if not lander.awake:
        terminated, reward = True, +100.0
    return reward, terminated


class LanderPool:
    """``width`` unwrapped LunarLander-v3 envs built as :func:`make_env` builds them."""

    def __init__(self, width: int, physics: str) -> None:
        self.envs: list[gym.Env] = [
            make_env("LunarLander-v3", physics).unwrapped for _ in range(width)
        ]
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
        for k, (slot, action) in enumerate(zip(rows.tolist(), a.tolist(), strict=True)):
            rewards[k], terminated[k] = lander_step(
                envs[slot], action, main[slot], side[slot], all_obs[slot]
            )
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
