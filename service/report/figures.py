"""The report's figures (ccalib.plots): robustness curves, ratio-vs-shift curves and per-cell
coverage histograms, each as PNG + SVG in the report folder."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from service.report.data import ExperimentReport


def figures(rep: ExperimentReport, folder: Path) -> list[str]:
    """Draw every figure of ``rep`` into ``folder``; returns the PNG file names (none for a
    report with no evaluations yet)."""
    import matplotlib.pyplot as plt

    from ccalib import plots

    names: list[str] = []

    def draw(stem: str, plot: Any, data: Any, **kwargs: Any) -> None:
        plt.close(plot(data, path=[folder / f"{stem}.png", folder / f"{stem}.svg"], **kwargs))
        names.append(f"{stem}.png")

    env, param, nominal = rep.spec.env, rep.spec.shift_param(), rep.spec.nominal_value()
    curves = [
        (f"robustness-{algo}", g, f"{env} {algo}: mean return vs {param}")
        for algo, g in rep.evaluations.groupby("algo")
    ]
    if rep.evaluations["algo"].nunique() > 1:  # the algorithms side by side (thesis Fig. 5.3)
        every = rep.evaluations.assign(
            method=rep.evaluations["algo"] + " / " + rep.evaluations["method"]
        )
        curves.append(("robustness-algos", every, f"{env}: mean return vs {param}, every algo"))
    for stem, g, title in curves:
        draw(stem, plots.robustness_curves, g, param=param, nominal=nominal, title=title)
    for algo, g in rep.summary.groupby("algo"):
        title = f"{env} {algo}: IQM improvement ratio over seeds"
        draw(f"ratio-{algo}", plots.ratio_curves, g, param=param, nominal=nominal, title=title)
    for (algo, method), c in sorted(rep.coverage.items()):
        calibrated = c["cell_n_calib"][~c["cell_fallback"].astype(bool)]
        n_calib = int(np.median(calibrated)) if calibrated.size else 0
        if n_calib < 1:
            continue
        draw(
            f"coverage-{algo}-{method}",
            plots.coverage_histogram,
            c["cell_coverage"],
            n_calib=n_calib,
            alpha=float(np.nanmean(c["alpha"])),
            weights=c["cell_visits"],
            fallback=c["cell_fallback"].astype(bool),
            title=f"{env} {algo} {method}: per-cell coverage (median n = {n_calib})",
        )
    return names
