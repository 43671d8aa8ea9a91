"""Writing a report folder: CSV tables, figures, report.md and report.html (the same report as
one self-contained page, figures inlined, for MLflow's artifact viewer), and a comparison's files.

Nothing here touches the database or MLflow: :mod:`service.report.record` records the
``reports`` row, and the caller logs the folder to MLflow (``Tracker.log_report``).
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from service.report.data import ExperimentReport, comparison_frame
from service.report.figures import figures
from service.report.html import html_page
from service.report.markdown import comparison_markdown, markdown


def write_folder(rep: ExperimentReport, reports_dir: Path) -> Path:
    """Write ``reports_dir/<experiment>/``: ratios, summary, agents and evaluations as CSV,
    the figures as PNG + SVG, report.md and report.html. Sets and returns ``rep.folder``."""
    import matplotlib

    matplotlib.use("Agg")
    folder = Path(reports_dir) / rep.name
    folder.mkdir(parents=True, exist_ok=True)
    rep.ratios.to_csv(folder / "ratios.csv", index=False)
    rep.summary.to_csv(folder / "summary.csv", index=False)
    agents = rep.agents.drop(columns=["agent_key"])
    if "environment" in agents:  # one JSON object per agent, empty for agents without one
        agents["environment"] = [
            json.dumps(e, sort_keys=True) if e else "" for e in agents["environment"]
        ]
    agents.to_csv(folder / "agents.csv", index=False)
    rep.evaluations.to_csv(folder / "evaluations.csv", index=False)
    names = figures(rep, folder)
    text = markdown(rep, names)
    (folder / "report.md").write_text(text)
    (folder / "report.html").write_text(html_page(text, rep.name, folder))
    rep.folder = folder
    return folder


def write_comparison(
    reports: list[ExperimentReport], reports_dir: Path
) -> tuple[pd.DataFrame, Path]:
    """``ccalib report A B``: the experiments' headlines in one Markdown table and CSV, in
    ``reports_dir/compare-A-vs-B/``. Returns the table and the Markdown file's path."""
    df = comparison_frame(reports)
    names = [r.name for r in reports]
    folder = Path(reports_dir) / ("compare-" + "-vs-".join(names))
    folder.mkdir(parents=True, exist_ok=True)
    df.to_csv(folder / "comparison.csv", index=False)
    (folder / "comparison.md").write_text(comparison_markdown(names, df))
    return df, folder / "comparison.md"
