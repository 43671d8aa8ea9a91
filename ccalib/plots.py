"""Matplotlib figures of the thesis evaluation (chapter 5), from tidy pandas / numpy inputs.

Every function builds a fresh :class:`matplotlib.figure.Figure` (no pyplot global state, so
it is safe in workers and tests; rendering uses the Agg canvas), returns it, and saves it
when ``path`` is given: one path or several, the format taken from each suffix (``.png``,
``.svg``, ``.pdf``). Colours follow the Okabe-Ito colour-blind-safe palette; legends sit
outside the data area.
"""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from scipy.stats import beta as beta_dist

from ccalib.calibration.conformal import conformal_k
from ccalib.stats import iqm

PathArg = str | PathLike[str] | Sequence[str | PathLike[str]] | None

OKABE_ITO = (
    "#0072B2",  # blue
    "#E69F00",  # orange
    "#009E73",  # bluish green
    "#D55E00",  # vermillion
    "#CC79A7",  # reddish purple
    "#56B4E9",  # sky blue
    "#F0E442",  # yellow
    "#000000",  # black
)
"""Okabe & Ito (2008) colour-blind-safe palette."""

_DPI = 120


def palette(names: Sequence[str]) -> dict[str, str]:
    """A stable colour per name (in the given order), cycling the Okabe-Ito palette."""
    return {name: OKABE_ITO[i % len(OKABE_ITO)] for i, name in enumerate(names)}


# what makes a saved file differ between two saves of the same figure: the creation date
# (SVG, PDF) and the SVG element ids, random unless salted
_UNDATED = {".png": {}, ".svg": {"Date": None}, ".pdf": {"CreationDate": None}}


def save(fig: Figure, path: PathArg, dpi: int = _DPI, tight: bool = True) -> Figure:
    """Save ``fig`` to each path (format from its suffix), the same bytes for the same figure
    (no date, fixed SVG ids); return ``fig``. ``tight``: crop to the drawn area."""
    import matplotlib

    if path is None:
        return fig
    paths = [path] if isinstance(path, str | PathLike) else list(path)
    for p in paths:
        p = Path(p)
        if p.suffix.lower() not in _UNDATED:
            raise ValueError(f"path must end in .png, .svg or .pdf; got {str(p)!r}")
        p.parent.mkdir(parents=True, exist_ok=True)
        with matplotlib.rc_context({"svg.hashsalt": "ccalib"}):
            fig.savefig(p, dpi=dpi, bbox_inches="tight" if tight else None,
                        metadata=_UNDATED[p.suffix.lower()])  # fmt: skip
    return fig


def _require(df: pd.DataFrame, cols: Sequence[str], name: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise ValueError(f"{name} is missing columns {missing}; has {list(df.columns)}")
    if df.empty:
        raise ValueError(f"{name} is empty")


def _legend_outside(ax: Axes) -> None:
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)


def _new_figure(width: float = 7.5, height: float = 4.2) -> tuple[Figure, Axes]:
    fig = Figure(figsize=(width, height), layout="constrained")
    return fig, fig.add_subplot()


def robustness_curves(
    returns: pd.DataFrame,
    *,
    param: str = "shift value",
    nominal: float | None = None,
    title: str | None = None,
    value: str = "mean_return",
    path: PathArg = None,
) -> Figure:
    """Mean return vs shift value per method: bold IQM over seeds, thin per-seed lines
    (thesis Fig. 5.1 / 5.3); the nominal shift value as a dotted vertical line.

    Args:
        returns: long table with columns method, seed, shift_value and ``value`` (one row per
            method, seed and shift value), e.g. the evaluations of one env and algo.
        param: the shifted parameter's name (and unit), used as the x label.
        nominal: the nominal parameter value, or None.
    """
    _require(returns, ["method", "seed", "shift_value", value], "returns")
    fig, ax = _new_figure()
    methods = list(dict.fromkeys(returns["method"]))
    colours = palette(methods)
    for method in methods:
        table = returns[returns["method"] == method].pivot(
            index="shift_value", columns="seed", values=value
        )
        x, y = table.index.to_numpy(float), table.to_numpy(float)  # (n_shifts, n_seeds)
        ax.plot(x, y, color=colours[method], linewidth=0.6, alpha=0.35)
        centre = iqm(y, axis=1, nan_policy="omit")
        ax.plot(x, centre, color=colours[method], linewidth=2.4, label=f"{method} (IQM)")
    if nominal is not None:
        ax.axvline(
            nominal, color="0.3", linestyle=":", linewidth=1.2, label=f"nominal ({nominal:g})"
        )
    ax.set_xlabel(param)
    ax.set_ylabel("mean episode return")
    n_seeds = returns["seed"].nunique()
    ax.set_title(title or f"Robustness to {param} ({n_seeds} seeds; thin lines: seeds)")
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    return save(fig, path)


