"""A headline that holds near r_min: the return difference normalised by the env's return range.

The improvement ratio ``(mu_c - r_min) / (mu_u - r_min)`` divides by the uncalibrated mean's
distance to r_min, which is near zero where the uncalibrated agent fails (MountainCar's -200,
a LunarLander crash): there one return unit moves the ratio by orders of magnitude, and at
``mu_u == r_min`` it is undefined. The normalised difference
``d_ij = (mu_c - mu_u) / (r_hi - r_lo)`` has a fixed denominator (the env's return range, from
its definition: ``ccalib.agents.RETURN_RANGE``), is defined for every (seed, shift value), and
is 0 where calibration changes nothing; its headline is summarised exactly as the ratio's (the
mean over shift values of the per-shift IQM over seeds, Agarwal et al. 2021), with the same
seed bootstrap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccalib.stats._checks import as_float_array
from ccalib.stats.improvement_probability import probability_of_improvement
from ccalib.stats.intervals import bootstrap_ci
from ccalib.stats.ratios import headline


@dataclass(frozen=True)
class NormalisedHeadline:
    """``value``: mean over shift values of the per-shift IQM of the normalised difference;
    ``ci_lo``/``ci_hi``: its percentile seed-bootstrap CI; ``p_improvement`` (``p_lo``,
    ``p_hi``): the paired P(calibrated > uncalibrated) of the same mean returns."""

    value: float
    ci_lo: float
    ci_hi: float
    p_improvement: float
    p_lo: float
    p_hi: float


def return_range_width(return_range: tuple[float, float]) -> float:
    """``r_hi - r_lo`` of a finite ``(r_lo, r_hi)`` with ``r_lo < r_hi`` (else ``ValueError``)."""
    lo, hi = (float(v) for v in return_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(
            f"return_range must be finite (r_lo, r_hi) with r_lo < r_hi; got {return_range!r}"
        )
    return hi - lo


def normalised_difference(
    mu_calibrated: object, mu_uncalibrated: object, return_range: tuple[float, float]
) -> np.ndarray:
    """``(mu_c - mu_u) / (r_hi - r_lo)`` elementwise.

    Args:
        mu_calibrated, mu_uncalibrated: mean returns of the same shape, e.g.
            (n_seeds, n_shifts) (paired: seed i's calibrated and uncalibrated policy).
        return_range: the env's ``(r_lo, r_hi)``.

    Returns:
        float64 array of that shape; 1 means calibration gained the env's whole return range.
    """
    x = as_float_array(mu_calibrated, "mu_calibrated")
    y = as_float_array(mu_uncalibrated, "mu_uncalibrated")
    if x.shape != y.shape:
        raise ValueError(f"mu_calibrated {x.shape} and mu_uncalibrated {y.shape} differ in shape")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("mean returns must be finite")
    return (x - y) / return_range_width(return_range)


def normalised_headline(
    mu_calibrated: object,
    mu_uncalibrated: object,
    return_range: tuple[float, float],
    *,
    reps: int = 50_000,
    level: float = 0.95,
    seed: int | np.random.Generator = 0,
) -> NormalisedHeadline:
    """The normalised difference's headline, its seed-bootstrap CI and P(improvement).

    ``value`` is :func:`~ccalib.stats.headline` of :func:`normalised_difference` (the IQM over
    seeds per shift value, then the mean over shift values), the CI
    :func:`~ccalib.stats.bootstrap_ci` of it (seeds resampled jointly across shift values),
    P(improvement) :func:`~ccalib.stats.probability_of_improvement` (paired), each with
    ``reps``, ``level`` and ``seed``.

    Args:
        mu_calibrated, mu_uncalibrated: (n_seeds,) or (n_seeds, n_shifts) mean returns.
        return_range: the env's ``(r_lo, r_hi)``.
    """
    d = normalised_difference(mu_calibrated, mu_uncalibrated, return_range)
    lo, hi = bootstrap_ci(d, None, reps=reps, level=level, seed=seed)
    poi = probability_of_improvement(
        mu_calibrated, mu_uncalibrated, reps=reps, level=level, seed=seed
    )
    return NormalisedHeadline(
        headline(d), float(lo), float(hi), poi.overall, poi.overall_lo, poi.overall_hi
    )
