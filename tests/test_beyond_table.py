"""results/beyond/build.py, the "Beyond the thesis" table, on committed thesis report folders:
paired rows are the reports' headlines, and agents compared with themselves unpaired give 1."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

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
    frame = build.main(tmp_path)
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


def test_the_readme_tables_are_the_committed_folders() -> None:
    """Every README table of "Beyond the thesis" is build.py's, from the committed folders."""
    build = _build()
    frame = pd.read_csv(ROOT / "results" / "beyond" / "beyond.csv")
    # the committed CSV is the folders' (run: python results/beyond/build.py)
    pd.testing.assert_frame_equal(frame, build.table(), check_dtype=False, rtol=1e-12)
    tables = build.readme_tables(frame)
    assert {n.split("-")[1] for n in tables} >= {"cartpole", "mountaincar"}
    readme = (ROOT / "README.md").read_text()
    for name, text in tables.items():
        assert text in readme, f"README lacks the table of {name}: python results/beyond/build.py"
        assert len(text.splitlines()) - 2 == (frame["experiment"] == name).sum()
