"""Any gymnasium environment: made with ``gymnasium.make``, shifted by attribute or keyword.

The four thesis environments have exact batched dynamics and physics-consistent shift setters
(:mod:`ccalib.envs.single`). Every other setup — another env id, constructor keywords
(``env_kwargs``), a module that registers the env, or a shift given as a constructor keyword —
is a :class:`GymEnv` and runs through gymnasium's vector env (:mod:`ccalib.envs.sim_gym`).

A shift is applied one of two ways (``GymEnv.shift``):

- ``"attribute"``: ``setattr(env.unwrapped, param, value)`` before each episode's reset;
- ``"kwarg"``: ``gymnasium.make(id, **kwargs, param=value)`` (the env is rebuilt when the
  value changes).

Nominal means no shift: ``gymnasium.make(id, **kwargs)``.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from ccalib.envs.specs import ENV_IDS

ShiftKind = Literal["attribute", "kwarg"]
SHIFT_KINDS: tuple[str, ...] = ("attribute", "kwarg")


@dataclass(frozen=True)
class GymEnv:
    """A gymnasium env id with its constructor keywords, registering module and shift kind."""

    id: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    module: str | None = None
    shift: ShiftKind = "attribute"

    def make(self, **shift_kwargs: Any) -> gym.Env:
        """``gymnasium.make(id, **kwargs, **shift_kwargs)`` after importing ``module``."""
        import_env_module(self.module)
        return gym.make(self.id, **{**dict(self.kwargs), **shift_kwargs})


EnvRef = str | GymEnv
"""A built-in env id (exact batched dynamics) or a :class:`GymEnv`."""


def env_ref(
    env_id: str,
    kwargs: Mapping[str, Any] | None = None,
    module: str | None = None,
    shift: str = "attribute",
) -> EnvRef:
    """``env_id`` itself when it is a built-in env with neither keywords, module nor keyword
    shift (the thesis path, unchanged); a :class:`GymEnv` otherwise."""
    if env_id in ENV_IDS and not kwargs and module is None and shift == "attribute":
        return env_id
    if shift not in SHIFT_KINDS:
        raise ValueError(f"shift={shift!r} is not a shift kind; allowed: {list(SHIFT_KINDS)}")
    return GymEnv(env_id, dict(kwargs or {}), module, shift)  # type: ignore[arg-type]


def env_name(env: EnvRef) -> str:
    """The env id of ``env``."""
    return env if isinstance(env, str) else env.id


def import_env_module(module: str | None) -> None:
    """Import ``module`` (which registers the user's env ids); ValueError if it cannot be."""
    if module is None:
        return
    try:
        importlib.import_module(module)
    except Exception as exc:  # noqa: BLE001 — any import failure is the user's module's
        msg = f"cannot import env_module {module!r}: {type(exc).__name__}: {exc}"
        raise ValueError(msg) from None


def check_gym_env(env: GymEnv) -> tuple[gym.Space, gym.Space]:
    """The (observation_space, action_space) of ``env``; ValueError unless it is registered,
    can be made with its keywords, acts in a ``Discrete`` space and observes a 1-D ``Box``."""
    import_env_module(env.module)
    if env.id not in gym.registry:
        hint = "" if env.module else "; or give env_module: the module that registers it"
        raise ValueError(
            f"unknown env {env.id!r}: not registered with gymnasium (built in: "
            f"{', '.join(ENV_IDS)}){hint}"
        )
    try:
        made = env.make()
    except Exception as exc:  # noqa: BLE001 — the env's constructor refused its keywords
        raise ValueError(f"gymnasium.make({env.id!r}, **env_kwargs) failed: {exc}") from None
    obs_space, act_space = made.observation_space, made.action_space
    made.close()
    if not isinstance(act_space, gym.spaces.Discrete):
        raise ValueError(f"env {env.id!r} has action space {act_space}; allowed: Discrete")
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"env {env.id!r} has observation space {obs_space}; allowed: 1-D Box")
    return obs_space, act_space


def check_gym_shift(env: GymEnv, param: str, values: Iterable[float] | np.ndarray) -> None:
    """ValueError unless every value is finite and ``param`` is an attribute of the unwrapped
    env (``shift="attribute"``) or a constructor keyword that accepts each value (``"kwarg"``)."""
    grid = np.atleast_1d(np.asarray(values, dtype=np.float64))
    if grid.size == 0 or not np.isfinite(grid).all():
        raise ValueError(f"{param}: the shift values must be finite and non-empty, got {values!r}")
    if env.shift == "attribute":
        made = env.make()
        try:
            current = getattr(made.unwrapped, param, None)
        finally:
            made.close()
        if isinstance(current, bool) or not isinstance(current, int | float | np.number):
            what = "has no attribute" if current is None else "has a non-numeric attribute"
            raise ValueError(f"env {env.id!r} {what} {param!r} on its unwrapped env")
        return
    for value in grid:
        try:
            env.make(**{param: float(value)}).close()
        except TypeError as exc:
            raise ValueError(
                f"env {env.id!r} has no constructor keyword {param!r} ({exc})"
            ) from None
        except Exception as exc:  # noqa: BLE001 — the constructor refused the value
            raise ValueError(f"env {env.id!r} refused {param}={value:g}: {exc}") from None


def set_attribute(env: gym.Env, param: str, value: float) -> None:
    """``setattr(env.unwrapped, param, value)``, keeping an int attribute an int when whole."""
    base = env.unwrapped
    current = getattr(base, param)
    whole = isinstance(current, int | np.integer) and math.isclose(value, round(value))
    setattr(base, param, int(round(value)) if whole else float(value))
