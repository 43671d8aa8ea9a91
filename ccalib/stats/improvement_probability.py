"""Probability of improvement: P(calibrated > uncalibrated) with seed-bootstrap CIs."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ccalib.stats._checks import as_float_array, check_finite
from ccalib.stats.intervals import DegenerateIntervalWarning, bootstrap_ci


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


def wins(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``1[x > y] + 0.5 * 1[x == y]`` elementwise (broadcast): x beats y, ties count half."""
    return (x > y) + 0.5 * (x == y)


def _poi_paired(samples: np.ndarray) -> np.ndarray:
    """(reps, n, S, 2) -> (reps, S): mean over seeds of :func:`wins` (x_i, y_i)."""
    return np.mean(wins(samples[..., 0], samples[..., 1]), axis=1)


def _poi_all_pairs(samples: np.ndarray) -> np.ndarray:
    """(reps, n, S, 2) -> (reps, S): mean over all seed pairs (i, k) of :func:`wins`
    (x_i, y_k) (rliable's Mann-Whitney definition)."""
    return np.mean(wins(samples[:, :, None, :, 0], samples[:, None, :, :, 1]), axis=(1, 2))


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
    x = as_float_array(mu_calibrated, "mu_calibrated")
    y = as_float_array(mu_uncalibrated, "mu_uncalibrated")
    if x.shape != y.shape or x.ndim not in (1, 2) or x.shape[0] == 0:
        raise ValueError(
            "mu_calibrated and mu_uncalibrated must share a (n_seeds,) or (n_seeds, n_shifts) "
            f"shape; got {x.shape} and {y.shape}"
        )
    for arr, name in ((x, "mu_calibrated"), (y, "mu_uncalibrated")):
        check_finite(arr, name, "raise")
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
