"""Split-conformal quantiles (thesis §2.2, eq. for ``delta_{1-alpha}``; docs/semantics.md#conformal-quantile).

Two conventions are supported:

* ``"exact"`` (default): the k-th smallest score, k = ceil((n + 1)(1 - alpha)); +inf when k > n.
  This is the order statistic used by MAPIE, crepes, TorchCP and puncc.
* ``"reference"``: numpy ``quantile(scores, min(1, k / n), method="higher")``, as the thesis
  code computed it (docs/semantics.md#conformal-quantile); one rank more conservative in general.

The calibrators never use +inf: a set with k > n uses its largest score instead (k clipped to
n, nominal coverage n / (n + 1)); :func:`conformal_rank` reports which sets were clipped.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ccalib.calibration.checks import check_alpha, check_quantile_mode
from ccalib.calibration.choices import QuantileMode

# (n + 1)(1 - alpha) is often an integer in exact arithmetic (n = 99, alpha = 0.01) but not in
# floating point; without a tolerance ceil() would then jump one rank too high.
_CEIL_TOL = 1e-9


def conformal_k(n: np.ndarray | int, alpha: float) -> np.ndarray:
    """k = ceil((n + 1)(1 - alpha)) for set sizes ``n`` (any shape) -> int64, same shape."""
    n_arr = np.asarray(n, dtype=np.int64)
    raw = (n_arr + 1) * (1.0 - alpha)
    return np.ceil(raw - _CEIL_TOL * (n_arr + 1)).astype(np.int64)


@lru_cache(maxsize=4096)
def _reference_rank(n: int, alpha: float) -> int:
    # numpy's own index choice for method="higher": the quantile of arange(n) is its index
    k = int(conformal_k(n, alpha))
    level = min(1.0, k / n)
    return int(np.quantile(np.arange(n, dtype=np.float64), level, method="higher"))


def conformal_rank(
    n: np.ndarray | int, alpha: float, quantile: QuantileMode = "exact"
) -> tuple[np.ndarray, np.ndarray]:
    """0-based rank of the conformal order statistic in sets of sizes ``n`` (k clipped to n).

    Returns ``(rank, small)``, both with the shape of ``n``: ``rank`` int64 in [0, n - 1];
    ``small`` bool, True where k > n (the set is too small for a finite bound and uses its
    largest score, docs/semantics.md#too-few-scores-k-clipped-to-n).
    """
    check_quantile_mode(quantile)
    n_arr = np.asarray(n, dtype=np.int64)
    if np.any(n_arr < 1):
        raise ValueError(f"set sizes n must be >= 1, got min {int(n_arr.min())}")
    k = conformal_k(n_arr, alpha)
    small = k > n_arr
    if quantile == "exact":
        rank = np.minimum(k, n_arr) - 1
    else:
        flat = [_reference_rank(int(m), alpha) for m in n_arr.ravel()]
        rank = np.asarray(flat, dtype=np.int64).reshape(n_arr.shape)
    return rank, small


def conformal_quantile(scores: np.ndarray, alpha: float, quantile: QuantileMode = "exact") -> float:
    """Conformal (1 - alpha) quantile of a 1-D array of n scores (thesis §2.2).

    ``"exact"``: the k-th smallest score, k = ceil((n + 1)(1 - alpha)), or +inf if k > n.
    ``"reference"``: ``np.quantile(scores, min(1, k / n), method="higher")`` (docs/semantics.md#conformal-quantile), which
    returns the maximum when k > n.
    """
    alpha = check_alpha(alpha)
    check_quantile_mode(quantile)
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim != 1 or s.size == 0:
        raise ValueError(f"scores must be a non-empty 1-D array, got shape {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError("scores must be finite (found NaN or inf)")
    n = s.size
    k = int(conformal_k(n, alpha))
    if quantile == "reference":
        return float(np.quantile(s, min(1.0, k / n), method="higher"))
    if k > n:
        return math.inf
    return float(np.partition(s, k - 1)[k - 1])


def clipped_conformal_quantile(
    scores: np.ndarray, alpha: float, quantile: QuantileMode = "exact"
) -> tuple[float, bool]:
    """The calibrators' rule: like :func:`conformal_quantile` but k clipped to n.

    Returns ``(value, small)`` with ``small`` True when k > n (value = max score).
    """
    s = np.sort(np.asarray(scores, dtype=np.float64))
    if s.ndim != 1 or s.size == 0:
        raise ValueError(f"scores must be a non-empty 1-D array, got shape {s.shape}")
    rank, small = conformal_rank(s.size, alpha, quantile)
    return float(s[int(rank)]), bool(small)


def grouped_conformal(
    group: np.ndarray, scores: np.ndarray, alpha: float, quantile: QuantileMode = "exact"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Clipped conformal quantile of the scores of every group, vectorised.

    ``group`` (M,) int64 labels, ``scores`` (M,) float. Returns ``(labels, value, n, small)``,
    each (G,) for the G distinct labels in ascending order.
    """
    order = np.lexsort((scores, group))  # by group, then by score within a group
    g = group[order]
    s = np.asarray(scores, dtype=np.float64)[order]
    starts = np.flatnonzero(np.concatenate([[True], g[1:] != g[:-1]]))
    counts = np.diff(np.concatenate([starts, [g.size]]))
    rank, small = conformal_rank(counts, alpha, quantile)
    return g[starts], s[starts + rank], counts, small


def keep_most_recent(group: np.ndarray, max_per_group: int) -> np.ndarray:
    """Bool mask (M,) keeping, per group, the last ``max_per_group`` entries in array order.

    Array order is time order, so this is a per-group ``deque(maxlen=max_per_group)``.
    """
    order = np.argsort(group, kind="stable")
    g = group[order]
    starts = np.flatnonzero(np.concatenate([[True], g[1:] != g[:-1]]))
    counts = np.diff(np.concatenate([starts, [g.size]]))
    position = np.arange(g.size) - np.repeat(starts, counts)
    keep_sorted = position >= np.repeat(counts, counts) - max_per_group
    keep = np.empty(group.size, dtype=bool)
    keep[order] = keep_sorted
    return keep