def ratio_curves(
    summary: pd.DataFrame,
    *,
    param: str = "shift value",
    nominal: float | None = None,
    title: str | None = None,
    path: PathArg = None,
) -> Figure:
    """IQM improvement ratio vs shift value per method with its CI band and a y = 1 line
    (thesis Fig. 5.2 / 5.4 / 5.6).

    Args:
        summary: output of :func:`ccalib.stats.summarise` (columns method, scope, shift_value,
            iqm, ci_lo, ci_hi) for one env and algo; ``scope == "overall"`` rows, if present,
            put the headline and its CI in the legend.
    """
    _require(summary, ["method", "shift_value", "iqm", "ci_lo", "ci_hi"], "summary")
    scope = summary["scope"] if "scope" in summary.columns else pd.Series("shift", summary.index)
    fig, ax = _new_figure()
    methods = list(dict.fromkeys(summary["method"]))
    colours = palette(methods)
    level_note = "shaded: 95 % bootstrap CI"
    for method in methods:
        rows = summary[(summary["method"] == method) & (scope == "shift")]
        rows = rows.sort_values("shift_value")
        x = rows["shift_value"].to_numpy(float)
        label = method
        overall = summary[(summary["method"] == method) & (scope == "overall")]
        if len(overall):
            o = overall.iloc[0]
            label = f"{method}: {o['iqm']:.3f} ({o['ci_lo']:.3f}-{o['ci_hi']:.3f})"
        ax.fill_between(x, rows["ci_lo"], rows["ci_hi"], color=colours[method], alpha=0.2)
        ax.plot(x, rows["iqm"], color=colours[method], linewidth=2.0, marker="o", ms=3, label=label)
    ax.axhline(1.0, color="0.2", linestyle="--", linewidth=1.0, label="no improvement (1)")
    if nominal is not None:
        ax.axvline(
            nominal, color="0.3", linestyle=":", linewidth=1.2, label=f"nominal ({nominal:g})"
        )
    ax.set_xlabel(param)
    ax.set_ylabel("improvement ratio (IQM over seeds)")
    ax.set_title(title or f"Improvement ratio vs {param} ({level_note})")
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    return save(fig, path)


def coverage_histogram(
    coverage: np.ndarray,
    *,
    n_calib: int,
    alpha: float,
    weights: np.ndarray | None = None,
    fallback: np.ndarray | None = None,
    bins: int = 40,
    title: str | None = None,
    path: PathArg = None,
) -> Figure:
    """Occupancy-weighted histogram of per-cell empirical coverage with the conformal
    reference density Beta(k, n + 1 - k), k = ceil((n + 1)(1 - alpha)) (thesis §5.2.6,
    Fig. 5.9; the coverage of a split-conformal bound with n calibration points is Beta).

    Args:
        coverage: (n_cells,) empirical coverage in [0, 1] per visited cell.
        n_calib: calibration-set size per cell (the thesis fixes 250 for this figure).
        alpha: the miscoverage rate used.
        weights: (n_cells,) occupancy (visits) per cell, or None for unweighted.
        fallback: (n_cells,) bool, True for cells using the fallback offset (drawn apart).
    """
    cov = np.asarray(coverage, dtype=float)
    if cov.ndim != 1 or cov.size == 0:
        raise ValueError(f"coverage must be a non-empty 1-D array; got shape {cov.shape}")
    if np.any(~np.isfinite(cov)) or np.any((cov < 0) | (cov > 1)):
        raise ValueError("coverage must hold finite values in [0, 1]")
    if not isinstance(n_calib, int | np.integer) or n_calib < 1:
        raise ValueError(f"n_calib must be a positive int; got {n_calib!r}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1); got {alpha!r}")
    w = np.ones_like(cov) if weights is None else np.asarray(weights, dtype=float)
    fb = np.zeros(cov.shape, bool) if fallback is None else np.asarray(fallback, dtype=bool)
    if w.shape != cov.shape or fb.shape != cov.shape or np.any(w < 0):
        raise ValueError("weights and fallback must match coverage's shape; weights >= 0")
    k = int(conformal_k(int(n_calib), alpha))  # the calibrators' own k (float-safe ceil)
    # k > n: no finite conformal bound at this set size (the calibrators use the largest
    # score, docs/semantics.md#too-few-scores-k-clipped-to-n), so there is no Beta reference to draw
    ref = beta_dist(k, n_calib + 1 - k) if k <= n_calib else None
    fig, ax = _new_figure()
    # Zoom on where the mass is: from the lowest coverage (or the Beta's 0.1 % tail) to 1.
    tail = float(cov.min()) if ref is None else float(ref.ppf(0.001))
    left = max(0.0, min(float(cov.min()), tail) - 0.01)
    edges = np.linspace(left, 1.0, bins + 1)
    total = w.sum()
    if total <= 0:
        raise ValueError("weights sum to zero")
    # density=True over both stacks: the total area is 1, comparable with the Beta density.
    ax.hist(
        [cov[~fb], cov[fb]],
        bins=edges.tolist(),
        weights=[w[~fb] / total / np.diff(edges)[0], w[fb] / total / np.diff(edges)[0]],
        stacked=True,
        color=[OKABE_ITO[0], OKABE_ITO[1]],
        label=["calibrated cells", "fallback cells"],
    )
    if ref is not None:
        grid = np.linspace(left, 1.0, 400)
        ax.plot(grid, ref.pdf(grid), color=OKABE_ITO[7], linewidth=1.6,
                label=f"Beta({k}, {n_calib + 1 - k}) reference")  # fmt: skip
    mean_cov = float(np.sum(w * cov) / total)
    ax.axvline(
        1 - alpha, color=OKABE_ITO[3], linestyle="--", label=f"target 1 - alpha = {1 - alpha:g}"
    )
    ax.axvline(mean_cov, color=OKABE_ITO[2], linestyle=":", label=f"weighted mean {mean_cov:.3f}")
    ax.set_xlabel("empirical coverage per cell")
    ax.set_ylabel("occupancy-weighted density")
    ax.set_title(title or f"Coverage per cell (n = {n_calib}, alpha = {alpha:g})")
    _legend_outside(ax)
    return save(fig, path)


