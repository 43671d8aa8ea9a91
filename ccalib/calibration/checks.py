"""Parameter and input checks shared by the calibrators, their parts and the registry.

Every check raises :class:`ParamError`, a ``ValueError`` that carries the name of the
parameter at fault (``param``; ``params`` when a rule ties several together), so a caller that
built the parameters from a config (the service's spec) can point at the field. Messages name
the parameter, what is allowed and the value given, e.g. ``alpha must be a float greater than
0 and less than 1, got 1.5``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NoReturn, TypeVar

import numpy as np

from ccalib.calibration.choices import QUANTILE_MODES, QuantileMode

T = TypeVar("T", bound=str)


class ParamError(ValueError):
    """An invalid parameter value; ``param`` is its name, ``params`` every name involved
    (more than one for a rule between parameters, e.g. ``min_calib <= max_calib``)."""

    def __init__(self, param: str | Sequence[str], message: str) -> None:
        self.params: tuple[str, ...] = (param,) if isinstance(param, str) else tuple(param)
        self.param = self.params[0]
        super().__init__(message)


def fail(name: str, value: object, allowed: str) -> NoReturn:
    """Raise ``ParamError(name, "<name> must be <allowed>, got <value>")``."""
    raise ParamError(name, f"{name} must be {allowed}, got {value!r}")


def _num(x: float) -> str:
    return f"{x:g}"


def _bounds(
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> str:
    parts = []
    if gt is not None:
        parts.append(f"greater than {_num(gt)}")
    if ge is not None:
        parts.append(f"greater than or equal to {_num(ge)}")
    if lt is not None:
        parts.append(f"less than {_num(lt)}")
    if le is not None:
        parts.append(f"less than or equal to {_num(le)}")
    return (" " + " and ".join(parts)) if parts else ""


def _within(
    x: float, gt: float | None, ge: float | None, lt: float | None, le: float | None
) -> bool:
    return (
        (gt is None or x > gt)
        and (ge is None or x >= ge)
        and (lt is None or x < lt)
        and (le is None or x <= le)
    )


def check_int(
    name: str, value: object, minimum: int | None = None, maximum: int | None = None
) -> int:
    """An int (numpy ints too, bools not) in ``[minimum, maximum]`` -> ``int``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        fail(name, value, "an int" + _bounds(ge=minimum, le=maximum))
    if not _within(int(value), None, minimum, None, maximum):
        fail(name, value, "an int" + _bounds(ge=minimum, le=maximum))
    return int(value)


def check_float(
    name: str,
    value: object,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> float:
    """A finite real number (ints accepted, bools not) within the given bounds -> ``float``."""
    allowed = "a float" + _bounds(gt, ge, lt, le)
    if isinstance(value, bool | np.bool_) or not isinstance(
        value, int | float | np.integer | np.floating
    ):
        fail(name, value, allowed)
    x = float(value)
    if not math.isfinite(x) or not _within(x, gt, ge, lt, le):
        fail(name, value, allowed)
    return x


def check_bool(name: str, value: object) -> bool:
    """``True`` or ``False`` (numpy bools too) -> ``bool``."""
    if not isinstance(value, bool | np.bool_):
        fail(name, value, "a bool (true or false)")
    return bool(value)


def check_choice(name: str, value: object, allowed: tuple[T, ...]) -> T:
    """``value`` if it is one of ``allowed`` (typically a ``Literal``'s arguments)."""
    for option in allowed:
        if isinstance(value, str) and value == option:
            return option
    fail(name, value, f"one of {allowed}")


def check_alpha(alpha: object, name: str = "alpha") -> float:
    """A miscoverage rate: a float in the open interval (0, 1) (thesis §2.2)."""
    return check_float(name, alpha, gt=0.0, lt=1.0)


def check_gamma(gamma: object) -> float:
    """A discount factor in [0, 1]."""
    return check_float("gamma", gamma, ge=0.0, le=1.0)


def check_quantile_mode(quantile: object) -> QuantileMode:
    """The conformal quantile convention: "exact" or "reference" (docs/semantics.md#conformal-quantile)."""
    return check_choice("quantile", quantile, QUANTILE_MODES)


def check_quantiles(quantiles: object, name: str = "quantiles") -> tuple[float, float]:
    """A pair ``(lo, hi)`` of probabilities with ``0 <= lo < hi <= 1`` -> float tuple."""
    allowed = "a pair [lo, hi] with 0 <= lo < hi <= 1"
    if isinstance(quantiles, str | bytes) or not isinstance(quantiles, Sequence | np.ndarray):
        fail(name, quantiles, allowed)
    try:
        q = tuple(check_float(name, v) for v in quantiles)
    except ParamError:
        fail(name, quantiles, allowed)
    if len(q) != 2 or not 0.0 <= q[0] < q[1] <= 1.0:
        fail(name, quantiles, allowed)
    return q[0], q[1]


def check_obs(obs: np.ndarray, obs_dim: int, name: str = "obs") -> np.ndarray:
    """(B, obs_dim) float64 copy of ``obs``; ParamError on a wrong shape."""
    x = np.asarray(obs, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != obs_dim:
        raise ParamError(name, f"{name} must have shape (B, {obs_dim}), got {x.shape}")
    return x
