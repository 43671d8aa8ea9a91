"""results/beyond/build.py, the "Beyond the thesis" table, on committed thesis report folders:
paired rows are the reports' headlines, and agents compared with themselves unpaired give 1;
docs/results/beyond.md shows build.py's tables of the committed folders."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
THESIS = ROOT / "results" / "thesis" / "thesis-cartpole-dqn"


def _build():
    spec = importlib.util.spec_from_file_location("beyond_build", ROOT / "results/beyond/build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_table_from_report_folders(tmp_path: Path) -> None:
    build = _build()
    shutil.copytree(THESIS, tmp_path / "beyond-cartpole")
    shutil.copytree(THESIS, tmp_path / "beyond-cartpole-randomised")  # the same agents
    shutil.copytree(THESIS, tmp_path / "beyond-cartpole-randomised-30")  # a "-N": N seeds
    shutil.copytree(THESIS, tmp_path / "beyond-cartpole-randomisedx")  # not a randomised run
    frame = full = build.main(tmp_path)
    tagged = frame[frame["experiment"] == "beyond-cartpole-randomised-30"]
    assert set(tagged["method"]) >= {"randomised (30 seeds)", "randomised (30 seeds) + cc-disc",
                                     "randomised (30 seeds): cc-disc vs randomised"}  # fmt: skip
    assert "beyond-cartpole-randomisedx" not in set(frame["experiment"])
    lines = build.page_tables(frame)["beyond-cartpole-randomised-30"].splitlines()
    assert lines[2].startswith("| randomised DQN | plain DQN | 1.000 (")
    frame = frame[frame["experiment"] != "beyond-cartpole-randomised-30"]
    summary = pd.read_csv(THESIS / "summary.csv")
    for method in ("cc-disc", "cc-nn"):
        want = summary[(summary["scope"] == "overall") & (summary["method"] == method)].iloc[0]
        got = frame[(frame["method"] == method) & (frame["comparison"] == "paired")].iloc[0]
        assert (got["headline"], got["ci_lo"], got["ci_hi"]) == pytest.approx(
            (want["iqm"], want["ci_lo"], want["ci_hi"])
        )
    same = frame[frame["method"] == "randomised"].iloc[0]
    assert same["comparison"] == "unpaired"
    assert same["headline"] == pytest.approx(1.0) and same["p_improvement"] == pytest.approx(0.5)
    assert same["nominal_cost"] == 0.0 and same["n_seeds"] == 14
    ratios = pd.read_csv(THESIS / "ratios.csv")
    at = ratios[(ratios["method"] == "cc-disc") & (ratios["shift_value"] == 0.5)]
    row = frame[frame["method"] == "cc-disc"].iloc[0]
    assert row["nominal_calibrated"] == pytest.approx(at["mu_calibrated"].mean())
    assert (tmp_path / "beyond.csv").is_file() and (tmp_path / "beyond.png").is_file()
    text = (tmp_path / "report.md").read_text()
    assert "| CartPole | cc-disc | paired | 1.046 (1.020 – 1.092) | 14 |" in text
    # the family: every paired row with a headline (the copies share their seeds), its
    # headlines the reports', each Bonferroni interval around the row's own CI
    family = pd.read_csv(tmp_path / "familywise.csv")
    paired = full[(full["comparison"] == "paired") & full["headline"].notna()]
    assert len(family) == len(paired) and set(family["family"]) == {len(paired)}
    both = family.merge(paired, on=["experiment", "method"], suffixes=("", "_row"))
    assert both["headline"].to_numpy() == pytest.approx(both["headline_row"].to_numpy(), rel=1e-12)
    assert (both["bonferroni_lo"] <= both["ci_lo"]).all()
    assert (both["ci_hi"] <= both["bonferroni_hi"]).all()
    assert (both["bonferroni_lo"] <= both["simultaneous_lo"] + 1e-12).all()
    assert (both["simultaneous_hi"] <= both["bonferroni_hi"] + 1e-12).all()
    lines = build.page_tables(full, family)["beyond-cartpole"].splitlines()
    assert "family-wise CI (Bonferroni; * Holm)" in lines[0]
    (disc,) = [line for line in lines if line.startswith("| CC-DISC, thesis rule")]
    f = family[(family["experiment"] == "beyond-cartpole") & (family["method"] == "cc-disc")].iloc[
        0
    ]
    assert f"| {f['bonferroni_lo']:.3f} – {f['bonferroni_hi']:.3f} *" in disc
    # the return difference over CartPole's range [0, 500], by hand from ratios.csv
    from scipy.stats import trim_mean

    diff = pd.read_csv(tmp_path / "normalised.csv").set_index(["experiment", "method"])
    assert len(diff) == (full["comparison"] == "paired").sum()
    one = ratios[ratios["method"] == "cc-disc"]
    d = (one["mu_calibrated"] - one["mu_uncalibrated"]) / 500.0
    per_shift = d.groupby(one["shift_value"]).apply(lambda x: trim_mean(x, 0.25))
    got = diff.loc[("beyond-cartpole", "cc-disc")]
    assert got["difference"] == pytest.approx(per_shift.mean(), rel=1e-12)
    assert got["difference_lo"] <= got["difference"] <= got["difference_hi"]
    assert (got["return_lo"], got["return_hi"]) == (0.0, 500.0)


@pytest.fixture(scope="module")
def committed() -> tuple:
    """build.py and its table of the committed folders (built once: it bootstraps them all)."""
    build = _build()
    return build, build.table()


PAGE = ROOT / "docs" / "results" / "beyond.md"  # the page that shows build.py's tables


def test_the_page_tables_are_the_committed_folders(committed) -> None:
    """Every table of docs/results/beyond.md is build.py's, from the committed folders."""
    build, table = committed
    frame = pd.read_csv(ROOT / "results" / "beyond" / "beyond.csv")
    # the committed CSV is the folders' (run: python results/beyond/build.py)
    pd.testing.assert_frame_equal(frame, table, check_dtype=False, rtol=1e-12)
    family = pd.read_csv(ROOT / "results" / "beyond" / "familywise.csv")
    tables = build.page_tables(frame, family)
    assert {n.split("-")[1] for n in tables} >= {"cartpole", "mountaincar"}
    page = PAGE.read_text()
    for name, text in tables.items():
        assert text in page, (
            f"{PAGE.name} lacks the table of {name}: python results/beyond/build.py"
        )
        assert len(text.splitlines()) - 2 == (frame["experiment"] == name).sum()


