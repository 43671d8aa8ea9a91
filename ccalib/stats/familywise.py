"""Intervals and decisions for a family of m comparisons made on one env.

A report that compares several methods with the same uncalibrated agents makes m comparisons;
a 95 % interval per method covers its own truth 95 % of the time, but all m together less
often. Two adjustments, both from seed-bootstrap replicates of each method's statistic:

- **Max-statistic (simultaneous) bootstrap**: the m methods' statistics are recomputed on the
  same seed resample in each replicate (the methods are paired on the agents' seeds), and the
  (1 - alpha) quantile ``c`` of ``max_k |theta*_k - theta_k| / se_k`` (or of the max absolute
  deviation) gives ``theta_k -/+ c se_k``, intervals that cover all m truths together at level
  1 - alpha (the sup-t band of Montiel Olea & Plagborg-Moller 2019, J. Appl. Econometrics
  34(1); the max-T idea of Westfall & Young 1993, "Resampling-based multiple testing" §2.6,
  and Romano & Wolf 2005, JASA 100(469)); or, on the percentile scale, the common tail share
  cut from every method's own bootstrap distribution such that all m replicates lie inside
  together with probability 1 - alpha (Mandel & Betensky 2008), which keeps the skew of a
  ratio's bootstrap distribution where a symmetric ``theta -/+ c se`` does not.
- **Bonferroni / Holm**: each method's percentile interval at level ``1 - alpha / m``, and the
  decisions "the interval excludes 1" by Holm's step-down on the methods' bootstrap p-values
  (Holm 1979, Scand. J. Statist. 6(2)), which controls the family-wise error rate under any
  dependence between the methods and rejects at least what Bonferroni rejects.

Shapes: ``theta`` (m,) point estimates, ``boot`` (reps, m) replicates (column k: method k).
"""

from __future__ import annotations

import warnings
from typing import Literal

import numpy as np

from ccalib.stats._checks import NanPolicy, as_float_array
from ccalib.stats.bootstrap import as_generator, check_reps, prepare, replicates
from ccalib.stats.intervals import _quantiles_per_element
from ccalib.stats.ratios import per_shift_stat

Scale = Literal["standardised", "absolute"]


def _level(level: float) -> float:
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1); got {level!r}")
    return float(level)


def _boot(boot: object) -> np.ndarray:
    arr = as_float_array(boot, "boot")
    if arr.ndim != 2 or arr.shape[0] < 2 or arr.shape[1] == 0:
        raise ValueError(f"boot must be (reps >= 2, m >= 1); got shape {arr.shape}")
    if np.isinf(arr).any():
        raise ValueError("boot contains inf")
    return arr


def bonferroni_level(level: float, m: int) -> float:
    """The per-comparison confidence level ``1 - (1 - level) / m`` of a family of ``m``."""
    if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1:
        raise ValueError(f"m must be an int >= 1; got {m!r}")
    return 1 - (1 - _level(level)) / int(m)


def family_headline_stat(samples: np.ndarray, defined: np.ndarray) -> np.ndarray:
    """(reps, n_seeds, m[, n_shifts]) -> (reps, m): each method's headline (mean over its shift
    values of the per-shift IQM over seeds), as :func:`~ccalib.stats.headline`.

    Args:
        samples: seed resamples; NaN entries (a missing ratio) are left out of each IQM.
        defined: (m, n_shifts) True where the method has a value at that shift in the data;
            the mean runs over those shifts, and a replicate with one of them empty (every
            drawn seed missing there) is NaN, as :func:`~ccalib.stats.bootstrap_ci` drops it.
    """
    per = per_shift_stat(samples)  # (reps, m[, S])
    if per.ndim == 2:
        return per
    bad = np.any(np.isnan(per) & defined, axis=-1)
    total = np.where(defined, np.nan_to_num(per), 0.0).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(bad, np.nan, total / defined.sum(axis=-1))


