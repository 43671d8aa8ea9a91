"""Reports: per-seed ratios → IQM and bootstrap CIs (ccalib.stats) → tables, Markdown, figures.

The headline per method is the mean over the shift grid of the per-shift IQM ratio, and its CI
bootstraps that whole statistic, resampling seeds jointly across shift values (DESIGN.md §5).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from service.models import Report
from service.queries import (
    agents_frame,
    coverage_arrays,
    evaluations_frame,
    ratios_frame,
)
from service.spec import ExperimentSpec
from service.store import Store, utcnow


@dataclass
class ExperimentReport:
    name: str
    spec: ExperimentSpec
    ratios: pd.DataFrame  # one row per (algo, method, seed, shift value)
    summary: pd.DataFrame  # ccalib.stats.summarise output
    agents: pd.DataFrame  # one row per trained agent: seed, algo, nominal_return, kept
    evaluations: pd.DataFrame  # mean return per (agent, policy, shift value)
    improvement: pd.DataFrame  # probability of improvement per (algo, method), overall
    coverage: dict[tuple[str, str], dict[str, np.ndarray]]  # (algo, method) -> per-cell arrays
    folder: Path | None = None

    def headline(self) -> dict[str, dict[str, Any]]:
        """Per "algo/method": the headline IQM ratio, its CI, seeds, P(improvement) and CI."""
        overall = self.summary[self.summary["scope"] == "overall"]
        poi = {(r.algo, r.method): r for r in self.improvement.itertuples()}
        out: dict[str, dict[str, Any]] = {}
        for r in overall.itertuples():
            row = {"iqm": r.iqm, "ci_lo": r.ci_lo, "ci_hi": r.ci_hi, "n_seeds": int(r.n_seeds)}
            if (r.algo, r.method) in poi:
                p = poi[(r.algo, r.method)]
                row |= {"p_improvement": p.p, "p_lo": p.p_lo, "p_hi": p.p_hi}
            out[f"{r.algo}/{r.method}"] = row
        return out


def improvement_frame(ratios: pd.DataFrame, reps: int, level: float, seed: int) -> pd.DataFrame:
    """Probability that calibration improves the mean return (paired over seeds), overall."""
    from ccalib.stats import probability_of_improvement

    rows = []
    usable = ratios[~ratios["below_r_min"].astype(bool)] if len(ratios) else ratios
    for (algo, method), g in usable.groupby(["algo", "method"], sort=True):
        mu_c = g.pivot(index="seed", columns="shift_value", values="mu_calibrated").dropna()
        mu_u = g.pivot(index="seed", columns="shift_value", values="mu_uncalibrated").loc[
            mu_c.index
        ]
        if mu_c.empty:
            continue
        poi = probability_of_improvement(
            mu_c.to_numpy(), mu_u.to_numpy(), reps=reps, level=level, seed=seed
        )
        rows.append({"algo": algo, "method": method, "p": float(poi.overall),
                     "p_lo": float(poi.overall_lo), "p_hi": float(poi.overall_hi)})  # fmt: skip
    return pd.DataFrame(rows, columns=["algo", "method", "p", "p_lo", "p_hi"])


def build_report(store: Store, name: str, artefacts: Any = None) -> ExperimentReport:
    """Compute the report of experiment ``name`` from the store (no files written)."""
    from ccalib.stats import summarise

    exp = store.experiment(name)
    if exp is None:
        raise KeyError(f"no experiment named {name!r} in {store.url}")
    spec = ExperimentSpec.model_validate(exp.spec)
    ratios = ratios_frame(store, exp.id)
    usable = ratios.dropna(subset=["ratio"])
    if usable.empty:
        summary = pd.DataFrame(
            columns=[
                "env",
                "algo",
                "method",
                "scope",
                "shift_value",
                "iqm",
                "ci_lo",
                "ci_hi",
                "n_seeds",
            ]
        )
    else:
        summary = summarise(
            usable, reps=spec.report.reps, level=spec.report.level, seed=spec.report.seed
        )
    return ExperimentReport(
        name,
        spec,
        ratios,
        summary,
        agents_frame(store, exp.id, spec.threshold()),
        evaluations_frame(store, exp.id),
        improvement_frame(ratios, spec.report.reps, spec.report.level, spec.report.seed),
        coverage_arrays(store, exp.id, artefacts) if artefacts is not None else {},
    )


def fmt_ratio(x: float) -> str:
    """A ratio or CI bound for Markdown tables: 3 decimals, an em dash when undefined."""
    return "—" if x is None or not np.isfinite(x) else f"{x:.3f}"


def markdown(rep: ExperimentReport, figures: list[str]) -> str:
    spec = rep.spec
    kept = rep.agents[rep.agents["kept"]]
    lines = [
        f"# {rep.name}",
        "",
        f"- env: `{spec.env}` (physics: {spec.physics}); shift `{spec.shift_param()}` over "
        f"{len(spec.shift_values())} values; {spec.evaluation.episodes} paired episodes each",
        f"- agents: {', '.join(spec.agents.algos)}; seeds kept {len(kept)} of {len(rep.agents)} "
        f"(threshold {spec.threshold():g} on the nominal mean return): "
        f"{', '.join(str(s) for s in kept['seed'])}",
        f"- ratio = (mu_cal - r_min) / (mu_uncal - r_min), r_min = {spec.r_min():g}; IQM over "
        f"seeds, {int(spec.report.level * 100)} % percentile bootstrap CI ({spec.report.reps} "
        "resamples of seeds, jointly across shift values)",
    ]
    flagged = int(rep.ratios["below_r_min"].sum()) if len(rep.ratios) else 0
    if flagged:
        lines.append(
            f"- **{flagged} ratio rows flagged** (a mean return at or below r_min, where the "
            "ratio is undefined or meaningless): not used"
        )
    lines += [
        "",
        "## Headline (mean over the shift grid of the per-shift IQM)",
        "",
        "| algo | method | IQM ratio | 95 % CI | seeds | P(improvement) |",
        "|---|---|---|---|---|---|",
    ]
    for key, h in rep.headline().items():
        algo, method = key.split("/", 1)
        poi = "—"
        if "p_improvement" in h:
            poi = f"{h['p_improvement']:.2f} ({h['p_lo']:.2f} – {h['p_hi']:.2f})"
        lines.append(
            f"| {algo} | {method} | {fmt_ratio(h['iqm'])} | {fmt_ratio(h['ci_lo'])} – {fmt_ratio(h['ci_hi'])} "
            f"| {h['n_seeds']} | {poi} |"
        )
    lines += [
        "",
        "P(improvement): the share of seeds whose mean return calibration improves, averaged "
        "over the shift grid (ties count half), with its bootstrap CI.",
    ]
    lines += ["", "## Per shift value", ""]
    per = rep.summary[rep.summary["scope"] == "shift"]
    for (algo, method), g in per.groupby(["algo", "method"], sort=True):
        lines += [
            f"### {algo} / {method}",
            "",
            f"| {spec.shift_param()} | IQM ratio | CI | seeds |",
            "|---|---|---|---|",
        ]
        for r in g.itertuples():
            lines.append(
                f"| {r.shift_value:g} | {fmt_ratio(r.iqm)} | {fmt_ratio(r.ci_lo)} – {fmt_ratio(r.ci_hi)} | {r.n_seeds} |"
            )
        lines.append("")
    lines += returns_table(rep)
    if len(rep.evaluations):
        diag = (
            rep.evaluations[rep.evaluations["method"] != "uncalibrated"]
            .groupby(["algo", "method"])[["action_change", "fallback"]]
            .mean()
        )
        if len(diag):
            lines += [
                "## Diagnostics (mean over seeds and shift values)",
                "",
                "| algo | method | actions changed | fallback look-ups |",
                "|---|---|---|---|",
            ]
            for (algo, method), r in diag.iterrows():
                lines.append(f"| {algo} | {method} | {r.action_change:.3f} | {r.fallback:.3f} |")
            lines.append("")
    if rep.coverage:
        lines += ["## Coverage on fresh nominal transitions (thesis §5.2.6)", "",
                  "| algo | method | alpha | mean coverage | target 1 - alpha | cells |",
                  "|---|---|---|---|---|---|"]  # fmt: skip
        for (algo, method), c in sorted(rep.coverage.items()):
            alpha = float(np.nanmean(c["alpha"]))
            w = c["cell_visits"].astype(float)
            mean = float(np.sum(w * c["cell_coverage"]) / np.sum(w))
            lines.append(f"| {algo} | {method} | {alpha:g} | {mean:.3f} | {1 - alpha:.3f} | "
                         f"{c['cell_visits'].size} |")  # fmt: skip
        lines.append("")
    for fig in figures:
        lines += [f"![{Path(fig).stem}]({fig})", ""]
    return "\n".join(lines) + "\n"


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


def figures(rep: ExperimentReport, folder: Path) -> list[str]:
    """Robustness curves and ratio-vs-shift curves as PNG + SVG; returns PNG file names."""
    import matplotlib.pyplot as plt

    from ccalib import plots

    names: list[str] = []

    def draw(stem: str, plot: Any, data: Any, **kwargs: Any) -> None:
        plt.close(plot(data, path=[folder / f"{stem}.png", folder / f"{stem}.svg"], **kwargs))
        names.append(f"{stem}.png")

    env, param, nominal = rep.spec.env, rep.spec.shift_param(), _nominal(rep.spec)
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


def _nominal(spec: ExperimentSpec) -> float | None:
    from ccalib.envs import PARAMETERS

    p = PARAMETERS[spec.env].get(spec.shift_param())
    return None if p is None else float(p.nominal)


def write_report(
    store: Store, rep: ExperimentReport, reports_dir: Path, tracker: Any = None
) -> Path:
    """Write tables, figures and report.md to ``reports_dir/<experiment>/`` and record it."""
    import matplotlib

    matplotlib.use("Agg")
    folder = Path(reports_dir) / rep.name
    folder.mkdir(parents=True, exist_ok=True)
    rep.ratios.to_csv(folder / "ratios.csv", index=False)
    rep.summary.to_csv(folder / "summary.csv", index=False)
    rep.agents.drop(columns=["agent_key"]).to_csv(folder / "agents.csv", index=False)
    rep.evaluations.to_csv(folder / "evaluations.csv", index=False)
    names = figures(rep, folder)
    (folder / "report.md").write_text(markdown(rep, names))
    rep.folder = folder
    exp = store.experiment(rep.name)
    assert exp is not None
    headline = rep.headline()
    with store.session() as s:
        s.add(
            Report(
                experiment_id=exp.id,
                created_at=utcnow(),
                summary=json.loads(json.dumps(headline, default=float)),
                path=str(folder),
            )
        )
    if tracker is not None:
        tracker.log_report(exp.id, rep.spec, headline, folder)
    return folder


def comparison_frame(reports: list[ExperimentReport]) -> pd.DataFrame:
    """One row per (experiment, algo, method): the headline and its CI, side by side."""
    rows = []
    for rep in reports:
        for key, h in rep.headline().items():
            algo, method = key.split("/", 1)
            rows.append({"experiment": rep.name, "env": rep.spec.env, "physics": rep.spec.physics,
                         "algo": algo, "method": method, **h})  # fmt: skip
    cols = ["experiment", "env", "physics", "algo", "method", "iqm", "ci_lo", "ci_hi", "n_seeds"]
    df = pd.DataFrame(rows)
    return (
        df[cols + [c for c in df.columns if c not in cols]]
        if len(df)
        else pd.DataFrame(columns=cols)
    )


def write_comparison(
    reports: list[ExperimentReport], reports_dir: Path
) -> tuple[pd.DataFrame, Path]:
    """``ccalib report A B``: the experiments' headlines in one Markdown table and CSV."""
    df = comparison_frame(reports)
    folder = Path(reports_dir) / ("compare-" + "-vs-".join(r.name for r in reports))
    folder.mkdir(parents=True, exist_ok=True)
    df.to_csv(folder / "comparison.csv", index=False)
    lines = [f"# {' vs '.join(r.name for r in reports)}", "",
             "| experiment | env | physics | algo | method | IQM ratio | 95 % CI | seeds |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in df.itertuples():
        lines.append(f"| {r.experiment} | {r.env} | {r.physics} | {r.algo} | {r.method} | "
                     f"{fmt_ratio(r.iqm)} | {fmt_ratio(r.ci_lo)} – {fmt_ratio(r.ci_hi)} | {r.n_seeds} |")  # fmt: skip
    (folder / "comparison.md").write_text("\n".join(lines) + "\n")
    return df, folder / "comparison.md"
