"""The headline figure of the thesis reproduction: published ratios beside ccalib's.

``python results/thesis/headline.py`` reads the committed ``summary.csv`` of each thesis run
(the overall rows: mean over the shift grid of the per-shift IQM ratio, 95 % bootstrap CI) and
draws them next to the published numbers (thesis Table 5.1 / docs/thesis.md, "Published
numbers") as one forest plot, ``headline.png`` and ``headline.svg`` beside this file.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

HERE = Path(__file__).resolve().parent
X_MAX = 3.0  # MountainCar's CI reaches 13: drawn to the edge, with its value written

# (label, published (iqm, lo, hi) or None, [(run folder, method, series name), ...])
ROWS: list[tuple[str, tuple[float, float, float] | None, list[tuple[str, str, str]]]] = [
    ("CartPole CC-DISC", (1.696, 1.295, 3.501),
     [("thesis-cartpole-dqn-reference", "cc-disc", "thesis-code"),
      ("thesis-cartpole-dqn", "cc-disc", "default")]),
    ("CartPole CC-NN", (1.074, 0.987, 1.373),
     [("thesis-cartpole-dqn-reference", "cc-nn", "thesis-code"),
      ("thesis-cartpole-dqn", "cc-nn", "default")]),
    ("MountainCar CC-DISC", (1.226, 1.029, 1.527),
     [("thesis-mountaincar-dqn", "cc-disc", "default")]),
    ("MountainCar CC-NN", (1.075, 1.007, 1.242),
     [("thesis-mountaincar-dqn", "cc-nn", "default")]),
    ("Acrobot CC-DISC", (1.005, 0.994, 1.017),
     [("thesis-acrobot-dqn", "cc-disc", "default")]),
    ("Acrobot CC-NN", (0.943, 0.907, 0.976),
     [("thesis-acrobot-dqn", "cc-nn", "default")]),
    ("LunarLander CC-NN", (1.108, 0.87, 1.75),
     [("thesis-lunarlander-dqn", "cc-nn", "default")]),
    ("LunarLander CC-DISC (tiles)", None,
     [("thesis-lunarlander-dqn", "cc-disc", "default")]),
]  # fmt: skip
STYLE = {
    "published": {"color": "black", "marker": "s"},
    "thesis-code": {"color": "tab:orange", "marker": "o"},
    "default": {"color": "tab:blue", "marker": "o"},
}
LABELS = {
    "published": "thesis (published)",
    "thesis-code": "ccalib, thesis-code semantics",
    "default": "ccalib, default semantics",
}


def overall(folder: str, method: str) -> tuple[float, float, float]:
    """(IQM, CI low, CI high) of ``method``'s headline in ``folder/summary.csv``."""
    df = pd.read_csv(HERE / folder / "summary.csv")
    row = df[(df["scope"] == "overall") & (df["method"] == method)].iloc[0]
    return float(row["iqm"]), float(row["ci_lo"]), float(row["ci_hi"])


def draw(path_stem: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 5.5))
    seen: set[str] = set()
    y = 0.0
    ticks: list[tuple[float, str]] = []
    for label, published, runs in ROWS:
        series = [("published", published)] if published else []
        series += [(name, overall(folder, method)) for folder, method, name in runs]
        for i, (name, (mid, lo, hi)) in enumerate(series):
            yy = y - 0.25 * (i - (len(series) - 1) / 2)
            style = STYLE[name]
            ax.plot([lo, min(hi, X_MAX)], [yy, yy], color=style["color"], lw=1.5)
            ax.plot(
                [mid], [yy], linestyle="none", **style,
                label=None if name in seen else LABELS[name],
            )  # fmt: skip
            if hi > X_MAX:
                ax.annotate(f"→ {hi:.1f}", (X_MAX, yy), xytext=(-30, 3),
                            textcoords="offset points", fontsize=7)  # fmt: skip
            seen.add(name)
        ticks.append((y, label))
        y -= 1.0
    ax.axvline(1.0, color="grey", lw=0.8, ls="--")
    ax.set_yticks([t for t, _ in ticks], [lab for _, lab in ticks])
    ax.set_xlim(0.4, X_MAX)
    ax.set_xlabel("improvement ratio: mean over the shift grid of the per-shift IQM (95 % CI)")
    ax.set_title("Thesis reproduction: published headline ratios beside ccalib's")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    for suffix in (".png", ".svg"):
        fig.savefig(path_stem.with_suffix(suffix), dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    draw(HERE / "headline")
    print(f"wrote {HERE / 'headline.png'} and .svg")
