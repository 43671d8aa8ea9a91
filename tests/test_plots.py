"""Figures from small synthetic data: saved, reopened and checked as real images."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from ccalib import plots
from ccalib.stats import summarise


def _check_png(path: Path) -> None:
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] >= 200 and img.shape[1] >= 300
    assert img[..., :3].std() > 0.01  # not a blank canvas
    assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 20  # lines, text, fills


def _check_svg(path: Path) -> None:
    root = ET.parse(path).getroot()
    assert root.tag.endswith("svg")
    assert len(list(root.iter())) > 50


def _save_and_check(fig: Figure, tmp_path: Path, name: str) -> None:
    png, svg = tmp_path / f"{name}.png", tmp_path / "sub" / f"{name}.svg"
    assert plots.save(fig, [png, svg]) is fig
    _check_png(png)
    _check_svg(svg)


@pytest.fixture
def returns() -> pd.DataFrame:
    """Long table: 2 methods x 5 seeds x 8 pole lengths of mean returns."""
    rng = np.random.default_rng(0)
    lengths = np.round(np.arange(0.1, 1.7, 0.2), 2)
    rows = []
    for seed in range(5):
        base = 500 * np.exp(-((lengths - 0.5) ** 2) / rng.uniform(0.2, 0.6))
        for method, gain in (("uncalibrated", 1.0), ("cc-disc", 1.3)):
            mu = np.clip(base * gain + rng.normal(0, 10, lengths.size), 8, 500)
            rows += [(method, seed, v, m) for v, m in zip(lengths, mu, strict=True)]
    return pd.DataFrame(rows, columns=["method", "seed", "shift_value", "mean_return"])


def test_robustness_curves(returns: pd.DataFrame, tmp_path: Path) -> None:
    fig = plots.robustness_curves(returns, param="pole half-length (m)", nominal=0.5)
    ax = fig.axes[0]
    # 5 thin seed lines + 1 bold IQM line per method, plus the nominal marker.
    assert len(ax.lines) == 2 * (5 + 1) + 1
    assert ax.get_xlabel() == "pole half-length (m)"
    assert ax.get_legend() is not None
    bold = [ln for ln in ax.lines if ln.get_linewidth() > 2]
    assert [ln.get_label() for ln in bold] == ["uncalibrated (IQM)", "cc-disc (IQM)"]
    _save_and_check(fig, tmp_path, "robustness")


def test_ratio_curves_from_summarise(returns: pd.DataFrame, tmp_path: Path) -> None:
    wide = returns.pivot_table(
        index=["seed", "shift_value"], columns="method", values="mean_return"
    )
    long = wide.reset_index().assign(
        env="CartPole-v1", algo="dqn", method="cc-disc",
        ratio=wide["cc-disc"].to_numpy() / wide["uncalibrated"].to_numpy(),
    )  # fmt: skip
    summary = summarise(long, reps=500)
    fig = plots.ratio_curves(summary, param="pole half-length (m)", nominal=0.5)
    ax = fig.axes[0]
    assert len(ax.collections) == 1  # the CI band
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[0].startswith("cc-disc: ") and "no improvement (1)" in labels
    assert any(np.allclose(ln.get_ydata(), 1.0) for ln in ax.lines)  # the y = 1 line
    _save_and_check(fig, tmp_path, "ratio")


def test_coverage_histogram_against_beta(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    n, alpha = 250, 0.1
    k = math.ceil((n + 1) * (1 - alpha))
    cov = rng.beta(k, n + 1 - k, size=400)
    fallback = np.zeros(400, bool)
    fallback[:10], cov[:10] = True, 1.0
    fig = plots.coverage_histogram(
        cov, n_calib=n, alpha=alpha, weights=rng.integers(1, 50, 400), fallback=fallback
    )
    ax = fig.axes[0]
    heights = np.array([p.get_height() for p in ax.patches])
    widths = np.array([p.get_width() for p in ax.patches])
    assert np.sum(heights * widths) == pytest.approx(1.0)  # a density over both stacks
    assert f"Beta({k}, {n + 1 - k}) reference" in [ln.get_label() for ln in ax.lines]
    _save_and_check(fig, tmp_path, "coverage")
    with pytest.raises(ValueError, match="coverage"):
        plots.coverage_histogram(np.array([1.2]), n_calib=n, alpha=alpha)
    # too few scores per cell for a finite bound (k > n): drawn without a Beta reference
    small = plots.coverage_histogram(cov, n_calib=66, alpha=0.01)
    assert not any(ln.get_label().startswith("Beta") for ln in small.axes[0].lines)
    with pytest.raises(ValueError, match="alpha"):
        plots.coverage_histogram(cov, n_calib=n, alpha=1.5)


def test_overhead_bars(tmp_path: Path) -> None:
    timings = pd.DataFrame(
        {
            "env": ["CartPole (4)"] * 3 + ["LunarLander (8)"] * 3,
            "method": ["dqn", "cc-disc", "cc-nn"] * 2,
            "us_per_step": [33.8, 41.4, 88.0, 35.0, 43.0, 158.0],
            "std": [1.0, 1.5, 4.0, 1.1, 1.2, 6.0],
        }
    )
    fig = plots.overhead_bars(timings)
    ax = fig.axes[0]
    assert len(ax.patches) == 6
    assert sorted(p.get_height() for p in ax.patches) == sorted(timings.us_per_step)
    assert "µs" in ax.get_ylabel()
    _save_and_check(fig, tmp_path, "overhead")


@pytest.mark.parametrize("grouped", [False, True])
def test_ablation_bars(tmp_path: Path, grouped: bool) -> None:
    results = pd.DataFrame(
        {
            "variant": ["signed", "unsigned", "signed", "unsigned"],
            "env": ["CartPole", "CartPole", "Acrobot", "Acrobot"],
            "iqm": [1.60, 1.39, 1.00, 0.98],
            "ci_lo": [1.2, 1.1, 0.99, 0.95],
            "ci_hi": [2.5, 1.9, 1.02, 1.01],
        }
    )
    if grouped:
        fig = plots.ablation_bars(results, group="env")
    else:
        fig = plots.ablation_bars(results.iloc[:2], title="Score function (Cart Pole)")
    ax = fig.axes[0]
    assert len(ax.patches) == (4 if grouped else 2)
    _save_and_check(fig, tmp_path, f"ablation_{grouped}")
    bad = results.assign(ci_lo=results.iqm + 1)
    with pytest.raises(ValueError, match="ci_lo"):
        plots.ablation_bars(bad)


def test_bad_inputs_and_save_suffix(returns: pd.DataFrame, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="missing columns"):
        plots.robustness_curves(returns.drop(columns="seed"))
    with pytest.raises(ValueError, match="empty"):
        plots.robustness_curves(returns.iloc[:0])
    fig = plots.robustness_curves(returns)
    with pytest.raises(ValueError, match=r"\.png"):
        plots.save(fig, tmp_path / "figure.jpg")
    out = tmp_path / "direct.png"
    plots.robustness_curves(returns, path=out)
    _check_png(out)


def test_palette_is_stable_and_colour_blind_safe() -> None:
    p = plots.palette(["a", "b", "c"])
    assert p == {"a": plots.OKABE_ITO[0], "b": plots.OKABE_ITO[1], "c": plots.OKABE_ITO[2]}


@pytest.mark.parametrize("suffix", [".png", ".svg", ".pdf"])
def test_saving_the_same_figure_twice_gives_the_same_bytes(
    returns: pd.DataFrame, tmp_path: Path, suffix: str
) -> None:
    """Committed figures only change when their data does: no date, no random SVG ids."""
    import matplotlib.pyplot as plt

    first, second = tmp_path / f"a{suffix}", tmp_path / f"b{suffix}"
    for path in (first, second):
        plt.close(plots.robustness_curves(returns, path=path, param="length", nominal=1.0))
    assert first.read_bytes() == second.read_bytes()
