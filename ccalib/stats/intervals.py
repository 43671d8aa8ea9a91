"""Two-sided seed-bootstrap confidence intervals: percentile and BCa (thesis §5.1).

The headline interval bootstraps the whole headline statistic, resampling seeds jointly
across shift values (docs/semantics.md#headline-number-and-its-confidence-interval; the reference code averaged per-shift CI bounds, which is not
a CI). With one seed the bootstrap distribution is a point mass, so the interval is
``(x, x)`` and a :class:`DegenerateIntervalWarning` says so.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Literal

import numpy as np
from scipy.special import ndtr, ndtri

from ccalib.stats._checks import NanPolicy
from ccalib.stats.bootstrap import Statistic, as_generator, check_reps, prepare, replicates

CIMethod = Literal["percentile", "bca"]


class DegenerateIntervalWarning(UserWarning):
    """A confidence interval was computed from data that cannot support one (e.g. one seed)."""


def bootstrap_ci(
    ratios: object,
    statistic: Statistic = None,
    reps: int = 50_000,
    level: float = 0.95,
    seed: int | np.random.Generator = 0,
    method: CIMethod = "percentile",
    *,
    nan_policy: NanPolicy = "raise",
) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Two-sided bootstrap confidence interval over seeds (thesis §5.1, docs/semantics.md#bootstrap).

    Args:
        ratios: (n_seeds,) or (n_seeds, n_shifts) per-seed improvement ratios. Seeds (axis 0)
            are resampled with replacement, jointly across shift values.
        statistic: ``None`` / ``"headline"``: IQM over seeds, then (2-D) the mean over shift
            values, giving scalar bounds. ``"per_shift"``: the IQM of each shift column,
            giving (n_shifts,) bounds. Or a vectorised callable mapping resamples
            (reps, n_seeds, ...) to (reps, ...) values.
        reps: number of bootstrap resamples (thesis: 50,000).
        level: confidence level in (0, 1).
        seed: int seed or ``numpy.random.Generator``; the same seed and data give the same CI.
        method: ``"percentile"`` (the thesis) or ``"bca"`` (bias-corrected and accelerated,
            Efron & Tibshirani 1993 §14.3, acceleration from the leave-one-seed-out jackknife).
        nan_policy: ``"raise"`` or ``"omit"`` (see the :mod:`ccalib.stats` docstring).

    Returns:
        ``(lo, hi)``: floats for scalar statistics, arrays otherwise. Percentiles use
        numpy's default linear interpolation (as scipy.stats.bootstrap).
    """
    arr, stat = prepare(ratios, statistic, nan_policy)
    reps = check_reps(reps)
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1); got {level!r}")
    if method not in ("percentile", "bca"):
        raise ValueError(f"method must be 'percentile' or 'bca'; got {method!r}")
    theta = np.asarray(stat(arr[None]))[0]
    if arr.shape[0] == 1:
        warnings.warn(
            "bootstrap_ci with one seed: every resample is that seed, so the interval is the "
            "point estimate itself",
            DegenerateIntervalWarning,
            stacklevel=2,
        )
        return _unwrap(theta), _unwrap(theta)
    boot = replicates(arr, stat, reps, as_generator(seed))
    tail = (1 - level) / 2
    q_lo = np.full(theta.shape, tail)
    q_hi = np.full(theta.shape, 1 - tail)
    if method == "bca":
        q_lo, q_hi = _bca_levels(arr, stat, theta, boot, tail)
    lo, hi = _quantiles_per_element(boot, q_lo), _quantiles_per_element(boot, q_hi)
    return _unwrap(lo), _unwrap(hi)


def _unwrap(x: np.ndarray) -> np.ndarray | float:
    return float(x) if np.ndim(x) == 0 else x


def _quantiles_per_element(boot: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Linear-interpolation quantile of each statistic element at its own level ``q``.

    Args:
        boot: (reps, ...) replicates; NaN replicates (undefined under nan_policy="omit")
            are left out of their element's quantile.
        q: levels, shape ``boot.shape[1:]`` (BCa levels differ per element).
    """
    s = np.sort(boot, axis=0)
    valid = np.sum(~np.isnan(s), axis=0)
    dropped = boot.shape[0] - valid
    if np.any(dropped):
        warnings.warn(
            f"{int(dropped.max())} bootstrap resample(s) had an undefined statistic (all drawn "
            "seeds missing) and were dropped",
            RuntimeWarning,
            stacklevel=3,
        )
    h = q * (valid - 1)
    bad = np.isnan(h) | (valid == 0)
    h = np.where(bad, 0.0, h)
    lo = np.floor(h).astype(np.intp)
    hi = np.minimum(lo + 1, valid - 1)
    a = np.take_along_axis(s, lo[None], axis=0)[0]
    b = np.take_along_axis(s, hi[None], axis=0)[0]
    return np.where(bad, np.nan, a + (h - lo) * (b - a))


def _bca_levels(
    arr: np.ndarray,
    stat: Callable[[np.ndarray], np.ndarray],
    theta: np.ndarray,
    boot: np.ndarray,
    tail: float,
) -> tuple[np.ndarray, np.ndarray]:
    """BCa-adjusted lower/upper quantile levels (Efron & Tibshirani 1993, eq. 14.10, 14.15).

    z0 = Phi^-1(share of replicates below theta, ties counted half); the acceleration
    a = sum(d^3) / (6 (sum d^2)^1.5) with d = mean(theta_(i)) - theta_(i) over the n
    leave-one-seed-out estimates theta_(i).

    Args:
        arr: (n_seeds, ...) data; theta: point estimate, shape ``boot.shape[1:]``;
        boot: (reps, ...) replicates.
    """
    n = arr.shape[0]
    valid = np.sum(~np.isnan(boot), axis=0)
    share = (np.sum(boot < theta, axis=0) + np.sum(boot <= theta, axis=0)) / (2 * valid)
    z0 = ndtri(share)
    # Leave-one-out index sets: row i holds every seed but i, shape (n, n - 1).
    loo = np.array([np.delete(np.arange(n), i) for i in range(n)])
    jack = np.asarray(stat(arr[loo]))
    d = np.nanmean(jack, axis=0) - jack
    num, den = np.nansum(d**3, axis=0), np.nansum(d**2, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        accel = np.where(den > 0, num / (6 * den**1.5), 0.0)
    if np.any(~np.isfinite(z0)):
        warnings.warn(
            "BCa interval undefined: the point estimate lies outside the bootstrap "
            "distribution (z0 infinite); returning NaN there",
            DegenerateIntervalWarning,
            stacklevel=3,
        )
    spread = np.nanmax(boot, axis=0) > np.nanmin(boot, axis=0)

    def adjust(z_alpha: float) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            level = ndtr(z0 + (z0 + z_alpha) / (1 - accel * (z0 + z_alpha)))
        # A point-mass bootstrap distribution has a point CI whatever z0 says.
        return np.where(spread, level, 0.5)

    return adjust(float(ndtri(tail))), adjust(float(ndtri(1 - tail)))