def test_the_committed_family_wise_intervals_are_the_folders(committed) -> None:
    """familywise.csv is build.familywise of the committed folders (bit for bit up to float
    printing), and the adjusted intervals say what the page says: CartPole's thesis rule,
    `fallback: auto` and test-time adaptation stay above 1, LunarLander's CC-NN `auto` rows
    (on states and on embeddings) do not."""
    build, frame = committed
    family = pd.read_csv(ROOT / "results" / "beyond" / "familywise.csv")
    again = build.familywise(frame)
    pd.testing.assert_frame_equal(family, again, check_dtype=False, rtol=1e-12)
    rows = family.set_index(["env", "method"])
    assert set(family.groupby("env")["family"].first()) == {20, 22, 17, 21}
    for method in ("cc-disc", "cc-disc-auto", "cc-disc-tta"):
        r = rows.loc[("CartPole-v1", method)]
        assert r["bonferroni_lo"] > 1 and r["holm_excludes_1"]
    for method in ("cc-nn-auto", "cc-nn-embedding-auto (20 episodes)"):
        r = rows.loc[("LunarLander-v3", method)]
        assert r["ci_lo"] > 1 and r["bonferroni_lo"] < 1 and not r["holm_excludes_1"]


def test_the_committed_normalised_differences_are_the_folders(committed) -> None:
    """normalised.csv is build.normalised of the committed folders: recomputed here for
    MountainCar's `fallback: auto` and thesis rule (the ratio's fragile env) and LunarLander's
    CC-NN `auto` (the bootstrap makes the whole file too slow to redo in a test)."""
    build, frame = committed
    committed_csv = pd.read_csv(ROOT / "results" / "beyond" / "normalised.csv")
    pick = [("beyond-mountaincar", "cc-disc-auto"), ("beyond-mountaincar", "cc-disc"),
            ("beyond-lunarlander", "cc-nn-auto")]  # fmt: skip
    key = list(zip(frame["experiment"], frame["method"], strict=True))
    again = build.normalised(frame[[k in pick for k in key]])
    want = committed_csv[[k in pick for k in zip(committed_csv["experiment"],
                                                 committed_csv["method"], strict=True)]]  # fmt: skip
    pd.testing.assert_frame_equal(want.reset_index(drop=True), again, check_dtype=False,
                                  rtol=1e-12)  # fmt: skip
    assert len(committed_csv) == (frame["comparison"] == "paired").sum()