def family_replicates(
    data: object,
    reps: int = 50_000,
    seed: int | np.random.Generator = 0,
    *,
    nan_policy: NanPolicy = "raise",
) -> tuple[np.ndarray, np.ndarray]:
    """Point estimates and bootstrap replicates of m methods' headlines, paired on seeds.

    Each replicate draws one resample of the seeds (with replacement) and computes every
    method's headline on it, so the replicates keep the methods' dependence (the methods
    calibrate the same agents). Resamples come from :func:`~ccalib.stats.bootstrap.replicates`
    (shape-determined chunks: the same data shape, reps and seed give the same replicates).

    Args:
        data: (n_seeds, m) or (n_seeds, m, n_shifts) per-seed ratios, method k in column k.
        reps: number of resamples.
        seed: int seed or ``numpy.random.Generator``.
        nan_policy: ``"omit"``: NaN is a missing ratio (see :func:`family_headline_stat`).

    Returns:
        ``(theta, boot)``: (m,) headlines and (reps, m) replicates (a row is NaN in a method
        whose statistic is undefined in that resample).
    """
    arr, _ = prepare(data, lambda s: s, nan_policy)
    if arr.ndim not in (2, 3):
        raise ValueError(f"data must be (n_seeds, m) or (n_seeds, m, n_shifts); got {arr.shape}")
    defined = np.ones(arr.shape[1:], dtype=bool) if arr.ndim == 2 else ~np.isnan(arr).all(axis=0)
    if arr.ndim == 3 and not defined.any(axis=1).all():
        raise ValueError("every method needs a finite ratio at one shift value at least")

    def stat(samples: np.ndarray) -> np.ndarray:
        return family_headline_stat(samples, defined)

    theta = stat(arr[None])[0]
    return theta, replicates(arr, stat, check_reps(reps), as_generator(seed))


def _defined(b: np.ndarray) -> np.ndarray:
    """The (reps, m) replicates without the rows that hold a NaN, with a warning if any."""
    keep = ~np.isnan(b).any(axis=1)
    if not keep.all():
        warnings.warn(
            f"{int((~keep).sum())} bootstrap resample(s) had an undefined statistic and were "
            "dropped",
            RuntimeWarning,
            stacklevel=3,
        )
    return b[keep]


def simultaneous_intervals(
    theta: object, boot: object, level: float = 0.95, *, scale: Scale = "standardised"
) -> tuple[np.ndarray, np.ndarray, float]:
    """Max-statistic simultaneous intervals ``theta_k -/+ c s_k`` for a family of m.

    ``c`` is the ``level`` quantile (linear interpolation) over replicates r of
    ``max_k |boot_rk - theta_k| / s_k``, with ``s_k`` the bootstrap standard deviation of
    method k (``scale="standardised"``, the sup-t band) or ``s_k = 1`` (``"absolute"``, the
    max absolute deviation). A method with no bootstrap spread (``s_k == 0``, e.g. a policy
    identical to the uncalibrated one) has deviation 0 and the point interval. Replicates with
    a NaN (an undefined statistic) are dropped, with a warning.

    Args:
        theta: (m,) point estimates.
        boot: (reps, m) bootstrap replicates, one resample per row shared by the family.
        level: the simultaneous confidence level 1 - alpha.

    Returns:
        ``(lo, hi, c)``: (m,) bounds and the critical value.
    """
    b = _boot(boot)
    t = as_float_array(theta, "theta")
    if t.shape != (b.shape[1],) or not np.isfinite(t).all():
        raise ValueError(f"theta must be finite, shape ({b.shape[1]},); got {t.shape}")
    if scale not in ("standardised", "absolute"):
        raise ValueError(f"scale must be 'standardised' or 'absolute'; got {scale!r}")
    b = _defined(b)
    if len(b) < 2:
        raise ValueError("fewer than 2 bootstrap replicates have a defined statistic")
    s = b.std(axis=0, ddof=1) if scale == "standardised" else np.ones(b.shape[1])
    dev = np.abs(b - t)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(s > 0, dev / s, 0.0)
    c = float(np.quantile(z.max(axis=1), _level(level)))
    return t - c * s, t + c * s, c


def simultaneous_percentile_intervals(
    boot: object, level: float = 0.95
) -> tuple[np.ndarray, np.ndarray, float]:
    """Max-statistic simultaneous intervals on the percentile scale (Mandel & Betensky 2008,
    Comput. Stat. Data Anal. 52(4)): each method's interval is ``[b_(j+1), b_(R-j)]``, the
    order statistics of its own R replicates with ``j`` cut from each tail, and ``j`` is the
    largest such that the share of replicates with every method inside its interval is at
    least ``level``. The statistic is the max over methods of how far into a tail a replicate
    lies (its rank depth), so the intervals follow a skewed bootstrap distribution as the
    per-method percentile intervals do, and lie between those and the Bonferroni ones.
    Replicates with a NaN are dropped, with a warning.

    Args:
        boot: (reps, m) bootstrap replicates, one resample per row shared by the family.
        level: the simultaneous confidence level.

    Returns:
        ``(lo, hi, tail)``: (m,) bounds and ``tail = j / R``, the per-method tail share.
    """
    b = _boot(boot)
    b = _defined(b)
    reps = len(b)
    if reps < 2:
        raise ValueError("fewer than 2 bootstrap replicates have a defined statistic")
    level = _level(level)
    s = np.sort(b, axis=0)

    def covered(j: int) -> float:
        inside = (b >= s[j]) & (b <= s[reps - 1 - j])
        return float(np.mean(inside.all(axis=1)))

    lo_j, hi_j = 0, (reps - 1) // 2  # covered(0) == 1; the answer lies in [lo_j, hi_j]
    while lo_j < hi_j:  # covered() falls as j grows: the largest j with covered(j) >= level
        mid = (lo_j + hi_j + 1) // 2
        if covered(mid) >= level:
            lo_j = mid
        else:
            hi_j = mid - 1
    return s[lo_j].copy(), s[reps - 1 - lo_j].copy(), lo_j / reps


