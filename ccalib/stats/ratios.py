"""Improvement ratios and interquartile means: the point estimates of thesis §5.1.

Per seed ``i`` and shift value ``j`` the improvement ratio ``x_ij = (mu_c - r_min) /
(mu_u - r_min)``; per shift value the IQM over seeds (``scipy.stats.trim_mean(x, 0.25)``, as
rliable); the headline is the mean over shift values of the per-shift IQMs.
"""

from __future__ import annotations

import warnings
from typing import Literal

import numpy as np

from ccalib.stats._checks import NanPolicy, as_float_array, check_finite, check_ratios, positions

TRIM = 0.25
"""Fraction cut from each end for the IQM (scipy trims ``int(TRIM * n)`` values per end)."""


def improvement_ratio(
    mu_calibrated: object,
    mu_uncalibrated: object,
    r_min: float,
    *,
    on_zero: Literal["raise", "nan"] = "raise",
) -> np.ndarray:
    """Per-seed improvement ratio ``(mu_c - r_min) / (mu_u - r_min)`` (thesis §5.1).

    Args:
        mu_calibrated: mean return of the calibrated policy, any shape (broadcast with the next).
        mu_uncalibrated: mean return of the uncalibrated policy, same (broadcastable) shape.
        r_min: minimum possible episode return of the environment (thesis Table B.3).
        on_zero: where ``mu_uncalibrated == r_min`` the ratio divides by zero: ``"raise"``
            (default) raises ``ValueError``; ``"nan"`` returns NaN there and warns.

    Returns:
        float64 array of the broadcast shape. Means below ``r_min`` are computed but warned
        about, because the ratio then loses its meaning (see
        :func:`~ccalib.stats.flag_below_r_min`).
    """
    mu_c = as_float_array(mu_calibrated, "mu_calibrated")
    mu_u = as_float_array(mu_uncalibrated, "mu_uncalibrated")
    if not np.isfinite(r_min):
        raise ValueError(f"r_min must be a finite number; got {r_min!r}")
    if on_zero not in ("raise", "nan"):
        raise ValueError(f"on_zero must be 'raise' or 'nan'; got {on_zero!r}")
    for arr, name in ((mu_c, "mu_calibrated"), (mu_u, "mu_uncalibrated")):
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite; non-finite at {positions(~np.isfinite(arr))}")
    try:
        mu_c, mu_u = np.broadcast_arrays(mu_c, mu_u)
    except ValueError as err:
        raise ValueError(
            f"mu_calibrated {mu_c.shape} and mu_uncalibrated {mu_u.shape} do not broadcast"
        ) from err
    denom = mu_u - r_min
    zero = denom == 0
    if zero.any():
        msg = (
            f"mu_uncalibrated == r_min ({r_min}) at positions {positions(zero)}: "
            "the improvement ratio divides by zero"
        )
        if on_zero == "raise":
            raise ValueError(msg + "; pass on_zero='nan' to get NaN there")
        warnings.warn(msg + "; returning NaN there", RuntimeWarning, stacklevel=2)
    below = (mu_c < r_min) | (mu_u < r_min)
    if below.any():
        warnings.warn(
            f"mean returns below r_min ({r_min}) at positions {positions(below)}: "
            "those ratios are not meaningful (see flag_below_r_min)",
            UserWarning,
            stacklevel=2,
        )
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = (mu_c - r_min) / denom
    return np.where(zero, np.nan, ratio)


def iqm(x: object, axis: int | None = 0, *, nan_policy: NanPolicy = "raise") -> np.ndarray:
    """Interquartile mean along ``axis``: ``scipy.stats.trim_mean(x, 0.25, axis)`` exactly.

    ``int(0.25 * n)`` values are cut from each end of the sorted slice and the rest averaged
    (thesis §5.1, Agarwal et al. 2021). ``axis=None`` uses the flattened array.

    Args:
        x: array of any shape, e.g. (n_seeds, n_shifts) of ratios.
        axis: the axis to reduce (seeds).
        nan_policy: ``"raise"`` or ``"omit"``; with ``"omit"`` each slice uses its finite
            values only (``n`` = their count); an all-NaN slice gives NaN.

    Returns:
        ``x`` with ``axis`` removed (a 0-d array for 1-D input; use ``float()`` for a scalar).
    """
    arr = as_float_array(x, "x")
    check_finite(arr, "x", nan_policy)
    if axis is None:
        arr, axis = arr.reshape(-1), 0
    if arr.ndim == 0:
        raise ValueError("x must have at least one dimension; got a scalar")
    if not -arr.ndim <= axis < arr.ndim:
        raise ValueError(f"axis must be in [-{arr.ndim}, {arr.ndim}); got {axis}")
    if arr.shape[axis] == 0:
        raise ValueError(f"x has no entries along axis {axis} (shape {arr.shape})")
    return iqm_sorted(np.sort(arr, axis=axis), axis)


def iqm_sorted(s: np.ndarray, axis: int) -> np.ndarray:
    """IQM of an array already sorted along ``axis`` (NaNs, if any, sort last).

    Args:
        s: array of any shape, sorted along ``axis``.

    Returns:
        ``s`` with ``axis`` removed.
    """
    s = np.moveaxis(s, axis, -1)
    n = s.shape[-1]
    nan = np.isnan(s[..., -1])  # NaNs sort last, so the last entry tells whether any exist
    if not nan.any():
        g = int(TRIM * n)
        return np.mean(s[..., g : n - g], axis=-1)
    # nan_policy="omit": slice-dependent n, so mask ranks [g, m - g) of each slice instead.
    m = np.sum(~np.isnan(s), axis=-1, keepdims=True)
    g = np.floor(TRIM * m)
    rank = np.arange(n)
    keep = (rank >= g) & (rank < m - g)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(keep, s, 0.0).sum(axis=-1) / (m[..., 0] - 2 * g[..., 0])


def headline(ratios: object, *, nan_policy: NanPolicy = "raise") -> float:
    """The headline number: mean over shift values of the per-shift IQM over seeds (§5.1).

    Args:
        ratios: (n_seeds,) or (n_seeds, n_shifts) per-seed improvement ratios.
    """
    arr = check_ratios(ratios, nan_policy)
    return float(headline_stat(arr[None])[0])


# Vectorised statistics: (reps, n_seeds, ...) resamples -> (reps, ...) values.
def per_shift_stat(samples: np.ndarray) -> np.ndarray:
    """(reps, n_seeds) or (reps, n_seeds, n_shifts) -> (reps,) or (reps, n_shifts) IQMs."""
    return iqm_sorted(np.sort(samples, axis=1), 1)


def headline_stat(samples: np.ndarray) -> np.ndarray:
    """(reps, n_seeds[, n_shifts]) -> (reps,): mean over shift values of the per-shift IQMs."""
    per_shift = per_shift_stat(samples)
    return per_shift if per_shift.ndim == 1 else per_shift.mean(axis=1)