def test_recomputed_percentile_cis_are_the_reports_and_bca_is_printed_beside(committed) -> None:
    """recomputed_ci(..., "percentile") on LunarLander's passing rows (the folder with flagged
    ratios and a shift value with none defined) gives each row's own CI, handled as the report
    handles them, so its BCa interval is a like-for-like check of the same resamples."""
    build, frame = committed
    lunar = frame[frame["env"] == "LunarLander-v3"]
    ok = build.passing(lunar)
    assert len(ok) and (ok["ci_lo"] > 1).all() and (ok["nominal_cost"] < 0.01).all()
    again = build.recomputed_ci(lunar, method="percentile")
    assert again[["ci_lo", "ci_hi"]].to_numpy() == pytest.approx(ok[["ci_lo", "ci_hi"]].to_numpy())
    bca = build.recomputed_ci(lunar, method="bca")
    assert (bca["ci_lo"] <= bca["headline"]).all() and (bca["headline"] <= bca["ci_hi"]).all()
    assert not np.allclose(bca["ci_lo"], again["ci_lo"])  # another interval, not a copy


def test_a_method_below_r_min_everywhere_is_an_undefined_row_not_a_missing_one(committed) -> None:
    """LunarLander's tree (thesis rule) has every calibrated mean below r_min = 0: its row is
    there, headline NaN (the page: "undefined"), P(improvement) 0 and its nominal cost."""
    build, frame = committed
    tree = frame[(frame["env"] == "LunarLander-v3") & (frame["method"] == "cc-disc-tree")]
    (row,) = tree.itertuples()
    assert pd.isna(row.headline) and row.n_seeds == 0 and row.p_improvement == 0.0
    assert row.nominal_calibrated < 0 < row.nominal_uncalibrated and row.nominal_cost > 1
    tables = build.page_tables(frame)
    assert "| CC-DISC, tree | undefined (every ratio below r_min) |" in tables["beyond-lunarlander"]


def test_lunarlanders_unpaired_rows_leave_out_means_below_r_min(committed) -> None:
    """Randomised against plain LunarLander agents: the plain agents' IQM is below r_min = 0 at
    the weakest gravities, so those leave the grid; the headline is the mean of the per-shift
    ratios of trimmed means over each group's kept seeds above r_min, recomputed here."""
    from scipy.stats import trim_mean

    _, frame = committed
    folders = ROOT / "results" / "beyond"
    row = frame[(frame["experiment"] == "beyond-lunarlander-randomised")
                & (frame["method"] == "randomised")].iloc[0]  # fmt: skip

    def kept_means(name: str) -> pd.DataFrame:
        agents = pd.read_csv(folders / name / "agents.csv")
        ev = pd.read_csv(folders / name / "evaluations.csv")
        ev = ev[
            ev["seed"].isin(agents.loc[agents["kept"], "seed"]) & (ev["method"] == "uncalibrated")
        ]
        return ev.pivot(index="seed", columns="shift_value", values="mean_return")

    a, b = kept_means("beyond-lunarlander-randomised"), kept_means("beyond-lunarlander")
    ratios = []
    for g in b.columns:
        xa, xb = a[g][a[g] > 0], b[g][b[g] > 0]
        if len(xa) and len(xb):
            ratios.append(trim_mean(xa, 0.25) / trim_mean(xb, 0.25))
    assert trim_mean(b[-0.5], 0.25) < 0 < len(ratios) < len(b.columns) + 1
    assert row["headline"] == pytest.approx(np.mean(ratios), rel=1e-12)
    assert row["ci_lo"] <= row["headline"] <= row["ci_hi"] and row["n_seeds"] == len(a)
