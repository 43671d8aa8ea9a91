"""Reports: per-seed ratios → IQM and bootstrap CIs (ccalib.stats) → tables, Markdown, figures.

- :mod:`service.report.data`: :class:`ExperimentReport` and :func:`build_report` (numbers only)
- :mod:`service.report.markdown`: report.md and comparison.md text, :func:`fmt_ratio`
- :mod:`service.report.figures`: the PNG + SVG figures
- :mod:`service.report.html`: report.html, the Markdown as one page with the figures inlined
- :mod:`service.report.files`: the report folder (CSV, figures, report.md/.html), comparisons
- :mod:`service.report.record`: the ``reports`` row; :func:`write_report` = folder + row

MLflow logging is the caller's (``Tracker.log_report``). Note that ``service.report.figures``
names the function here, re-exported over the submodule of the same name: import the module's
other names with ``from service.report.figures import ...``.
"""

from __future__ import annotations

from service.report.data import (
    ExperimentReport,
    build_report,
    comparison_frame,
    improvement_frame,
    summary_frame,
)
from service.report.figures import figures
from service.report.files import write_comparison, write_folder
from service.report.markdown import comparison_markdown, fmt_ratio, markdown, returns_table
from service.report.record import record_report, write_report

__all__ = [
    "ExperimentReport",
    "build_report",
    "comparison_frame",
    "comparison_markdown",
    "figures",
    "fmt_ratio",
    "improvement_frame",
    "markdown",
    "record_report",
    "returns_table",
    "summary_frame",
    "write_comparison",
    "write_folder",
    "write_report",
]
