"""Improvement ratios, interquartile means and seed-bootstrap confidence intervals.

The evaluation protocol of thesis §5.1: per seed ``i`` and shift value ``j`` the improvement
ratio ``x_ij = (mu_c - r_min) / (mu_u - r_min)``; per shift value the interquartile mean (IQM)
over seeds (Agarwal et al. 2021, as rliable: ``scipy.stats.trim_mean(x, 0.25)``); the headline
number is the mean over shift values of the per-shift IQMs, and its confidence interval
bootstraps that whole statistic, resampling seeds jointly across shift values (DESIGN §5; the
reference code averaged per-shift CI bounds, which is not a CI).

Conventions (documented choices for the cases the thesis leaves open):

- **Bootstrap resamples seeds** (axis 0) with replacement, with a seeded
  ``numpy.random.Generator``. Resamples are drawn in chunks whose size depends only on the
  data shape, so the same ``(data shape, reps, seed)`` always gives the same resamples; the
  per-shift and headline intervals of one data set therefore share their resamples.
- **One seed**: the bootstrap distribution is a point mass, so the interval is ``(x, x)``;
  a :class:`DegenerateIntervalWarning` says so (a one-seed CI carries no information).
- **NaN** raises ``ValueError`` naming its positions unless ``nan_policy="omit"``: then each
  IQM is taken over the finite entries of its slice (per shift value, and per resample), and
  resamples whose statistic is undefined (every drawn seed missing) are dropped with a warning.
  ``inf`` always raises.
- **mu_u == r_min** makes the ratio a division by zero: :func:`improvement_ratio` raises
  ``ValueError`` by default, or with ``on_zero="nan"`` returns NaN there (with a warning) so
  the entry can be omitted downstream.
- **Mean returns below r_min** make the ratio meaningless (a negative denominator flips its
  sense): :func:`improvement_ratio` warns, :func:`flag_below_r_min` marks such rows, and
  :func:`summarise` does not use them.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
from scipy.special import ndtr, ndtri

NanPolicy = Literal["raise", "omit"]
CIMethod = Literal["percentile", "bca"]
Statistic = None | Literal["headline", "per_shift"] | Callable[[np.ndarray], np.ndarray]

TRIM = 0.25
"""Fraction cut from each end for the IQM (scipy trims ``int(TRIM * n)`` values per end)."""

_CHUNK_ELEMENTS = 1 << 21
"""Resampled elements held at once (about 16 MB of float64): bounds bootstrap memory."""

RATIO_COLUMNS = ("env", "algo", "method", "seed", "shift_value", "ratio")
"""Columns of the long per-seed ratio table that :func:`summarise` reads."""


class DegenerateIntervalWarning(UserWarning):
    """A confidence interval was computed from data that cannot support one (e.g. one seed)."""


# --------------------------------------------------------------------------------------------
# validation helpers


def _as_float_array(x: object, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be numeric array-like; got {type(x).__name__}") from err
    return arr


def _check_nan_policy(nan_policy: str) -> None:
    if nan_policy not in ("raise", "omit"):
        raise ValueError(f"nan_policy must be 'raise' or 'omit'; got {nan_policy!r}")


def _positions(mask: np.ndarray, limit: int = 5) -> str:
    """Human-readable list of the first ``limit`` True positions of ``mask``."""
    idx = np.argwhere(mask)
    shown = ", ".join(str(tuple(int(i) for i in row)) for row in idx[:limit])
    more = f" and {len(idx) - limit} more" if len(idx) > limit else ""
    return f"{shown}{more}"


def _check_finite(x: np.ndarray, name: str, nan_policy: NanPolicy) -> None:
    """Raise ``ValueError`` for inf always and for NaN unless ``nan_policy == 'omit'``."""
    _check_nan_policy(nan_policy)
    inf = np.isinf(x)
    if inf.any():
        raise ValueError(
            f"{name} contains inf at positions {_positions(inf)}; infinite values have no IQM "
            "(a ratio with mu_uncalibrated == r_min? use improvement_ratio(on_zero='nan'))"
        )
    nan = np.isnan(x)
    if nan_policy == "raise" and nan.any():
        raise ValueError(
            f"{name} contains NaN at positions {_positions(nan)}; "
            "pass nan_policy='omit' to ignore them"
        )


# --------------------------------------------------------------------------------------------
# ratios and point estimates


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
        about, because the ratio then loses its meaning (see :func:`flag_below_r_min`).
    """
    mu_c = _as_float_array(mu_calibrated, "mu_calibrated")
    mu_u = _as_float_array(mu_uncalibrated, "mu_uncalibrated")
    if not np.isfinite(r_min):
        raise ValueError(f"r_min must be a finite number; got {r_min!r}")
    if on_zero not in ("raise", "nan"):
        raise ValueError(f"on_zero must be 'raise' or 'nan'; got {on_zero!r}")
    for arr, name in ((mu_c, "mu_calibrated"), (mu_u, "mu_uncalibrated")):
        if not np.isfinite(arr).all():
            raise ValueError(
                f"{name} must be finite; non-finite at {_positions(~np.isfinite(arr))}"
            )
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
            f"mu_uncalibrated == r_min ({r_min}) at positions {_positions(zero)}: "
            "the improvement ratio divides by zero"
        )
        if on_zero == "raise":
            raise ValueError(msg + "; pass on_zero='nan' to get NaN there")
        warnings.warn(msg + "; returning NaN there", RuntimeWarning, stacklevel=2)
    below = (mu_c < r_min) | (mu_u < r_min)
    if below.any():
        warnings.warn(
            f"mean returns below r_min ({r_min}) at positions {_positions(below)}: "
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
    arr = _as_float_array(x, "x")
    _check_finite(arr, "x", nan_policy)
    if axis is None:
        arr, axis = arr.reshape(-1), 0
    if arr.ndim == 0:
        raise ValueError("x must have at least one dimension; got a scalar")
    if not -arr.ndim <= axis < arr.ndim:
        raise ValueError(f"axis must be in [-{arr.ndim}, {arr.ndim}); got {axis}")
    if arr.shape[axis] == 0:
        raise ValueError(f"x has no entries along axis {axis} (shape {arr.shape})")
    return _iqm_sorted(np.sort(arr, axis=axis), axis)


def _iqm_sorted(s: np.ndarray, axis: int) -> np.ndarray:
    """IQM of an array already sorted along ``axis`` (NaNs, if any, sort last)."""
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
    arr = _check_ratios(ratios, nan_policy)
    return float(_headline_stat(arr[None])[0])


def _check_ratios(ratios: object, nan_policy: NanPolicy) -> np.ndarray:
    arr = _as_float_array(ratios, "ratios")
    if arr.ndim not in (1, 2):
        raise ValueError(f"ratios must be (n_seeds,) or (n_seeds, n_shifts); got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.size == 0:
        raise ValueError(f"ratios is empty (shape {arr.shape}); need at least one seed")
    _check_finite(arr, "ratios", nan_policy)
    empty = np.isnan(arr).all(axis=0)
    if np.any(empty):
        raise ValueError(f"ratios has no finite value for shift column(s) {np.flatnonzero(empty)}")
    return arr


# Vectorised statistics: (reps, n_seeds, ...) resamples -> (reps, ...) values.
def _per_shift_stat(samples: np.ndarray) -> np.ndarray:
    return _iqm_sorted(np.sort(samples, axis=1), 1)


def _headline_stat(samples: np.ndarray) -> np.ndarray:
    per_shift = _per_shift_stat(samples)
    return per_shift if per_shift.ndim == 1 else per_shift.mean(axis=1)


# --------------------------------------------------------------------------------------------
# bootstrap


def _resolve_statistic(statistic: Statistic) -> Callable[[np.ndarray], np.ndarray]:
    if statistic is None or statistic == "headline":
        return _headline_stat
    if statistic == "per_shift":
        return _per_shift_stat
    if callable(statistic):
        return statistic
    raise ValueError(
        "statistic must be None, 'headline', 'per_shift' or a vectorised callable "
        f"(reps, n_seeds, ...) -> (reps, ...); got {statistic!r}"
    )


def _rng(seed: int | np.random.Generator) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int or a numpy Generator; got {seed!r}")
    return np.random.default_rng(int(seed))


def bootstrap_distribution(
    data: object,
    statistic: Statistic = None,
    reps: int = 50_000,
    seed: int | np.random.Generator = 0,
    *,
    nan_policy: NanPolicy = "raise",
) -> np.ndarray:
    """Bootstrap replicates of ``statistic``, resampling seeds (axis 0) with replacement.

    Args:
        data: (n_seeds,) or (n_seeds, n_shifts) ratios (any trailing shape for a callable).
        statistic: see :func:`bootstrap_ci`.
        reps: number of resamples.
        seed: int seed or a ``numpy.random.Generator``.

    Returns:
        (reps,) or (reps, n_shifts) replicates, in resample order.
    """
    arr, stat = _prepare(data, statistic, nan_policy)
    reps = _check_reps(reps)
    return _replicates(arr, stat, reps, _rng(seed))


def _prepare(
    data: object, statistic: Statistic, nan_policy: NanPolicy
) -> tuple[np.ndarray, Callable[[np.ndarray], np.ndarray]]:
    stat = _resolve_statistic(statistic)
    if callable(statistic):
        arr = _as_float_array(data, "ratios")
        if arr.ndim == 0 or arr.shape[0] == 0:
            raise ValueError(f"ratios must have at least one seed on axis 0; got {arr.shape}")
        _check_finite(arr, "ratios", nan_policy)
    else:
        arr = _check_ratios(data, nan_policy)
    return arr, stat


def _check_reps(reps: int) -> int:
    if isinstance(reps, bool) or not isinstance(reps, int | np.integer) or reps < 2:
        raise ValueError(f"reps must be an int >= 2; got {reps!r}")
    return int(reps)


def _replicates(
    arr: np.ndarray,
    stat: Callable[[np.ndarray], np.ndarray],
    reps: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """(reps, ...) statistic of ``reps`` seed resamples, drawn in shape-determined chunks."""
    n = arr.shape[0]
    chunk = max(1, _CHUNK_ELEMENTS // arr.size)
    out: list[np.ndarray] = []
    for start in range(0, reps, chunk):
        idx = rng.integers(0, n, size=(min(chunk, reps - start), n))
        out.append(np.asarray(stat(arr[idx])))
    return np.concatenate(out, axis=0)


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
    """Two-sided bootstrap confidence interval over seeds (thesis §5.1, DESIGN §3/§5).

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
        nan_policy: ``"raise"`` or ``"omit"`` (see the module docstring).

    Returns:
        ``(lo, hi)``: floats for scalar statistics, arrays otherwise. Percentiles use
        numpy's default linear interpolation (as scipy.stats.bootstrap).
    """
    arr, stat = _prepare(ratios, statistic, nan_policy)
    reps = _check_reps(reps)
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
    boot = _replicates(arr, stat, reps, _rng(seed))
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


# --------------------------------------------------------------------------------------------
# probability of improvement


@dataclass(frozen=True)
class ProbabilityOfImprovement:
    """P(calibrated > uncalibrated) per shift value and overall, with bootstrap CIs.

    Attributes:
        per_shift, per_shift_lo, per_shift_hi: (n_shifts,) estimates and CI bounds.
        overall, overall_lo, overall_hi: the mean over shift values and its CI.
    """

    per_shift: np.ndarray
    per_shift_lo: np.ndarray
    per_shift_hi: np.ndarray
    overall: float
    overall_lo: float
    overall_hi: float


def _poi_paired(samples: np.ndarray) -> np.ndarray:
    """(reps, n, S, 2) -> (reps, S): mean over seeds of 1[x > y] + 0.5 * 1[x == y]."""
    x, y = samples[..., 0], samples[..., 1]
    return np.mean((x > y) + 0.5 * (x == y), axis=1)


def _poi_all_pairs(samples: np.ndarray) -> np.ndarray:
    """(reps, n, S, 2) -> (reps, S): mean over all seed pairs (i, k) of
    1[x_i > y_k] + 0.5 * 1[x_i == y_k] (rliable's Mann-Whitney definition)."""
    x, y = samples[:, :, None, :, 0], samples[:, None, :, :, 1]
    return np.mean((x > y) + 0.5 * (x == y), axis=(1, 2))


def probability_of_improvement(
    mu_calibrated: object,
    mu_uncalibrated: object,
    *,
    paired: bool = True,
    reps: int = 50_000,
    level: float = 0.95,
    seed: int | np.random.Generator = 0,
) -> ProbabilityOfImprovement:
    """Probability that calibration improves the mean return, with percentile bootstrap CIs.

    Definition used. Per shift value ``j``, over the ``n`` seeds:

    - ``paired=True`` (default; the seeds are paired, the calibrated agent *is* the
      uncalibrated agent plus offsets): ``P_j = (1/n) sum_i 1[x_ij > y_ij] + 0.5 1[x_ij = y_ij]``,
      the share of seeds that calibration improves, ties counted half. With
      ``mu_uncalibrated > r_min`` this equals the share of ratios above 1.
    - ``paired=False``: rliable's ``probability_of_improvement`` (Agarwal et al. 2021),
      ``P_j = (1/n^2) sum_{i,k} 1[x_ij > y_kj] + 0.5 1[x_ij = y_kj]`` = Mann-Whitney U / n^2.

    Overall = mean over shift values. The CI resamples seeds jointly (pairs kept together).

    Args:
        mu_calibrated, mu_uncalibrated: (n_seeds,) or (n_seeds, n_shifts) mean returns.
    """
    x = _as_float_array(mu_calibrated, "mu_calibrated")
    y = _as_float_array(mu_uncalibrated, "mu_uncalibrated")
    if x.shape != y.shape or x.ndim not in (1, 2) or x.shape[0] == 0:
        raise ValueError(
            "mu_calibrated and mu_uncalibrated must share a (n_seeds,) or (n_seeds, n_shifts) "
            f"shape; got {x.shape} and {y.shape}"
        )
    for arr, name in ((x, "mu_calibrated"), (y, "mu_uncalibrated")):
        _check_finite(arr, name, "raise")
    stacked = np.stack([x.reshape(len(x), -1), y.reshape(len(y), -1)], axis=-1)  # (n, S, 2)
    per = _poi_paired if paired else _poi_all_pairs

    def overall(samples: np.ndarray) -> np.ndarray:
        return per(samples).mean(axis=1)

    kw = {"reps": reps, "level": level, "seed": seed, "method": "percentile"}
    with warnings.catch_warnings():
        # One seed is legitimate here too; the degenerate CI is documented behaviour.
        warnings.simplefilter("ignore", DegenerateIntervalWarning)
        lo_s, hi_s = bootstrap_ci(stacked, per, **kw)  # type: ignore[arg-type]
        lo_o, hi_o = bootstrap_ci(stacked, overall, **kw)  # type: ignore[arg-type]
    return ProbabilityOfImprovement(
        per_shift=per(stacked[None])[0],
        per_shift_lo=np.atleast_1d(lo_s),
        per_shift_hi=np.atleast_1d(hi_s),
        overall=float(overall(stacked[None])[0]),
        overall_lo=float(lo_o),
        overall_hi=float(hi_o),
    )


# --------------------------------------------------------------------------------------------
# seeds, flags and tidy tables


def seed_filter(
    nominal_returns: Mapping[int, float], threshold: float
) -> tuple[list[int], list[int]]:
    """Keep a seed iff its uncalibrated agent's nominal mean return >= ``threshold``.

    (Thesis §5.1 / Table B.3; DESIGN §5: the reference kept a seed if any column passed.)

    Returns:
        ``(kept, dropped)``: sorted seed lists.
    """
    if not np.isfinite(threshold):
        raise ValueError(f"threshold must be a finite number; got {threshold!r}")
    bad = {s: r for s, r in nominal_returns.items() if not np.isfinite(r)}
    if bad:
        raise ValueError(f"nominal_returns must be finite; got {bad}")
    kept = sorted(s for s, r in nominal_returns.items() if r >= threshold)
    dropped = sorted(s for s, r in nominal_returns.items() if r < threshold)
    return kept, dropped


def flag_below_r_min(
    df: pd.DataFrame,
    r_min: float,
    columns: Sequence[str] = ("mu_calibrated", "mu_uncalibrated"),
) -> pd.Series:
    """Boolean Series (index of ``df``, name ``below_r_min``): True where any of ``columns``
    (mean returns) is below ``r_min``, where the improvement ratio is not meaningful.

    Such rows are reported, not used: :func:`summarise` skips rows whose ``below_r_min`` is
    True (facts.md: Acrobot returns reach -500 with r_min = -200).
    """
    if not np.isfinite(r_min):
        raise ValueError(f"r_min must be a finite number; got {r_min!r}")
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"columns {missing} not in df; available: {list(df.columns)}")
    flags = np.zeros(len(df), dtype=bool)
    for col in columns:
        flags |= df[col].to_numpy(dtype=np.float64) < r_min
    return pd.Series(flags, index=df.index, name="below_r_min")


def ratio_table(
    means: pd.DataFrame,
    r_min: float,
    *,
    uncalibrated: str = "uncalibrated",
    value: str = "mean_return",
) -> pd.DataFrame:
    """Long per-seed ratio table from a long table of mean returns.

    Args:
        means: columns env, algo, method, seed, shift_value and ``value``; one row per
            (env, algo, method, seed, shift_value); ``method == uncalibrated`` rows are the
            denominators.
        r_min: minimum episode return (thesis Table B.3).

    Returns:
        columns env, algo, method, seed, shift_value, mu_calibrated, mu_uncalibrated, ratio,
        below_r_min: one row per calibrated (method, seed, shift value) with a matching
        uncalibrated row; ``ratio`` is NaN where ``mu_uncalibrated == r_min`` and those rows
        are flagged too.
    """
    keys = ["env", "algo", "seed", "shift_value"]
    _require_columns(means, [*keys, "method", value], "means")
    base = means[means["method"] == uncalibrated]
    if base.empty:
        raise ValueError(f"means has no rows with method == {uncalibrated!r}")
    _require_unique(means, [*keys, "method"], "means")
    cal = means[means["method"] != uncalibrated].rename(columns={value: "mu_calibrated"})
    base = base[keys + [value]].rename(columns={value: "mu_uncalibrated"})
    out = cal[[*keys, "method", "mu_calibrated"]].merge(base, on=keys, how="inner")
    with warnings.catch_warnings():
        # The flags below carry this information row by row.
        warnings.simplefilter("ignore")
        out["ratio"] = improvement_ratio(
            out["mu_calibrated"], out["mu_uncalibrated"], r_min, on_zero="nan"
        )
    out["below_r_min"] = flag_below_r_min(out, r_min) | (out["mu_uncalibrated"] == r_min)
    cols = ["env", "algo", "method", "seed", "shift_value"]
    rest = ["mu_calibrated", "mu_uncalibrated", "ratio", "below_r_min"]
    return out[cols + rest].sort_values(cols, kind="stable").reset_index(drop=True)


def _require_columns(df: pd.DataFrame, cols: Sequence[str], name: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise ValueError(f"{name} is missing columns {missing}; has {list(df.columns)}")


def _require_unique(df: pd.DataFrame, cols: Sequence[str], name: str) -> None:
    dup = df.duplicated(subset=list(cols), keep=False)
    if dup.any():
        first = df.loc[dup, list(cols)].iloc[0].to_dict()
        raise ValueError(
            f"{name} has {int(dup.sum())} duplicate rows on {list(cols)}, e.g. {first}"
        )


def summarise(
    df: pd.DataFrame,
    *,
    reps: int = 50_000,
    level: float = 0.95,
    seed: int = 0,
    method: CIMethod = "percentile",
    by: Sequence[str] = ("env", "algo", "method"),
    nan_policy: NanPolicy = "omit",
) -> pd.DataFrame:
    """Tidy IQM / CI table per group and shift value, plus an overall (headline) row per group.

    Args:
        df: long per-seed ratio table with columns env, algo, method, seed, shift_value, ratio
            (e.g. from :func:`ratio_table`); rows with ``below_r_min == True`` are not used.
        reps, level, seed, method: passed to :func:`bootstrap_ci`.
        by: grouping columns; each group gets its own (n_seeds, n_shifts) matrix.
        nan_policy: missing (seed, shift) entries are NaN in that matrix; ``"omit"`` (default)
            uses the available seeds per shift, ``"raise"`` rejects incomplete groups.

    Returns:
        DataFrame with columns ``*by, scope, shift_value, iqm, ci_lo, ci_hi, n_seeds``.
        ``scope == "shift"`` rows: the IQM over seeds at ``shift_value`` and its CI.
        ``scope == "overall"`` row (``shift_value`` NaN): ``iqm`` holds the headline (mean over
        shift values of the per-shift IQMs) and its CI resamples seeds jointly; ``n_seeds``
        counts seeds with at least one used ratio.
    """
    by = list(by)
    _require_columns(df, [*by, "seed", "shift_value", "ratio"], "df")
    _require_unique(df, [*by, "seed", "shift_value"], "df")
    used = df if "below_r_min" not in df.columns else df[~df["below_r_min"].astype(bool)]
    rows: list[dict[str, object]] = []
    for key, group in used.groupby(by, sort=True):
        labels = dict(zip(by, key if isinstance(key, tuple) else (key,), strict=True))
        mat = group.pivot(index="seed", columns="shift_value", values="ratio")
        x = mat.to_numpy(dtype=np.float64)
        if nan_policy == "raise" and np.isnan(x).any():
            raise ValueError(f"group {labels} has missing or NaN ratios; use nan_policy='omit'")
        kw = {"reps": reps, "level": level, "seed": seed, "method": method}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DegenerateIntervalWarning)  # n_seeds says it
            lo, hi = bootstrap_ci(x, "per_shift", nan_policy=nan_policy, **kw)  # type: ignore[arg-type]
            hlo, hhi = bootstrap_ci(x, None, nan_policy=nan_policy, **kw)  # type: ignore[arg-type]
        est = iqm(x, axis=0, nan_policy=nan_policy)
        counts = np.sum(~np.isnan(x), axis=0)
        for j, shift in enumerate(mat.columns):
            rows.append(
                {**labels, "scope": "shift", "shift_value": float(shift), "iqm": float(est[j]),
                 "ci_lo": float(np.atleast_1d(lo)[j]), "ci_hi": float(np.atleast_1d(hi)[j]),
                 "n_seeds": int(counts[j])}
            )  # fmt: skip
        rows.append(
            {**labels, "scope": "overall", "shift_value": np.nan, "iqm": float(np.mean(est)),
             "ci_lo": float(hlo), "ci_hi": float(hhi),
             "n_seeds": int(np.sum(~np.isnan(x).all(axis=1)))}
        )  # fmt: skip
    columns = [*by, "scope", "shift_value", "iqm", "ci_lo", "ci_hi", "n_seeds"]
    return pd.DataFrame(rows, columns=columns)