def simultaneous_ci(
    data: object,
    reps: int = 50_000,
    level: float = 0.95,
    seed: int | np.random.Generator = 0,
    *,
    scale: Scale = "standardised",
    nan_policy: NanPolicy = "raise",
) -> tuple[np.ndarray, np.ndarray]:
    """Simultaneous intervals of m methods' headlines paired on seeds:
    :func:`family_replicates` then :func:`simultaneous_intervals`.

    Args:
        data: (n_seeds, m) or (n_seeds, m, n_shifts) per-seed ratios.

    Returns:
        ``(lo, hi)``, each (m,).
    """
    theta, boot = family_replicates(data, reps, seed, nan_policy=nan_policy)
    lo, hi, _ = simultaneous_intervals(theta, boot, level, scale=scale)
    return lo, hi


def bonferroni_intervals(
    boot: object, level: float = 0.95, m: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Percentile intervals of each column of ``boot`` at the Bonferroni level
    ``1 - (1 - level) / m`` (what :func:`~ccalib.stats.bootstrap_ci` gives at that level from
    the same replicates; NaN replicates are left out of their column).

    Args:
        boot: (reps, m) replicates.
        m: the family size (default: the number of columns).

    Returns:
        ``(lo, hi)``, each (m_columns,).
    """
    b = _boot(boot)
    adj = bonferroni_level(level, b.shape[1] if m is None else m)
    tail = (1 - adj) / 2
    q = np.full(b.shape[1], tail)
    return _quantiles_per_element(b, q), _quantiles_per_element(b, 1 - q)


def bootstrap_p_values(boot: object, null: float = 1.0) -> np.ndarray:
    """Two-sided percentile-bootstrap p-value of ``H0: theta_k = null`` per column:
    ``min(1, 2 min(P*(theta* <= null), P*(theta* >= null)))`` over the column's defined
    replicates, the smallest alpha at which the equal-tailed percentile interval at level
    1 - alpha excludes ``null`` (Efron & Tibshirani 1993, §16.4's achieved significance level
    of the interval; up to the quantile interpolation).

    Args:
        boot: (reps, m) replicates.

    Returns:
        (m,) p-values.
    """
    b = _boot(boot)
    n = np.sum(~np.isnan(b), axis=0)
    if np.any(n == 0):
        raise ValueError("a column of boot has no defined replicate")
    below = np.sum(b <= null, axis=0) / n
    above = np.sum(b >= null, axis=0) / n
    return np.minimum(1.0, 2 * np.minimum(below, above))


def holm(p_values: object, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Holm's step-down (Holm 1979) at family-wise level ``alpha = 1 - level``.

    With the p-values sorted, ``p_(1) <= ... <= p_(m)``, reject ``H_(1), ..., H_(i)`` while
    ``p_(i) <= alpha / (m - i + 1)``, and stop at the first that is not. Adjusted p-values:
    ``p~_(i) = max_{j <= i} min(1, (m - j + 1) p_(j))`` (``H_k`` rejected iff ``p~_k <= alpha``;
    statsmodels' ``multipletests(method="holm")`` gives the same).

    Args:
        p_values: (m,) p-values in [0, 1].

    Returns:
        ``(adjusted, reject)``: (m,) adjusted p-values and booleans, in the input's order.
    """
    p = as_float_array(p_values, "p_values")
    if p.ndim != 1 or p.size == 0 or not np.all((p >= 0) & (p <= 1)):
        raise ValueError(f"p_values must be a non-empty 1-D array in [0, 1]; got {p!r}")
    alpha = 1 - _level(level)
    m = p.size
    order = np.argsort(p, kind="stable")
    stepped = np.minimum(1.0, (m - np.arange(m)) * p[order])
    adjusted = np.empty(m)
    adjusted[order] = np.maximum.accumulate(stepped)
    return adjusted, adjusted <= alpha