def _grouped_bars(
    ax: Axes,
    table: pd.DataFrame,
    group: str,
    series: str,
    height: str,
    err: tuple[np.ndarray, np.ndarray] | None,
) -> None:
    """Bars of ``height`` at each ``group`` (x ticks), one colour per ``series``."""
    groups = list(dict.fromkeys(table[group]))
    names = list(dict.fromkeys(table[series]))
    colours = palette(names)
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        rows = table[table[series] == name]
        pos = np.array([groups.index(g) for g in rows[group]]) + (i - (len(names) - 1) / 2) * width
        yerr = None
        if err is not None:
            sel = (table[series] == name).to_numpy()
            yerr = np.vstack([err[0][sel], err[1][sel]])
        ax.bar(pos, rows[height], width=width * 0.95, color=colours[name], label=str(name),
               yerr=yerr, capsize=3, error_kw={"linewidth": 1.0})  # fmt: skip
    ax.set_xticks(range(len(groups)), [str(g) for g in groups])


def overhead_bars(
    timings: pd.DataFrame,
    *,
    value: str = "us_per_step",
    title: str | None = None,
    path: PathArg = None,
) -> Figure:
    """Action-selection cost per step by env and method (thesis Fig. 5.7).

    Args:
        timings: columns env, method, ``value`` (microseconds per step); optional ``ci_lo`` /
            ``ci_hi`` (or ``std``) draw error bars. Env labels may carry the state dimension.
    """
    _require(timings, ["env", "method", value], "timings")
    fig, ax = _new_figure()
    err = _errors(timings, value)
    _grouped_bars(ax, timings, "env", "method", value, err)
    ax.set_xlabel("environment")
    ax.set_ylabel("action selection time per step (µs)")
    ax.set_title(title or "Inference overhead of calibration")
    ax.grid(axis="y", alpha=0.3)
    _legend_outside(ax)
    return save(fig, path)


def ablation_bars(
    results: pd.DataFrame,
    *,
    label: str = "variant",
    group: str | None = None,
    title: str | None = None,
    ylabel: str = "improvement ratio (IQM, mean over shifts)",
    path: PathArg = None,
) -> Figure:
    """Headline ratio with its CI per ablation variant (thesis Fig. 5.10-5.13), y = 1 marked.

    Args:
        results: columns ``label``, iqm, ci_lo, ci_hi (e.g. the ``scope == "overall"`` rows of
            :func:`ccalib.stats.summarise`, one per variant); with ``group`` (e.g. env) bars
            are grouped by that column and coloured by ``label``.
    """
    _require(results, [label, "iqm", "ci_lo", "ci_hi"], "results")
    fig, ax = _new_figure()
    err = _errors(results, "iqm")
    if group is None:
        names = [str(n) for n in results[label]]
        colours = palette(names)
        yerr = None if err is None else np.vstack(err)
        ax.bar(range(len(names)), results["iqm"], color=[colours[n] for n in names],
               yerr=yerr, capsize=4, error_kw={"linewidth": 1.0})  # fmt: skip
        ax.set_xticks(range(len(names)), names)
    else:
        _require(results, [group], "results")
        _grouped_bars(ax, results, group, label, "iqm", err)
        _legend_outside(ax)
    ax.axhline(1.0, color="0.2", linestyle="--", linewidth=1.0)
    ax.set_xlabel(group or label)
    ax.set_ylabel(ylabel)
    ax.set_title(title or "Ablation (bars: IQM; whiskers: 95 % bootstrap CI; dashed: no change)")
    ax.grid(axis="y", alpha=0.3)
    return save(fig, path)


def _errors(table: pd.DataFrame, value: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Asymmetric (below, above) error-bar lengths from ci_lo/ci_hi, or std, or None."""
    v = table[value].to_numpy(float)
    if {"ci_lo", "ci_hi"} <= set(table.columns):
        lo, hi = table["ci_lo"].to_numpy(float), table["ci_hi"].to_numpy(float)
        if np.any(lo > v) or np.any(hi < v):
            raise ValueError(f"ci_lo <= {value} <= ci_hi must hold for every row")
        return v - lo, hi - v
    if "std" in table.columns:
        s = table["std"].to_numpy(float)
        return s, s
    return None
