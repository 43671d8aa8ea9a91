"""Input validation shared by the statistics modules (private).

Every check raises ``ValueError`` with a message that names the offending positions or columns.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import pandas as pd

NanPolicy = Literal["raise", "omit"]


def as_float_array(x: object, name: str) -> np.ndarray:
    """``x`` as a float64 array of any shape (``ValueError`` naming ``name`` if not numeric)."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be numeric array-like; got {type(x).__name__}") from err
    return arr


def check_nan_policy(nan_policy: str) -> None:
    """Raise ``ValueError`` unless ``nan_policy`` is ``"raise"`` or ``"omit"``."""
    if nan_policy not in ("raise", "omit"):
        raise ValueError(f"nan_policy must be 'raise' or 'omit'; got {nan_policy!r}")


def positions(mask: np.ndarray, limit: int = 5) -> str:
    """Human-readable list of the first ``limit`` True positions of ``mask``."""
    idx = np.argwhere(mask)
    shown = ", ".join(str(tuple(int(i) for i in row)) for row in idx[:limit])
    more = f" and {len(idx) - limit} more" if len(idx) > limit else ""
    return f"{shown}{more}"


def check_finite(x: np.ndarray, name: str, nan_policy: NanPolicy) -> None:
    """Raise ``ValueError`` for inf always and for NaN unless ``nan_policy == 'omit'``."""
    check_nan_policy(nan_policy)
    inf = np.isinf(x)
    if inf.any():
        raise ValueError(
            f"{name} contains inf at positions {positions(inf)}; infinite values have no IQM "
            "(a ratio with mu_uncalibrated == r_min? use improvement_ratio(on_zero='nan'))"
        )
    nan = np.isnan(x)
    if nan_policy == "raise" and nan.any():
        raise ValueError(
            f"{name} contains NaN at positions {positions(nan)}; "
            "pass nan_policy='omit' to ignore them"
        )


def check_ratios(ratios: object, nan_policy: NanPolicy) -> np.ndarray:
    """(n_seeds,) or (n_seeds, n_shifts) float64 ratios, each shift column with a finite value."""
    arr = as_float_array(ratios, "ratios")
    if arr.ndim not in (1, 2):
        raise ValueError(f"ratios must be (n_seeds,) or (n_seeds, n_shifts); got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.size == 0:
        raise ValueError(f"ratios is empty (shape {arr.shape}); need at least one seed")
    check_finite(arr, "ratios", nan_policy)
    empty = np.isnan(arr).all(axis=0)
    if np.any(empty):
        raise ValueError(f"ratios has no finite value for shift column(s) {np.flatnonzero(empty)}")
    return arr


def require_columns(df: pd.DataFrame, cols: Sequence[str], name: str) -> None:
    """Raise ``ValueError`` naming the ``cols`` that ``df`` lacks."""
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise ValueError(f"{name} is missing columns {missing}; has {list(df.columns)}")


def require_unique(df: pd.DataFrame, cols: Sequence[str], name: str) -> None:
    """Raise ``ValueError`` if two rows of ``df`` share their ``cols`` values."""
    dup = df.duplicated(subset=list(cols), keep=False)
    if dup.any():
        first = df.loc[dup, list(cols)].iloc[0].to_dict()
        raise ValueError(
            f"{name} has {int(dup.sum())} duplicate rows on {list(cols)}, e.g. {first}"
        )
