"""The "Beyond the thesis" table: which post-hoc mechanism makes a DQN more robust.

``python results/beyond/build.py`` reads the committed report folders beside this file
(``beyond-<env>/``, ``beyond-<env>-embedding/``, ``beyond-<env>-alpha/`` and
``beyond-<env>-randomised/``, each as ``ccalib run`` wrote it) and
writes ``beyond.csv``, ``familywise.csv`` (:func:`familywise`), ``normalised.csv``
(:func:`normalised`), ``report.md`` and
``beyond.png``/``.svg``, and prints the tables of
docs/results/beyond.md (:func:`page_tables`; ``tests/test_beyond_table.py`` checks the page has them).
Nothing here reruns an experiment; every number comes from the folders' ``summary.csv``,
``ratios.csv``, ``agents.csv`` and ``evaluations.csv``.

Rows of ``beyond.csv``, one per (env, method):

- ``comparison = paired``: a calibrated policy against the same agent uncalibrated: the
  report's headline (mean over the shift grid of the per-shift IQM ratio, seed-bootstrap CI)
  and its paired P(improvement).
- ``comparison = unpaired``: domain-randomised agents (uncalibrated or calibrated) against
  the plain agents uncalibrated; different agents, so ``ccalib.stats.unpaired_headline``
  (its headline and rliable's unpaired P(improvement)) over the seeds each experiment kept;
  a mean return at or below r_min is left out, as in the paired reports (``below_r_min``).

``nominal_cost`` = (uncalibrated - calibrated) / |uncalibrated| of the mean return over kept
seeds at the env's nominal parameter value (its evaluation episodes there): the share of
nominal return a method gives up (negative: it gains).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.ticker import LogFormatterSciNotation  # noqa: E402

from ccalib import plots  # noqa: E402
from ccalib.envs.specs import SHIFTS  # noqa: E402
from ccalib.stats import summarise, unpaired_headline  # noqa: E402
from service.report.data import improvement_frame  # noqa: E402

HERE = Path(__file__).resolve().parent
ENVS = {"cartpole": "CartPole-v1", "mountaincar": "MountainCar-v0", "acrobot": "Acrobot-v1",
        "lunarlander": "LunarLander-v3"}  # fmt: skip
REPS, LEVEL, SEED = 50_000, 0.95, 0  # the experiments' report settings
NOMINAL_RULE = "cc-disc-auto"  # the pre-declared nominal-only choice (docs: fallback: auto)
MAX_NOMINAL_COST = 0.01
RANDOMISED = re.compile(r"-randomised(?:-(\d+))?$")  # folder suffix; -75: the same spec, 75 seeds
RUN = r"randomised(?: \(\d+ seeds\))?"  # table()'s name of a randomised run's agents
COLUMNS = ["env", "method", "comparison", "headline", "ci_lo", "ci_hi", "n_seeds",
           "p_improvement", "p_lo", "p_hi", "nominal_calibrated", "nominal_uncalibrated",
           "nominal_cost", "experiment"]  # fmt: skip


def _read(folder: Path, name: str) -> pd.DataFrame:
    return pd.read_csv(folder / name)


def _nominal(env: str, shift_values: np.ndarray) -> float:
    """The grid value equal to the env's nominal parameter (every thesis grid holds it)."""
    nominal = SHIFTS[env].nominal
    hit = shift_values[np.isclose(shift_values, nominal)]
    if not len(hit):
        raise ValueError(f"{env}: the nominal value {nominal} is not in the shift grid")
    return float(hit[0])


def paired_rows(folder: Path, env: str) -> list[dict]:
    """One row per calibrated method of one experiment, against its own uncalibrated agents:
    the report's headline and its P(improvement) (computed as the report computes it)."""
    summary, ratios = _read(folder, "summary.csv"), _read(folder, "ratios.csv")
    improvement = improvement_frame(ratios, REPS, LEVEL, SEED).set_index("method")
    nominal = _nominal(env, ratios["shift_value"].unique())
    overall = summary[summary["scope"] == "overall"].set_index("method")
    rows = []
    for method, g in ratios.groupby("method", sort=False):
        # no overall row: every ratio is below r_min, so the headline is undefined (NaN);
        # P(improvement) and the nominal means compare mean returns and are defined
        head = (
            overall.loc[method] if method in overall.index else pd.Series(np.nan, overall.columns)
        )
        poi = improvement.loc[method]
        at = g[np.isclose(g["shift_value"], nominal)]  # every kept seed: no r_min is involved
        rows.append(_row(env, method, "paired", head["iqm"], head["ci_lo"], head["ci_hi"],
                         int(np.nan_to_num(head["n_seeds"])), (poi["p"], poi["p_lo"], poi["p_hi"]),
                         at["mu_calibrated"].mean(), at["mu_uncalibrated"].mean()))  # fmt: skip
    return rows


