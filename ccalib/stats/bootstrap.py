"""Seed-bootstrap replicates: resample seeds (axis 0) with replacement, in fixed-size chunks.

Resamples are drawn with a seeded ``numpy.random.Generator`` in chunks whose size depends
only on the data shape, so the same ``(data shape, reps, seed)`` always gives the same
resamples, and the per-shift and headline statistics of one data set share their resamples.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np

from ccalib.stats._checks import NanPolicy, as_float_array, check_finite, check_ratios
from ccalib.stats.ratios import headline_stat, per_shift_stat

Statistic = None | Literal["headline", "per_shift"] | Callable[[np.ndarray], np.ndarray]
"""``None`` / ``"headline"``, ``"per_shift"``, or a vectorised (reps, n_seeds, ...) ->
(reps, ...) callable."""

_CHUNK_ELEMENTS = 1 << 21
"""Resampled elements held at once (about 16 MB of float64): bounds bootstrap memory."""


def resolve_statistic(statistic: Statistic) -> Callable[[np.ndarray], np.ndarray]:
    """The vectorised (reps, n_seeds, ...) -> (reps, ...) function named by ``statistic``."""
    if statistic is None or statistic == "headline":
        return headline_stat
    if statistic == "per_shift":
        return per_shift_stat
    if callable(statistic):
        return statistic
    raise ValueError(
        "statistic must be None, 'headline', 'per_shift' or a vectorised callable "
        f"(reps, n_seeds, ...) -> (reps, ...); got {statistic!r}"
    )


def as_generator(seed: int | np.random.Generator) -> np.random.Generator:
    """``seed`` itself if a Generator, else ``numpy.random.default_rng(seed)``."""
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
        statistic: see :func:`~ccalib.stats.bootstrap_ci`.
        reps: number of resamples.
        seed: int seed or a ``numpy.random.Generator``.

    Returns:
        (reps,) or (reps, n_shifts) replicates, in resample order.
    """
    arr, stat = prepare(data, statistic, nan_policy)
    reps = check_reps(reps)
    return replicates(arr, stat, reps, as_generator(seed))


def prepare(
    data: object, statistic: Statistic, nan_policy: NanPolicy
) -> tuple[np.ndarray, Callable[[np.ndarray], np.ndarray]]:
    """Validated float64 data (n_seeds, ...) and the resolved vectorised statistic."""
    stat = resolve_statistic(statistic)
    if callable(statistic):
        arr = as_float_array(data, "ratios")
        if arr.ndim == 0 or arr.shape[0] == 0:
            raise ValueError(f"ratios must have at least one seed on axis 0; got {arr.shape}")
        check_finite(arr, "ratios", nan_policy)
    else:
        arr = check_ratios(data, nan_policy)
    return arr, stat


def check_reps(reps: int) -> int:
    """``reps`` as an int, ``ValueError`` unless it is an integer >= 2."""
    if isinstance(reps, bool) or not isinstance(reps, int | np.integer) or reps < 2:
        raise ValueError(f"reps must be an int >= 2; got {reps!r}")
    return int(reps)


def replicates(
    arr: np.ndarray,
    stat: Callable[[np.ndarray], np.ndarray],
    reps: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """(reps, ...) statistic of ``reps`` seed resamples, drawn in shape-determined chunks.

    Args:
        arr: (n_seeds, ...) data; each resample is (n_seeds, ...) rows drawn from it.
    """
    n = arr.shape[0]
    chunk = max(1, _CHUNK_ELEMENTS // arr.size)
    out: list[np.ndarray] = []
    for start in range(0, reps, chunk):
        idx = rng.integers(0, n, size=(min(chunk, reps - start), n))
        out.append(np.asarray(stat(arr[idx])))
    return np.concatenate(out, axis=0)
