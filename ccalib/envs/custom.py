"""Any gymnasium environment: made with ``gymnasium.make``, shifted by attribute or keyword.

The four thesis environments have exact batched dynamics and physics-consistent shift setters
(:mod:`ccalib.envs.single`). Every other setup — another env id, constructor keywords
(``env_kwargs``), a module that registers the env, or a shift given as a constructor keyword —
is a :class:`GymEnv` and runs through gymnasium's vector env (:mod:`ccalib.envs.sim_gym`).

A shift is applied one of two ways (``GymEnv.shift``):

- ``"attribute"``: ``setattr(env.unwrapped, param, value)`` before each episode's reset;
- ``"kwarg"``: ``gymnasium.make(id, **kwargs, param=value)`` (the env is rebuilt when the
  value changes). A dotted name reaches into a mapping keyword: ``config.vehicles_density``
  makes the env with ``config={**kwargs["config"], "vehicles_density": value}`` (highway-env's
  envs take their settings as one ``config`` dict).

Observations are ``Box`` spaces of any shape: the simulators hand calibrators and policies
the flattened (B, prod(shape)) batch (a 1-D ``Box`` is unchanged), and an agent's Q-function
reshapes it back to its network's input.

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
        """``gymnasium.make(id, **kwargs, **shift_kwargs)`` after importing ``module``; a
        dotted shift keyword sets one key of a mapping keyword (:func:`with_keyword`)."""
        import_env_module(self.module)
        kwargs: dict[str, Any] = dict(self.kwargs)
        for name, value in shift_kwargs.items():
            kwargs = with_keyword(kwargs, name, value)
        return gym.make(self.id, **kwargs)


def with_keyword(kwargs: Mapping[str, Any], name: str, value: Any) -> dict[str, Any]:
    """A copy of ``kwargs`` with keyword ``name`` set to ``value``; ``"a.b"`` sets key ``b`` of
    the mapping ``kwargs["a"]`` (a new one when absent), copying every mapping on the way.
    ValueError when a part on the way is not a mapping."""
    head, _, rest = name.partition(".")
    out = dict(kwargs)
    if not rest:
        out[head] = value
        return out
    inner = out.get(head, {})
    if not isinstance(inner, Mapping):
        raise ValueError(f"cannot set {name!r}: env keyword {head!r} is {inner!r}, not a mapping")
    out[head] = with_keyword(inner, rest, value)
    return out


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
    can be made with its keywords, acts in a ``Discrete`` space and observes a ``Box`` (any
    shape: the simulators flatten it)."""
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
    if not isinstance(obs_space, gym.spaces.Box) or not obs_space.shape:
        raise ValueError(
            f"env {env.id!r} has observation space {obs_space}; allowed: a Box (any shape)"
        )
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
    if "." in param:
        nominal = env.make()
        try:
            _check_taken(nominal, env.id, param, None)
        finally:
            nominal.close()
    for value in grid:
        try:
            made = env.make(**{param: float(value)})
        except TypeError as exc:
            raise ValueError(
                f"env {env.id!r} has no constructor keyword {param!r} ({exc})"
            ) from None
        except Exception as exc:  # noqa: BLE001 — the constructor refused the value
            raise ValueError(f"env {env.id!r} refused {param}={value:g}: {exc}") from None
        try:
            _check_taken(made, env.id, param, float(value))
        finally:
            made.close()


def _held(made: gym.Env, param: str) -> Any:
    """The value at dotted ``param`` = ``a.b...`` in the made env's unwrapped ``a`` mapping,
    None where there is none."""
    head, _, rest = param.partition(".")
    held: Any = getattr(made.unwrapped, head, None)
    for part in rest.split("."):
        held = held.get(part) if isinstance(held, Mapping) else None
    return held


def _check_taken(made: gym.Env, env_id: str, param: str, value: float | None) -> None:
    """For a dotted keyword ``a.b``: ValueError unless the made env's unwrapped ``a`` mapping
    holds a number at ``b`` (``value`` itself when given). An env that merges a settings dict
    keeps a misspelt key without using it, so the nominal env must already have the key."""
    if "." not in param:
        return
    held = _held(made, param)
    number = isinstance(held, int | float | np.number) and not isinstance(held, bool)
    if not number or (value is not None and not math.isclose(float(held), value)):
        head, _, rest = param.partition(".")
        what = "did not take" if value is not None else "has no numeric setting"
        shown = param if value is None else f"{param}={value:g}"
        raise ValueError(
            f"env {env_id!r} {what} {shown}: its unwrapped env's {head!r} has {rest!r} = {held!r}"
        )


def set_attribute(env: gym.Env, param: str, value: float) -> None:
    """``setattr(env.unwrapped, param, value)``, keeping an int attribute an int when whole."""
    base = env.unwrapped
    current = getattr(base, param)
    whole = isinstance(current, int | np.integer) and math.isclose(value, round(value))
    setattr(base, param, int(round(value)) if whole else float(value))