def _kept_means(folder: Path) -> pd.DataFrame:
    """(method, seed) x shift value mean returns of the experiment's kept seeds."""
    agents, ev = _read(folder, "agents.csv"), _read(folder, "evaluations.csv")
    kept = set(agents.loc[agents["kept"].astype(bool), "seed"])
    ev = ev[ev["seed"].isin(kept)]
    return ev.pivot_table(index=["method", "seed"], columns="shift_value", values="mean_return")


def unpaired_rows(randomised: Path, plain: Path, env: str, tag: str = "randomised") -> list[dict]:
    """Every policy of the randomised experiment against the plain agents, uncalibrated
    (methods named ``tag`` and ``tag + M``)."""
    r_min = float(_read(plain, "ratios.csv")["r_min"].iloc[0])
    dr, base = _kept_means(randomised), _kept_means(plain).loc["uncalibrated"]
    nominal = _nominal(env, base.columns.to_numpy())
    rows = []
    for method in dr.index.get_level_values("method").unique():
        mu = dr.loc[method][base.columns]
        with warnings.catch_warnings():  # resamples drawing only seeds below r_min: dropped
            warnings.simplefilter("ignore", RuntimeWarning)
            res = unpaired_headline(mu.to_numpy(), base.to_numpy(), r_min, reps=REPS,
                                    level=LEVEL, seed=SEED, below_r_min="omit")  # fmt: skip
        label = tag if method == "uncalibrated" else f"{tag} + {method}"
        rows.append(_row(env, label, "unpaired", res.headline, res.ci_lo, res.ci_hi, len(mu),
                         (res.p_improvement, res.p_lo, res.p_hi), mu[nominal].mean(),
                         base[nominal].mean()))  # fmt: skip
    return rows


def _row(env, method, comparison, head, lo, hi, n, poi, nom_c, nom_u) -> dict:  # noqa: ANN001
    return dict(zip(COLUMNS[:-1], [env, method, comparison, float(head), float(lo), float(hi), n,
                              *map(float, poi),
                              float(nom_c), float(nom_u),
                              float((nom_u - nom_c) / abs(nom_u))], strict=True))  # fmt: skip


def episodes(folder: Path) -> int:
    """The paired episodes per shift value of a report folder, as its report.md states."""
    match = re.search(r"; (\d+) paired episodes each", (folder / "report.md").read_text())
    if match is None:
        raise ValueError(f"{folder / 'report.md'} does not state its episodes per shift value")
    return int(match.group(1))


def table(root: Path = HERE) -> pd.DataFrame:
    rows: list[dict] = []

    def add(folder: Path, found: list[dict]) -> None:
        rows.extend({**r, "experiment": folder.name} for r in found)

    for short, env in ENVS.items():
        plain = root / f"beyond-{short}"
        if not (plain / "summary.csv").is_file():
            continue  # not run yet
        add(plain, paired_rows(plain, env))
        embedding = root / f"beyond-{short}-embedding"  # fewer episodes: its own rows
        if (embedding / "summary.csv").is_file():
            n = episodes(embedding)
            add(embedding, [{**r, "method": f"{r['method']} ({n} episodes)"}
                            for r in paired_rows(embedding, env)])  # fmt: skip
        alpha = root / f"beyond-{short}-alpha"  # a sweep of alpha, its labels say which
        if (alpha / "summary.csv").is_file():
            add(alpha, paired_rows(alpha, env))
        for randomised in sorted(root.glob(f"beyond-{short}-randomised*")):
            seeds = RANDOMISED.fullmatch(randomised.name.removeprefix(f"beyond-{short}"))
            if seeds is None or not (randomised / "summary.csv").is_file():
                continue
            tag = f"randomised ({seeds[1]} seeds)" if seeds[1] else "randomised"  # -75: 75 seeds
            add(randomised, [{**r, "method": f"{tag}: {r['method']} vs randomised"}
                             for r in paired_rows(randomised, env)])  # fmt: skip
            add(randomised, unpaired_rows(randomised, plain, env, tag))
    return pd.DataFrame(rows, columns=COLUMNS)


