"""Which seeds and rows enter the statistics: the seed filter and the below-r_min flag."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TypeVar

import numpy as np
import pandas as pd

K = TypeVar("K")


def seed_filter(
    nominal_returns: Mapping[int, float], threshold: float
) -> tuple[list[int], list[int]]:
    """Keep a seed iff its uncalibrated agent's nominal mean return >= ``threshold``.

    (Thesis §5.1 / Table B.3; docs/semantics.md#seed-filter: the reference kept a seed if any column passed.)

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


def any_policy_filter(
    policy_means: Mapping[K, Sequence[float]], threshold: float
) -> tuple[list[K], list[K]]:
    """Keep a seed iff **any** of its policies reaches ``threshold`` at the nominal value.

    The thesis notebook's ``filter_df`` (docs/semantics.md#seed-filter): per seed, the mean
    evaluation returns at the nominal shift value of every policy (uncalibrated and each
    calibrated one); a seed is dropped only when all of them are below the threshold.

    Args:
        policy_means: seed (any sortable key) -> the (P,) nominal mean returns of its
            policies; NaN entries (a policy not evaluated yet) are ignored.
        threshold: the reward threshold.

    Returns:
        ``(kept, dropped)``: sorted key lists (a seed with no finite mean is dropped).
    """
    if not np.isfinite(threshold):
        raise ValueError(f"threshold must be a finite number; got {threshold!r}")
    kept: list[K] = []
    dropped: list[K] = []
    for key, means in policy_means.items():
        m = np.asarray(means, dtype=np.float64)
        (kept if np.any(m[np.isfinite(m)] >= threshold) else dropped).append(key)
    return sorted(kept), sorted(dropped)  # type: ignore[type-var]


def flag_below_r_min(
    df: pd.DataFrame,
    r_min: float,
    columns: Sequence[str] = ("mu_calibrated", "mu_uncalibrated"),
) -> pd.Series:
    """Boolean Series (index of ``df``, name ``below_r_min``): True where any of ``columns``
    (mean returns) is below ``r_min``, where the improvement ratio is not meaningful.

    Such rows are reported, not used: :func:`~ccalib.stats.summarise` skips rows whose
    ``below_r_min`` is True (docs/thesis.md: Acrobot returns reach -500 with r_min = -200).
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
