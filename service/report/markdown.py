"""The report as Markdown: headline, per-shift tables, raw mean returns, diagnostics, coverage,
and the side-by-side comparison of several experiments. Pure text from an ExperimentReport."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from service.report.data import ExperimentReport

NO_RATIOS = (
    "**No improvement ratios yet**: no calibrated evaluation of this experiment has its "
    "uncalibrated counterpart done (run or resume the experiment first)."
)


def fmt_ratio(x: float | None) -> str:
    """A ratio or CI bound for Markdown tables: 3 decimals, an em dash when undefined."""
    return "—" if x is None or not np.isfinite(x) else f"{x:.3f}"


def markdown(rep: ExperimentReport, figures: list[str]) -> str:
    """The whole ``report.md`` of ``rep``; ``figures`` are image file names in its folder."""
    lines = _preamble(rep)
    if rep.has_ratios:
        lines += _headline(rep) + _per_shift(rep)
    else:
        lines += ["", NO_RATIOS, ""]
    lines += returns_table(rep) + _diagnostics(rep) + _coverage(rep)
    for fig in figures:
        lines += [f"![{Path(fig).stem}]({fig})", ""]
    return "\n".join(lines) + "\n"


def _preamble(rep: ExperimentReport) -> list[str]:
    spec = rep.spec
    kept = rep.kept_agents()
    lines = [
        f"# {rep.name}",
        "",
        f"- env: `{spec.env}` (physics: {spec.physics}); shift `{spec.shift_param()}` over "
        f"{len(spec.shift_values())} values; {spec.evaluation.episodes} "
        f"{spec.evaluation.pairing} episodes each"
        + (
            "; protocol: reference (docs/reference-protocol.md)"
            if spec.protocol == "reference"
            else ""
        ),
        f"- agents: {', '.join(spec.agents.algos)}; seeds kept {len(kept)} of {len(rep.agents)} "
        f"(threshold {spec.threshold():g} on {_filter_text(spec.agents.seed_filter)}): "
        f"{', '.join(str(s) for s in kept['seed'])}",
        *_environments(rep.agents),
        f"- ratio = (mu_cal - r_min) / (mu_uncal - r_min), r_min = {spec.r_min():g}; IQM over "
        f"seeds, {int(spec.report.level * 100)} % percentile bootstrap CI ({spec.report.reps} "
        "resamples of seeds, jointly across shift values)",
    ]
    flagged = int(rep.ratios["below_r_min"].sum()) if len(rep.ratios) else 0
    if flagged and spec.evaluation.below_r_min == "keep":
        lines.append(
            f"- {flagged} ratio rows have a mean return below r_min: used as they are "
            "(`below_r_min: keep`, as the thesis notebook)"
        )
    elif flagged:
        lines.append(
            f"- **{flagged} ratio rows flagged** (a mean return at or below r_min, where the "
            "ratio is undefined or meaningless): not used"
        )
    return lines


def _filter_text(rule: str) -> str:
    if rule == "any_policy":
        return "any policy's mean evaluation return at the nominal value"
    return "the nominal mean return"


def _environments(agents: pd.DataFrame) -> list[str]:
    """One "environment" line per distinct training environment (versions, CPU kernels, CPU),
    naming its agents when there are several; nothing when no agent is recorded yet."""
    from ccalib.agents.environment import environment_label

    if not len(agents) or "environment" not in agents:
        return []
    groups: dict[str, list[str]] = {}
    for a in agents.itertuples():
        label = environment_label(a.environment)
        groups.setdefault(label, []).append(f"{a.algo} seed {a.seed}")
    if len(groups) == 1:
        return [f"- environment: {next(iter(groups))}"]
    lines = [f"- {len(groups)} training environments (per-seed numbers differ between them):"]
    return lines + [f"  - {label}: {', '.join(who)}" for label, who in groups.items()]


def _headline(rep: ExperimentReport) -> list[str]:
    lines = [
        "",
        "## Headline (mean over the shift grid of the per-shift IQM)",
        "",
        "| algo | method | IQM ratio | 95 % CI | family-wise CI | seeds | P(improvement) | "
        "return difference / range (95 % CI) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    headline = rep.headline()
    family = {f"{r.algo}/{r.method}": r for r in rep.familywise.itertuples()}
    normalised = {f"{r.algo}/{r.method}": r for r in rep.normalised.itertuples()}
    # a method whose every ratio is below r_min has no IQM but still a P(improvement), which
    # compares mean returns: it is listed, not left out (a method that drives the returns
    # below r_min everywhere is the worst case, not a missing one)
    improvement = {f"{r.algo}/{r.method}": r for r in rep.improvement.itertuples()}
    undefined = sorted(improvement.keys() - headline.keys())
    for key in sorted(headline.keys() | improvement.keys(), key=lambda k: tuple(k.split("/", 1))):
        algo, method = key.split("/", 1)
        p = improvement.get(key)
        poi = "—" if p is None else f"{p.p:.2f} ({p.p_lo:.2f} – {p.p_hi:.2f})"
        d = normalised.get(key)
        diff = "—" if d is None else f"{d.d:+.3f} ({d.d_lo:+.3f} – {d.d_hi:+.3f})"
        h = headline.get(key)
        if h is None:
            lines.append(f"| {algo} | {method} | undefined | — | — | 0 | {poi} | {diff} |")
        else:
            f = family.get(key)
            adjusted = "—" if f is None else (
                f"{fmt_ratio(f.adj_lo)} – {fmt_ratio(f.adj_hi)}"
                + (" *" if f.holm_excludes_1 else "")
            )  # fmt: skip
            lines.append(
                f"| {algo} | {method} | {fmt_ratio(h['iqm'])} | {fmt_ratio(h['ci_lo'])} – "
                f"{fmt_ratio(h['ci_hi'])} | {adjusted} | {h['n_seeds']} | {poi} | {diff} |"
            )
    lines += [
        "",
        "P(improvement): the share of seeds whose mean return calibration improves, averaged "
        "over the shift grid (ties count half), with its bootstrap CI.",
    ]
    if family:
        m = len(family)
        level = rep.spec.report.level
        lines += [
            "",
            f"Family-wise CI: this table makes {m} comparison{'s' if m > 1 else ''} (every "
            f"row with a headline); each headline's percentile bootstrap interval at the "
            f"Bonferroni level 1 - {1 - level:g} / {m}; `*`: Holm's step-down over the {m} "
            f"finds the headline different from 1 at family-wise level {1 - level:g} "
            "(docs/semantics.md#family-wise-intervals).",
        ]
    if normalised:
        lo, hi = rep.spec.return_range() or (np.nan, np.nan)
        lines += [
            "",
            "Return difference / range: (mu_cal - mu_uncal) / (r_hi - r_lo) per seed and shift "
            f"value, with the env's return range [{lo:g}, {hi:g}] "
            "(docs/semantics.md#return-range); IQM over seeds, mean over the shift grid, "
            "bootstrap CI. Defined near r_min, where the ratio is not; 0: no change.",
        ]
    if undefined:
        lines += [
            "",
            f"undefined: every ratio of {', '.join(f'`{k}`' for k in undefined)} has a "
            f"mean return at or below r_min = {rep.spec.r_min():g}, so it has no IQM "
            '(its returns: "Mean return per shift value" below).',
        ]
    return lines + (_thesis_headline(rep) if rep.spec.report.thesis_interval else [])


def _thesis_headline(rep: ExperimentReport) -> list[str]:
    lines = [
        "",
        "## Headline as the thesis computed it",
        "",
        "The same mean of per-shift IQMs, with the mean of the per-shift CI bounds as its "
        "interval (the thesis notebook's `lower.mean()`, `upper.mean()`). That interval is "
        "not a confidence interval of the headline; the table above has the valid one.",
        "",
        "| algo | method | IQM ratio | mean of per-shift bounds | fewest seeds |",
        "|---|---|---|---|---|",
    ]
    for key, h in rep.thesis_headline().items():
        algo, method = key.split("/", 1)
        lines.append(
            f"| {algo} | {method} | {fmt_ratio(h['iqm'])} | {fmt_ratio(h['ci_lo'])} – "
            f"{fmt_ratio(h['ci_hi'])} | {h['n_seeds']} |"
        )
    return lines


def _per_shift(rep: ExperimentReport) -> list[str]:
    lines = ["", "## Per shift value", ""]
    per = rep.summary[rep.summary["scope"] == "shift"]
    for (algo, method), g in per.groupby(["algo", "method"], sort=True):
        lines += [
            f"### {algo} / {method}",
            "",
            f"| {rep.spec.shift_param()} | IQM ratio | CI | seeds |",
            "|---|---|---|---|",
        ]
        for r in g.itertuples():
            lines.append(
                f"| {r.shift_value:g} | {fmt_ratio(r.iqm)} | {fmt_ratio(r.ci_lo)} – {fmt_ratio(r.ci_hi)} | {r.n_seeds} |"
            )
        lines.append("")
    return lines


def returns_table(rep: ExperimentReport) -> list[str]:
    """Markdown lines: the mean return per shift value and policy, averaged over kept seeds
    (the raw numbers behind the ratios, readable where a ratio is ill-defined)."""
    if not len(rep.evaluations):
        return []
    means = rep.evaluations.pivot_table(
        index="shift_value", columns=["algo", "method"], values="mean_return", aggfunc="mean"
    )
    cols = list(means.columns)
    lines = [
        "## Mean return per shift value (mean over the kept seeds)",
        "",
        f"| {rep.spec.shift_param()} | " + " | ".join(f"{a} / {m}" for a, m in cols) + " |",
        "|" + "---|" * (len(cols) + 1),
    ]
    for value, row in means.iterrows():
        lines.append(f"| {value:g} | " + " | ".join(f"{row[c]:.1f}" for c in cols) + " |")
    return [*lines, ""]


def _diagnostics(rep: ExperimentReport) -> list[str]:
    if not len(rep.evaluations):
        return []
    diag = (
        rep.evaluations[rep.evaluations["method"] != "uncalibrated"]
        .groupby(["algo", "method"])[["action_change", "fallback"]]
        .mean()
    )
    if not len(diag):
        return []
    lines = [
        "## Diagnostics (mean over seeds and shift values)",
        "",
        "| algo | method | actions changed | fallback look-ups |",
        "|---|---|---|---|",
    ]
    for (algo, method), r in diag.iterrows():
        lines.append(f"| {algo} | {method} | {r.action_change:.3f} | {r.fallback:.3f} |")
    return [*lines, ""]


def _coverage(rep: ExperimentReport) -> list[str]:
    if not rep.coverage:
        return []
    lines = ["## Coverage on fresh nominal transitions (thesis §5.2.6)", "",
             "| algo | method | alpha | mean coverage | target 1 - alpha | cells |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for (algo, method), c in sorted(rep.coverage.items()):
        alpha = float(np.nanmean(c["alpha"]))
        w = c["cell_visits"].astype(float)
        mean = float(np.sum(w * c["cell_coverage"]) / np.sum(w))
        lines.append(f"| {algo} | {method} | {alpha:g} | {mean:.3f} | {1 - alpha:.3f} | "
                     f"{c['cell_visits'].size} |")  # fmt: skip
    return [*lines, ""]


def comparison_markdown(names: list[str], df: pd.DataFrame) -> str:
    """``comparison.md``: the experiments' headlines (:func:`comparison_frame`) in one table."""
    lines = [f"# {' vs '.join(names)}", "",
             "| experiment | env | physics | algo | method | IQM ratio | 95 % CI | seeds |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in df.itertuples():
        lines.append(f"| {r.experiment} | {r.env} | {r.physics} | {r.algo} | {r.method} | "
                     f"{fmt_ratio(r.iqm)} | {fmt_ratio(r.ci_lo)} – {fmt_ratio(r.ci_hi)} | {r.n_seeds} |")  # fmt: skip
    return "\n".join(lines) + "\n"
