"""Shiftable physical parameters, their valid ranges and the thesis shift grids.

The thesis (§5.1, Table B.2) shifts one physical attribute per environment; the ranges of the
other parameters follow the CARL benchmark (see ``docs/thesis.md#other-shiftable-parameters``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

TIME_LIMITS: dict[str, int] = {
    "CartPole-v1": 500,
    "MountainCar-v0": 200,
    "Acrobot-v1": 500,
    "LunarLander-v3": 1000,
}
"""Episode step limits of gymnasium's registrations (TimeLimit ``max_episode_steps``)."""

ENV_IDS: tuple[str, ...] = tuple(TIME_LIMITS)


@dataclass(frozen=True)
class ShiftSpec:
    """One shiftable physical parameter of an environment.

    ``low`` / ``high`` bound the valid values; ``low_open`` / ``high_open`` make the bound
    exclusive (LunarLander gravity lives in [-20, 0)).
    """

    param: str
    nominal: float
    low: float
    high: float
    description: str
    low_open: bool = False
    high_open: bool = False

    def range_text(self) -> str:
        """Human-readable interval, e.g. ``[-20, 0)``."""
        left = "(" if self.low_open else "["
        right = ")" if self.high_open else "]"
        return f"{left}{self.low:g}, {self.high:g}{right}"

    def contains(self, values: np.ndarray) -> np.ndarray:
        """Elementwise: finite and inside the valid interval."""
        v = np.asarray(values, dtype=np.float64)
        above = v > self.low if self.low_open else v >= self.low
        below = v < self.high if self.high_open else v <= self.high
        return np.isfinite(v) & above & below


def _spec(param: str, nominal: float, low: float, high: float, description: str, **kw: bool):
    return ShiftSpec(param, nominal, low, high, description, **kw)


_INF = math.inf

PARAMETERS: dict[str, dict[str, ShiftSpec]] = {
    "CartPole-v1": {
        s.param: s
        for s in (
            _spec("length", 0.5, 0.05, 5.0, "half pole length [m]"),
            _spec("gravity", 9.8, 0.1, _INF, "gravitational acceleration [m/s^2]"),
            _spec("masscart", 1.0, 0.1, 10.0, "cart mass [kg]"),
            _spec("masspole", 0.1, 0.01, 1.0, "pole mass [kg]"),
            _spec("force_mag", 10.0, 1.0, 100.0, "push force magnitude [N]"),
            _spec("tau", 0.02, 0.002, 0.2, "integration time step [s]"),
        )
    },
    "MountainCar-v0": {
        s.param: s
        for s in (
            _spec("gravity", 0.0025, 0.0, _INF, "gravity coefficient of the hill"),
            _spec("force", 0.001, 0.0, _INF, "engine force coefficient"),
        )
    },
    "Acrobot-v1": {
        s.param: s
        for s in (
            _spec("LINK_LENGTH_1", 1.0, 0.1, 10.0, "length of link 1 [m]"),
            # gymnasium's dynamics never read LINK_LENGTH_2 (it only changes the drawing)
            _spec("LINK_LENGTH_2", 1.0, 0.1, 10.0, "length of link 2 [m] (rendering only)"),
            _spec("LINK_MASS_1", 1.0, 0.1, 10.0, "mass of link 1 [kg]"),
            _spec("LINK_MASS_2", 1.0, 0.1, 10.0, "mass of link 2 [kg]"),
            _spec("LINK_COM_POS_1", 0.5, 0.0, 1.0, "centre of mass of link 1 [m]"),
            _spec("LINK_COM_POS_2", 0.5, 0.0, 1.0, "centre of mass of link 2 [m]"),
        )
    },
    "LunarLander-v3": {
        s.param: s
        for s in (
            _spec("gravity", -10.0, -20.0, 0.0, "vertical gravity [m/s^2]", high_open=True),
            _spec("main_engine_power", 13.0, 0.0, 50.0, "main engine power"),
            _spec("side_engine_power", 0.6, 0.0, 50.0, "side engine power"),
            # nominal 0 = LunarLander-v3's default (no wind); a positive value enables wind
            _spec("wind_power", 0.0, 0.0, 20.0, "maximum linear wind (enables wind when > 0)"),
            _spec("turbulence_power", 0.0, 0.0, 2.0, "maximum rotational wind (enables wind)"),
        )
    },
}
"""``PARAMETERS[env_id][param]``: every shiftable parameter with its valid range."""

