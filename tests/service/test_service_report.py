"""The report of an experiment whose jobs have not run: it says so instead of crashing, in
report.md, in the CLI's output and in the ``reports`` row (no Ray or training needed)."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import select
from tiny_spec import TINY_SPEC

from service.planner.plan import plan
from service.report import markdown
from service.report.data import build_report
from service.report.markdown import NO_RATIOS, fmt_ratio
from service.report.record import write_report
from service.spec.experiment import parse_spec
from service.store.tables import Report
from service.workspace import Workspace


def _planned_workspace(root: Path) -> Workspace:
    """A workspace with the tiny experiment registered and its jobs enqueued, none run."""
    spec = parse_spec(TINY_SPEC)
    ws = Workspace.resolve(root)
    store = ws.store()
    exp_id = store.register_experiment(spec.name, spec.model_dump(mode="json"), spec.spec_hash())
    store.add_jobs(exp_id, plan(spec))
    return ws


def test_a_report_before_any_job_ran_says_there_are_no_ratios(tmp_path: Path) -> None:
    with _planned_workspace(tmp_path / "ws") as ws:
        store = ws.store()
        rep = build_report(store, "tiny", ws.artefacts())
        assert not rep.has_ratios and rep.headline() == {} and rep.kept_agents().empty
        assert rep.experiment_id == store.experiment("tiny").id
        assert NO_RATIOS in markdown(rep, [])
        folder = write_report(store, rep, ws.reports)
        assert rep.folder == folder
        names = {p.name for p in folder.iterdir()}
        assert names == {"report.md", "report.html", "ratios.csv", "summary.csv", "agents.csv",
                         "evaluations.csv"}  # fmt: skip
        text = (folder / "report.md").read_text()
        assert "seeds kept 0 of 0" in text and "No improvement ratios yet" in text
        assert "## Headline" not in text
        with store.session() as s:
            rows = list(s.scalars(select(Report)))
        assert [(r.summary, r.path) for r in rows] == [({}, str(folder))]


def test_ccalib_report_of_an_experiment_not_run_yet_exits_0_and_says_so(tmp_path: Path) -> None:
    from mlflow.tracking import MlflowClient
    from typer.testing import CliRunner

    from service.cli.app import app

    with _planned_workspace(tmp_path / "ws") as ws:
        pass
    result = CliRunner().invoke(app, ["report", "tiny", "-w", str(ws.root)])
    assert result.exit_code == 0, result.output
    assert "tiny: no improvement ratios yet" in result.output
    assert "seeds kept: 0 of 0" in result.output
    assert (ws.reports / "tiny" / "report.md").exists()
    # the CLI logs the report run to MLflow itself (write_report does not)
    client = MlflowClient(ws.mlflow_uri)
    exp = client.get_experiment_by_name("tiny")
    runs = client.search_runs([exp.experiment_id], "tags.`ccalib.kind` = 'report'")
    assert len(runs) == 1
    assert "report/report.md" in {
        a.path for a in client.list_artifacts(runs[0].info.run_id, "report")
    }


def test_fmt_ratio_is_importable_from_the_package() -> None:
    assert fmt_ratio(1.23456) == "1.235" and fmt_ratio(float("nan")) == "—"
    assert fmt_ratio(None) == "—"


def test_p_improvement_counts_every_seed_even_with_rows_below_r_min() -> None:
    """Rows below r_min (no ratio) at different shift values for different seeds stay in
    P(improvement), which compares the mean returns: hand-computed over all 3 seeds, and the
    bootstrap CI is not the one-seed degenerate point."""
    import pandas as pd

    from service.report.data import improvement_frame

    mu = {  # seed -> [(calibrated, uncalibrated) at shift 1, 2, 3]
        0: [(5.0, 4.0), (-1.0, -2.0), (3.0, 3.0)],  # below r_min = 0 at shift 2
        1: [(1.0, 2.0), (6.0, 5.0), (-3.0, -1.0)],  # below r_min at shift 3
        2: [(2.0, 1.0), (4.0, 5.0), (7.0, 6.0)],  # none below
    }
    rows = [{"algo": "dqn", "method": "cc-nn", "seed": s, "shift_value": float(j + 1),
             "mu_calibrated": c, "mu_uncalibrated": u, "r_min": 0.0,
             "ratio": c / u if min(c, u) > 0 else float("nan"), "below_r_min": min(c, u) <= 0}
            for s, pairs in mu.items() for j, (c, u) in enumerate(pairs)]  # fmt: skip
    frame = improvement_frame(pd.DataFrame(rows), reps=2000, level=0.95, seed=0)
    # wins per shift: (1 + 0 + 1) / 3, (1 + 1 + 0) / 3, (0.5 + 0 + 1) / 3; their mean
    want = ((2 / 3) + (2 / 3) + (1.5 / 3)) / 3
    (row,) = frame.itertuples()
    assert row.p == pytest.approx(want)
    assert row.p_lo < row.p < row.p_hi


def test_a_method_below_r_min_everywhere_is_listed_as_undefined_not_left_out() -> None:
    """A method whose calibrated mean is below r_min at every (seed, shift value) has no IQM;
    the headline table still lists it, with its P(improvement) over the mean returns (0 here:
    it loses everywhere) and a line naming it (LunarLander's tree: returns -136 to -3495)."""
    import pandas as pd

    from service.report.data import (
        ExperimentReport,
        familywise_frame,
        improvement_frame,
        normalised_frame,
        summary_frame,
    )

    spec = parse_spec(TINY_SPEC)
    rows = []
    for method, calibrated in (("cc-disc", 1.5), ("cc-tree", -4.0)):
        for seed in range(3):
            for j in range(2):
                c, u = calibrated + seed + j, 2.0 + seed + j
                rows.append({"env": spec.env, "algo": "dqn", "method": method, "seed": seed,
                             "shift_param": "length", "shift_value": float(j),
                             "mu_calibrated": c, "mu_uncalibrated": u, "r_min": 0.0,
                             "ratio": c / u, "below_r_min": min(c, u) <= 0})  # fmt: skip
    ratios = pd.DataFrame(rows)
    assert ratios.loc[ratios["method"] == "cc-tree", "below_r_min"].all()
    rep = ExperimentReport(name="tiny", spec=spec, ratios=ratios,
                           summary=summary_frame(ratios, spec),
                           agents=pd.DataFrame(columns=["seed", "algo", "kept", "environment"]),
                           evaluations=pd.DataFrame(),
                           improvement=improvement_frame(ratios, 2000, 0.95, 0), coverage={},
                           familywise=familywise_frame(ratios, 2000, 0.95, 0),
                           normalised=normalised_frame(ratios, spec.return_range(), 2000, 0.95,
                                                       0))  # fmt: skip
    assert set(rep.headline()) == {"dqn/cc-disc"}
    text = markdown(rep, [])
    (tree_row,) = [line for line in text.splitlines() if line.startswith("| dqn | cc-tree |")]
    # no ratio, but a return difference: 6 return units below the uncalibrated, of 500
    assert tree_row == (
        "| dqn | cc-tree | undefined | — | — | 0 | 0.00 (0.00 – 0.00) | -0.012 (-0.012 – -0.012) |"
    )
    # a family of one: the family-wise interval is the CI itself
    assert "this table makes 1 comparison (every row with a headline)" in text
    assert "undefined: every ratio of `dqn/cc-tree` has a mean return at or below r_min = 0" in text
    assert any(line.startswith("| dqn | cc-disc | ") and "undefined" not in line
               for line in text.splitlines())  # fmt: skip


def test_the_headline_table_has_family_wise_intervals_and_the_normalised_difference() -> None:
    """Three methods on the same 8 seeds: the family-wise column is each headline's bootstrap
    CI at the Bonferroni level 1 - 0.05 / 3 (the report's resamples), starred where Holm's
    step-down over the three excludes 1; the return difference over the env's range [0, 500]
    is the IQM over seeds of (mu_c - mu_u) / 500 per shift value, averaged over the grid."""
    import numpy as np
    import pandas as pd
    import scipy.stats as ss

    from ccalib.stats import bootstrap_ci, normalised_headline
    from service.report.data import (
        ExperimentReport,
        familywise_frame,
        improvement_frame,
        normalised_frame,
        summary_frame,
    )

    spec = parse_spec(TINY_SPEC)
    rng = np.random.default_rng(0)
    mu_u = rng.uniform(100, 300, size=(8, 3))
    gains = {"big": 1.8, "small": 1.02, "none": 1.0}
    rows = []
    for method, gain in gains.items():
        noise = rng.uniform(0.97, 1.03, size=mu_u.shape) if method != "none" else 1.0
        mu_c = mu_u * gain * noise  # "none": the uncalibrated policy itself
        for seed in range(8):
            for j in range(3):
                c, u = float(mu_c[seed, j]), float(mu_u[seed, j])
                rows.append({"env": spec.env, "algo": "dqn", "method": method, "seed": seed,
                             "shift_param": "length", "shift_value": float(j),
                             "mu_calibrated": c, "mu_uncalibrated": u, "r_min": 0.0,
                             "ratio": c / u, "below_r_min": False})  # fmt: skip
    ratios = pd.DataFrame(rows)
    reps = 3000
    family = familywise_frame(ratios, reps, 0.95, 0)
    assert family["family"].tolist() == [3, 3, 3]
    for r in family.itertuples():
        one = ratios[ratios["method"] == r.method]
        x = one.pivot(index="seed", columns="shift_value", values="ratio").to_numpy()
        assert (r.adj_lo, r.adj_hi) == pytest.approx(
            bootstrap_ci(x, None, reps=reps, level=1 - 0.05 / 3, seed=0)
        )
    holm = dict(zip(family["method"], family["holm_excludes_1"], strict=True))
    assert holm["big"] and not holm["none"]
    normalised = normalised_frame(ratios, spec.return_range(), reps, 0.95, 0)
    for r in normalised.itertuples():
        one = ratios[ratios["method"] == r.method]
        d = ((one["mu_calibrated"] - one["mu_uncalibrated"]) / 500.0).to_numpy()
        d = d.reshape(8, 3)  # rows are seed-major, shift value within seed
        assert r.d == pytest.approx(np.mean([ss.trim_mean(d[:, j], 0.25) for j in range(3)]))
        assert r.d_lo <= r.d <= r.d_hi
        h = normalised_headline(one["mu_calibrated"].to_numpy().reshape(8, 3),
                                one["mu_uncalibrated"].to_numpy().reshape(8, 3), (0, 500),
                                reps=reps, seed=0)  # fmt: skip
        assert (r.d, r.d_lo, r.d_hi) == (h.value, h.ci_lo, h.ci_hi)
    rep = ExperimentReport(name="tiny", spec=spec, ratios=ratios,
                           summary=summary_frame(ratios, spec),
                           agents=pd.DataFrame(columns=["seed", "algo", "kept", "environment"]),
                           evaluations=pd.DataFrame(),
                           improvement=improvement_frame(ratios, reps, 0.95, 0), coverage={},
                           familywise=family, normalised=normalised)  # fmt: skip
    text = markdown(rep, [])
    header = [line for line in text.splitlines() if line.startswith("| algo | method |")][0]
    assert header == ("| algo | method | IQM ratio | 95 % CI | family-wise CI | seeds | "
                      "P(improvement) | return difference / range (95 % CI) |")  # fmt: skip
    (big,) = [line for line in text.splitlines() if line.startswith("| dqn | big |")]
    f = family.set_index("method").loc["big"]
    n = normalised.set_index("method").loc["big"]
    assert f"| {fmt_ratio(f.adj_lo)} – {fmt_ratio(f.adj_hi)} * |" in big
    assert big.endswith(f"| {n.d:+.3f} ({n.d_lo:+.3f} – {n.d_hi:+.3f}) |")
    assert "this table makes 3 comparisons" in text
    assert "return range [0, 500]" in text
