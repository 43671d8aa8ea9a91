"""The report's numbers: frames from the read layer (service.store.reads) and the statistics of
ccalib.stats over them. Nothing here writes files, draws or logs.

The headline per method is the mean over the shift grid of the per-shift IQM ratio, and its CI
bootstraps that whole statistic, resampling seeds jointly across shift values (docs/semantics.md#headline-number-and-its-confidence-interval).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from service.spec.experiment import ExperimentSpec
from service.store.database import Store
from service.store.reads import agents_frame, coverage_arrays, evaluations_frame, ratios_frame

SUMMARY_COLUMNS = ["env", "algo", "method", "scope", "shift_value", "iqm", "ci_lo", "ci_hi",
                   "n_seeds"]  # fmt: skip
IMPROVEMENT_COLUMNS = ["algo", "method", "p", "p_lo", "p_hi"]
FAMILY_COLUMNS = ["algo", "method", "family", "adj_lo", "adj_hi", "p_value", "p_holm",
                  "holm_excludes_1"]  # fmt: skip
NORMALISED_COLUMNS = ["algo", "method", "d", "d_lo", "d_hi"]
COMPARISON_COLUMNS = ["experiment", "env", "physics", "algo", "method", "iqm", "ci_lo", "ci_hi",
                      "n_seeds"]  # fmt: skip


@dataclass
class ExperimentReport:
    """Everything a report shows, computed from the store (see :func:`build_report`)."""

    name: str
    spec: ExperimentSpec
    ratios: pd.DataFrame  # one row per (algo, method, seed, shift value)
    summary: pd.DataFrame  # ccalib.stats.summarise output
    agents: pd.DataFrame  # one row per trained agent: seed, algo, nominal_return, kept
    evaluations: pd.DataFrame  # mean return per (agent, policy, shift value)
    improvement: pd.DataFrame  # probability of improvement per (algo, method), overall
    coverage: dict[tuple[str, str], dict[str, np.ndarray]]  # (algo, method) -> per-cell arrays
    # the headlines adjusted for the family of the report's comparisons (familywise_frame)
    familywise: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=FAMILY_COLUMNS))
    # the return difference over the env's return range per (algo, method) (normalised_frame)
    normalised: pd.DataFrame = field(
        default_factory=lambda: pd.DataFrame(columns=NORMALISED_COLUMNS)
    )
    folder: Path | None = None  # set once the report is written
    experiment_id: int | None = None  # the experiment's row in the results database

    @property
    def has_ratios(self) -> bool:
        """Whether any improvement ratio is stored yet (an experiment whose evaluations have
        not run has none: its report says so instead of showing empty tables)."""
        return len(self.ratios) > 0

    def kept_agents(self) -> pd.DataFrame:
        """The agents that pass the seed filter (an empty frame when none trained yet)."""
        if not len(self.agents):
            return self.agents
        return self.agents[self.agents["kept"].astype(bool)]

    def thesis_headline(self) -> dict[str, dict[str, Any]]:
        """Per "algo/method": the headline as the thesis notebook reported it — the mean of the
        per-shift IQMs with the means of the per-shift CI bounds as its "interval"
        (docs/semantics.md#headline-number-and-its-confidence-interval). Not a CI."""
        return mean_of_bounds(self.summary)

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


def mean_of_bounds(summary: pd.DataFrame) -> dict[str, dict[str, Any]]:
    """Per "algo/method" of a :func:`summary_frame`: the means over shift values of the
    per-shift IQM, lower and upper bound (the notebook's ``lower.mean()``, ``upper.mean()``),
    and the fewest seeds of a shift value."""
    per = summary[summary["scope"] == "shift"]
    out: dict[str, dict[str, Any]] = {}
    for (algo, method), g in per.groupby(["algo", "method"], sort=True):
        out[f"{algo}/{method}"] = {
            "iqm": float(g["iqm"].mean()),
            "ci_lo": float(g["ci_lo"].mean()),
            "ci_hi": float(g["ci_hi"].mean()),
            "n_seeds": int(g["n_seeds"].min()),
        }
    return out


def usable_ratios(ratios: pd.DataFrame, below_r_min: str) -> pd.DataFrame:
    """The ratio rows the statistics use: with ``below_r_min: keep`` (the notebook), flagged
    rows whose ratio is defined count as unflagged; with ``exclude`` the rows as stored."""
    if below_r_min == "exclude" or not len(ratios):
        return ratios
    out = ratios.copy()
    out["below_r_min"] = out["ratio"].isna()
    return out


def improvement_frame(ratios: pd.DataFrame, reps: int, level: float, seed: int) -> pd.DataFrame:
    """Probability that calibration improves the mean return (paired over seeds), overall.

    Over every (seed, shift value) row, those below r_min included: P(improvement) compares
    the two mean returns and needs no r_min, which only the ratio divides by. (Leaving those
    rows out dropped every seed that had one at any shift value, since a seed must have all
    of them: 4 of MountainCar's 8 seeds, 8 of 9 in LunarLander's ledger.)"""
    from ccalib.stats import probability_of_improvement

    rows = []
    for (algo, method), g in ratios.groupby(["algo", "method"], sort=True):
        mu_c, mu_u = _paired_means(g)
        if mu_c.empty:
            continue
        poi = probability_of_improvement(
            mu_c.to_numpy(), mu_u.to_numpy(), reps=reps, level=level, seed=seed
        )
        rows.append({"algo": algo, "method": method, "p": float(poi.overall),
                     "p_lo": float(poi.overall_lo), "p_hi": float(poi.overall_hi)})  # fmt: skip
    return pd.DataFrame(rows, columns=IMPROVEMENT_COLUMNS)


def _paired_means(g: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(seed x shift value) calibrated and uncalibrated mean returns of one (algo, method), the
    seeds that have every shift value."""
    mu_c = g.pivot(index="seed", columns="shift_value", values="mu_calibrated").dropna()
    mu_u = g.pivot(index="seed", columns="shift_value", values="mu_uncalibrated").loc[mu_c.index]
    return mu_c, mu_u


def familywise_frame(ratios: pd.DataFrame, reps: int, level: float, seed: int) -> pd.DataFrame:
    """The headlines adjusted for the family of comparisons the report makes.

    The family is every (algo, method) with a defined headline (``m`` = their number). Per
    member, from the seed-bootstrap replicates of its headline (the matrix, resamples and seed
    :func:`summary_frame` uses, so ``m = 1`` gives its CI): the percentile interval at the
    Bonferroni level ``1 - (1 - level) / m``, the percentile-bootstrap p-value of "headline
    = 1", and Holm's step-down over the family at ``1 - level``
    (docs/semantics.md#family-wise-intervals)."""
    from ccalib.stats import (
        bonferroni_intervals,
        bootstrap_distribution,
        bootstrap_p_values,
        holm,
    )

    used = ratios.dropna(subset=["ratio"])
    if "below_r_min" in used.columns:
        used = used[~used["below_r_min"].astype(bool)]
    if used.empty:
        return pd.DataFrame(columns=FAMILY_COLUMNS)
    keys, boots = [], []
    for key, g in used.groupby(["algo", "method"], sort=True):
        x = g.pivot(index="seed", columns="shift_value", values="ratio").to_numpy(np.float64)
        keys.append(key)
        boots.append(bootstrap_distribution(x, None, reps, seed, nan_policy="omit"))
    boot, m = np.column_stack(boots), len(keys)
    with warnings.catch_warnings():  # resamples drawing only missing seeds: dropped
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = bonferroni_intervals(boot, level, m)
    p = bootstrap_p_values(boot)
    adjusted, reject = holm(p, level)
    rows = [{"algo": a, "method": k, "family": m, "adj_lo": float(lo[i]), "adj_hi": float(hi[i]),
             "p_value": float(p[i]), "p_holm": float(adjusted[i]),
             "holm_excludes_1": bool(reject[i])}
            for i, (a, k) in enumerate(keys)]  # fmt: skip
    return pd.DataFrame(rows, columns=FAMILY_COLUMNS)


def normalised_frame(
    ratios: pd.DataFrame, return_range: tuple[float, float] | None, reps: int, level: float,
    seed: int,
) -> pd.DataFrame:  # fmt: skip
    """Per (algo, method): the headline of the return difference over the env's return range
    and its CI (as ``ccalib.stats.normalised_headline``, whose P(improvement) is
    :func:`improvement_frame`'s), over every (seed, shift value) row, those below r_min
    included, as P(improvement); empty without a return range."""
    from ccalib.stats import (
        DegenerateIntervalWarning,
        bootstrap_ci,
        headline,
        normalised_difference,
    )

    if return_range is None or not len(ratios):
        return pd.DataFrame(columns=NORMALISED_COLUMNS)
    rows = []
    for (algo, method), g in ratios.groupby(["algo", "method"], sort=True):
        mu_c, mu_u = _paired_means(g)
        if mu_c.empty:
            continue
        d = normalised_difference(mu_c.to_numpy(), mu_u.to_numpy(), return_range)
        with warnings.catch_warnings():  # one seed: the documented point interval
            warnings.simplefilter("ignore", DegenerateIntervalWarning)
            lo, hi = bootstrap_ci(d, None, reps=reps, level=level, seed=seed)
        rows.append({"algo": algo, "method": method, "d": headline(d), "d_lo": float(lo),
                     "d_hi": float(hi)})  # fmt: skip
    return pd.DataFrame(rows, columns=NORMALISED_COLUMNS)


def summary_frame(ratios: pd.DataFrame, spec: ExperimentSpec) -> pd.DataFrame:
    """IQM and bootstrap CI per shift value and overall (empty, with its columns, when no
    ratio is defined yet)."""
    from ccalib.stats import summarise

    usable = ratios.dropna(subset=["ratio"])
    if usable.empty:
        return pd.DataFrame(columns=SUMMARY_COLUMNS)
    return summarise(usable, reps=spec.report.reps, level=spec.report.level, seed=spec.report.seed)


def build_report(store: Store, name: str, artefacts: Any = None) -> ExperimentReport:
    """Compute the report of experiment ``name`` from the store (no files written).

    Coverage arrays are read from ``artefacts`` (an :class:`~service.store.artefacts.ArtefactStore`)
    when given. Raises :class:`KeyError` for an unknown experiment.
    """
    exp = store.experiment(name)
    if exp is None:
        raise KeyError(f"no experiment named {name!r} in {store.url}")
    spec = ExperimentSpec.model_validate(exp.spec)
    ratios = ratios_frame(store, exp.id)
    used = usable_ratios(ratios, spec.evaluation.below_r_min)
    rs = spec.report
    return ExperimentReport(
        name=name,
        spec=spec,
        ratios=ratios,
        summary=summary_frame(used, spec),
        agents=agents_frame(store, exp.id, spec.threshold(), spec.filter_nominal()),
        evaluations=evaluations_frame(store, exp.id),
        improvement=improvement_frame(used, spec.report.reps, spec.report.level, spec.report.seed),
        coverage=coverage_arrays(store, exp.id, artefacts) if artefacts is not None else {},
        experiment_id=exp.id,
        familywise=familywise_frame(used, rs.reps, rs.level, rs.seed),
        normalised=normalised_frame(used, spec.return_range(), rs.reps, rs.level, rs.seed),
    )


def comparison_frame(reports: list[ExperimentReport]) -> pd.DataFrame:
    """One row per (experiment, algo, method): the headline and its CI, side by side."""
    rows = []
    for rep in reports:
        for key, h in rep.headline().items():
            algo, method = key.split("/", 1)
            rows.append({"experiment": rep.name, "env": rep.spec.env, "physics": rep.spec.physics,
                         "algo": algo, "method": method, **h})  # fmt: skip
    df = pd.DataFrame(rows)
    if not len(df):
        return pd.DataFrame(columns=COMPARISON_COLUMNS)
    return df[COMPARISON_COLUMNS + [c for c in df.columns if c not in COMPARISON_COLUMNS]]