def passing(frame: pd.DataFrame) -> pd.DataFrame:
    """The post-hoc rows that meet the bar: CI above 1 at a nominal cost under 1 %."""
    return frame[(frame["comparison"] == "paired") & ~frame["method"].str.startswith("randomised")
                 & (frame["ci_lo"] > 1.0) & (frame["nominal_cost"] < MAX_NOMINAL_COST)]  # fmt: skip


def pick(frame: pd.DataFrame, env: str) -> str:
    """The evidence's answer for ``env`` among the post-hoc methods on the plain agents: the
    highest headline whose CI is above 1 at a nominal cost under 1 %, else that none helps."""
    ok = passing(frame[frame["env"] == env])
    if ok.empty:
        return "none: no method's CI is above 1 at a nominal cost under 1 %"
    best = ok.sort_values("headline", ascending=False).iloc[0]
    return f"{best['method']} ({best['headline']:.3f}, {best['ci_lo']:.3f} – {best['ci_hi']:.3f})"


def _cell(rows: pd.DataFrame) -> str:
    if rows.empty:
        return "not run"
    r = rows.iloc[0]
    return (f"{r['headline']:.3f} ({r['ci_lo']:.3f} – {r['ci_hi']:.3f}), "
            f"nominal cost {100 * r['nominal_cost']:+.2f} %")  # fmt: skip


