"""Tidy (long) pandas tables: per-seed ratios from mean returns, and IQM / CI summaries."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import pandas as pd

from ccalib.stats._checks import NanPolicy, require_columns, require_unique
from ccalib.stats.filters import flag_below_r_min
from ccalib.stats.intervals import CIMethod, DegenerateIntervalWarning, bootstrap_ci
from ccalib.stats.ratios import improvement_ratio, iqm

RATIO_COLUMNS = ("env", "algo", "method", "seed", "shift_value", "ratio")
"""Columns of the long per-seed ratio table that :func:`summarise` reads."""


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
    require_columns(means, [*keys, "method", value], "means")
    base = means[means["method"] == uncalibrated]
    if base.empty:
        raise ValueError(f"means has no rows with method == {uncalibrated!r}")
    require_unique(means, [*keys, "method"], "means")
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
        reps, level, seed, method: passed to :func:`~ccalib.stats.bootstrap_ci`.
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
    require_columns(df, [*by, "seed", "shift_value", "ratio"], "df")
    require_unique(df, [*by, "seed", "shift_value"], "df")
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
