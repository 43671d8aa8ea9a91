"""Single gymnasium environments with physical shifts applied (thesis §5.1).

Two physics modes (docs/semantics.md#cartpole-length-shift-physics):

- ``"reference"`` reproduces the thesis code: ``setattr`` on the unwrapped env only, so
  quantities that gymnasium derives once in ``__init__`` (CartPole's ``polemass_length``
  and ``total_mass``) keep their nominal values.
- ``"consistent"`` (default) also recomputes those derived quantities.

MountainCar, Acrobot and LunarLander read their parameters at every step (or, for
LunarLander's gravity, when ``reset`` rebuilds the Box2D world), so both modes coincide there.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
from gymnasium.envs.box2d import lunar_lander as _ll

from ccalib.envs.specs import check_env_id, check_physics, validate_shift

_ENGINE_GLOBALS = {
    "main_engine_power": "MAIN_ENGINE_POWER",
    "side_engine_power": "SIDE_ENGINE_POWER",
}


@contextmanager
def _engine_powers(main: float, side: float) -> Iterator[None]:
    """Temporarily set gymnasium's module-level LunarLander engine powers.

    gymnasium reads ``MAIN_ENGINE_POWER`` / ``SIDE_ENGINE_POWER`` as module globals inside
    ``step``; swapping them for the duration of one call gives each env its own value
    (single-threaded use; AsyncVectorEnv workers are separate processes).
    """
    saved = (_ll.MAIN_ENGINE_POWER, _ll.SIDE_ENGINE_POWER)
    _ll.MAIN_ENGINE_POWER, _ll.SIDE_ENGINE_POWER = main, side
    try:
        yield
    finally:
        _ll.MAIN_ENGINE_POWER, _ll.SIDE_ENGINE_POWER = saved


class EnginePowerWrapper(gym.Wrapper):
    """LunarLander with its own main / side engine power (nominal 13.0 / 0.6)."""

    def __init__(self, env: gym.Env, main_engine_power: float, side_engine_power: float):
        super().__init__(env)
        self.main_engine_power = float(main_engine_power)
        self.side_engine_power = float(side_engine_power)

    def step(self, action: Any) -> Any:
        with _engine_powers(self.main_engine_power, self.side_engine_power):
            return self.env.step(action)


def apply_shift(env: gym.Env, env_id: str, physics: str = "consistent", **params: float) -> None:
    """Set shifted parameters on an already-made env of ``env_id`` (in place).

    Validates every value first (ValueError naming the parameter and its range). For
    LunarLander engine powers the env must be wrapped by :class:`EnginePowerWrapper`
    (``make_env`` does that); gravity and wind take effect at the next ``reset``.
    """
    check_env_id(env_id)
    check_physics(physics)
    for name, value in params.items():
        validate_shift(env_id, name, value)
    base = env.unwrapped
    for name, value in params.items():
        if name in _ENGINE_GLOBALS:
            env.set_wrapper_attr(name, float(value))
        else:
            setattr(base, name, float(value))
    if env_id == "LunarLander-v3" and ("wind_power" in params or "turbulence_power" in params):
        # gymnasium's constructor default is wind off; a positive wind or turbulence turns it on
        base.enable_wind = bool(base.wind_power > 0 or base.turbulence_power > 0)  # type: ignore[attr-defined]
    if physics == "consistent" and env_id == "CartPole-v1":
        # derived once in CartPoleEnv.__init__; recompute in the same order of operations
        base.total_mass = base.masspole + base.masscart  # type: ignore[attr-defined]
        base.polemass_length = base.masspole * base.length  # type: ignore[attr-defined]


def make_env(env_id: str, physics: str = "consistent", **params: float) -> gym.Env:
    """``gymnasium.make(env_id)`` with the shifts ``params`` applied.

    Example: ``make_env("CartPole-v1", length=0.8)``. LunarLander gravity is accepted in
    [-20, 0) in both modes: gymnasium's constructor refuses g <= -12, so the env is built at
    its nominal gravity and the attribute that ``reset`` uses to build the Box2D world is set.
    Raises ValueError for unknown env ids / parameters / physics modes and out-of-range values.
    """
    check_env_id(env_id)
    check_physics(physics)
    for name, value in params.items():
        validate_shift(env_id, name, value)
    env = gym.make(env_id)
    if env_id == "LunarLander-v3":
        env = EnginePowerWrapper(env, _ll.MAIN_ENGINE_POWER, _ll.SIDE_ENGINE_POWER)
        env.unwrapped.wind_power = 0.0  # type: ignore[attr-defined]
        env.unwrapped.turbulence_power = 0.0  # type: ignore[attr-defined]
    apply_shift(env, env_id, physics, **params)
    return env