def markdown(frame: pd.DataFrame) -> str:
    lines = ["| env | method | vs | headline (95 % CI) | seeds | P(improvement) | nominal return "
             "(calibrated / uncalibrated) | nominal cost |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for _, r in frame.iterrows():
        lines.append(
            f"| {r.env.split('-')[0]} | {r.method} | {r.comparison} | {_headline_cell(r)} "
            f"| {r.n_seeds} | {r.p_improvement:.2f} "
            f"({r.p_lo:.2f} – {r.p_hi:.2f}) | {r.nominal_calibrated:.1f} / "
            f"{r.nominal_uncalibrated:.1f} | {100 * r.nominal_cost:+.2f} % |"
        )
    lines += ["", "| env | nominal-only rule (`cc-disc-auto`) | best post-hoc method by the evidence "
              "| domain randomisation, told the shift range (vs plain DQN) |",
              "|---|---|---|---|"]  # fmt: skip
    for env in frame["env"].unique():
        here = frame[frame["env"] == env]
        rule = _cell(here[here["method"] == NOMINAL_RULE])
        runs = here[here["method"].str.fullmatch(RUN)]
        runs = runs.sort_values("n_seeds", ascending=False, kind="stable")  # the most kept seeds
        randomised = _cell(runs) + ("" if runs.empty else f", {runs['n_seeds'].iloc[0]} kept seeds")
        lines.append(f"| {env.split('-')[0]} | {rule} | {pick(frame, env)} | {randomised} |")
    return "\n".join(lines) + "\n"


class _Decimal(LogFormatterSciNotation):
    """matplotlib's choice of which log ticks to label, each written as a decimal."""

    def __call__(self, x: float, pos: int | None = None) -> str:
        return f"{x:g}" if super().__call__(x, pos) else ""


def draw(frame: pd.DataFrame, stem: Path) -> None:
    envs = list(frame["env"].unique())
    fig, axes = plt.subplots(
        1,
        len(envs),
        figsize=(max(7.0, 4.2 * len(envs)), 0.32 * frame.groupby("env").size().max() + 1.5),
        squeeze=False,
    )
    for ax, env in zip(axes[0], envs, strict=True):
        g = frame[frame["env"] == env].reset_index(drop=True)
        y = -np.arange(len(g), dtype=float)
        colour = np.where(g["comparison"] == "unpaired", "tab:green", "tab:blue")
        ax.hlines(y, g["ci_lo"], g["ci_hi"], colors=colour, lw=1.5)
        ax.scatter(g["headline"], y, c=colour, zorder=3, s=14)
        ax.axvline(1.0, color="grey", lw=0.8, ls="--")
        for yi in y[g["headline"].isna().to_numpy()]:  # no point to draw: say why
            ax.text(0.03, yi, "undefined: all ratios below r_min", fontsize=6, va="center",
                    color="tab:red", transform=ax.get_yaxis_transform())  # fmt: skip
        ax.set_xscale("log")  # randomisation's ~7x beside calibration's 1-2x
        ax.xaxis.set_major_formatter(_Decimal())  # "0.4", not "4 x 10^-1": they overlapped
        ax.xaxis.set_minor_formatter(_Decimal(labelOnlyBase=False))
        ax.set_yticks(y, g["method"], fontsize=7)
        ax.set_title(env, fontsize=9)
        ax.set_xlabel("headline ratio (95 % CI)", fontsize=8)
    fig.suptitle("Beyond the thesis: headline ratio per method\nblue: against the same agent "
                 "uncalibrated; green: against plain DQN (unpaired)", fontsize=9)  # fmt: skip
    fig.tight_layout()
    plt.close(plots.save(fig, [stem.with_suffix(".png"), stem.with_suffix(".svg")], tight=False))


LABELS = {  # method label -> its name in the tables of docs/results/beyond.md, in the tables' order
    "cc-disc": "CC-DISC, thesis rule (`fallback: max`)",
    "cc-disc-global": "CC-DISC, `fallback: global`",
    "cc-disc-fb10": "CC-DISC, fallback 10",
    "cc-disc-fb30": "CC-DISC, fallback 30",
    "cc-disc-fb90": "CC-DISC, fallback 90",
    "cc-disc-auto": "CC-DISC, `fallback: auto` (nominal-only)",
    "cc-disc-auto-abstain": "CC-DISC, `auto`, abstaining when unmet",
    "cc-disc-tta": "CC-DISC, test-time adaptation",
    "cc-disc-tree": "CC-DISC, tree",
    "cc-disc-tree-auto": "CC-DISC, tree, `fallback: auto`",
    "cc-disc-tree-auto-abstain": "CC-DISC, tree, `auto`, abstaining when unmet",
    "cc-disc-tree-tta": "CC-DISC, tree, test-time adaptation",
    "cc-disc-a10": "CC-DISC, α 0.1",
    "cc-disc-a20": "CC-DISC, α 0.2",
    "cc-disc-a35": "CC-DISC, α 0.35",
    "cc-disc-a20-auto": "CC-DISC, α 0.2, `fallback: auto`",
    "cc-disc-tree-a20": "CC-DISC, tree, α 0.2",
    "cc-nn": "CC-NN, thesis rule",
    "cc-nn-auto": "CC-NN, `fallback: auto`",
    "cc-nn-auto-abstain": "CC-NN, `auto`, abstaining when unmet",
}
EMBEDDING_LABELS = {"cc-nn": "CC-NN on states", "cc-nn-embedding": "CC-NN on embeddings",
                    "cc-nn-embedding-auto": "CC-NN on embeddings, `fallback: auto`"}  # fmt: skip
POLICIES = {"cc-disc": "CC-DISC", "cc-disc-auto": "CC-DISC, `auto`", "cc-nn": "CC-NN",
            "cc-nn-auto": "CC-NN, `auto`"}  # fmt: skip


def _headline_cell(r: pd.Series) -> str:
    if np.isnan(r["headline"]):
        return "undefined (every ratio below r_min)"
    return f"{r['headline']:.3f} ({r['ci_lo']:.3f} – {r['ci_hi']:.3f})"


def _family_cell(r: pd.Series, family: pd.DataFrame | None) -> str:
    """`` | lo – hi[ *]`` (Bonferroni interval, ``*``: Holm excludes 1), ``| —`` for a row
    outside every family (undefined, or unpaired); nothing without ``family``."""
    if family is None:
        return ""
    hit = family[(family["experiment"] == r["experiment"]) & (family["method"] == r["method"])]
    if hit.empty:
        return " — |"
    f = hit.iloc[0]
    return f" {f['bonferroni_lo']:.3f} – {f['bonferroni_hi']:.3f}{' *' if f['holm_excludes_1'] else ''} |"


def _cells(r: pd.Series, family: pd.DataFrame | None = None) -> str:
    return (f"{_headline_cell(r)} |{_family_cell(r, family)} "
            f"{r['p_improvement']:.2f} ({r['p_lo']:.2f} – {r['p_hi']:.2f}) | "
            f"{r['nominal_calibrated']:.1f} | {100 * r['nominal_cost']:+.2f} % |")  # fmt: skip


def _ranked(g: pd.DataFrame, names: pd.Series, order: list[str]) -> pd.DataFrame:
    """``g``'s rows sorted stably by the place of ``names`` (one per row) in ``order``."""
    rank = names.map({m: i for i, m in enumerate(order)}).fillna(len(order))
    return g.assign(_rank=rank.to_numpy()).sort_values("_rank", kind="stable")


def _randomised_lines(g: pd.DataFrame, family: pd.DataFrame | None = None) -> list[str]:
    """Rows against plain DQN (unpaired) first, then against the randomised agents (paired);
    :data:`POLICIES` order within each, the uncalibrated agents first."""
    # table()'s names: "randomised", "randomised + M" (unpaired), "randomised: M vs randomised",
    # "randomised" possibly tagged "randomised (75 seeds)"
    inner = g["method"].str.replace(rf"^{RUN}(: | \+ )?| vs randomised$", "", regex=True)
    g = _ranked(g.assign(_inner=inner), inner, ["", *POLICIES])
    g = g.sort_values("comparison", key=lambda c: c != "unpaired", kind="stable")
    lines = []
    for _, r in g.iterrows():
        policy = "randomised DQN" + (f" + {POLICIES.get(r['_inner'], r['_inner'])}"
                                     if r["_inner"] else "")  # fmt: skip
        vs = "plain DQN" if r["comparison"] == "unpaired" else "randomised DQN"
        lines.append(f"| {policy} | {vs} | {_cells(r, family)}")
    return lines


def page_tables(frame: pd.DataFrame, family: pd.DataFrame | None = None) -> dict[str, str]:
    """The tables of docs/results/beyond.md, one per experiment folder (``frame``: :func:`table`'s rows):
    method | headline | [family-wise |] P(improvement) | nominal return | nominal cost, rows in
    :data:`LABELS` order (randomised experiments: policy | vs | ...); the family-wise column
    with ``family`` (:func:`familywise`'s rows): the Bonferroni interval over the env's paired
    rows, ``*`` where Holm's step-down excludes 1."""
    fam = "" if family is None else " family-wise CI (Bonferroni; * Holm) |"
    head = f"| headline (95 % CI) |{fam} P(improvement) | nominal return | nominal cost |"
    rule = "|---" * (head.count("|") - 1)
    tables = {}
    for name, g in frame.groupby("experiment", sort=False):
        if RANDOMISED.search(str(name)):
            lines = [f"| policy | vs {head}", f"|---|---{rule}|", *_randomised_lines(g, family)]
        else:
            labels = EMBEDDING_LABELS if str(name).endswith("-embedding") else LABELS
            base = g["method"].str.replace(r" \(\d+ episodes\)$", "", regex=True)
            lines = [f"| method {head}", f"|---{rule}|"]
            for _, r in _ranked(g.assign(_base=base), base, list(labels)).iterrows():
                lines.append(f"| {labels.get(r['_base'], r['_base'])} | {_cells(r, family)}")
        tables[str(name)] = "\n".join(lines)
    return tables


INTRO = """# Beyond the thesis: which post-hoc mechanism makes a DQN more robust

Written by `python results/beyond/build.py` from the report folders beside it (specs in
`experiments/beyond/`). Headline: mean over the shift grid of the per-shift IQM ratio over
seeds, 95 % seed-bootstrap CI. `paired`: the calibrated agent against itself uncalibrated;
`unpaired`: domain-randomised agents against the plain agents, both uncalibrated unless named.
Nominal cost: the share of the uncalibrated nominal mean return a method gives up (on the
evaluation episodes at the nominal value). "Best by the evidence" looks at the shifted
results and is therefore not a nominal-only choice; `cc-disc-auto` is.

"""


def recomputed_ci(frame: pd.DataFrame, root: Path = HERE, method: str = "bca") -> pd.DataFrame:
    """The rows of :func:`passing` with their headline CI recomputed from the folders'
    ``ratios.csv`` by ``method`` (``bca`` or ``percentile``) through the reports' own
    ``ccalib.stats.summarise`` (seed ``SEED``): whether a headline clears 1 only by the
    interval's method. ``percentile`` gives the reports' own CI."""
    rows = []
    for _, r in passing(frame).iterrows():
        ratios = _read(root / r["experiment"], "ratios.csv")
        one = ratios[ratios["method"] == re.sub(r" \(\d+ episodes\)$", "", r["method"])]
        with warnings.catch_warnings():  # resamples drawing only missing seeds: dropped
            warnings.simplefilter("ignore", RuntimeWarning)
            summary = summarise(one, reps=REPS, level=LEVEL, seed=SEED, method=method)  # type: ignore[arg-type]
        head = summary[summary["scope"] == "overall"].iloc[0]
        rows.append({"env": r["env"], "method": r["method"], "headline": r["headline"],
                     "ci_lo": float(head["ci_lo"]), "ci_hi": float(head["ci_hi"])})  # fmt: skip
    return pd.DataFrame(rows, columns=["env", "method", "headline", "ci_lo", "ci_hi"])


FAMILY_COLUMNS = ["env", "method", "experiment", "family", "headline", "ci_lo", "ci_hi",
                  "bonferroni_lo", "bonferroni_hi", "p_value", "p_holm", "holm_excludes_1",
                  "simultaneous_lo", "simultaneous_hi", "sup_t_lo", "sup_t_hi"]  # fmt: skip


def _base_method(label: str) -> str:
    """The method name in a folder's ratios.csv of a :func:`table` label."""
    label = re.sub(r" \(\d+ episodes\)$", "", label)
    return re.sub(rf"^{RUN}: (.*) vs randomised$", r"\1", label)


def _kept(folder: Path) -> tuple[int, ...]:
    agents = _read(folder, "agents.csv")
    return tuple(sorted(int(s) for s in agents.loc[agents["kept"].astype(bool), "seed"]))


def familywise(frame: pd.DataFrame, root: Path = HERE) -> pd.DataFrame:
    """Each env's paired rows with a defined headline as one family of ``m`` comparisons.

    Replicates: rows whose experiments kept the same seeds (the plain agents: ``beyond-<env>``,
    ``-embedding``, ``-alpha``) are resampled together, one seed resample per replicate for
    all of them (``ccalib.stats.family_replicates``, the reports' ratios with flagged rows
    left out); other seed sets (the randomised agents) from the same generator on their own.
    From the (REPS, m) replicates: the Bonferroni intervals at ``1 - (1 - LEVEL) / m``, the
    percentile-bootstrap p-values of "headline = 1" with Holm's step-down, the max-statistic
    simultaneous intervals on the percentile scale (``simultaneous``) and the standardised
    ``theta -/+ c se`` ones (``sup_t``; docs/semantics.md#family-wise-intervals).
    """
    from ccalib.stats import (
        bonferroni_intervals,
        bootstrap_p_values,
        family_replicates,
        holm,
        simultaneous_intervals,
        simultaneous_percentile_intervals,
    )

    rng = np.random.default_rng(SEED)
    paired = frame[(frame["comparison"] == "paired") & frame["headline"].notna()]
    out = []
    for _, rows in paired.groupby("env", sort=False):
        rows = rows.reset_index(drop=True)
        groups: dict[tuple[int, ...], list[int]] = {}
        mats = []
        for i, r in rows.iterrows():
            ratios = _read(root / r["experiment"], "ratios.csv")
            one = ratios[(ratios["method"] == _base_method(r["method"]))
                         & ~ratios["below_r_min"].astype(bool)]  # fmt: skip
            mats.append(one.pivot(index="seed", columns="shift_value", values="ratio"))
            groups.setdefault(_kept(root / r["experiment"]), []).append(int(i))  # type: ignore[call-overload]
        m = len(rows)
        theta, boot = np.empty(m), np.empty((REPS, m))
        for seeds, idx in groups.items():
            shifts = sorted(set().union(*(mats[i].columns for i in idx)))
            data = np.stack([mats[i].reindex(index=list(seeds), columns=shifts).to_numpy()
                             for i in idx], axis=1)  # fmt: skip
            theta[idx], boot[:, idx] = family_replicates(data, REPS, rng, nan_policy="omit")
        with warnings.catch_warnings():  # resamples drawing only missing seeds: dropped
            warnings.simplefilter("ignore", RuntimeWarning)
            b_lo, b_hi = bonferroni_intervals(boot, LEVEL)
            s_lo, s_hi, _ = simultaneous_percentile_intervals(boot, LEVEL)
            t_lo, t_hi, _ = simultaneous_intervals(theta, boot, LEVEL)
        p = bootstrap_p_values(boot)
        p_holm, reject = holm(p, LEVEL)
        for i, r in rows.iterrows():
            k = int(i)  # type: ignore[call-overload]
            out.append([r["env"], r["method"], r["experiment"], m, theta[k], r["ci_lo"],
                        r["ci_hi"], b_lo[k], b_hi[k], p[k], p_holm[k], bool(reject[k]), s_lo[k],
                        s_hi[k], t_lo[k], t_hi[k]])  # fmt: skip
    return pd.DataFrame(out, columns=FAMILY_COLUMNS)


NORMALISED_COLUMNS = ["env", "method", "experiment", "return_lo", "return_hi", "headline",
                      "difference", "difference_lo", "difference_hi", "p_improvement", "p_lo",
                      "p_hi"]  # fmt: skip


def normalised(frame: pd.DataFrame, root: Path = HERE) -> pd.DataFrame:
    """Per paired row: the headline of the return difference over the env's return range
    (``ccalib.stats.normalised_headline`` with ``ccalib.agents.RETURN_RANGE``; every kept
    seed and shift value, those below r_min included) beside the ratio's headline."""
    from ccalib.agents import RETURN_RANGE
    from ccalib.stats import normalised_headline

    out = []
    for _, r in frame[frame["comparison"] == "paired"].iterrows():
        ratios = _read(root / r["experiment"], "ratios.csv")
        one = ratios[ratios["method"] == _base_method(r["method"])]
        mu = {c: one.pivot(index="seed", columns="shift_value", values=c).to_numpy()
              for c in ("mu_calibrated", "mu_uncalibrated")}  # fmt: skip
        span = RETURN_RANGE[r["env"]]
        h = normalised_headline(mu["mu_calibrated"], mu["mu_uncalibrated"], span, reps=REPS,
                                level=LEVEL, seed=SEED)  # fmt: skip
        out.append([r["env"], r["method"], r["experiment"], *span, r["headline"], h.value,
                    h.ci_lo, h.ci_hi, h.p_improvement, h.p_lo, h.p_hi])  # fmt: skip
    return pd.DataFrame(out, columns=NORMALISED_COLUMNS)


def main(root: Path = HERE) -> pd.DataFrame:
    frame = table(root)
    frame.to_csv(root / "beyond.csv", index=False)
    familywise(frame, root).to_csv(root / "familywise.csv", index=False)
    normalised(frame, root).to_csv(root / "normalised.csv", index=False)
    (root / "report.md").write_text(INTRO + markdown(frame))
    draw(frame, root / "beyond")
    return frame


if __name__ == "__main__":
    import sys

    root = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
    frame = main(root)
    print(markdown(frame))
    family = pd.read_csv(root / "familywise.csv")
    for name, text in page_tables(frame, family).items():  # the page's tables, as it shows them
        print(f"table of {name}:\n\n{text}\n")
    print("Rows meeting the bar, their CI by BCa beside the percentile CI:\n")
    ok, bca = passing(frame), recomputed_ci(frame, method="bca")
    for r, b in zip(ok.itertuples(), bca.itertuples(), strict=True):
        print(f"- {r.env} {r.method}: {r.headline:.3f}, percentile {r.ci_lo:.3f} – "
              f"{r.ci_hi:.3f}, BCa {b.ci_lo:.3f} – {b.ci_hi:.3f}")  # fmt: skip
    print("\nThose rows adjusted for their env's family of paired comparisons:\n")
    for r in passing(frame).merge(family, on=["experiment", "method"]).itertuples():
        print(f"- {r.env_x} {r.method} (family of {r.family}): Bonferroni {r.bonferroni_lo:.3f} – "
              f"{r.bonferroni_hi:.3f}, simultaneous {r.simultaneous_lo:.3f} – "
              f"{r.simultaneous_hi:.3f}, Holm {'excludes' if r.holm_excludes_1 else 'keeps'} 1")  # fmt: skip