SHIFTS: dict[str, ShiftSpec] = {
    "CartPole-v1": PARAMETERS["CartPole-v1"]["length"],
    "MountainCar-v0": PARAMETERS["MountainCar-v0"]["gravity"],
    "Acrobot-v1": PARAMETERS["Acrobot-v1"]["LINK_LENGTH_1"],
    "LunarLander-v3": PARAMETERS["LunarLander-v3"]["gravity"],
}
"""``SHIFTS[env_id]``: the parameter the thesis shifts (thesis §5.1, docs/thesis.md#environments-and-shift-grids)."""

PHYSICS_MODES: tuple[str, ...] = ("consistent", "reference")


def check_env_id(env_id: str) -> None:
    """Raise ValueError unless ``env_id`` is one of :data:`ENV_IDS`."""
    if env_id not in PARAMETERS:
        raise ValueError(f"env_id={env_id!r} is not supported; allowed: {list(ENV_IDS)}")


def check_physics(physics: str) -> None:
    """Raise ValueError unless ``physics`` is ``"consistent"`` or ``"reference"``."""
    if physics not in PHYSICS_MODES:
        raise ValueError(
            f"physics={physics!r} is not a physics mode; allowed: {list(PHYSICS_MODES)}"
        )


def shift_spec(env_id: str, param: str) -> ShiftSpec:
    """The :class:`ShiftSpec` of ``param`` in ``env_id`` (ValueError if unknown)."""
    check_env_id(env_id)
    specs = PARAMETERS[env_id]
    if param not in specs:
        raise ValueError(
            f"param={param!r} is not a shiftable parameter of {env_id}; allowed: {list(specs)}"
        )
    return specs[param]


def validate_shift(env_id: str, param: str, values: float | Iterable[float] | np.ndarray) -> None:
    """Raise ValueError unless every value of ``param`` lies in its valid range.

    ``values``: a scalar or any array-like of shift values (e.g. a whole grid).
    """
    spec = shift_spec(env_id, param)
    try:
        v = np.atleast_1d(np.asarray(values, dtype=np.float64))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{param}={values!r} is not numeric") from e
    if v.size == 0:
        raise ValueError(f"{param}: empty list of shift values")
    bad = ~spec.contains(v)
    if bad.any():
        raise ValueError(
            f"{param}={float(v[bad][0])!r} is outside the valid range of {env_id} {param}: "
            f"{spec.range_text()} (finite values only)"
        )


def thesis_grid(env_id: str) -> np.ndarray:
    """The thesis shift grid of ``SHIFTS[env_id].param`` (docs/thesis.md#environments-and-shift-grids), rounded to 10 decimals.

    Returns (n,) float64: CartPole n=15, Acrobot n=16, MountainCar n=17, LunarLander n=24.
    """
    check_env_id(env_id)
    grids = {
        "CartPole-v1": lambda: np.arange(0.1, 3.1, 0.2),
        "Acrobot-v1": lambda: np.linspace(0.5, 2.0, 16),
        "MountainCar-v0": lambda: np.arange(0.001, 0.00525, 0.00025),
        "LunarLander-v3": lambda: np.arange(-12.0, 0.0, 0.5),
    }
    # rounding removes arange's accumulated float noise (0.30000000000000004 -> 0.3)
    return np.round(grids[env_id](), 10)


def full_params(
    env_id: str, n: int, params: dict[str, float | np.ndarray]
) -> dict[str, np.ndarray]:
    """Every shiftable parameter of ``env_id`` as a (n,) float64 array, nominal unless given.

    ``params`` values are scalars or (n,) arrays; each is validated with :func:`validate_shift`.
    """
    check_env_id(env_id)
    out: dict[str, np.ndarray] = {}
    for name, value in params.items():
        validate_shift(env_id, name, value)
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] != n):
            raise ValueError(f"{name} has shape {arr.shape}; expected a scalar or ({n},)")
        out[name] = np.broadcast_to(arr, (n,)).copy()
    for name, spec in PARAMETERS[env_id].items():
        if name not in out:
            out[name] = np.full(n, spec.nominal, dtype=np.float64)
    return out


def episode_seed(seed: int, *key: int) -> int:
    """A gymnasium reset seed derived from ``seed`` and an integer ``key`` path.

    Uses ``np.random.SeedSequence(seed, spawn_key=key)``, so different keys give
    statistically independent initial states and the same key always gives the same one.
    """
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r} must be a non-negative int")
    ss = np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key))
    return int(ss.generate_state(1, np.uint32)[0])


def episode_seeds(seed: int, keys: np.ndarray) -> np.ndarray:
    """:func:`episode_seed` for each row of ``keys`` (K, depth) int -> (K,) int64 seeds."""
    keys = np.asarray(keys, dtype=np.int64)
    return np.array([episode_seed(seed, *row) for row in keys], dtype=np.int64)
