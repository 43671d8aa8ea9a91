"""Empirical coverage of a fitted calibrator (thesis §5.2.6, Fig. 5.9; §2.2.3).

A transition is covered when its TD target lies above the calibrated lower bound:
y >= Q(s, a) - delta(s, a). For a cell with n exchangeable calibration scores the coverage,
conditional on the calibration set, is Beta(k, n + 1 - k) with k = ceil((n + 1)(1 - alpha))
(k clipped to n, as the calibrators do); its mean is k / (n + 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from ccalib.calibration.base import Calibrator, QFunction
from ccalib.calibration.checks import check_alpha
from ccalib.calibration.conformal import conformal_k
from ccalib.calibration.scores import q_values, td_targets
from ccalib.calibration.transitions import Transitions


def beta_reference(n: int, alpha: float) -> stats.rv_continuous:
    """Frozen Beta(k, n + 1 - k) law of a cell's coverage given n calibration scores."""
    alpha = check_alpha(alpha)
    if not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n must be an int >= 1, got {n!r}")
    k = min(int(conformal_k(int(n), alpha)), int(n))
    return stats.beta(k, int(n) + 1 - k)


@dataclass(frozen=True)
class CoverageReport:
    """Coverage of N fresh transitions.

    ``covered`` (N,) bool; ``overall`` the covered fraction. Per cell (CC-DISC with one
    tiling only, else the arrays are empty): ``cell_keys`` (C,) visited cells, ``cell_visits``
    (C,) occupancy counts, ``cell_coverage`` (C,) covered fraction, ``cell_n_calib`` (C,)
    calibration scores in the cell (0 if none), ``cell_fallback`` (C,) cell used the fallback.
    """

    alpha: float
    overall: float
    n: int
    covered: np.ndarray
    fallback_fraction: float
    cell_keys: np.ndarray
    cell_visits: np.ndarray
    cell_coverage: np.ndarray
    cell_n_calib: np.ndarray
    cell_fallback: np.ndarray

    def beta_reference(self, n_calib: int) -> stats.rv_continuous:
        """Beta(k, n + 1 - k) reference for a cell with ``n_calib`` calibration scores."""
        return beta_reference(n_calib, self.alpha)

    def to_dict(self) -> dict[str, float | int]:
        """Scalar summary (JSON-able)."""
        return {
            "alpha": self.alpha,
            "coverage": self.overall,
            "n": self.n,
            "fallback_fraction": self.fallback_fraction,
            "n_cells": int(self.cell_keys.size),
        }


def coverage(
    cal: Calibrator,
    t: Transitions,
    q_fn: QFunction,
    gamma: float,
    truncation_as_terminal: bool | None = None,
) -> CoverageReport:
    """Fraction of transitions with y >= Q(s, a) - delta(s, a), overall and per cell.

    ``t`` should be fresh nominal transitions (not the calibration set). The TD target
    follows the calibrator's ``truncation_as_terminal`` unless given.
    """
    alpha = float(getattr(cal, "alpha", np.nan))
    if truncation_as_terminal is None:
        truncation_as_terminal = bool(getattr(cal, "truncation_as_terminal", False))
    y = td_targets(t, q_fn, gamma, truncation_as_terminal)
    rows = np.arange(len(t))
    q_taken = q_values(q_fn, t.obs)[rows, t.actions]
    offsets, mask = cal.offsets_with_fallback(t.obs)
    covered = y >= q_taken - offsets[rows, t.actions]
    fell_back = mask[rows, t.actions]
    empty_i = np.zeros(0, dtype=np.int64)
    keys, visits, cov, n_calib, fb = empty_i, empty_i, np.zeros(0), empty_i, np.zeros(0, bool)
    cell_keys_fn = getattr(cal, "cell_keys", None)
    if cell_keys_fn is not None:
        all_keys = cell_keys_fn(t.obs, t.actions)
        if all_keys.shape[1] == 1:
            keys, inverse, visits = np.unique(
                all_keys[:, 0], return_inverse=True, return_counts=True
            )
            cov = np.bincount(inverse, weights=covered.astype(float)) / visits
            n_calib = cal.cell_counts(keys)  # type: ignore[attr-defined]
            fb = np.bincount(inverse, weights=fell_back.astype(float)) > 0
    return CoverageReport(
        alpha=alpha,
        overall=float(covered.mean()),
        n=len(t),
        covered=covered,
        fallback_fraction=float(fell_back.mean()),
        cell_keys=keys,
        cell_visits=visits,
        cell_coverage=cov,
        cell_n_calib=n_calib,
        cell_fallback=fb,
    )
